"""Regression of the closed loop through the FMUs against committed reference results.

Scenarios: payload 0 and 5 kg x Gauss-Seidel and Jacobi coupling, and the adaptive variant at 0 and 5 kg
(Gauss-Seidel) (``SCENARIOS``), each a
``harness.closed_loop.fmu_loop`` over the FMUs' whole DefaultExperiment window (the trajectory window,
13 s on the paper scenario), 1 ms step. References are ``REFERENCE_DIR/<scenario>.csv``
(``harness/reference/``, installed with the package) in ``fmpy.util.write_csv``/``read_csv`` format.

Every run must reach its stop time (completed and last time == stop). Every recorded signal is compared
with ``fmpy.util.validate_signal`` (``num`` = the reference's own sample count, ``dx = 1``: no widening, the
runs are fixed-step so the time grids coincide; ``dy`` = tube / range) against an ABSOLUTE tube per scenario
and per signal, read from ``TUBES_FILE`` (``harness/reference/tubes.json``). The tubes are sized by how well
the same code reproduces itself where it is meant to run, not by the signal's range: each holds the largest
deviation from the reference measured over reruns in other environments (a rebuilt FMU, other BLAS thread
counts, another numpy / scipy / numba; the file says which), times ``TUBE_MARGIN``, and at least
``TUBE_FLOOR`` times the signal's magnitude (round-off; for bit-identical reruns). The measured deviations
are ``flexarm regress --update --reference DIR`` in each environment, then ``flexarm regress --tubes-from
DIR ...`` writes the tubes. Constant reference signals (range 0, where validate_signal would use 0.5 or
|y| * dy) are compared directly.

    report = run_regression(plant_fmu, controller_fmu)              # compare
    report = run_regression(plant_fmu, controller_fmu, update=True) # rewrite the references on purpose
    report = run_regression(plant_fmu, controller_fmu, settings={"plant": {"damping_ratio": 0.011}})
    print(report["text"])

``flexarm regress [--update] [--plots DIR] [--scenario NAME] [--stop-time T] [--set COMPONENT.NAME=VALUE]``
does the same with the default FMUs; ``--set`` perturbs an FMU on purpose (a test of the regression itself).
"""

from __future__ import annotations

import json
import logging
import math
import os
from pathlib import Path

import numpy as np
from fmpy.util import read_csv, validate_signal, write_csv

from .closed_loop import fmu_loop
from .master import LoopResult

log = logging.getLogger(__name__)

REFERENCE_DIR = Path(__file__).resolve().parent / "reference"
TUBES_FILE = "tubes.json"
STOP_TIME = None  # the FMUs' DefaultExperiment stop time: the whole window
STEP = 1e-3
# The references are the paper's scenario: the plant's linear geometry, set explicitly (the plant FMU's default is
# quadratic), and a controller whose stage 1 inverted the linear model of the paper arm.
PLANT_GEOMETRY = "linear"
INVERSION_GEOMETRY = "linear"
SCENARIOS = [{"name": f"payload{m:g}_{c}", "payload_kg": float(m), "coupling": c}
             for m in (0.0, 5.0) for c in ("gauss-seidel", "jacobi")]
# the adaptive variant (flexarm.payload: the payload estimated online, unknown to the controller)
SCENARIOS += [{"name": f"adaptive_payload{m:g}_gauss-seidel", "payload_kg": float(m), "coupling": "gauss-seidel",
               "controller": {"payload_estimation": True}} for m in (0.0, 5.0)]
# tube = max(TUBE_MARGIN * largest deviation measured between environments, TUBE_FLOOR * max |y_ref|)
TUBE_MARGIN = 10.0
TUBE_FLOOR = 1e-12  # relative: a few thousand ulps, where the reruns agree bit for bit


def check_reference_build(plant_fmu, controller_fmu) -> None:
    """Refuse FMUs the references were not made for: a controller whose stage 1 inverted another model or
    another arm than the paper's (3 links), which would fail every scenario for no fault of the FMUs."""
    from .fmu_build.info import build_config

    nominal = build_config(controller_fmu)["nominal_arm"]
    n_links = len(build_config(plant_fmu)["arm"]["lengths"])
    if nominal["geometry"] != INVERSION_GEOMETRY or n_links != 3 or len(nominal["lengths"]) != 3:
        raise ValueError(f"the references are the paper's scenario (3 links, stage 1 on the {INVERSION_GEOMETRY} "
                         f"model); {controller_fmu} inverted the {nominal['geometry']} model of a "
                         f"{len(nominal['lengths'])}-link arm: build the paper's FMUs with flexarm build "
                         "--plant-geometry linear --out DIR and run flexarm regress --fmus DIR")


