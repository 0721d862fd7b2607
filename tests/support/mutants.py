"""Mutation check: does the fast test subset notice a deliberate physics or plumbing bug?

    python3 tasks.py mutants                    # every curated mutant, 2 at a time (what the README reports)
    .venv/bin/python tests/support/mutants.py [ID ...] [--jobs N] [--json FILE]

Each mutant of ``MUTANTS`` is one exact snippet of flexarm/ or flexarm_fmu/ replaced by a plausible bug (a
sign, a factor, a swapped weight, a dropped term, a misrouted parameter). One at a time, on a fresh copy of
the checkout's tracked and new files (never the checkout itself), the snippet is replaced (it must occur
exactly once) and ``FAST_TESTS`` runs with the copy first on the import path, its own empty numba cache
(numba keys its cache by the source file's mtime, so a kernel inlined from a mutated file could otherwise come
back from another mutant's or the original's cache) and a time limit. A mutant is killed when the subset
fails (or runs past ``MUTANT_TIMEOUT_S``); the unmutated copy must pass first. Plain string replacement keeps
the list deterministic and reviewable (mutmut's random operators mostly hit messages and defaults).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MUTANT_TIMEOUT_S = 900  # the unmutated subset took 279 s on the shared 2-core machine; a crawl past 3x that is a kill

# The tests that build or run no FMU and are not slow (the markers of pyproject.toml; conftest.py marks every
# test that uses an FMU build): what a physics or plumbing bug must fail without minutes of builds.
FAST_TESTS = ["-m", "not fmu and not slow"]

# (id, file, exact original snippet, replacement)
MUTANTS = [
    ("M-centrifugal-sign", "flexarm/kernels.py",
     "fo0 = m * gam0 - thetad * thetad * rs0 + 2.0 * thetad * syd * (-c)",
     "fo0 = m * gam0 + thetad * thetad * rs0 + 2.0 * thetad * syd * (-c)"),
    ("V-coriolis-factor", "flexarm/kernels.py",
     "fth = ers0 * gam0 + ers1 * gam1 + 2.0 * thetad * qdmq",
     "fth = ers0 * gam0 + ers1 * gam1 + 1.0 * thetad * qdmq"),
    ("M-rotary-inertia-x1.01", "flexarm/kernels.py",
     "+ ers1 * (ja1 * jt[b] + jta * jo[1, b]) + jth * jta * jt[b])",
     "+ ers1 * (ja1 * jt[b] + jta * jo[1, b]) + 1.01 * jth * jta * jt[b])"),
    ("M-angle-elastic-sign", "flexarm/kernels.py",
     "cpl = proj * sbar[i, k] + jta * sxb[i, k]",
     "cpl = proj * sbar[i, k] - jta * sxb[i, k]"),
    ("M-motor-inertia-x1.01", "flexarm/kernels.py",
     "M[i, i] += motor[i]",
     "M[i, i] += 1.01 * motor[i]"),
    ("payload-J-missing-L", "flexarm/model.py",
     "j0[last] += mp * p.lengths[last] ** 2",
     "j0[last] += mp * p.lengths[last]"),
    ("payload-dropped-from-M-coupling", "flexarm/model.py",
     "sxb[last] += mp * p.lengths[last] * tip_w[last]",
     "sxb[last] += 0.0 * mp * p.lengths[last] * tip_w[last]"),
    ("payload-M_ff-half", "flexarm/model.py",
     "mff[last] += mp * np.outer(tip_w[last], tip_w[last])",
     "mff[last] += 0.5 * mp * np.outer(tip_w[last], tip_w[last])"),
    ("E-x1.01-in-build_model", "flexarm/model.py",
     "link_fem(p.lengths[i], p.areas[i], p.youngs_modulus[i], p.density[i], p.second_moments[i], ne)",
     "link_fem(p.lengths[i], p.areas[i], 1.01 * p.youngs_modulus[i], p.density[i], p.second_moments[i], ne)"),
    ("Gamma-tip-deflection-half", "flexarm/model.py",
     "gamma[i, cols] += tip_w[i] / p.lengths[i]",
     "gamma[i, cols] += 0.5 * tip_w[i] / p.lengths[i]"),
    ("Eq8-Kv-halved", "flexarm/control_law.py",
     "kp * e + kv * ed, feedforward,",
     "kp * e + 0.5 * kv * ed, feedforward,"),
    ("Eq8-Kp-halved", "flexarm/control_law.py",
     "kp * e + kv * ed, feedforward,",
     "0.5 * kp * e + kv * ed, feedforward,"),
    ("Eq8-M_rf-sign", "flexarm/control_law.py",
     "ff[i] += M[i, n + j] * q_f_ddot[j]",
     "ff[i] -= M[i, n + j] * q_f_ddot[j]"),
    ("Eq8-V-dropped", "flexarm/control_law.py",
     "ff[i] += V[i] + G[i]",
     "ff[i] += G[i]"),
    ("Eq8-lead-backwards", "flexarm/control_law.py",
     "grid_row(packed, t_start, step, t + lead, ahead)",
     "grid_row(packed, t_start, step, t - lead, ahead)"),
    ("lead-default-h", "flexarm/control_law.py",
     "return 0.5 * step if step is not None else 0.0",
     "return step if step is not None else 0.0"),
    ("interpolation-weights-swapped", "flexarm/interpolation.py",
     "out[j] = (1.0 - w) * packed[k, j] + w * packed[k + 1, j]",
     "out[j] = w * packed[k, j] + (1.0 - w) * packed[k + 1, j]"),
    ("integrator-beta", "flexarm/integrator.py",
     "beta = 0.25 * (gamma + 0.5) ** 2",
     "beta = 0.25 * (gamma + 0.5)"),
    ("integrator-alpha_f", "flexarm/integrator.py",
     "alpha_f = rho / (rho + 1)",
     "alpha_f = rho / (rho + 2)"),
    ("integrator-velocity-weights-swapped", "flexarm/integrator.py",
     "v += h_step * ((1.0 - gamma) * acc_alpha + gamma * aa)",
     "v += h_step * ((1.0 - gamma) * aa + gamma * acc_alpha)"),
    ("integrator-error-control-off", "flexarm/integrator.py",
     "if error > error_tol * max(1.0, np.max(np.abs(q))):",
     "if error > 1e3 * error_tol * max(1.0, np.max(np.abs(q))):"),
    ("trajectory-grid-not-increasing-accepted", "flexarm/trajectory.py",
     "if not np.all(steps > 0.0):",
     "if not np.all(steps >= 0.0):"),
    ("trajectory-infinite-accepted", "flexarm/trajectory.py",
     "bad = np.argwhere(~np.isfinite(value))",
     "bad = np.argwhere(np.isnan(value))"),
    ("fmu-motor_inertia-to-hub", "flexarm_fmu/plant_slave.py",
     '"motor_inertia": "motor_inertia"}',
     '"motor_inertia": "hub_inertia"}'),
    ("fmu-density-ignored", "flexarm_fmu/plant_slave.py",
     "data.update({field: self.parameters[name] for name, field in ARM_FIELDS.items()})",
     "data.update({field: self.parameters[name] for name, field in ARM_FIELDS.items() if name != \"density\"})"),
]


def tree_files() -> list[str]:
    """The checkout's tracked and new (not ignored) files: what a commit of the working tree would hold."""
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                         check=True, capture_output=True).stdout.decode()
    return [f for f in out.split("\0") if f and (ROOT / f).is_file()]


