"""Benchmark of the closed loop through the two FMUs, and where its time goes.

``loop_benchmark`` runs, in one process and interleaved ``repeats`` times:

* ``fmu``: the loop through both FMUs with the project's master (``harness.closed_loop.fmu_loop``,
  Gauss-Seidel, 1 ms, the DefaultExperiment window);
* ``physics``: what the plant FMU computes per step, without FMI: ``flexarm.plant.ArmPlant.step`` and
  ``write_outputs`` (the component the plant FMU wraps: ``advance`` plus the outputs) with the torques that FMU
  run applied;
* ``control``: what the controller FMU computes per step, without FMI: ``flexarm.controller.ArmController``'s
  ``output_vector`` (Eq. 8 and the references; the FMU's ``PayloadController`` calls it at the nominal payload)
  at the measured states of that run;
* ``in_process``: ``flexarm.simulate.simulate_closed_loop`` over the same window on the plant FMU's model
  (the same components stepped by ``flexarm.loop.step_closed_loop``, no FMI at all).

``fmu_benchmark_table`` runs it for the FMI 2.0 pair at the built mesh and at n_e = 8, the FMI 3.0 pair and
``FlexArmLoop.fmu`` (``flexarm bench fmu``).

The FMI overhead is ``fmu - physics - control``: the master's calls, pythonfmu's C++/Python crossing and
the slaves' FMI glue, and what running the two components alternately costs beyond running each alone (the
caches), which the in-process loop pays too; ``fmu - in_process`` is what the FMI layer adds to that loop. Every figure is the median over the repeats; fractions and ratios are of medians.

``portable_benchmark`` sets lean FMUs against portable ones (``flexarm build --portable``): sizes, cold and
warm instantiation, and the loop's cost per step.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
from fmpy import extract

from flexarm.control_law import ControllerSettings
from flexarm.controller import ArmController
from flexarm.model import build_model, plant_modes
from flexarm.params import ArmParameters
from flexarm.plant import ArmPlant
from flexarm.simulate import simulate_closed_loop
from flexarm.trajectory import load_trajectory
from flexarm_fmu import interface
from flexarm_fmu.runtime import read_build_config

from .closed_loop import fmu_loop, loop_trace
from .master import Component, model_description, simulate_system

STEP = 1e-3


def _baked_in(plant_fmu, controller_fmu):
    """The plant FMU's default arm and the stage-1 trajectory baked into the controller FMU."""
    with tempfile.TemporaryDirectory() as tmp:
        extract(plant_fmu, unzipdir=f"{tmp}/plant")
        extract(controller_fmu, unzipdir=f"{tmp}/controller")
        arm = ArmParameters.from_dict(read_build_config(f"{tmp}/plant/resources")["arm"])
        return arm, load_trajectory(str(Path(tmp) / "controller" / "resources" / "trajectory.npz"))


def _physics(model, q0, taus) -> float:
    plant = ArmPlant(model, q0)
    out = np.empty(4 * model.n_links + 2)
    wall = time.perf_counter()
    for tau in taus:
        plant.step(tau, STEP)
        plant.write_outputs(out)  # what the plant FMU serves after each step
    return time.perf_counter() - wall


def _control(controller, times, qs, qds) -> float:
    out = np.empty(2 * controller.model.n_links + 2)
    qs, qds = np.ascontiguousarray(qs, float), np.ascontiguousarray(qds, float)
    wall = time.perf_counter()
    for t, q, qd in zip(times.tolist(), qs, qds):
        controller.output_vector(t, q, qd, out)  # what the controller FMU computes into its output block
    return time.perf_counter() - wall


