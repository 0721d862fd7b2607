"""The commands that run the closed loop: ``flexarm simulate`` (one run), ``flexarm batch`` (sweeps and Monte
Carlo on Dask) and ``flexarm regress`` (the co-simulation regression)."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

from flexarm_fmu import interface

from . import options

log = logging.getLogger("harness.cli")

# The controller FMU's parameters of each variant it runs; "rigid" has its own trajectory (in process only).
FMU_VARIANTS = {"robust": {}, "feedforward": {"feedback": False}, "adaptive": {"payload_estimation": True}}
VARIANTS = ("rigid", "feedforward", "robust", "adaptive", "tip-robust")  # flexarm.simulate.VARIANTS (a test checks)
BATCH_VARIANTS = ("robust", "adaptive", "tip-robust")  # harness.batch: VARIANT_PARAMETERS, IN_PROCESS_VARIANTS
COUPLINGS = ("gauss-seidel", "jacobi")
# The options only one engine reads (argparse dest: flag). The fmu engine runs built FMUs; the in-process loop
# computes its own trajectory from the arm and tip path options and has no FMU start values, master step or coupling.
ENGINE_OPTIONS = {
    "fmu": {"fmus": "--fmus", "step": "--step", "coupling": "--coupling", "fmi": "--fmi", "out": "--out",
            "set": "--set", "scenario": "--scenario"},
    "inprocess": {"elements": "--elements", "arm_set": "--arm", "duration": "--duration", "centre": "--centre",
                  "diameter": "--diameter", "direction": "--direction", "revolutions": "--revolutions",
                  "start": "--start", "modes": "--modes", "rest": "--rest", "paths": "--path/--line/--move"},
}
_parsers = {}


def register(commands) -> None:
    sim = commands.add_parser("simulate", help="stage 2: the closed loop on the FEM plant, through the FMUs or in "
                                               "process (Figs. 7-10)")
    sim.add_argument("--engine", choices=["fmu", "inprocess"], default="fmu",
                     help="fmu (default): the built FMUs with the fmpy master; inprocess: the same loop without FMI, "
                          "on the arm and tip path of the options")
    options.add_fmus_option(sim)
    sim.add_argument("--variant", choices=VARIANTS, default="robust",
                     help="robust (Eq. 8, default), feedforward (Eq. 7 alone), adaptive (payload estimated online), "
                          "tip-robust (tip feedback on an observer fed by strain gauges and a tip accelerometer; in "
                          "process only), rigid (rigid inverse; in process only)")
    sim.add_argument("--payload", type=options.non_negative_float, default=0.0,
                     help="tip payload unknown to the controller (kg)")
    sim.add_argument("--step", type=options.positive_float, default=1e-3, help="communication step (s), engine fmu")
    sim.add_argument("--coupling", choices=COUPLINGS, default="gauss-seidel")
    sim.add_argument("--fmi", type=int, choices=[2, 3], default=2, help="FMI version of the FMUs (3: FMUS/fmi3)")
    sim.add_argument("--set", action="append", default=[], metavar="COMPONENT.NAME=VALUE",
                     help="an FMU start value (repeatable), e.g. plant.damping_ratio=0.02")
    sim.add_argument("--scenario", metavar="FILE", help='JSON {"plant": {...}, "controller": {...}, "step": S, '
                                                        '"coupling": C} of start values (--set wins)')
    sim.add_argument("--out", metavar="DIR", help="engine fmu: the result CSV (fmpy format) and metrics JSON, named "
                                                  "result_VARIANT_COUPLING_PAYLOADkg.csv and metrics_...json")
    sim.add_argument("--plot", metavar="DIR", help="write the error plots and the tip path as PNG into DIR")
    options.add_arm_options(sim)
    sim.add_argument("--rest", type=options.non_negative_float, default=8.0,
                     help="engine inprocess: s of held final reference after the trajectory")
    sim.add_argument("--json", action="store_true")
    sim.set_defaults(func=cmd_simulate)
    _parsers["simulate"] = sim

    batch = commands.add_parser("batch", help="sweeps and Monte Carlo through the FMUs on Dask")
    options.add_fmus_option(batch)
    batch.add_argument("--payload", type=float, nargs="*", default=[], help="payload masses (kg)")
    batch.add_argument("--samples", type=int, default=0,
                       help="Monte Carlo runs (E and rho within +-SPREAD, payload 0-5 kg)")
    batch.add_argument("--spread", type=options.fraction, default=0.05,
                       help="Monte Carlo: relative half-width of the E and rho draws (default 0.05)")
    batch.add_argument("--corners", action="store_true",
                       help="the 8 corners of the box: payload 0 and 5 kg x E and rho at 1 -+ SPREAD")
    batch.add_argument("--per-link", action="store_true",
                       help="Monte Carlo: each link draws its own E and rho (engine inprocess)")
    batch.add_argument("--seed", type=int, default=0)
    batch.add_argument("--variants", nargs="+", choices=list(BATCH_VARIANTS), default=None,
                       help="controller variants per case (default: robust; robust and adaptive with --samples; "
                            "tip-robust with --engine inprocess)")
    batch.add_argument("--engine", choices=["fmu", "inprocess"], default="fmu",
                       help="fmu: the FMUs; inprocess: the same cases without FMI (the FMUs' own arm and trajectory)")
    batch.add_argument("--workers", type=options.positive_int, default=None,
                       help="local worker processes (default: cores)")
    batch.add_argument("--scheduler", default=None, help="address of an existing dask.distributed scheduler")
    batch.add_argument("--out", default=f"{options.DEFAULT_FMUS}/batch.csv", help="results table (.csv or .parquet)")
    batch.add_argument("--json", action="store_true")
    batch.set_defaults(func=cmd_batch)

    regress = commands.add_parser("regress", help="co-simulation regression against the reference results")
    regress.add_argument("--fmus", metavar="DIR", default=None,
                         help="the FMUs to check: a build of the paper's scenario (flexarm build --plant-geometry "
                              "linear --out DIR; default dist/paper/, built first if there are none)")
    regress.add_argument("--plant", default=None, help="the plant FMU (with --controller; instead of --fmus)")
    regress.add_argument("--controller", default=None, help="the controller FMU (with --plant)")
    regress.add_argument("--update", action="store_true", help="rewrite the references (on purpose)")
    regress.add_argument("--reference", default=None, help="reference directory (default harness/reference)")
    regress.add_argument("--plots", default=None, help="directory for plots of failing signals")
    regress.add_argument("--set", action="append", default=[], metavar="COMPONENT.NAME=VALUE",
                         help="perturb the FMUs' start values (repeatable)")
    regress.add_argument("--scenario", action="append", default=None, metavar="NAME",
                         help="run only this scenario (repeatable; default all)")
    regress.add_argument("--stop-time", type=options.positive_float, default=None,
                         help="stop early (s; default the whole window)")
    regress.add_argument("--tubes-from", nargs="+", default=None, metavar="DIR",
                         help="measure the tubes from reruns in other environments (directories of result CSVs) "
                              "instead of running")
    regress.add_argument("--environment", action="append", default=[], help="what a --tubes-from DIR was (repeatable)")
    regress.set_defaults(func=cmd_regress)


# -------------------------------------------------------------------------------------------------- simulate
def _check_engine_options(args) -> None:
    """Refuse options the chosen engine would silently ignore."""
    parser = _parsers["simulate"]
    other = "inprocess" if args.engine == "fmu" else "fmu"
    given = [flag for dest, flag in ENGINE_OPTIONS[other].items() if getattr(args, dest) != parser.get_default(dest)]
    if given:
        hint = ("it runs built FMUs: build others with flexarm build, set their parameters with --set "
                "COMPONENT.NAME=VALUE" if args.engine == "fmu" else
                "the in-process loop has no FMU start values, master step or coupling")
        raise ValueError(f"--engine {args.engine} does not read {', '.join(given)}, only --engine {other} does ({hint})")


def cmd_simulate(args) -> int:
    _check_engine_options(args)
    for directory in (args.out, args.plot):
        if directory:
            options.writable_dir(directory)
    if args.engine == "fmu":
        return _simulate_fmu(args)
    return _simulate_inprocess(args)


def _variant_metrics(result) -> dict:
    """The metrics of an in-process run and how it was set up."""
    from flexarm.metrics import tracking_metrics

    return {**tracking_metrics(result), "variant": result.variant, "payload_kg": result.payload_kg,
            "step_s": result.step, "feedforward_lead_s": result.lead}


def estimate_metrics(times, estimate) -> dict:
    """The payload estimate at t = 3 s of the motion and at the end (kg)."""
    import numpy as np

    times, estimate = np.asarray(times), np.asarray(estimate)
    return {"payload_estimate_3s_kg": float(estimate[min(np.searchsorted(times, 3.0), len(times) - 1)]),
            "payload_estimate_final_kg": float(estimate[-1])}


def _simulate_inprocess(args) -> int:
    from flexarm.inversion import build_trajectory
    from flexarm.simulate import run_variant
    from harness.results import length_text

    params, path, settings = options.arm_and_path(args)
    trajectory = build_trajectory(params, path, settings=settings)
    result = run_variant(args.variant, args.payload, trajectory, plant_params=params, extra_rest=args.rest)
    metrics = _variant_metrics(result)
    metrics["geometry"] = params.geometry
    if result.payload_estimate is not None:
        metrics.update(estimate_metrics(result.times, result.payload_estimate))
    if args.plot:
        from flexarm.plots import plot_closed_loop, plot_payload_estimate

        tag = f"{args.variant}_{args.payload:g}kg"
        metrics["plots"] = [str(p) for p in plot_closed_loop(result, args.plot, tag)]
        if result.payload_estimate is not None:
            metrics["plots"].append(str(plot_payload_estimate(result.times, result.payload_estimate, args.payload,
                                                              Path(args.plot) / f"payload_estimate_{tag}.png")))
    if args.json:
        print(json.dumps(metrics))
        return 0
    print(f"{args.variant} variant in process, {params.n_links}-link arm, {params.geometry} geometry (plant and "
          f"stage 1), payload {args.payload:g} kg (unknown to the controller), h = {metrics['step_s'] * 1e3:g} ms, "
          f"{result.times[0]:g} .. {result.times[-1]:g} s")
    print(f"  exact tip error: max {length_text(metrics['tip_error_max_m'])}, rms {length_text(metrics['tip_error_rms_m'])}")
    print("  joint error max (rad): " + ", ".join(f"{e:.3g}" for e in metrics["joint_error_max_rad"]))
    print("  joint error rms (rad): " + ", ".join(f"{e:.3g}" for e in metrics["joint_error_rms_rad"]))
    if "payload_estimate_3s_kg" in metrics:
        print(f"  payload estimate: {metrics['payload_estimate_3s_kg']:.4g} kg at t = 3 s, "
              f"{metrics['payload_estimate_final_kg']:.4g} kg at the end")
    print(f"  wall {metrics['wall_s']:.2f} s, {metrics['rtf']:.1f}x real time")
    for path in metrics.get("plots", []):
        print(f"  plot: {path}")
    return 0


def start_values(args) -> dict:
    """{"plant": {...}, "controller": {...}} from --scenario FILE (JSON: those two keys, and optionally "step"
    and "coupling") and then --set COMPONENT.NAME=VALUE (later wins)."""
    from harness.settings import parse_setting

    starts = {"plant": {}, "controller": {}}
    if args.scenario:
        try:
            data = json.loads(Path(args.scenario).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"scenario file {args.scenario}: {exc}") from exc
        unknown = set(data) - {"plant", "controller", "step", "coupling"} if isinstance(data, dict) else None
        if unknown is None or unknown:
            raise ValueError(f"scenario file {args.scenario}: expected an object with keys plant, controller, step, "
                             f"coupling; got {sorted(unknown) if isinstance(data, dict) else type(data).__name__}")
        for component in interface.ROLES:
            starts[component].update(data.get(component, {}))
        starts.update({k: data[k] for k in ("step", "coupling") if k in data})
    for item in args.set:
        component, name, value = parse_setting(item)
        starts[component][name] = value
    return starts


def _links_of_fmus(args, fmi: int) -> int:
    """The number of links of the FMUs in --fmus (3, the default build's, when they are still to be built)."""
    from harness.fmu_build.info import build_config

    folder = Path(args.fmus or options.DEFAULT_FMUS) / ("fmi3" if fmi == 3 else "")
    plant = folder / interface.COMPONENTS["plant"].fmu_name
    return len(build_config(plant)["arm"]["lengths"]) if plant.is_file() else 3


def _simulate_fmu(args) -> int:
    from fmpy.util import write_csv

    from harness.closed_loop import fmu_loop, loop_report, loop_trace
    from harness.results import length_text
    from harness.settings import check_names

    from .output import progress_bar

    if args.variant not in FMU_VARIANTS:
        raise ValueError(f"--variant {args.variant} runs in process only (--engine inprocess); the controller FMU "
                         f"runs {', '.join(FMU_VARIANTS)}")
    starts = start_values(args)
    step = float(starts.pop("step", args.step))
    coupling = starts.pop("coupling", args.coupling)
    if not step > 0 or coupling not in COUPLINGS:
        raise ValueError(f"scenario file {args.scenario}: step {step!r} must be > 0 and coupling one of "
                         f"{', '.join(COUPLINGS)}")
    check_names(starts, _links_of_fmus(args, args.fmi))
    starts["controller"] = {**FMU_VARIANTS[args.variant], **starts["controller"]}
    payload = float(starts["plant"].get("payload_mass", args.payload))
    plant, controller = options.fmus(args, fmi=args.fmi)
    built = options.what_ran(plant, controller)
    with progress_bar(desc="co-simulation", unit=" s", bar_format="{desc}: {n:.1f} s simulated [{elapsed}]") as bar:
        run = fmu_loop(plant, controller, payload, step=step, coupling=coupling, plant_start=starts["plant"],
                       controller_start=starts["controller"],
                       progress=lambda t: bar.update(1000 * step))  # called every 1000 steps
    metrics = loop_report(run, payload)
    metrics.update(coupling=coupling, step_s=step, start_values=starts, variant=args.variant, fmi=args.fmi,
                   built=built)
    estimate = run.result["controller.payload_estimate"] if run.result.size else None
    if starts["controller"].get("payload_estimation") and estimate is not None:
        metrics.update(estimate_metrics(run.result["time"], estimate))
    tag = f"{args.variant}_{coupling}_{payload:g}kg"
    if args.out:
        out = Path(args.out)
        write_csv(str(out / f"result_{tag}.csv"), run.result)
        (out / f"metrics_{tag}.json").write_text(json.dumps(metrics, indent=1) + "\n")
        metrics["files"] = [str(out / f"result_{tag}.csv"), str(out / f"metrics_{tag}.json")]
    if args.plot:
        from flexarm.plots import plot_closed_loop

        metrics["plots"] = [str(p) for p in plot_closed_loop(loop_trace(run), args.plot, f"fmu_{tag}")]
        if "payload_estimate_3s_kg" in metrics:
            from flexarm.plots import plot_payload_estimate

            metrics["plots"].append(str(plot_payload_estimate(
                run.result["time"], estimate, payload, Path(args.plot) / f"payload_estimate_fmu_{tag}.png")))
    if not run.completed:
        print(f"flexarm simulate: error: {run.message}", file=sys.stderr)
    if args.json:
        print(json.dumps(metrics))
        return 0 if run.completed else 2
    geometry = starts["plant"].get("geometry")
    print(f"FMU co-simulation: {built}{f' (plant geometry set to {geometry})' if geometry else ''}")
    print(f"  FMI {args.fmi}.0, {args.variant} variant, fmpy master {coupling}, h = {step:g} s, payload {payload:g} kg "
          "(unknown to the controller)")
    if "payload_estimate_3s_kg" in metrics:
        print(f"  payload estimate: {metrics['payload_estimate_3s_kg']:.4g} kg at t = 3 s, "
              f"{metrics['payload_estimate_final_kg']:.4g} kg at the end")
    print(f"  exact tip error: max {length_text(metrics['tip_error_max_m'])}, rms {length_text(metrics['tip_error_rms_m'])}; "
          "joint error max " + ", ".join(f"{e:.3g}" for e in metrics["joint_error_max_rad"])
          + f" rad; {metrics['rtf']:.1f}x real time")
    for path in metrics.get("files", []) + metrics.get("plots", []):
        print(f"  wrote {path}")
    return 0 if run.completed else 2


# ----------------------------------------------------------------------------------------------------- batch
def cmd_batch(args) -> int:
    from harness.batch import (TABLE_SUFFIXES, box_corners, monte_carlo_cases, payload_sweep, plot_summary,
                               run_batch, summary_table, variant_cases, variant_summary, write_table)

    from .output import progress_enabled

    cases = payload_sweep(args.payload) if args.payload else []
    if args.per_link and args.engine != "inprocess":
        raise ValueError("--per-link runs with --engine inprocess only: the plant FMU has one E and one rho for all "
                         "links")
    if args.corners:
        cases += box_corners(args.spread)
    if args.samples:
        cases += monte_carlo_cases(args.samples, args.seed, spread=args.spread, per_link=args.per_link)
    if not cases:
        raise ValueError("nothing to run: give --payload KG ..., --corners and/or --samples N")
    variants = args.variants or (["robust", "adaptive"] if args.samples else ["robust"])
    cases = variant_cases(cases, variants, engine=args.engine)
    options.writable_file(args.out, TABLE_SUFFIXES)
    plant, controller = options.fmus(args)
    log.info("batch: %d runs of %s", len(cases), options.what_ran(plant, controller))
    rows = run_batch(plant, controller, cases, workers=args.workers, scheduler=args.scheduler,
                     progress=progress_enabled(), engine=args.engine)
    table = write_table(rows, args.out)
    plot = plot_summary(rows, str(Path(args.out).with_suffix(".png")), seed=args.seed if args.samples else None)
    failed = sum(r.get("status") != "ok" for r in rows)
    summary = variant_summary(rows)
    if args.json:
        print(json.dumps({"table": table, "plot": plot, "runs": len(rows), "failed": failed, "variants": summary}))
    else:
        print(summary_table(summary))
        print(f"{len(rows)} runs ({failed} failed): table {table}, plot {plot}")
    return 0


# --------------------------------------------------------------------------------------------------- regress
def cmd_regress(args) -> int:
    from harness.regress import REFERENCE_DIR, SCENARIOS, check_reference_build, measure_tubes, run_regression
    from harness.settings import check_names, settings_from

    reference = args.reference or str(REFERENCE_DIR)
    if args.tubes_from:
        data = measure_tubes(reference, args.tubes_from, args.environment or args.tubes_from)
        widest = {name: max(columns.items(), key=lambda kv: kv[1]["measured"])
                  for name, columns in data["scenarios"].items()}
        for name, (column, entry) in widest.items():
            print(f"{name}: largest deviation {entry['measured']:.3g} ({column}), tube {entry['tube']:.3g}")
        return 0
    names = [s["name"] for s in SCENARIOS]
    unknown = [n for n in args.scenario or () if n not in names]
    if unknown:
        raise ValueError(f"--scenario {unknown[0]}: no such scenario (one of {', '.join(names)})")
    if (args.plant is None) != (args.controller is None):
        raise ValueError("--plant and --controller go together (or give the folder of both with --fmus)")
    if args.plant and args.fmus:
        raise ValueError("give the FMUs either with --fmus DIR or with --plant and --controller")
    settings = settings_from(args.set)
    if args.plant:
        plant, controller = args.plant, args.controller
    else:
        plant, controller = _paper_fmus(args.fmus)
    check_reference_build(plant, controller)
    from harness.fmu_build.info import build_config

    check_names(settings, len(build_config(plant)["arm"]["lengths"]))
    scenarios = [s for s in SCENARIOS if args.scenario is None or s["name"] in args.scenario]
    report = run_regression(plant, controller, reference, update=args.update, plot_dir=args.plots,
                            scenarios=scenarios, stop_time=args.stop_time, settings=settings)
    print(report["text"])
    return 0 if report["passed"] else 1


PAPER_FMUS = f"{options.DEFAULT_FMUS}/paper"


def _paper_fmus(directory: str | None) -> tuple[str, str]:
    """The FMUs of the paper's scenario in ``directory`` (default dist/paper, built first if empty)."""
    from types import SimpleNamespace

    folder = Path(directory or PAPER_FMUS)
    if directory is None and not (folder / interface.COMPONENTS["controller"].fmu_name).is_file():
        from flexarm.params import PAPER_ARM
        from harness.fmu_build import build_all

        log.info("no FMUs in %s/ yet: building the paper's scenario there first (flexarm build --plant-geometry "
                 "linear --out %s)", folder, folder)
        paper = PAPER_ARM.replace(payload_mass=0.0)
        build_all(folder, nominal=paper, plant_arm=paper, cache_dir=Path(options.DEFAULT_FMUS) / "cache")
    return options.fmus(SimpleNamespace(fmus=str(folder)))