def copy_tree(dest: Path, files: list[str]) -> None:
    for f in files:
        (dest / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dest / f)


def apply(dest: Path, path: str, original: str, replacement: str) -> None:
    target = dest / path
    text = target.read_text()
    count = text.count(original)
    if count != 1:
        raise SystemExit(f"mutant snippet found {count} times in {path} (expected once): {original!r}")
    target.write_text(text.replace(original, replacement))


def run_subset(dest: Path) -> tuple[bool, str, float]:
    """(passed, first failing test or reason, seconds) of FAST_TESTS on the copy in ``dest``."""
    env = dict(os.environ, PYTHONPATH=str(dest), NUMBA_CACHE_DIR=str(dest / ".numba-cache"),
               OPENBLAS_NUM_THREADS="1", PYTHONDONTWRITEBYTECODE="1")
    start = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                               "--timeout", "300", *FAST_TESTS], cwd=dest, env=env, capture_output=True,
                              text=True, timeout=MUTANT_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return False, f"timed out after {MUTANT_TIMEOUT_S} s", time.perf_counter() - start
    seconds = time.perf_counter() - start
    failed = [line.split(" ", 1)[1].split(" - ")[0] for line in proc.stdout.splitlines()
              if line.startswith(("FAILED ", "ERROR "))]
    reason = failed[0] if failed else proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else proc.stderr[-300:]
    return proc.returncode == 0, reason, seconds


