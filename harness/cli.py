"""Command line: ``flexarm <command>`` (installed as the ``flexarm`` console script), on top of everything it
drives: the library (``flexarm``), the FMU build (``harness.fmu_build``), the master, SSP, batch, regression and
benchmarks (``harness``). Errors print one readable line and exit non-zero.

Options that describe the arm and the stage-1 circle are added by :func:`add_arm_options` and read by
:func:`arm_and_circle`, for every command that computes a trajectory (``trajectory``, ``simulate --engine
inprocess``, ``build``).
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from pathlib import Path

import numpy as np

from flexarm.beam import clamped_free_frequencies
from flexarm.inversion import InversionSettings
from flexarm.model import build_model, locked_joint_frequencies, tip_position
from flexarm.params import PAPER_ARM, ArmParameters
from flexarm.reference import DEFAULT_DURATION, CircleTrajectory
from flexarm_fmu import interface

DIST = "dist"


# ------------------------------------------------------------------------------------------ shared options
def add_arm_options(parser: argparse.ArgumentParser, elements_default: int | None = 2, set_flag: str = "--set") -> None:
    """The options that choose the arm (the paper scenario ``PAPER_ARM`` by default), the stage-1 circle and
    the inversion model. ``set_flag`` names the arm-parameter option (``simulate`` keeps ``--set`` for FMU
    variables)."""
    parser.add_argument("--elements", type=int, default=elements_default,
                        help=f"Hermite elements per link n_e (default {elements_default or 'see the command'})")
    parser.add_argument(set_flag, dest="arm_set", action="append", default=[], metavar="NAME=VALUE",
                        help="an ArmParameters field (repeatable), e.g. payload_mass=2.5, youngs_modulus=1.9e11, "
                             "lengths=4.5,4.0,3.5 (the number of lengths sets the number of links; per-link fields "
                             "not given keep their values, added links repeat the last one's)")
    parser.add_argument("--duration", type=float, default=None,
                        help=f"circle duration T in s (default {DEFAULT_DURATION:g})")
    parser.add_argument("--centre", type=float, nargs=2, metavar=("X", "Y"), default=None,
                        help="circle centre in m (default 8 3)")
    parser.add_argument("--diameter", type=float, default=None, help="circle diameter in m (default 2)")
    parser.add_argument("--direction", choices=["ccw", "cw"], default="ccw", help="sense of the circle (default ccw)")
    parser.add_argument("--revolutions", type=float, default=None, help="revolutions along the circle (default 1)")
    parser.add_argument("--start", type=float, nargs=2, metavar=("X", "Y"), default=None,
                        help="start point on the circle in m (default: the point at angle 0, right of the centre)")
    parser.add_argument("--modes", type=int, default=None,
                        help="fixed-interface modes per link of the Craig-Bampton inversion model, beside the two "
                             "tip constraint modes (default: chosen automatically, see flexarm.inversion)")


def _arm_value(name: str, text: str):
    """VALUE of --set NAME=VALUE, typed like the ArmParameters field NAME."""
    fields = ArmParameters.__dataclass_fields__
    if name not in fields:
        raise ValueError(f"--set {name}=...: no such arm parameter (one of {', '.join(fields)})")
    if name == "geometry":
        return text
    if name == "n_elements":
        try:
            return int(text)
        except ValueError:
            raise ValueError(f"--set n_elements={text}: not an integer") from None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--set {name}={text}: not a number or a comma-separated list of numbers") from None
    return values[0] if len(values) == 1 and name not in ("lengths", "gravity") else values


def arm_and_circle(args) -> tuple[ArmParameters, CircleTrajectory, InversionSettings]:
    """The arm (the nominal model of stage 1), the circle and the stage-1 settings the options describe."""
    arm = PAPER_ARM if args.elements is None else PAPER_ARM.replace(n_elements=args.elements)
    changes = {}
    for item in args.arm_set:
        name, sep, text = item.partition("=")
        if not sep:
            raise ValueError(f"--set {item!r}: expected NAME=VALUE")
        changes[name.strip()] = _arm_value(name.strip(), text.strip())
    arm = arm.replace(**changes)
    defaults = CircleTrajectory()
    centre = tuple(args.centre) if args.centre is not None else defaults.centre
    diameter = args.diameter if args.diameter is not None else defaults.diameter
    start = tuple(args.start) if args.start is not None else (centre[0] + diameter / 2, centre[1])
    circle = CircleTrajectory(centre=centre, diameter=diameter, start=start,
                              direction=1 if args.direction == "ccw" else -1,
                              revolutions=args.revolutions if args.revolutions is not None else defaults.revolutions,
                              duration=args.duration if args.duration is not None else DEFAULT_DURATION)
    return arm, circle, InversionSettings(modes=args.modes)


def _default_joints(n_links: int) -> list[float]:
    return [3 * (i + 1) / 10 for i in range(n_links)]  # 0.3, 0.6, 0.9, ... rad


def _fmus(out=DIST, fmi: int = 2) -> tuple[str, str]:
    """The default FMUs in ``out`` (FMI 3.0: in ``out/fmi3``), built (or refreshed from the cache in out/cache)
    first."""
    from .fmu_build import build_fmus

    built = build_fmus(out)
    if fmi == 3:  # after the FMI 2.0 build, whose compiled kernels it reuses
        built = build_fmus(Path(out) / "fmi3", cache_dir=Path(out) / "cache", fmi=3)
    return str(built["plant"]["path"]), str(built["controller"]["path"])


# ------------------------------------------------------------------------------------------ commands
def cmd_modes(args) -> int:
    model = build_model(ArmParameters(n_elements=args.elements, payload_mass=args.payload))
    joints = _default_joints(model.n_links) if args.joints is None else args.joints
    if len(joints) != model.n_links:
        raise ValueError(f"--joints needs {model.n_links} angles, got {len(joints)}")
    result = {
        "n_elements": model.params.n_elements,
        "joints_rad": list(joints),
        "payload_kg": model.params.payload_mass,
        "arm_hz": locked_joint_frequencies(model, joints).tolist(),
        "links_hz": [clamped_free_frequencies(link).tolist() for link in model.links],
    }
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"Arm with joints locked at {joints} rad, n_e = {result['n_elements']}, "
          f"payload {result['payload_kg']} kg: natural frequencies (Hz)")
    print("  " + " ".join(f"{f:.4g}" for f in result["arm_hz"]))
    for i, freqs in enumerate(result["links_hz"], 1):
        print(f"Link {i} alone, clamped-free (Hz): " + " ".join(f"{f:.4g}" for f in freqs))
    return 0


def cmd_trajectory(args) -> int:
    from flexarm.baseline import rigid_inverse_trajectory
    from flexarm.inversion import build_trajectory, open_loop_replay, trajectory_inversion_model
    from flexarm.model import tip_deflections
    from flexarm.trajectory import save_trajectory

    params, circle, settings = arm_and_circle(args)
    start = time.perf_counter()
    trajectory = build_trajectory(params, circle, settings=settings)
    wall = time.perf_counter() - start
    model = build_model(params)
    inversion = trajectory_inversion_model(trajectory)
    replay_tip, replay_error = open_loop_replay(inversion, trajectory)
    rigid = rigid_inverse_trajectory(params, circle, trajectory.times, trajectory.metadata["dls_damping_m"])
    _, rigid_error = open_loop_replay(inversion, rigid)
    q = np.concatenate([trajectory.q_rd, trajectory.q_f], axis=1)
    ilc = trajectory.metadata["ilc"]
    record = trajectory.metadata["inversion"]
    result = {
        "duration_s": circle.duration,
        "n_elements": params.n_elements,
        "arm": params.to_dict(),
        "circle": trajectory.metadata["circle"],
        "inversion": {key: record[key] for key in ("model", "fixed_interface_modes", "coordinates_per_link",
                                                  "gamma_slope_weight", "output", "decay_rate_1_s")},
        "window_s": [trajectory.t_start, trajectory.t_end],
        "max_qdd": float(np.linalg.norm(trajectory.q_rd_ddot, axis=1).max()),
        "max_tip_deflection_m": np.abs(tip_deflections(model, q)).max(axis=0).tolist(),
        "ilc_iterations": ilc["trials"],
        "residual": ilc["residual"],
        "tip_error_max_m": float(np.linalg.norm(tip_position(model, q) - trajectory.tip_desired, axis=1).max()),
        "replay_tip_error_max_m": float(replay_error.max()),
        "rigid_tip_error_max_m": float(rigid_error.max()),
        "wall_s": wall,
    }
    if args.out:
        save_trajectory(trajectory, args.out)
        result["file"] = str(args.out)
    if args.plot:
        from flexarm.plots import plot_trajectory

        result["plots"] = [str(p) for p in plot_trajectory(trajectory, args.plot, replay_tip)]
    if args.json:
        print(json.dumps(result))
        return 0
    turns = f"{circle.revolutions:g} revolution(s) {'ccw' if circle.direction > 0 else 'cw'}"
    print(f"stage 1: {params.n_links}-link arm, circle of {circle.diameter:g} m about ({circle.centre[0]:g}, "
          f"{circle.centre[1]:g}), {turns} in T = {circle.duration:g} s, window [{trajectory.t_start:g}, "
          f"{trajectory.t_end:g}] s, n_e = {params.n_elements} ({wall:.1f} s)")
    modes = record["fixed_interface_modes"]
    model_text = "nodal model" if modes is None else f"Craig-Bampton model, {modes} fixed-interface modes per link"
    print(f"  inverted: {record['output']} output on the {model_text}, Gamma slope weight "
          f"{record['gamma_slope_weight']:g}, internal dynamics decay >= {record['decay_rate_1_s']:.3g} 1/s")
    print(f"  max |q_rd''| = {result['max_qdd']:.3g} rad/s^2 (the paper assumes c = 7)")
    print("  max elastic tip deflection per link: "
          + ", ".join(f"{w * 1e3:.1f} mm" for w in result["max_tip_deflection_m"]))
    print(f"  iterative learning: {result['ilc_iterations']} trials, Eq. 5 elastic residual {result['residual']:.2e}; "
          f"exact FEM tip {result['tip_error_max_m']:.2e} m off the circle")
    print(f"  open-loop replay (tau_ff only): max exact tip error {result['replay_tip_error_max_m'] * 1e3:.3g} mm")
    print(f"  rigid inverse baseline:          max exact tip error {result['rigid_tip_error_max_m'] * 1e3:.3g} mm")
    for key in ("file", "plots"):
        if key in result:
            print(f"  {key}: {result[key]}")
    return 0


def _variant_metrics(result) -> dict:
    """The metrics of an in-process run and how it was set up."""
    from flexarm.metrics import tracking_metrics

    return {**tracking_metrics(result), "variant": result.variant, "payload_kg": result.payload_kg,
            "step_s": result.step, "feedforward_lead_s": result.lead}


# The options only one engine reads (argparse dest: flag). The fmu engine runs the FMUs built in dist/ with the
# default arm and circle; the in-process loop has no FMU start values, master step or coupling.
ENGINE_OPTIONS = {
    "fmu": {"step": "--step", "coupling": "--coupling", "fmi": "--fmi", "out": "--out", "set": "--set",
            "scenario": "--scenario"},
    "inprocess": {"elements": "--elements", "arm_set": "--arm", "duration": "--duration", "centre": "--centre",
                  "diameter": "--diameter", "direction": "--direction", "revolutions": "--revolutions",
                  "start": "--start", "modes": "--modes", "rest": "--rest"},
}


def _check_engine_options(args) -> None:
    """Refuse options the chosen engine would silently ignore."""
    defaults = build_parser().parse_args(["simulate"])
    other = "inprocess" if args.engine == "fmu" else "fmu"
    given = [flag for dest, flag in ENGINE_OPTIONS[other].items() if getattr(args, dest) != getattr(defaults, dest)]
    if given:
        hint = ("it runs the FMUs built in dist/ with the default arm and circle: build others with flexarm build, "
                "set plant parameters with --set plant.NAME=VALUE" if args.engine == "fmu" else
                "the in-process loop has no FMU start values, master step or coupling")
        raise ValueError(f"--engine {args.engine} does not read {', '.join(given)}, only --engine {other} does ({hint})")


def cmd_simulate(args) -> int:
    _check_engine_options(args)
    if args.engine == "fmu":
        return _simulate_fmu(args)
    from flexarm.inversion import build_trajectory
    from flexarm.simulate import run_variant

    params, circle, settings = arm_and_circle(args)
    trajectory = build_trajectory(params, circle, settings=settings)
    result = run_variant(args.variant, args.payload, trajectory, plant_params=params, extra_rest=args.rest)
    metrics = _variant_metrics(result)
    if result.payload_estimate is not None:
        metrics.update(_estimate_metrics(result.times, result.payload_estimate))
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
    print(f"{args.variant} variant, payload {args.payload:g} kg (unknown to the controller), "
          f"h = {metrics['step_s'] * 1e3:g} ms, {result.times[0]:g} .. {result.times[-1]:g} s")
    print(f"  exact tip error: max {metrics['tip_error_max_m'] * 1e3:.4g} mm, rms {metrics['tip_error_rms_m'] * 1e3:.4g} mm")
    print("  joint error max (rad): " + ", ".join(f"{e:.3g}" for e in metrics["joint_error_max_rad"]))
    print("  joint error rms (rad): " + ", ".join(f"{e:.3g}" for e in metrics["joint_error_rms_rad"]))
    if "payload_estimate_3s_kg" in metrics:
        print(f"  payload estimate: {metrics['payload_estimate_3s_kg']:.4g} kg at t = 3 s, "
              f"{metrics['payload_estimate_final_kg']:.4g} kg at the end")
    print(f"  wall {metrics['wall_s']:.2f} s, {metrics['rtf']:.1f}x real time")
    for path in metrics.get("plots", []):
        print(f"  plot: {path}")
    return 0


def _estimate_metrics(times, estimate) -> dict:
    """The payload estimate at t = 3 s of the motion and at the end (kg)."""
    times, estimate = np.asarray(times), np.asarray(estimate)
    return {"payload_estimate_3s_kg": float(estimate[min(np.searchsorted(times, 3.0), len(times) - 1)]),
            "payload_estimate_final_kg": float(estimate[-1])}


# The controller FMU's parameters of each variant it runs; "rigid" has its own trajectory (in process only).
FMU_VARIANTS = {"robust": {}, "feedforward": {"feedback": False}, "adaptive": {"payload_estimation": True}}


def _start_values(args) -> dict:
    """{"plant": {...}, "controller": {...}} from --scenario FILE (JSON: those two keys, and optionally "step"
    and "coupling") and then --set COMPONENT.VARIABLE=VALUE (later wins); the FMUs check the names."""
    starts = {"plant": {}, "controller": {}}
    if args.scenario:
        try:
            data = json.loads(Path(args.scenario).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"scenario file {args.scenario}: {exc}") from exc
        unknown = set(data) - {"plant", "controller", "step", "coupling"}
        if not isinstance(data, dict) or unknown:
            raise ValueError(f"scenario file {args.scenario}: expected an object with keys plant, controller, step, "
                             f"coupling; got {sorted(unknown) if isinstance(data, dict) else type(data).__name__}")
        for component in ("plant", "controller"):
            starts[component].update(data.get(component, {}))
        starts.update({k: data[k] for k in ("step", "coupling") if k in data})
    for item in args.set:
        name, sep, value = item.partition("=")
        component, dot, variable = name.partition(".")
        if not (sep and dot and variable) or component not in interface.ROLES:
            raise ValueError(f"--set {item!r}: expected plant.VARIABLE=VALUE or controller.VARIABLE=VALUE")
        starts[component][variable] = value
    return starts


def _simulate_fmu(args) -> int:
    from fmpy.util import write_csv
    from tqdm import tqdm

    from .closed_loop import fmu_loop, loop_report, loop_trace

    if args.variant not in FMU_VARIANTS:
        raise ValueError(f"--variant {args.variant} runs in process only (--engine inprocess); the controller FMU "
                         f"runs {', '.join(FMU_VARIANTS)}")
    starts = _start_values(args)
    starts["controller"] = {**FMU_VARIANTS[args.variant], **starts["controller"]}
    payload = float(starts["plant"].get("payload_mass", args.payload))
    step = float(starts.pop("step", args.step))
    coupling = starts.pop("coupling", args.coupling)
    plant, controller = _fmus(fmi=args.fmi)
    # shown after 2 s of wall time, and only on a terminal
    bar = tqdm(unit=" s", desc="co-simulation", bar_format="{desc}: {n:.1f} s simulated [{elapsed}]", delay=2.0,
               disable=not sys.stdout.isatty())
    with bar:
        run = fmu_loop(plant, controller, payload, step=step, coupling=coupling, plant_start=starts["plant"],
                       controller_start=starts["controller"],
                       progress=lambda t: bar.update(1000 * step))  # called every 1000 steps
    metrics = loop_report(run, payload)
    metrics.update(coupling=coupling, step_s=step, start_values=starts, variant=args.variant)
    estimate = run.result["controller.payload_estimate"] if run.result.size else None
    if starts["controller"].get("payload_estimation") and estimate is not None:
        metrics.update(_estimate_metrics(run.result["time"], estimate))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        tag = f"{coupling}_{payload:g}kg"
        write_csv(str(out / f"result_{tag}.csv"), run.result)
        (out / f"metrics_{tag}.json").write_text(json.dumps(metrics, indent=1))
        metrics["files"] = [str(out / f"result_{tag}.csv"), str(out / f"metrics_{tag}.json")]
    if args.plot:
        from flexarm.plots import plot_closed_loop

        metrics["plots"] = [str(p) for p in plot_closed_loop(loop_trace(run), args.plot,
                                                              f"fmu_{coupling}_{payload:g}kg")]
        if "payload_estimate_3s_kg" in metrics:
            from flexarm.plots import plot_payload_estimate

            metrics["plots"].append(str(plot_payload_estimate(
                run.result["time"], estimate, payload, Path(args.plot) / f"payload_estimate_fmu_{payload:g}kg.png")))
    if not run.completed:
        print(f"flexarm simulate: error: {run.message}", file=sys.stderr)
    if args.json:
        print(json.dumps(metrics))
    else:
        if "payload_estimate_3s_kg" in metrics:
            print(f"payload estimate: {metrics['payload_estimate_3s_kg']:.4g} kg at t = 3 s, "
                  f"{metrics['payload_estimate_final_kg']:.4g} kg at the end")
        print(f"FMU co-simulation (FMI {args.fmi}.0, {args.variant}, {coupling}, h = {step:g} s), payload {payload:g} kg: "
              f"tip error max {metrics['tip_error_max_m'] * 1e3:.4g} mm, rms {metrics['tip_error_rms_m'] * 1e3:.4g} "
              f"mm; joint error max " + ", ".join(f"{e:.3g}" for e in metrics["joint_error_max_rad"])
              + f" rad; {metrics['rtf']:.1f}x real time")
    return 0 if run.completed else 2


def cmd_build(args) -> int:
    """Both FMUs and the SSP of the loop into ``--out``."""
    from flexarm.trajectory import load_trajectory

    from .fmu_build import PLATFORMS, STEP_SIZE, build_fmus
    from .fmu_build.loop_fmu import build_loop_fmu
    from .ssp import write_ssp

    cache = args.cache or Path(args.out) / "cache"
    if args.trajectory:
        if args.payloads is not None:
            raise ValueError("--payloads chooses the stage-1 family; --trajectory FILE bakes that file alone")
        if args.duration is not None:
            raise ValueError("--duration chooses the stage-1 trajectory; --trajectory FILE gives it already")
        nominal = load_trajectory(args.trajectory).arm
        elements = args.elements if args.elements is not None else (nominal.n_elements or 2)
        plant_arm = nominal.replace(n_elements=elements, payload_mass=args.payload, geometry=args.plant_geometry)
        build = functools.partial(build_fmus, trajectory=args.trajectory, plant_arm=plant_arm, cache_dir=cache,
                                  portable=args.portable)
    else:
        nominal, circle, settings = arm_and_circle(args)
        if nominal.n_elements < 1:
            raise ValueError(f"--elements {nominal.n_elements} must be >= 1")
        build = functools.partial(build_fmus, nominal=nominal, circle=circle,
                                  plant_arm=nominal.replace(payload_mass=args.payload, geometry=args.plant_geometry), cache_dir=cache,
                                  settings=settings, payloads=_payload_list(args.payloads), portable=args.portable)
    built = build(args.out)
    fmi3 = build(Path(args.out) / "fmi3", fmi=3)  # after the FMI 2.0 build: it reuses its compiled kernels
    for r in [built[role] for role in interface.ROLES] + [fmi3[role] for role in interface.ROLES]:
        print(f"{r['path']}  guid {r['guid']}  vendored {r['package']}  ({r['seconds']:.1f} s)")
    ssp = write_ssp(built["plant"]["path"], built["controller"]["path"], Path(args.out) / "FlexArmLoop.ssp")
    print(f"{ssp}  (both FMUs, their connections and parameter values)")
    loop = build_loop_fmu(args.out, built["plant"]["path"], built["controller"]["path"], nominal.n_links, STEP_SIZE,
                          PLATFORMS)
    print(f"{loop}  (plant and controller in one FMU, Gauss-Seidel inside)")
    print(f"trajectory {built['trajectory']}; total {built['seconds']:.1f} s")
    return 0


def _payload_list(text: str | None) -> tuple[float, ...]:
    """--payloads: "0,1,2,3,4,5" or a range "START:STOP:COUNT" (COUNT evenly spaced values, both ends
    included); None: the default family."""
    from .fmu_build.trajectories import DEFAULT_PAYLOADS

    if text is None:
        return DEFAULT_PAYLOADS
    try:
        if ":" in text:
            start, stop, count = text.split(":")
            if int(count) < 1:
                raise ValueError
            values = tuple(float(v) for v in np.linspace(float(start), float(stop), int(count)))
        else:
            values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--payloads {text}: expected kg values like 0,2.5,5 or a range START:STOP:COUNT") from None
    if not all(np.isfinite(values)) or min(values) < 0:
        raise ValueError(f"--payloads {text}: payloads must be finite and >= 0 kg")
    return values


def cmd_interface(args) -> int:
    """The FMUs' interfaces for an arm of ``--links`` links, from the interface table."""
    if args.json:
        print(json.dumps({role: [{"name": v.name, "type": v.signal.type, "causality": v.signal.causality,
                                  "variability": v.signal.variability, "unit": v.signal.unit,
                                  "description": v.description}
                                 for v in interface.variables(role, args.links)] for role in interface.ROLES}))
    else:
        print(interface.markdown_table(args.links))
    return 0


