"""The main job, ``flexarm demo``: the default build and the paper's scenario through it, every figure and table.

1. ``flexarm build``'s default FMUs into the output directory (stage 1 of the paper arm on the plant's model, the
   quadratic geometry, and its payload family; the compiled kernels; the SSP and the loop FMU);
2. in process, from the same trajectories: every controller variant of ``flexarm.simulate.VARIANTS`` at 0 and 5 kg
   (payload unknown to the controller), and the paper's method beside them (stage 1 on the linear model);
3. through the FMUs with the fmpy master: the robust and the adaptive controller at 0 and 5 kg, Gauss-Seidel and
   Jacobi, against the in-process couplings;
4. ``results.json`` (``harness.results``: what the README's tables are generated from), ``results.md``, the result
   CSVs, the figures and ``report.html``.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

log = logging.getLogger(__name__)

PAYLOADS_KG = (0.0, 5.0)
# (label, engine, coupling, in-process delay prediction); the controller FMU tells a Jacobi master itself
COUPLING_RUNS = (("Gauss-Seidel (in process)", "inprocess", "gauss-seidel", False),
                 ("Jacobi (in process)", "inprocess", "jacobi", False),
                 ("Jacobi, predicted (in process)", "inprocess", "jacobi", True),
                 ("Gauss-Seidel (FMUs, fmpy master)", "fmu", "gauss-seidel", False),
                 ("Jacobi (FMUs, fmpy master)", "fmu", "jacobi", False))
ADAPTIVE = {"payload_estimation": True}  # the controller FMU's adaptive variant
FMU_MASTER = "through the FMUs (fmpy master)"
# the paper's method beside the default build: its linear stage 1 on the linear plant and on the quadratic one
PAPER_ROWS = ("robust, paper's model (linear plant and stage 1)", "robust, paper's linear stage 1 on the quadratic plant")


def _estimate_metrics(times, estimate) -> dict:
    import numpy as np

    times, estimate = np.asarray(times), np.asarray(estimate)
    return {"payload_estimate_3s_kg": float(estimate[min(np.searchsorted(times, 3.0), len(times) - 1)]),
            "payload_estimate_final_kg": float(estimate[-1])}


def _variant_row(result, label=None) -> dict:
    from flexarm.metrics import tracking_metrics

    row = {**tracking_metrics(result), "variant": label or result.variant, "payload_kg": result.payload_kg,
           "step_s": result.step, "feedforward_lead_s": result.lead}
    if result.payload_estimate is not None:
        row.update(_estimate_metrics(result.times, result.payload_estimate))
    return row


def _completed(run, what: str):
    """``run`` if it reached the end of its window; a run cut short must not become a table row."""
    if not run.completed:
        raise RuntimeError(f"{what}: the co-simulation stopped early: {run.message}")
    return run


def run_demo(out_dir, rest: float = 8.0) -> dict:
    """Everything of the main job into ``out_dir``; returns the results (``results.json``'s content)."""
    import fmpy
    from fmpy.util import write_csv

    from flexarm.metrics import tracking_metrics
    from flexarm.params import PAPER_ARM
    from flexarm.payload import PayloadFamily
    from flexarm.plots import plot_closed_loop, plot_payload_estimate, plot_trajectory
    from flexarm.reference import CircleTrajectory
    from flexarm.simulate import VARIANTS, run_variant, simulate_closed_loop
    from flexarm.trajectory import load_family, load_trajectory

    from .bench import loop_benchmark
    from .closed_loop import fmu_loop, loop_report, loop_trace
    from .fmu_build import STEP_SIZE, build_all
    from .fmu_build.trajectories import stage1_trajectory
    from .report import run_metadata, write_report
    from .results import RESULTS_FILE, render, robust_bound_figures, stage1_figures

    out = Path(out_dir)
    plots = out / "plots"
    built = build_all(out)
    plant, controller = (str(built["fmi2"][role]["path"]) for role in ("plant", "controller"))
    trajectory = load_trajectory(built["fmi2"]["trajectory"])
    shutil.copyfile(built["fmi2"]["trajectory"], out / "trajectory.npz")
    family = PayloadFamily(sorted([trajectory, *load_family(built["fmi2"]["payload_family"])],
                                  key=lambda tr: tr.arm.payload_mass))
    arm = trajectory.arm  # the default build's model: the paper arm with the plant's geometry
    motion_end = trajectory.metadata["duration_s"]
    stage1_plots = plot_trajectory(trajectory, plots)

    rows, figures = [], {}
    runs = [(variant, payload) for payload in PAYLOADS_KG for variant in VARIANTS]
    for i, (variant, payload) in enumerate(runs, 1):
        log.info("demo: in process %d/%d: %s, %g kg", i, len(runs), variant, payload)
        result = run_variant(variant, payload, trajectory, plant_params=arm, extra_rest=rest, family=family)
        figures[variant, payload] = plot_closed_loop(result, plots, f"{variant}_{payload:g}kg", variant=variant,
                                                     payload_kg=payload, motion_end=motion_end)
        rows.append(_variant_row(result))

    # the paper's method: stage 1 on the linear model, on the linear plant (the paper's scenario) and on the
    # default quadratic plant
    paper_arm = PAPER_ARM.replace(payload_mass=0.0)
    log.info("demo: the paper's linear inversion")
    linear = load_trajectory(stage1_trajectory(paper_arm, CircleTrajectory(), out / "cache"))
    for label, plant_arm in zip(PAPER_ROWS, (paper_arm, arm)):
        for payload in PAYLOADS_KG:
            rows.append(_variant_row(run_variant("robust", payload, linear, plant_params=plant_arm,
                                                 extra_rest=rest), label))

    coupling = {"payloads_kg": list(PAYLOADS_KG), "columns": [{"label": label, "runs": {}} for label, *_ in COUPLING_RUNS]}
    csv_files = []
    for payload in PAYLOADS_KG:
        for column, (label, engine, scheme, predicted) in zip(coupling["columns"], COUPLING_RUNS):
            log.info("demo: %s, %g kg", label, payload)
            if engine == "fmu":
                run = _completed(fmu_loop(plant, controller, payload, coupling=scheme), f"{label}, {payload:g} kg")
                metrics = loop_report(run, payload)
                if scheme == "gauss-seidel":
                    csv_files.append(out / f"fmu_result_{payload:g}kg.csv")
                    write_csv(str(csv_files[-1]), run.result)
                    figures["robust, FMUs (fmpy master)", payload] = plot_closed_loop(
                        loop_trace(run), plots, f"fmu_{payload:g}kg", variant="robust", payload_kg=payload,
                        master=FMU_MASTER, motion_end=motion_end)
                    rows.append({**metrics, "variant": "robust, FMUs (fmpy master)", "fmu": True})
            else:  # the same window as the FMUs' DefaultExperiment: the trajectory window, no extra rest
                metrics = tracking_metrics(simulate_closed_loop(arm, None, trajectory, payload=payload,
                                                                coupling=scheme, compensate_delay=predicted))
            column["runs"][f"{payload:g}"] = {k: metrics[k] for k in ("tip_error_max_m", "tip_error_rms_m",
                                                                      "joint_error_max_rad")}
    estimate_plots = []
    for payload in PAYLOADS_KG:  # the adaptive variant through the FMUs: the payload estimated online from 0 kg
        log.info("demo: adaptive (FMUs, fmpy master), %g kg", payload)
        run = _completed(fmu_loop(plant, controller, payload, controller_start=ADAPTIVE),
                         f"adaptive (FMUs), {payload:g} kg")
        csv_files.append(out / f"fmu_result_adaptive_{payload:g}kg.csv")
        write_csv(str(csv_files[-1]), run.result)
        figures["adaptive, FMUs (fmpy master)", payload] = plot_closed_loop(
            loop_trace(run), plots, f"fmu_adaptive_{payload:g}kg", variant="adaptive", payload_kg=payload,
            master=FMU_MASTER, motion_end=motion_end)
        estimate = run.result["controller.payload_estimate"]
        rows.append({**loop_report(run, payload), "variant": "adaptive, FMUs (fmpy master)", "fmu": True,
                     **_estimate_metrics(run.result["time"], estimate)})
        estimate_plots.append(plot_payload_estimate(run.result["time"], estimate, payload,
                                                    plots / f"payload_estimate_fmu_{payload:g}kg.png",
                                                    master=FMU_MASTER, motion_end=motion_end))
    results = {"rest_s": rest, "geometry": arm.geometry, "stage1": stage1_figures(trajectory), "stage2": rows,
               "coupling": coupling, "robust_bounds": robust_bound_figures(arm, trajectory)}
    (out / RESULTS_FILE).write_text(json.dumps(results, indent=1) + "\n")
    table = render(results)["stage2"]
    (out / "results.md").write_text(table + "\n")
    log.info("demo: FMU loop benchmark (one run)")
    benchmark = loop_benchmark(plant, controller, repeats=1)
    metadata = run_metadata(
        arm={"links": arm.n_links, "elements per link": arm.n_elements, "plant geometry": arm.geometry,
             "inversion model": trajectory.metadata["inversion"]["model"], "inversion geometry": arm.geometry,
             "payload family (kg)": ", ".join(f"{m:g}" for m in family.payloads)},
        master={"fmpy": fmpy.__version__, "coupling": "Gauss-Seidel (and Jacobi in the coupling table)",
                "step (s)": STEP_SIZE})
    write_report(out / "report.html", rows, figures, stage1_plots, benchmark, notes=table.split("\n\n", 1)[1].strip(),
                 metadata=metadata, csv_files=csv_files, estimate_figures=estimate_plots, motion_end_s=motion_end)
    return results