def check_copy_imports_itself(dest: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(dest))
    out = subprocess.run([sys.executable, "-c", "import flexarm, flexarm_fmu; print(flexarm.__file__); "
                          "print(flexarm_fmu.__file__)"], env=env, cwd=dest, capture_output=True, text=True,
                         check=True)
    for line in out.stdout.split():
        if not Path(line).resolve().is_relative_to(dest.resolve()):
            raise SystemExit(f"the copy does not import its own packages: {line}")


def run_mutant(tmp: Path, files: list[str], mutant) -> dict:
    name, path, original, replacement = mutant
    dest = tmp / name
    copy_tree(dest, files)
    apply(dest, path, original, replacement)
    passed, reason, seconds = run_subset(dest)
    shutil.rmtree(dest)
    print(f"{'killed  ' if not passed else 'SURVIVED'} {name} ({seconds:.0f} s){': ' + reason if not passed else ''}",
          flush=True)
    return {"mutant": name, "file": path, "killed": not passed, "by": "" if passed else reason,
            "seconds": round(seconds, 1)}


def main(argv: list[str]) -> int:
    if {"-h", "--help"} & set(argv):
        print(__doc__.strip())
        return 0
    json_path, jobs = None, 1
    for flag in ("--json", "--jobs"):
        if flag in argv:
            i = argv.index(flag)
            value, argv = argv[i + 1], argv[:i] + argv[i + 2:]
            json_path, jobs = (value, jobs) if flag == "--json" else (json_path, int(value))
    chosen = [m for m in MUTANTS if not argv or m[0] in argv]
    if argv and len(chosen) != len(argv):
        print(f"unknown mutant(s): {sorted(set(argv) - {m[0] for m in MUTANTS})}", file=sys.stderr)
        return 2
    files = tree_files()
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="flexarm-mutants-") as tmp:
        tmp = Path(tmp)
        baseline = tmp / "baseline"
        copy_tree(baseline, files)
        for _, path, original, _ in chosen:  # every snippet exists exactly once before any mutant runs
            apply(baseline, path, original, original)
        check_copy_imports_itself(baseline)
        passed, reason, seconds = run_subset(baseline)
        print(f"unmutated copy: {'passes' if passed else 'FAILS: ' + reason} ({seconds:.0f} s)", flush=True)
        if not passed:
            return 1
        shutil.rmtree(baseline)
        with ThreadPoolExecutor(max_workers=jobs) as pool:  # each mutant is its own pytest process
            results = list(pool.map(lambda m: run_mutant(tmp, files, m), chosen))
    killed = sum(r["killed"] for r in results)
    total_s = time.perf_counter() - start
    print(f"{killed}/{len(results)} mutants killed in {total_s / 60:.1f} min ({jobs} at a time)"
          + ("" if killed == len(results) else f"; survived: {', '.join(r['mutant'] for r in results if not r['killed'])}"))
    if json_path:
        Path(json_path).write_text(json.dumps({"killed": killed, "total": len(results), "minutes": total_s / 60,
                                               "jobs": jobs, "mutants": results}, indent=1) + "\n")
    return 0 if killed == len(results) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