def loop_benchmark(plant_fmu: str, controller_fmu: str, repeats: int = 5, n_elements: int | None = None,
                   loop_fmu: str | None = None) -> dict:
    """Medians of ``repeats`` closed loops through the FMUs (the plant's mesh set to ``n_elements`` if given;
    through ``loop_fmu``, a FlexArmLoop.fmu of the same build, instead of the pair if given) against their
    physics, their control and the in-process loop on the plant FMU's model (``plant_modes``), interleaved.
    The physics and control split replays the pair's run (the loop FMU holds the same two FMUs)."""
    plant_params, trajectory = _baked_in(plant_fmu, controller_fmu)
    start = {}
    if n_elements is not None:
        plant_params = plant_params.replace(n_elements=n_elements)
        start["n_elements"] = n_elements
    modes = plant_modes(plant_params)
    plant = build_model(plant_params, modes=modes)  # the plant FMU's model
    settings = ControllerSettings()
    controller = ArmController(build_model(trajectory.arm), trajectory, settings, lead=settings.lead(STEP))
    samples = {"fmu": [], "physics": [], "control": [], "in_process": []}
    simulated = None
    for _ in range(repeats):
        run = fmu_loop(plant_fmu, controller_fmu, payload_kg=plant_params.payload_mass, step=STEP, plant_start=start)
        if not run.completed:
            raise RuntimeError(f"benchmark loop failed: {run.message}")
        trace = loop_trace(run)
        simulated = float(trace.times[-1] - trace.times[0])
        if loop_fmu is not None:
            run = _single_fmu_loop(loop_fmu)
        samples["fmu"].append(run.wall_s)
        samples["physics"].append(_physics(plant, trace.q_r[0], trace.tau[:-1]))
        samples["control"].append(_control(controller, trace.times, trace.q_r, trace.qd_r))
        samples["in_process"].append(simulate_closed_loop(plant_params, trajectory.arm, trajectory, settings,
                                                          step=STEP, plant_modes=modes).wall_s)
    median = {k: float(np.median(v)) for k, v in samples.items()}
    fmi = median["fmu"] - median["physics"] - median["control"]
    n_steps = int(round(simulated / STEP))
    return {
        "fmus": "FlexArmLoop.fmu" if loop_fmu else f"FMI {_fmi_version(plant_fmu)} pair",
        "n_elements": plant_params.n_elements, "geometry": plant_params.geometry, "plant_dof": plant.n_dof,
        "simulated_s": simulated, "steps": n_steps, "repeats": repeats, "median_wall_s": median,
        "samples_wall_s": samples,
        "rtf": {"fmu": simulated / median["fmu"], "in_process": simulated / median["in_process"]},
        "per_step_us": {"fmu": median["fmu"] / n_steps * 1e6, "physics": median["physics"] / n_steps * 1e6,
                        "control": median["control"] / n_steps * 1e6, "fmi_overhead": fmi / n_steps * 1e6,
                        "in_process": median["in_process"] / n_steps * 1e6},
        "fraction": {"physics": median["physics"] / median["fmu"], "control": median["control"] / median["fmu"],
                     "fmi_overhead": fmi / median["fmu"]},
        "fmu_over_in_process": median["fmu"] / median["in_process"],
        "fmu_minus_in_process_us": (median["fmu"] - median["in_process"]) / n_steps * 1e6,
    }


def _fmi_version(fmu) -> str:
    return model_description(str(fmu)).fmiVersion


def _single_fmu_loop(fmu: str):
    """FlexArmLoop.fmu over its DefaultExperiment with the project's master, every Real output recorded."""
    outputs = [v.name for v in model_description(fmu).modelVariables
               if v.causality == "output" and v.type in ("Real", "Float64")]
    run = simulate_system([Component("loop", fmu, {})], [], step=STEP, record={"loop": outputs})
    if not run.completed:
        raise RuntimeError(f"benchmark loop failed: {run.message}")
    return run


