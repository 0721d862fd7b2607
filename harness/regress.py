"""Regression of the closed loop through the FMUs against committed reference results.

Scenarios: payload 0 and 5 kg x Gauss-Seidel and Jacobi coupling, and the adaptive variant at 0 and 5 kg
(Gauss-Seidel) (``SCENARIOS``), each a
``harness.closed_loop.fmu_loop`` over the first ``STOP_TIME`` = 3 s of the window (kept short for CI), 1 ms
step. References are ``REFERENCE_DIR/<scenario>.csv`` (``harness/reference/``, installed with the package) in
``fmpy.util.write_csv``/``read_csv`` format.

Every run must reach its stop time (completed and last time == stop). Every recorded signal is compared
with ``fmpy.util.validate_signal``, whose tube half-width is ``dy * (max - min)`` of the reference (default
dy = 0.1, i.e. 10 % of the range) widened by a min/max filter ``dx`` samples wide over a ``num``-point
resampling (default 20 of 1000 points: 60 ms over 3 s, which alone admits centimetres of tip error at
arm speeds). Here: ``num`` = the reference's own sample count, ``dx = 1`` (no widening: the runs are
fixed-step, so the time grids coincide) and ``dy = tolerance / range`` for an ABSOLUTE tolerance per
signal (``TOLERANCES``): 1e-4 m on the tips, so a 1 mm tip change fails by 10x. Constant reference
signals (range 0, where validate_signal would use 0.5 or |y| * dy) are compared directly.

    report = run_regression(plant_fmu, controller_fmu)              # compare
    report = run_regression(plant_fmu, controller_fmu, update=True) # rewrite the references on purpose
    print(report["text"])

``flexarm regress [--update] [--plots DIR]`` does the same with the default FMUs.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from fmpy.util import read_csv, validate_signal, write_csv

from .closed_loop import fmu_loop
from .master import LoopResult

REFERENCE_DIR = Path(__file__).resolve().parent / "reference"
STOP_TIME = 3.0  # s: the first 3 s of the paper's window
STEP = 1e-3
SCENARIOS = [{"name": f"payload{m:g}_{c}", "payload_kg": float(m), "coupling": c}
             for m in (0.0, 5.0) for c in ("gauss-seidel", "jacobi")]
# the adaptive variant (flexarm.payload: the payload estimated online, unknown to the controller)
SCENARIOS += [{"name": f"adaptive_payload{m:g}_gauss-seidel", "payload_kg": float(m), "coupling": "gauss-seidel",
               "controller": {"payload_estimation": True}} for m in (0.0, 5.0)]
# absolute tolerances by signal (first match of the variable name's prefix wins); None = relative REL_TOL
TOLERANCES = (("tip_", 1e-4), ("w_tip", 1e-5), ("q_ref", 1e-5), ("q[", 1e-5), ("dq[", 1e-4), ("tau[", None))
REL_TOL = 1e-3  # of the reference's range, for signals without an absolute tolerance


def tolerance(column: str, y_ref: np.ndarray) -> float:
    """Absolute tolerance for a '<component>.<variable>' column."""
    variable = column.split(".", 1)[-1]
    for prefix, value in TOLERANCES:
        if variable.startswith(prefix):
            if value is not None:
                return value
            break
    span = float(np.ptp(y_ref)) if y_ref.size else 0.0
    return REL_TOL * span if span > 0 else REL_TOL * max(1.0, float(np.abs(y_ref).max(initial=0.0)))


def compare_signal(t, y, t_ref, y_ref, tol: float) -> dict | None:
    """None if y(t) lies in the tube y_ref +- tol, else where and by how much it leaves it."""
    t, y, t_ref, y_ref = (np.asarray(a, dtype=float) for a in (t, y, t_ref, y_ref))
    span = float(np.ptp(y_ref))
    if span > 0:
        t_band, y_min, y_max, i_out = validate_signal(t, y, t_ref.copy(), y_ref, num=len(t_ref), dx=1,
                                                      dy=tol / span)
        lo, hi = np.interp(t, t_band, y_min), np.interp(t, t_band, y_max)
    else:  # constant reference: validate_signal's band would be 0.5 (zero signal) or |y| * dy
        lo, hi = y_ref[0] - tol, y_ref[0] + tol
        i_out = ((y < lo) | (y > hi)) & (t >= t_ref[0]) & (t <= t_ref[-1])
        lo, hi = np.full_like(t, lo), np.full_like(t, hi)
    ends = (t == t_ref[0]) | (t == t_ref[-1])  # validate_signal skips the end points; check them too
    i_out = i_out | ((y < lo) | (y > hi)) & ends | ~np.isfinite(y)
    if not i_out.any():
        return None
    diff = np.abs(y - np.interp(t, t_ref, y_ref))
    diff[~np.isfinite(diff)] = np.inf
    worst = int(np.argmax(np.where(i_out, diff, -1.0)))
    out = np.flatnonzero(i_out)
    return {"n_out": int(out.size), "first_time": float(t[out[0]]), "last_time": float(t[out[-1]]),
            "worst_time": float(t[worst]), "max_diff": float(diff[worst]), "tolerance": float(tol),
            "value": float(y[worst]), "reference": float(np.interp(t[worst], t_ref, y_ref)),
            "band": (lo, hi, i_out)}


def check_scenario(name: str, run: LoopResult, reference_dir, stop_time: float = STOP_TIME, step: float = STEP,
                   plot_dir=None) -> dict:
    """Check one run: it reached ``stop_time``, and every column of its reference matches."""
    r = run.result
    last = float(r["time"][-1]) if r.size else math.nan
    reached = bool(run.completed and r.size and abs(last - stop_time) <= 0.5 * step)
    entry = {"scenario": name, "completed": bool(run.completed), "last_time": last, "stop_time": stop_time,
             "reached_stop": reached, "message": run.message, "failures": [], "missing": [], "error": ""}
    path = Path(reference_dir) / f"{name}.csv"
    if not path.is_file():
        entry["error"] = f"no reference {path} (run with update=True once, on purpose)"
    else:
        ref = read_csv(str(path))
        for column in ref.dtype.names[1:]:
            if column not in r.dtype.names:
                entry["missing"].append(column)
                continue
            if not r.size:
                continue
            failure = compare_signal(r["time"], r[column], ref["time"], ref[column], tolerance(column, ref[column]))
            if failure:
                entry["failures"].append({"signal": column, **failure})
        if plot_dir and entry["failures"]:
            entry["plot"] = _plot(name, r, ref, entry["failures"], Path(plot_dir))
    for failure in entry["failures"]:
        failure.pop("band", None)
    entry["passed"] = bool(reached and not entry["failures"] and not entry["missing"] and not entry["error"])
    return entry


def _plot(name, r, ref, failures, plot_dir: Path) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plot_dir.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(len(failures), 1, figsize=(8, 2.6 * len(failures)), sharex=True, squeeze=False)
    for ax, f in zip(axes[:, 0], failures):
        lo, hi, i_out = f["band"]
        t = r["time"]
        ax.fill_between(t, lo, hi, color="0.85", label=f"reference +- {f['tolerance']:.3g}")
        ax.plot(ref["time"], ref[f["signal"]], "k-", lw=0.8, label="reference")
        ax.plot(t, r[f["signal"]], "b-", lw=0.8, label="result")
        ax.plot(t[i_out], r[f["signal"]][i_out], "r.", ms=2, label=f"{f['n_out']} outside")
        ax.set_ylabel(f["signal"])
        ax.legend(fontsize=7, loc="best")
        ax.grid(True)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"{name}: failing signals")
    fig.tight_layout()
    out = plot_dir / f"{name}.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return str(out)


def format_report(report: dict) -> str:
    lines = []
    for e in report["scenarios"]:
        head = "PASS" if e["passed"] else "FAIL"
        lines.append(f"{head} {e['scenario']}: last t = {e['last_time']:.6g} s of {e['stop_time']:.6g} s"
                     f"{'' if e['reached_stop'] else ' — did NOT reach its stop time (' + e['message'] + ')'}")
        if e["error"]:
            lines.append(f"    {e['error']}")
        for column in e["missing"]:
            lines.append(f"    {column}: in the reference, not in the result")
        for f in e["failures"]:
            lines.append(f"    {f['signal']}: {f['n_out']} samples outside +-{f['tolerance']:.3g} from t = "
                         f"{f['first_time']:.6g} to {f['last_time']:.6g} s; worst at t = {f['worst_time']:.6g} s: "
                         f"{f['value']:.9g} vs reference {f['reference']:.9g} (|diff| = {f['max_diff']:.3g})")
        if e.get("plot"):
            lines.append(f"    plot: {e['plot']}")
        if e.get("updated"):
            lines.append(f"    reference written: {e['updated']}")
    lines.append(f"{'PASSED' if report['passed'] else 'FAILED'}: {sum(e['passed'] for e in report['scenarios'])}"
                 f"/{len(report['scenarios'])} scenarios")
    return "\n".join(lines)


def _run_scenarios(plant_fmu, controller_fmu, scenarios, stop_time, step):
    runs = []
    for s in scenarios:
        try:
            runs.append(fmu_loop(str(plant_fmu), str(controller_fmu), payload_kg=s["payload_kg"], step=step,
                                   coupling=s["coupling"], stop_time=stop_time, controller_start=s.get("controller")))
        except ValueError as exc:  # an FMU refused its setup: a run that never started
            runs.append(LoopResult(np.zeros(0, [("time", float)]), False, stop_time, str(exc), 0.0, []))
    return runs


def run_regression(plant_fmu, controller_fmu, reference_dir=REFERENCE_DIR, update: bool = False, plot_dir=None,
                   scenarios=None, stop_time: float = STOP_TIME, step: float = STEP, isolate: bool = True) -> dict:
    """Rerun the scenarios and compare (or, with ``update=True``, rewrite the references — only from runs that
    reached their stop time). Returns {"passed", "scenarios": [per-scenario dicts], "text"}.

    ``isolate``: run the co-simulations in one fresh (spawned) process, so this process never loads the
    FMUs (pythonfmu FMUs built without the project's shim have corrupted the heap at exit after several
    runs: "corrupted double-linked list", seen once in the stand-in tests)."""
    reference_dir = Path(reference_dir)
    scenarios = list(scenarios or SCENARIOS)
    if isolate:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
            runs = pool.submit(_run_scenarios, plant_fmu, controller_fmu, scenarios, stop_time, step).result()
    else:
        runs = _run_scenarios(plant_fmu, controller_fmu, scenarios, stop_time, step)
    entries = []
    for scenario, run in zip(scenarios, runs):
        name = scenario["name"]
        if update:
            r = run.result
            ok = bool(run.completed and r.size and abs(r["time"][-1] - stop_time) <= 0.5 * step)
            entry = {"scenario": name, "completed": run.completed, "last_time": float(r["time"][-1]) if r.size else math.nan,
                     "stop_time": stop_time, "reached_stop": ok, "message": run.message, "failures": [],
                     "missing": [], "error": "" if ok else "not written: the run did not reach its stop time"}
            if ok:
                reference_dir.mkdir(parents=True, exist_ok=True)
                write_csv(str(reference_dir / f"{name}.csv"), r)
                entry["updated"] = str(reference_dir / f"{name}.csv")
            entry["passed"] = ok
        else:
            entry = check_scenario(name, run, reference_dir, stop_time, step, plot_dir)
        entry["wall_s"] = run.wall_s
        entries.append(entry)
    report = {"passed": all(e["passed"] for e in entries), "scenarios": entries}
    report["text"] = format_report(report)
    return report