def cmd_ssp(args) -> int:
    from .ssp import write_ssp

    plant, controller = _fmus()
    print(f"wrote {write_ssp(plant, controller, args.out)}")
    return 0


def cmd_batch(args) -> int:
    from .batch import monte_carlo_cases, payload_sweep, plot_summary, run_batch, write_table

    from .batch import summary_table, variant_cases, variant_summary

    cases = payload_sweep(args.payload) if args.payload else []
    if args.samples:
        cases += monte_carlo_cases(args.samples, args.seed)
    if not cases:
        raise ValueError("nothing to run: give --payload KG ... and/or --samples N")
    variants = args.variants or (["robust", "adaptive"] if args.samples else ["robust"])
    cases = variant_cases(cases, variants)
    plant, controller = _fmus()
    rows = run_batch(plant, controller, cases, workers=args.workers, scheduler=args.scheduler,
                     progress=sys.stdout.isatty(), engine=args.engine)
    table = write_table(rows, args.out)
    plot = plot_summary(rows, str(args.out).rsplit(".", 1)[0] + ".png")
    failed = sum(r.get("status") != "ok" for r in rows)
    summary = variant_summary(rows)
    if args.json:
        print(json.dumps({"table": table, "plot": plot, "runs": len(rows), "failed": failed, "variants": summary}))
    else:
        print(summary_table(summary))
        print(f"{len(rows)} runs ({failed} failed): table {table}, plot {plot}")
    return 0