def load_tubes(reference_dir) -> dict:
    """{scenario: {column: tube half-width}} from ``reference_dir/TUBES_FILE`` ({} if absent)."""
    path = Path(reference_dir) / TUBES_FILE
    if not path.is_file():
        return {}
    data = json.loads(path.read_text())
    return {name: {column: entry["tube"] for column, entry in columns.items()}
            for name, columns in data["scenarios"].items()}


def measure_tubes(reference_dir, rerun_dirs, environments, margin: float = TUBE_MARGIN,
                  floor: float = TUBE_FLOOR) -> dict:
    """Tubes from reruns of the scenarios in other environments (directories of result CSVs named like the
    references, e.g. written by ``flexarm regress --update --reference DIR``): per scenario and column the
    largest |rerun - reference| over the reruns' common time grid, and the tube derived from it. Writes
    ``reference_dir/TUBES_FILE`` and returns its content."""
    reference_dir = Path(reference_dir)
    scenarios = {}
    for path in sorted(reference_dir.glob("*.csv")):
        ref = read_csv(str(path))
        columns = {}
        for column in ref.dtype.names[1:]:
            deviation = 0.0
            for rerun_dir in rerun_dirs:
                rerun = read_csv(str(Path(rerun_dir) / path.name))
                n = min(ref.size, rerun.size)
                if n < ref.size or not np.array_equal(rerun["time"][:n], ref["time"][:n]):
                    raise ValueError(f"{rerun_dir}/{path.name} does not cover the reference's time grid")
                deviation = max(deviation, float(np.max(np.abs(rerun[column][:n] - ref[column][:n]))))
            magnitude = float(np.max(np.abs(ref[column])))
            columns[column] = {"measured": deviation, "tube": max(margin * deviation, floor * magnitude)}
        scenarios[path.stem] = columns
    data = {"method": f"tube = max({margin:g} x the largest deviation measured over the reruns, "
                      f"{floor:g} x max |reference|)",
            "environments": list(environments), "scenarios": scenarios}
    (reference_dir / TUBES_FILE).write_text(json.dumps(data, indent=1) + "\n")
    return data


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


def check_scenario(name: str, run: LoopResult, reference_dir, stop_time=STOP_TIME, step: float = STEP,
                   plot_dir=None, tubes=None) -> dict:
    """Check one run: it reached ``stop_time`` (None: the reference's last time), and every column of its
    reference up to that time lies in its tube (``tubes`` = {column: half-width}, default from TUBES_FILE)."""
    r = run.result
    last = float(r["time"][-1]) if r.size else math.nan
    path = Path(reference_dir) / f"{name}.csv"
    ref = read_csv(str(path)) if path.is_file() else None
    if stop_time is None:
        stop_time = float(ref["time"][-1]) if ref is not None else float(run.stop_time)
    reached = bool(run.completed and r.size and abs(last - stop_time) <= 0.5 * step)
    entry = {"scenario": name, "completed": bool(run.completed), "last_time": last, "stop_time": stop_time,
             "reached_stop": reached, "message": run.message, "failures": [], "missing": [], "error": ""}
    tubes = load_tubes(reference_dir).get(name, {}) if tubes is None else tubes
    if ref is None:
        entry["error"] = f"no reference {path} (run with update=True once, on purpose)"
    else:
        ref = ref[ref["time"] <= stop_time + 0.5 * step]
        for column in ref.dtype.names[1:]:
            if column not in r.dtype.names:
                entry["missing"].append(column)
                continue
            if column not in tubes:
                entry["error"] = f"no tube for {column} in {Path(reference_dir) / TUBES_FILE}"
                continue
            if not r.size:
                continue
            failure = compare_signal(r["time"], r[column], ref["time"], ref[column], tubes[column])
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
    changed = [f"{c}.{k}={v}" for c, values in report.get("settings", {}).items() for k, v in values.items()]
    if changed:
        lines.append(f"FMUs perturbed on purpose: {', '.join(changed)}")
    for e in report["scenarios"]:
        head = "PASS" if e["passed"] else "FAIL"
        lines.append(f"{head} {e['scenario']}: last t = {e['last_time']:.6g} s of {e['stop_time']:.6g} s"
                     f"{'' if e['reached_stop'] else ' — did NOT reach its stop time (' + e['message'] + ')'}")
        if e["error"]:
            lines.append(f"    {e['error']}")
        for column in e["missing"]:
            lines.append(f"    {column}: in the reference, not in the result")
        for f in e["failures"]:
            lines.append(f"    {f['signal']}: {f['n_out']} samples outside the tube +-{f['tolerance']:.3g} from t = "
                         f"{f['first_time']:.6g} to {f['last_time']:.6g} s; worst at t = {f['worst_time']:.6g} s: "
                         f"{f['value']:.9g} vs reference {f['reference']:.9g} (|diff| = {f['max_diff']:.3g})")
        if e.get("plot"):
            lines.append(f"    plot: {e['plot']}")
        if e.get("updated"):
            lines.append(f"    reference written: {e['updated']}")
    lines.append(f"{'PASSED' if report['passed'] else 'FAILED'}: {sum(e['passed'] for e in report['scenarios'])}"
                 f"/{len(report['scenarios'])} scenarios")
    return "\n".join(lines)