def fmu_benchmark_table(fmus_dir, repeats: int = 5) -> list[dict]:
    """``loop_benchmark`` of a ``flexarm build`` folder: the FMI 2.0 pair at its mesh and at n_e = 8, the FMI 3.0
    pair and FlexArmLoop.fmu."""
    d = Path(fmus_dir)
    pair = (str(d / "FlexArmPlant.fmu"), str(d / "RobustController.fmu"))
    fmi3 = (str(d / "fmi3" / "FlexArmPlant.fmu"), str(d / "fmi3" / "RobustController.fmu"))
    return [loop_benchmark(*pair, repeats=repeats), loop_benchmark(*pair, repeats=repeats, n_elements=8),
            loop_benchmark(*fmi3, repeats=repeats),
            loop_benchmark(*pair, repeats=repeats, loop_fmu=str(d / "FlexArmLoop.fmu"))]


def format_loop_benchmark(result: dict) -> str:
    s, f, rtf = result["per_step_us"], result["fraction"], result["rtf"]
    return (f"closed loop through the {result['fmus']}, plant n_e = {result['n_elements']} ({result['geometry']}, "
            f"{result['plant_dof']} coordinates), {result['simulated_s']:g} s at h = 1 ms (median of "
            f"{result['repeats']}): {result['median_wall_s']['fmu']:.2f} s wall, real-time factor {rtf['fmu']:.1f}\n"
            f"  per step {s['fmu']:.0f} us = physics {s['physics']:.0f} us ({100 * f['physics']:.0f} %) + control "
            f"{s['control']:.0f} us ({100 * f['control']:.0f} %) + FMI overhead {s['fmi_overhead']:.0f} us "
            f"({100 * f['fmi_overhead']:.0f} %)\n"
            f"  in-process loop (same plant model, no FMI): {s['in_process']:.0f} us per step, real-time factor "
            f"{rtf['in_process']:.1f}; FMU loop - in-process = {result['fmu_minus_in_process_us']:.0f} us, "
            f"FMU loop / in-process = {result['fmu_over_in_process']:.2f}")