def cmd_regress(args) -> int:
    from .regress import SCENARIOS, measure_tubes, run_regression, settings_from

    if args.tubes_from:
        data = measure_tubes(args.reference, args.tubes_from, args.environment or args.tubes_from)
        widest = {name: max(columns.items(), key=lambda kv: kv[1]["measured"])
                  for name, columns in data["scenarios"].items()}
        for name, (column, entry) in widest.items():
            print(f"{name}: largest deviation {entry['measured']:.3g} ({column}), tube {entry['tube']:.3g}")
        return 0
    settings = settings_from(args.set)
    plant, controller = (args.plant, args.controller) if args.plant and args.controller else _fmus()
    scenarios = [s for s in SCENARIOS if args.scenario is None or s["name"] in args.scenario]
    report = run_regression(plant, controller, args.reference, update=args.update, plot_dir=args.plots,
                            scenarios=scenarios, stop_time=args.stop_time, settings=settings)
    print(report["text"])
    return 0 if report["passed"] else 1


def cmd_demo(args) -> int:
    """The main job: stage 1, every variant with and without the payload in process, then the FMUs built and
    the paper scenario run through them with the fmpy master; results table, plots and FMUs in ``--out``."""
    from fmpy.util import write_csv

    from flexarm.inversion import build_trajectory, solve_payload_family
    from flexarm.metrics import tracking_metrics
    from flexarm.plots import plot_closed_loop, plot_payload_estimate, plot_trajectory
    from flexarm.simulate import ADAPTIVE_PAYLOADS, VARIANTS, run_variant, simulate_closed_loop
    from flexarm.trajectory import save_trajectory

    from .bench import loop_benchmark
    from .closed_loop import fmu_loop, loop_report, loop_trace
    from .report import write_report
    from .results import RESULTS_FILE, render, robust_bound_figures, stage1_figures
    from .ssp import write_ssp

    cmd_summary(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = PAPER_ARM
    trajectory = build_trajectory(params, CircleTrajectory())
    save_trajectory(trajectory, out / "trajectory.npz")
    stage1_plots = plot_trajectory(trajectory, out / "plots")
    family = solve_payload_family(params, ADAPTIVE_PAYLOADS, base=trajectory)
    rows, figures = [], {}
    for payload in (0.0, 5.0):
        for variant in VARIANTS:
            result = run_variant(variant, payload, trajectory, plant_params=params, extra_rest=args.rest,
                                 family=family)
            figures[variant, payload] = plot_closed_loop(result, out / "plots", f"{variant}_{payload:g}kg")
            rows.append(_variant_metrics(result))
            if result.payload_estimate is not None:
                rows[-1].update(_estimate_metrics(result.times, result.payload_estimate))
    plant, controller = _fmus(str(out))
    # (label, engine, coupling, in-process delay prediction); the controller FMU detects a Jacobi master itself
    runs = (("Gauss-Seidel (in process)", "inprocess", "gauss-seidel", False),
            ("Jacobi (in process)", "inprocess", "jacobi", False),
            ("Jacobi, predicted (in process)", "inprocess", "jacobi", True),
            ("Gauss-Seidel (FMUs, fmpy master)", "fmu", "gauss-seidel", False),
            ("Jacobi (FMUs, fmpy master)", "fmu", "jacobi", False))
    coupling = {"payloads_kg": [0.0, 5.0], "columns": [{"label": label, "runs": {}} for label, *_ in runs]}
    for payload in (0.0, 5.0):
        for column, (_, engine, scheme, predicted) in zip(coupling["columns"], runs):
            if engine == "fmu":
                run = fmu_loop(plant, controller, payload, coupling=scheme,
                               plant_start={"geometry": "linear"})  # the paper's plant
                metrics = loop_report(run, payload)
                if scheme == "gauss-seidel":
                    write_csv(str(out / f"fmu_result_{payload:g}kg.csv"), run.result)
                    figures["robust, FMUs (fmpy master)", payload] = plot_closed_loop(
                        loop_trace(run), out / "plots", f"fmu_{payload:g}kg")
                    rows.append({**metrics, "variant": "robust, FMUs (fmpy master)", "fmu": True})
            else:  # the same window as the FMUs' DefaultExperiment: the trajectory window, no extra rest
                metrics = tracking_metrics(simulate_closed_loop(params, None, trajectory, payload=payload,
                                                                coupling=scheme, compensate_delay=predicted))
            column["runs"][f"{payload:g}"] = {k: metrics[k] for k in ("tip_error_max_m", "tip_error_rms_m",
                                                                      "joint_error_max_rad")}
    for payload in (0.0, 5.0):  # the adaptive variant through the FMUs: the payload estimated online from 0 kg
        run = fmu_loop(plant, controller, payload, controller_start=FMU_VARIANTS["adaptive"],
                       plant_start={"geometry": "linear"})
        write_csv(str(out / f"fmu_result_adaptive_{payload:g}kg.csv"), run.result)
        figures["adaptive, FMUs (fmpy master)", payload] = plot_closed_loop(loop_trace(run), out / "plots",
                                                                            f"fmu_adaptive_{payload:g}kg")
        estimate = run.result["controller.payload_estimate"]
        rows.append({**loop_report(run, payload), "variant": "adaptive, FMUs (fmpy master)", "fmu": True,
                     **_estimate_metrics(run.result["time"], estimate)})
        plot_payload_estimate(run.result["time"], estimate, payload,
                              out / "plots" / f"payload_estimate_fmu_{payload:g}kg.png")
    ssp = write_ssp(plant, controller, out / "FlexArmLoop.ssp")
    results = {"rest_s": args.rest, "stage1": stage1_figures(trajectory), "stage2": rows, "coupling": coupling,
               "robust_bounds": robust_bound_figures(params, trajectory)}
    (out / RESULTS_FILE).write_text(json.dumps(results, indent=1) + "\n")
    table = render(results)["stage2"]
    (out / "results.md").write_text(table + "\n")
    print(table)
    benchmark = loop_benchmark(plant, controller, repeats=1)
    report = write_report(out / "report.html", rows, figures, stage1_plots, benchmark,
                          notes=table.split("\n\n", 1)[1].strip())
    print(f"FMUs, {Path(ssp).name}, trajectory, results (results.md, {RESULTS_FILE}, {report.name}) and plots written "
          f"to {out}/")
    return 0


def cmd_readme(args) -> int:
    """Rewrite the README's generated results sections from the committed results file (after copying a new
    one there from ``--results``, on purpose)."""
    import shutil

    from .results import update_readme

    committed = Path(args.committed)
    if args.results:
        committed.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(args.results, committed)
    readme = Path(args.readme)
    text = readme.read_text()
    updated = update_readme(text, json.loads(committed.read_text()))
    if updated != text:
        readme.write_text(updated)
    print(f"{readme}: results sections {'rewritten' if updated != text else 'already up to date'} from {committed}")
    return 0


def _print_result(result, as_json: bool, header, rows) -> None:
    """The raw result as JSON, or its rows as a Markdown table (the README's form)."""
    if as_json:
        print(json.dumps(result))
        return
    for cells in (header, ["---"] * len(header), *rows):
        print("| " + " | ".join(str(cell) for cell in cells) + " |")


def cmd_bench(args) -> int:
    from flexarm.bench import benchmark, format_benchmark, stage1_benchmark

    if args.batch:
        from .batch import batch_benchmark

        result = batch_benchmark(*_fmus(), n_runs=args.batch)
        print(json.dumps(result) if args.json else
              f"{result['n_runs']} co-simulations through the FMUs on Dask (median of {result['repeats']}): 1 worker "
              f"{result['wall_s'][1]:.1f} s, 2 workers {result['wall_s'][2]:.1f} s, speed-up {result['ratio']:.2f}")
        return 0
    if args.build:
        import statistics
        import tempfile

        from .fmu_build import build_fmus

        walls = []
        for _ in range(args.build):  # warm: the stage-1 trajectory and the compiled kernels from dist/cache
            with tempfile.TemporaryDirectory() as tmp:
                start = time.perf_counter()
                build_fmus(tmp, cache_dir=Path(DIST) / "cache")
                walls.append(time.perf_counter() - start)
        print(json.dumps({"build_wall_s": walls}) if args.json else
              f"both FMUs built {args.build}x from the cache in {DIST}/cache: median {statistics.median(walls):.1f} s "
              f"(min {min(walls):.1f}, max {max(walls):.1f})")
        return 0
    if args.fmu_leak:
        from .leak import measure

        results = [measure(fmu, n=args.fmu_leak, collect=collect) for fmu in _fmus() for collect in (False, True)]
        print(json.dumps(results) if args.json else "\n".join(
            f"{Path(r['fmu']).name}: {r['cycles']} instantiate/initialise/{r['steps_per_cycle']} steps/free cycles in "
            f"one process{', gc.collect() after each' if r['collect'] else ''}: resident memory "
            f"{r['rss_first_b'] / 2**20:.1f} -> {r['rss_last_b'] / 2**20:.1f} MiB, "
            f"{r['growth_per_cycle_b'] / 1024:.2f} KiB per cycle after cycle {r['warmup']}" for r in results))
        return 0
    if args.portable:
        import tempfile

        from .bench import format_portable_benchmark, portable_benchmark
        from .fmu_build import build_fmus

        with tempfile.TemporaryDirectory(prefix="flexarm_portable_") as tmp:  # the lean ones are dist/'s
            built = build_fmus(tmp, cache_dir=Path(DIST) / "cache", portable=True)
            result = portable_benchmark({"lean": _fmus(), "portable": (str(built["plant"]["path"]),
                                                                      str(built["controller"]["path"]))},
                                        repeats=min(args.repeats, 5))
        print(json.dumps(result) if args.json else format_portable_benchmark(result))
        return 0
    if args.fmu:
        from .bench import format_loop_benchmark, loop_benchmark

        result = loop_benchmark(*_fmus(), repeats=min(args.repeats, 5), n_elements=args.elements)
        print(json.dumps(result) if args.json else format_loop_benchmark(result))
        return 0
    if args.stage1_envelope:
        from flexarm.envelope import envelope_benchmark

        result = envelope_benchmark(args.cases, args.seed, workers=args.workers,
                                    progress=None if args.json else _envelope_progress)
        print(json.dumps(result, default=str) if args.json else _format_envelope(result))
        return 0 if not result["failed"] else 1
    if args.stage1_reduction:
        from flexarm.envelope import reduction_cost

        rows = reduction_cost()
        _print_result(rows, args.json, ("n_e", "inversion model", "fixed-interface modes",
                                        "replay on the nodal mesh (m)", "stage 1 (s, CPU)"),
                      [(r["n_elements"], r["model"], r["fixed_interface_modes"], f"{r['replay_on_nodal_m']:.2g}",
                        f"{r['stage1_cpu_s']:.2f}") for r in rows])
        return 0
    if args.accuracy:
        from flexarm.bench import accuracy_benchmark

        result = accuracy_benchmark()
        _print_result(result, args.json, ("n_e", "torque step 50 N.m, 0.5 s: nodal / plant",
                                          "smooth_torque, 4 s: nodal / plant", "plant coordinates"),
                      [(ne, f"{row['nodal_torque_step_0.5s_m']:.2g} / {row['plant_torque_step_0.5s_m']:.2g} m",
                        f"{row['nodal_smooth_torque_4s_m']:.2g} / {row['plant_smooth_torque_4s_m']:.2g} m",
                        row["plant_modes"] or "nodal") for ne, row in result.items()])
        return 0
    if args.stage1:
        result = stage1_benchmark(repeats=min(args.repeats, 3))
        if args.json:
            print(json.dumps(result))
            return 0
        for ne, entry in result.items():
            print(f"stage 1, n_e = {ne}: " + (f"{entry['median_s']:.2f} s (median of {len(entry['runs_s'])})"
                                             if "median_s" in entry else f"refused: {entry['refused']}"))
        return 0
    result = benchmark(repeats=args.repeats)
    print(json.dumps(result) if args.json else format_benchmark(result))
    return 0


def _envelope_progress(row) -> None:
    outcome = row["status"] if row["status"] != "refused" else f"refused: {row['error'][:110]}"
    print(f"  case {row['index']:3d}: {row['n_links']} links, n_e = {row['n_elements']}, {row['payload_kg']:.2f} kg, "
          f"T = {row['duration_s']:.1f} s, {row['revolutions']:g} rev, {row['cpu_s']:.1f} s: {outcome}", flush=True)


def _format_envelope(result) -> str:
    lines = [f"stage-1 envelope, {result['cases']} random cases (seed {result['seed']}): {result['converged']} "
             f"converged, {result['refused_physical']} refused for a physical limit ({result['impasse']} impasse), "
             f"{len(result['failed'])} failed",
             f"  convergence rate on the physically valid cases: {result['convergence_rate'] * 100:.1f} %",
             f"  stage-1 CPU time per converged case: median {result['cpu_s_median']:.2f} s, max "
             f"{result['cpu_s_max']:.2f} s (one core); per refusal: median {result['refused_cpu_s_median']:.2f} s, "
             f"max {result['refused_cpu_s_max']:.2f} s",
             f"  worst: open-loop replay {result['worst_replay_m']:.2g} m, exact tip {result['worst_tip_m']:.2g} m, "
             f"Eq. 5 residual {result['worst_residual']:.2g}"]
    lines += [f"  FAILED case {r['index']}: {r.get('error') or r.get('failed')}" for r in result["failed"]]
    return "\n".join(lines)


def cmd_summary(args) -> int:
    """What the main job shows until the FMUs exist: the model of Table 1 and its spectrum."""
    model = build_model(PAPER_ARM)
    p = model.params
    print(f"flexarm: {p.n_links}-link planar flexible manipulator (paper Table 1), floating-frame FEM")
    print(f"  geared joint motors, reflected inertia {p.motor_inertia} kg m^2 (see flexarm/params.py)")
    for i in range(p.n_links):
        print(f"  link {i + 1}: L = {p.lengths[i]} m, A = {p.areas[i]} m^2, I = {p.second_moments[i]:.4g} m^4, "
              f"mass = {model.links[i].mass:.4g} kg, first clamped-free mode "
              f"{clamped_free_frequencies(model.links[i])[0]:.4g} Hz")
    print(f"  {p.n_elements} Hermite elements per link -> {model.n_dof} DOF "
          f"({model.n_links} rigid + {model.n_elastic} elastic)")
    joints = _default_joints(p.n_links)
    hz = locked_joint_frequencies(model, joints)
    print(f"  locked-joint arm modes at {tuple(joints)} rad: {hz[0]:.4g} ... {hz[-1]:.4g} Hz")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from .fmu_build import PLANT_GEOMETRY

    parser = argparse.ArgumentParser(prog="flexarm", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    modes = sub.add_parser("modes", help="natural frequencies of the arm and of each link")
    modes.add_argument("--elements", type=int, default=2, help="Hermite elements per link (default 2)")
    modes.add_argument("--joints", type=float, nargs="+", default=None,
                       help="locked joint angles (rad; default 0.3, 0.6, 0.9, ...)")
    modes.add_argument("--payload", type=float, default=0.0, help="tip payload (kg)")
    modes.add_argument("--json", action="store_true")
    modes.set_defaults(func=cmd_modes)

    traj = sub.add_parser("trajectory", help="stage 1: stable-inversion trajectory file (Figs. 3-6)")
    add_arm_options(traj)
    traj.add_argument("--out", help="write the trajectory file (.npz)")
    traj.add_argument("--plot", metavar="DIR", help="write Figs. 3-6 as PNG into DIR")
    traj.add_argument("--json", action="store_true")
    traj.set_defaults(func=cmd_trajectory)

    bench = sub.add_parser("bench", help="dynamics and integrator benchmark (medians)")
    bench.add_argument("--repeats", type=int, default=7)
    bench.add_argument("--stage1", action="store_true", help="time the stage-1 trajectory per mesh instead")
    bench.add_argument("--accuracy", action="store_true", help="tip error of the default integrator at h = 1 ms "
                       "against the converged nodal model, n_e = 2, 4, 8 (the accuracy behind the step costs)")
    bench.add_argument("--stage1-envelope", action="store_true", help="stage 1 on random arms and motions across "
                       "every axis (--cases, --seed, --workers): convergence rate, time per case, worst errors")
    bench.add_argument("--stage1-reduction", action="store_true", help="what the reduced inversion model costs: "
                       "its inverse replayed on the full mesh, n_e = 2, 4, 8, 16")
    bench.add_argument("--cases", type=int, default=100, help="--stage1-envelope: number of cases (default 100)")
    bench.add_argument("--seed", type=int, default=0, help="--stage1-envelope: random seed (default 0)")
    bench.add_argument("--workers", type=int, default=1, help="--stage1-envelope: cases run in parallel, one "
                       "core each (default 1)")
    bench.add_argument("--batch", type=int, metavar="N", default=0, help="time N batch runs through the FMUs on "
                       "1 and on 2 Dask workers instead")
    bench.add_argument("--portable", action="store_true", help="portable FMUs (build --portable) against the "
                       "lean ones: zip sizes, cold and warm instantiation, closed-loop cost per step")
    bench.add_argument("--fmu", action="store_true", help="time the closed loop through the built FMUs "
                       "(dist/) and split it into FMI overhead, physics and control")
    bench.add_argument("--elements", type=int, metavar="N", help="--fmu: the plant FMU's n_elements (default: as "
                       "built); the in-process comparison is then left out")
    bench.add_argument("--fmu-leak", type=int, metavar="CYCLES", nargs="?", const=1000, default=0,
                       help="memory per FMU instance: CYCLES (default 1000) instantiate/initialise/step/free cycles "
                            "of each built FMU in one fresh process, resident-memory growth per cycle after 200 (without and "
                            "with a garbage collection after each cycle)")
    bench.add_argument("--build", type=int, metavar="N", nargs="?", const=3, default=0,
                       help="time N builds of both FMUs from a warm cache (default 3)")
    bench.add_argument("--json", action="store_true")
    bench.set_defaults(func=cmd_bench)

    sim = sub.add_parser("simulate", help="stage 2: closed loop on the FEM plant (Figs. 7-10)")
    sim.add_argument("--engine", choices=["fmu", "inprocess"], default="fmu",
                     help="fmu: both FMUs through the fmpy master (default); inprocess: the library loop")
    sim.add_argument("--step", type=float, default=1e-3, help="communication step (s), engine fmu")
    sim.add_argument("--coupling", choices=["gauss-seidel", "jacobi"], default="gauss-seidel")
    sim.add_argument("--fmi", type=int, choices=[2, 3], default=2,
                     help="engine fmu: the FMI 2.0 FMUs (dist/) or the FMI 3.0 ones (dist/fmi3/)")
    sim.add_argument("--out", metavar="DIR", help="engine fmu: results CSV (fmpy format) and metrics JSON")
    sim.add_argument("--payload", type=float, default=0.0, help="tip payload unknown to the controller (kg)")
    sim.add_argument("--variant", choices=["rigid", "feedforward", "robust", "adaptive"], default="robust",
                     help="adaptive: the feedforward scheduled on an online payload estimate (engine fmu: "
                          "controller.payload_estimation=true); rigid: engine inprocess only")
    add_arm_options(sim, set_flag="--arm")
    sim.add_argument("--rest", type=float, default=8.0, help="s of held final reference after the trajectory")
    sim.add_argument("--plot", metavar="DIR", help="write the error plots and the tip path as PNG into DIR")
    sim.add_argument("--set", action="append", default=[], metavar="COMPONENT.VARIABLE=VALUE",
                     help="engine fmu: a start value or parameter of the plant or the controller (repeatable), "
                          "e.g. plant.damping_ratio=0.02 controller.Kp=100 (see flexarm interface)")
    sim.add_argument("--scenario", metavar="FILE", help="engine fmu: JSON {\"plant\": {...}, \"controller\": {...}, "
                     "\"step\": s, \"coupling\": ...} of start values and parameters (--set overrides it)")
    sim.add_argument("--json", action="store_true")
    sim.set_defaults(func=cmd_simulate)

    build = sub.add_parser("build", help="build FlexArmPlant.fmu, RobustController.fmu, FlexArmLoop.ssp and "
                                         "FlexArmLoop.fmu")
    build.add_argument("--out", default=DIST, help="output directory (default dist/)")
    add_arm_options(build, elements_default=None)
    build.add_argument("--payload", type=float, default=0.0, help="plant default payload_mass in kg (default 0)")
    build.add_argument("--plant-geometry", choices=("linear", "quadratic"), default=PLANT_GEOMETRY,
                       help=f"plant default geometry (default {PLANT_GEOMETRY}: with foreshortening; linear = the "
                            "paper's model, which the controller's stage 1 uses unless --set geometry=... says so)"),
    build.add_argument("--trajectory", metavar="FILE", help="bake this trajectory file into the controller "
                       "instead of computing stage 1 (its arm is the controller's model; the plant gets that arm "
                       "with --elements, default the file's mesh or 2 for a rigid one)")
    build.add_argument("--payloads", default=None, metavar="KG,KG,...|START:STOP:COUNT",
                       help="the controller's payload family: stage 1 at each payload (kg), the feedforward "
                            "interpolated between them (default 0,2.5,5)")
    build.add_argument("--cache", metavar="DIR", default=None, help="build cache (trajectories, compiled kernels; "
                       "default OUT/cache)")
    build.add_argument("--portable", action="store_true",
                       help="FMUs (FMI 2.0 and 3.0) that carry their own Python and run it in a process of their "
                            "own: they need no Python on the machine and run in any host (about 110 MB each)")
    build.set_defaults(func=cmd_build)

    iface = sub.add_parser("interface", help="the FMUs' variables (inputs, outputs, parameters) for n links")
    iface.add_argument("--links", type=int, default=PAPER_ARM.n_links, help="number of links (default 3)")
    iface.add_argument("--json", action="store_true", help="every variable with type, causality, unit")
    iface.set_defaults(func=cmd_interface)

    ssp = sub.add_parser("ssp", help="write the SSP of the closed loop")
    ssp.add_argument("--out", default=f"{DIST}/FlexArmLoop.ssp")
    ssp.set_defaults(func=cmd_ssp)

    batch = sub.add_parser("batch", help="sweeps and Monte Carlo through the FMUs on Dask")
    batch.add_argument("--payload", type=float, nargs="*", default=[], help="payload masses (kg)")
    batch.add_argument("--samples", type=int, default=0, help="Monte Carlo runs (+-5 %% E and rho, payload 0-5 kg)")
    batch.add_argument("--seed", type=int, default=0)
    batch.add_argument("--variants", nargs="+", choices=["robust", "adaptive"], default=None,
                       help="controller variants, every case run with each (default: robust and adaptive with "
                            "--samples, else robust)")
    batch.add_argument("--engine", choices=["fmu", "inprocess"], default="fmu",
                       help="fmu: co-simulate the FMUs (default); inprocess: the same components in process "
                            "(the FMUs' arm and baked trajectories, whole window, ~10x faster per case)")
    batch.add_argument("--workers", type=int, default=None, help="local worker processes (default: cores)")
    batch.add_argument("--scheduler", default=None, help="address of an existing dask.distributed scheduler")
    batch.add_argument("--out", default=f"{DIST}/batch.csv", help="results table (.csv or .parquet)")
    batch.add_argument("--json", action="store_true")
    batch.set_defaults(func=cmd_batch)

    from .regress import REFERENCE_DIR, SCENARIOS

    regress = sub.add_parser("regress", help="co-simulation regression against the reference results")
    regress.add_argument("--update", action="store_true", help="rewrite the references (on purpose)")
    regress.add_argument("--reference", default=str(REFERENCE_DIR),
                         help="reference directory (default: the installed harness/reference)")
    regress.add_argument("--plots", default=None, help="directory for plots of failing signals")
    regress.add_argument("--set", action="append", default=[], metavar="COMPONENT.NAME=VALUE",
                         help="start value set on an FMU in every scenario (repeatable), a deliberate perturbation, "
                              "e.g. plant.damping_ratio=0.011 or controller.Kv=72.2")
    regress.add_argument("--scenario", action="append", default=None, choices=[s["name"] for s in SCENARIOS],
                         help="run only this scenario (repeatable; default all)")
    regress.add_argument("--stop-time", type=float, default=None,
                         help="stop early and compare that prefix of the references (default the whole window)")
    regress.add_argument("--plant", default=None, help="plant FMU (default: dist/, built or refreshed first)")
    regress.add_argument("--controller", default=None, help="controller FMU (default: dist/)")
    regress.add_argument("--tubes-from", nargs="+", default=None, metavar="DIR",
                         help="write the tubes file from reruns in other environments (each DIR written by "
                              "--update --reference DIR there) instead of running; --environment says what each was")
    regress.add_argument("--environment", action="append", default=[], help="what a --tubes-from DIR was (repeatable)")
    regress.set_defaults(func=cmd_regress)

    demo = sub.add_parser("demo", help="the main job: stage 1 and the paper's closed-loop results into --out")
    demo.add_argument("--out", default=DIST, help="output directory (default dist/)")
    demo.add_argument("--rest", type=float, default=8.0, help="s of held final reference after the trajectory")
    demo.set_defaults(func=cmd_demo)

    readme = sub.add_parser("readme", help="rewrite the README's results sections from the committed results file")
    readme.add_argument("--results", default=None,
                        help="a results.json written by flexarm demo: copy it to --committed first (on purpose)")
    readme.add_argument("--committed", default="tests/data/results.json", help="the committed results file")
    readme.add_argument("--readme", default="README.md")
    readme.set_defaults(func=cmd_readme)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    try:
        return args.func(args)
    except (ValueError, RuntimeError, OSError) as exc:
        print(f"flexarm {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