def _run_scenarios(plant_fmu, controller_fmu, scenarios, stop_time, step, settings):
    runs = []
    for i, s in enumerate(scenarios, 1):
        log.info("regress: scenario %d/%d, %s", i, len(scenarios), s["name"])
        try:
            runs.append(fmu_loop(str(plant_fmu), str(controller_fmu), payload_kg=s["payload_kg"], step=step,
                                 coupling=s["coupling"], stop_time=stop_time,
                                 plant_start={"geometry": s.get("geometry", PLANT_GEOMETRY), **settings.get("plant", {})},
                                 controller_start={**s.get("controller", {}), **settings.get("controller", {})}))
        except ValueError as exc:  # an FMU refused its setup: a run that never started
            runs.append(LoopResult(np.zeros(0, [("time", float)]), False, stop_time or math.nan, str(exc), 0.0, []))
    return runs


def run_regression(plant_fmu, controller_fmu, reference_dir=REFERENCE_DIR, update: bool = False, plot_dir=None,
                   scenarios=None, stop_time=STOP_TIME, step: float = STEP, isolate: bool = True,
                   settings=None) -> dict:
    """Rerun the scenarios and compare (or, with ``update=True``, rewrite the references — only from runs that
    reached their stop time). ``stop_time`` None is the FMUs' whole window; an earlier one compares that
    prefix of the references. ``settings`` = {"plant": {name: value}, "controller": {...}}: start values set
    on the FMUs in every scenario (after the scenario's payload, so ``plant.payload_mass`` overrides it).
    Returns {"passed", "scenarios": [per-scenario dicts], "settings", "text"}.

    ``isolate``: run the co-simulations in fresh (spawned) processes, one scenario per task on as many
    processes as there are cores, so this process never loads the FMUs (pythonfmu FMUs built without the
    project's shim have corrupted the heap at exit after several runs: "corrupted double-linked list", seen
    once in the stand-in tests)."""
    reference_dir = Path(reference_dir)
    scenarios = list(scenarios or SCENARIOS)
    settings = {c: dict(v) for c, v in (settings or {}).items() if v}
    if isolate:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        workers = max(1, min(len(scenarios), os.cpu_count() or 1))
        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            tasks = [pool.submit(_run_scenarios, plant_fmu, controller_fmu, [s], stop_time, step, settings)
                     for s in scenarios]
            runs = [task.result()[0] for task in tasks]
    else:
        runs = _run_scenarios(plant_fmu, controller_fmu, scenarios, stop_time, step, settings)
    entries = []
    for scenario, run in zip(scenarios, runs):
        name = scenario["name"]
        if update:
            r = run.result
            ok = bool(run.completed and r.size and abs(r["time"][-1] - run.stop_time) <= 0.5 * step)
            entry = {"scenario": name, "completed": run.completed, "last_time": float(r["time"][-1]) if r.size else math.nan,
                     "stop_time": run.stop_time, "reached_stop": ok, "message": run.message, "failures": [],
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
    report = {"passed": all(e["passed"] for e in entries), "scenarios": entries, "settings": settings}
    report["text"] = format_report(report)
    return report