def format_benchmark_table(results: list[dict]) -> str:
    """The table of ``fmu_benchmark_table`` (markdown)."""
    rows = [f"closed loop per step, paper scenario 13 s at h = 1 ms, Gauss-Seidel, median of {results[0]['repeats']}:",
            "| FMUs | n_e (coordinates) | FMU loop | physics | control | FMI overhead | in-process | FMU - in-process "
            "| FMU / in-process |",
            "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        s = r["per_step_us"]
        rows.append(f"| {r['fmus']} | {r['n_elements']} ({r['plant_dof']}) | {s['fmu']:.0f} us | {s['physics']:.0f} us | "
                    f"{s['control']:.0f} us | {s['fmi_overhead']:.0f} us | {s['in_process']:.0f} us | "
                    f"{r['fmu_minus_in_process_us']:.0f} us | {r['fmu_over_in_process']:.2f} |")
    return "\n".join(rows)


def _instantiated(fmu: str, directory: str, name: str):
    """An fmpy slave of the FMU extracted in ``directory``, instantiated, set up and initialised at its
    DefaultExperiment start."""
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave

    from .master import fmi_log

    md = read_model_description(directory)
    slave = FMU2Slave(guid=md.guid, unzipDirectory=directory, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=name)
    slave.instantiate(callbacks=fmi_log().callbacks)
    start = float(md.defaultExperiment.startTime)
    slave.setupExperiment(startTime=start)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    return slave, md, start


def portable_benchmark(fmus: dict[str, tuple[str, str]], repeats: int = 3, steps: int = 2000) -> dict:
    """Lean against portable FMUs (``fmus``: {"lean": (plant, controller), "portable": (...)}), in one process
    and interleaved ``repeats`` times: zip sizes; cold instantiation (a fresh extraction, instantiate to the
    end of initialisation, both FMUs); warm instantiation (a second instance of each in the same extraction);
    the Gauss-Seidel loop's wall time per step over ``steps`` steps (fmpy's FMI calls, as a master makes them).
    Medians over the repeats; ``ratio``: portable / lean of the medians."""
    roles = interface.ROLES
    samples = {kind: {"cold_s": [], "warm_s": [], "step_us": []} for kind in fmus}
    for _ in range(repeats):
        for kind, pair in fmus.items():
            with tempfile.TemporaryDirectory(prefix=f"flexarm_{kind}_") as tmp:
                dirs = [extract(fmu, unzipdir=f"{tmp}/{role}") for fmu, role in zip(pair, roles)]
                wall = time.perf_counter()
                slaves = [_instantiated(fmu, d, role) for fmu, d, role in zip(pair, dirs, roles)]
                samples[kind]["cold_s"].append(time.perf_counter() - wall)
                wall = time.perf_counter()
                again = [_instantiated(fmu, d, role + "2") for fmu, d, role in zip(pair, dirs, roles)]
                samples[kind]["warm_s"].append(time.perf_counter() - wall)
                for slave, _md, _t in again:
                    slave.terminate()
                    slave.freeInstance()
                samples[kind]["step_us"].append(_gauss_seidel_wall(slaves, steps) / steps * 1e6)
                for slave, _md, _t in slaves:
                    slave.terminate()
                    slave.freeInstance()
    median = {kind: {k: float(np.median(v)) for k, v in s.items()} for kind, s in samples.items()}
    sizes = {kind: {role: Path(fmu).stat().st_size for fmu, role in zip(pair, roles)} for kind, pair in fmus.items()}
    return {"repeats": repeats, "steps": steps, "size_bytes": sizes, "median": median, "samples": samples,
            "ratio": {k: median["portable"][k] / median["lean"][k] for k in median["lean"]}}


def _gauss_seidel_wall(slaves, steps: int) -> float:
    """Seconds of ``steps`` Gauss-Seidel steps of the initialised plant and controller slaves at STEP."""
    (plant, pmd, t0), (controller, cmd, _) = slaves
    pv = {v.name: v.valueReference for v in pmd.modelVariables}
    cv = {v.name: v.valueReference for v in cmd.modelVariables}
    state = [n for n in pv if n.startswith(("q[", "dq[")) and n in cv]
    torques = [n for n in cv if n.startswith("tau[") and n in pv]
    p_state, c_state = [pv[n] for n in state], [cv[n] for n in state]
    c_tau, p_tau = [cv[n] for n in torques], [pv[n] for n in torques]
    wall = time.perf_counter()
    for k in range(steps):
        controller.setReal(c_state, plant.getReal(p_state))
        plant.setReal(p_tau, controller.getReal(c_tau))
        plant.doStep(t0 + k * STEP, STEP)
        controller.doStep(t0 + k * STEP, STEP)
    return time.perf_counter() - wall


def format_portable_benchmark(result: dict) -> str:
    m, r, size = result["median"], result["ratio"], result["size_bytes"]
    rows = [f"lean vs portable FMUs (median of {result['repeats']}, {result['steps']} Gauss-Seidel steps at 1 ms):",
            "| | lean | portable | portable / lean |", "|---|---|---|---|"]
    for role in ("plant", "controller"):
        rows.append(f"| {role} zip | {size['lean'][role] / 1e6:.1f} MB | {size['portable'][role] / 1e6:.1f} MB | "
                    f"{size['portable'][role] / size['lean'][role]:.0f} |")
    rows.append(f"| cold instantiation, both | {m['lean']['cold_s']:.2f} s | {m['portable']['cold_s']:.2f} s | "
                f"{r['cold_s']:.2f} |")
    rows.append(f"| warm instantiation, both | {m['lean']['warm_s']:.2f} s | {m['portable']['warm_s']:.2f} s | "
                f"{r['warm_s']:.2f} |")
    rows.append(f"| closed loop per step | {m['lean']['step_us']:.0f} us | {m['portable']['step_us']:.0f} us | "
                f"{r['step_us']:.2f} |")
    return "\n".join(rows)
