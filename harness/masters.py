"""The closed loop under third-party FMI masters at their default settings: Ecos (the two FMUs, the .ssp, the
loop FMU), an fmu-manipulation-toolbox container run in fmpy, and libcosim (the two FMUs, the .ssp).

Nothing is set but the plant's ``payload_mass``, each time through the master's own mechanism: an Ecos
named parameter set, a container INPUT set as a start value in fmpy, a libcosim initial value; an .ssp
carries its own (``harness.ssp.write_ssp``'s parameter set ``harness.ssp.PARAMETER_SET``, which Ecos is told
to apply and libcosim applies by itself). The loop is connected by name
(``flexarm_fmu.interface.connections``).

Each run is a child process (``sys.executable -c``; these C++ masters may take the process down) working in
a temporary directory that is also its ``TMPDIR`` (Ecos leaves an ``ecos_ssp_*`` folder per .ssp run there).
Every runner returns {"ok", "t", "tip_x", "tip_y", "log"}: the sample times as the master reports them, the
plant's ``tip_x``, ``tip_y`` at those times, and the last lines of the child's output. "ok" is False when
the child failed or the master did not reach the stop time; for Ecos, which ignores the FMUs' statuses and
shows their log only at log level ``debug`` (set here), also when an FMU logged an error or a fatal error.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from fmpy import read_model_description

from flexarm_fmu import interface

from .closed_loop import fmu_links
from .ssp import PARAMETER_SET, read_experiment

TIMEOUT = 3600.0  # s, per run
LOG_LINES = 40  # lines of the child's output kept in "log"
ECOS_INIT = "[ecos] [debug] Initializing simulation"
ECOS_FMU_ERROR = re.compile(r"\[ecos\] \[debug\] \[[^\]]+\] (?:fmi[23])?(?:Error|Fatal)\b")
TIP = ("tip_x", "tip_y")  # the plant outputs recorded


def run_ecos_pair(plant_fmu, controller_fmu, payload, start=0.0, stop=None, step=1e-3, unconnected=(),
                  timeout=TIMEOUT) -> dict:
    """Ecos on the two FMUs (FMI 2.0 or 3.0), its default algorithm, for ``stop - start`` (default the
    plant's DefaultExperiment duration). ``start`` goes to the FMUs' initialisation only: Ecos' clock starts
    at 0 whatever it is. ``unconnected``: signals left out of the connections (e.g. ``("measurement_time",)``)."""
    return _run({"master": "ecos", "plant": str(plant_fmu), "controller": str(controller_fmu),
                 "payload": float(payload), "start": float(start), "stop": stop, "step": float(step),
                 "unconnected": list(unconnected)}, timeout)


def run_ecos_ssp(ssp_path, start=0.0, stop=None, step=1e-3, timeout=TIMEOUT) -> dict:
    """Ecos on an .ssp of the loop (components ``plant`` and ``controller``), its parameter set
    ``PARAMETER_SET`` applied (checked: the plant's ``payload_mass`` reads back as bound); ``stop`` defaults to
    ``start`` plus the SSD's DefaultExperiment duration (Ecos itself ignores the DefaultExperiment)."""
    payload = read_experiment(ssp_path)["parameters"]["plant"]["payload_mass"]
    return _run({"master": "ecos", "ssp": str(ssp_path), "payload": float(payload), "start": float(start),
                 "stop": stop, "step": float(step)}, timeout)


def run_ecos_loop(loop_fmu, payload, start=0.0, stop=None, step=1e-3, timeout=TIMEOUT) -> dict:
    """Ecos on ``FlexArmLoop.fmu`` alone (its parameter ``payload_mass``, its outputs ``tip_x``, ``tip_y``);
    ``stop`` defaults to ``start`` plus its DefaultExperiment duration."""
    return _run({"master": "ecos", "loop": str(loop_fmu), "payload": float(payload), "start": float(start),
                 "stop": stop, "step": float(step)}, timeout)


def run_container(plant_fmu, controller_fmu, payload, sequential: bool, fmi=2, step=1e-3, unconnected=(),
                  timeout=TIMEOUT) -> dict:
    """An fmu-manipulation-toolbox container of the two FMUs (FMI ``fmi`` interface, the toolbox's defaults
    but ``sequential``), run by ``fmpy.simulate_fmu`` over its own DefaultExperiment, sampled every ``step``;
    ``unconnected`` as for ``run_ecos_pair``."""
    return _run({"master": "container", "plant": str(plant_fmu), "controller": str(controller_fmu),
                 "payload": float(payload), "sequential": bool(sequential), "fmi": int(fmi),
                 "step": float(step), "unconnected": list(unconnected)}, timeout)


def run_libcosim_pair(plant_fmu, controller_fmu, payload, stop=None, step=1e-3, unconnected=(),
                      timeout=TIMEOUT) -> dict:
    """libcosim on the two FMUs, its clock from 0 to ``stop`` (default the plant's DefaultExperiment
    duration); ``unconnected`` as for ``run_ecos_pair``."""
    return _run({"master": "libcosim", "plant": str(plant_fmu), "controller": str(controller_fmu),
                 "payload": float(payload), "stop": stop, "step": float(step), "unconnected": list(unconnected)},
                timeout)


def run_libcosim_ssp(ssp_path, stop=None, step=None, timeout=TIMEOUT) -> dict:
    """libcosim on an .ssp of the loop, its bindings applied: from the SSD's DefaultExperiment start
    (libcosim's default) to ``stop`` (default its stop time); ``step`` defaults to the SSD's OSP
    FixedStepAlgorithm annotation."""
    return _run({"master": "libcosim", "ssp": str(ssp_path), "stop": stop, "step": step}, timeout)


def _run(spec: dict, timeout: float) -> dict:
    """Run ``spec`` in a child process (``_child``) and read back what it wrote."""
    with tempfile.TemporaryDirectory(prefix="flexarm_masters_") as tmp:
        work = Path(tmp)
        (work / "spec.json").write_text(json.dumps({**spec, "work": str(work)}))
        command = [sys.executable, "-c", "import sys; from harness.masters import _child; _child(sys.argv[1])",
                   str(work / "spec.json")]
        env = {**os.environ, "TMPDIR": str(work)}
        try:
            run = subprocess.run(command, cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                 timeout=timeout)
            output, returncode = run.stdout.decode(errors="replace"), run.returncode
        except subprocess.TimeoutExpired as exc:
            output, returncode = (exc.stdout or b"").decode(errors="replace") + f"\ntimed out after {timeout} s", None
        lines = [line for line in output.splitlines() if line.strip()]
        log = "\n".join(lines[-LOG_LINES:])
        result = work / "result.npz"
        if returncode != 0 or not result.exists():
            return _failed(f"{spec['master']} child exited with {returncode}:\n{log}")
        with np.load(result) as data:
            out = {name: data[name].copy() for name in ("t", "tip_x", "tip_y")}
            reached = bool(data["reached"])
    errors = [line for line in lines[_ecos_init_line(lines):] if ECOS_FMU_ERROR.search(line)]
    if errors:
        return {**out, "ok": False, "log": f"{len(errors)} FMU error messages, the first: {errors[0]}\n{log}"}
    if not reached:
        return {**out, "ok": False, "log": f"{spec['master']} stopped at t = {out['t'][-1]!r} s\n{log}"}
    return {**out, "ok": True, "log": log}


def _ecos_init_line(lines: list[str]) -> int:
    """The index of the line where Ecos starts initialising (len(lines) if none): FMU errors logged before, at
    instantiation, did not stop the run (the fmu-manipulation-toolbox container logs its set-up as errors)."""
    return next((i for i, line in enumerate(lines) if ECOS_INIT in line), len(lines))


def _failed(log: str) -> dict:
    return {"ok": False, "t": np.empty(0), "tip_x": np.empty(0), "tip_y": np.empty(0), "log": log}


def _child(spec_path) -> None:
    """The child process: run the spec's master, write t, tip_x, tip_y and whether it reached the stop time."""
    spec = json.loads(Path(spec_path).read_text())
    run = {"ecos": _ecos, "container": _container, "libcosim": _libcosim}[spec["master"]]
    t, tip_x, tip_y, reached = run(spec)
    np.savez(Path(spec["work"]) / "result.npz", t=np.asarray(t, dtype=float), tip_x=np.asarray(tip_x, dtype=float),
             tip_y=np.asarray(tip_y, dtype=float), reached=reached)


def _duration(fmu) -> float:
    experiment = read_model_description(str(fmu)).defaultExperiment
    return float(experiment.stopTime) - float(experiment.startTime or 0.0)


def _pair_connections(spec) -> list[tuple[str, str, str, str]]:
    """The loop's connections by name, without those of the signals ``spec["unconnected"]``."""
    left_out = set(spec.get("unconnected", ()))
    return [c for c in interface.connections(fmu_links(spec["plant"])) if c[1].split("[")[0] not in left_out]


def _ecos(spec):
    from ecospy import EcosLib, EcosSimulation, EcosSimulationStructure

    EcosLib.set_log_level("debug")  # the FMUs' log messages (their errors) reach Ecos' log only at this level
    step, start = spec["step"], spec["start"]
    if "ssp" in spec:
        info = read_experiment(spec["ssp"])
        duration = info["stop_time"] - info["start_time"]
        simulation = EcosSimulation(step_size=step, ssp_path=spec["ssp"])
        tip, payload = ["plant::tip_x", "plant::tip_y"], "plant::payload_mass"
    else:
        structure = EcosSimulationStructure()
        if "loop" in spec:
            structure.add_model("loop", spec["loop"])
            duration = _duration(spec["loop"])
            tip, payload = ["loop::tip_x", "loop::tip_y"], "loop::payload_mass"
        else:
            for role in interface.ROLES:
                structure.add_model(role, spec[role])
            for source, output, target, input_ in _pair_connections(spec):
                structure.make_real_connection(f"{source}::{output}", f"{target}::{input_}")
            duration = _duration(spec["plant"])
            tip, payload = ["plant::tip_x", "plant::tip_y"], "plant::payload_mass"
        structure.add_parameter_set(PARAMETER_SET, {payload: spec["payload"]})
        simulation = EcosSimulation(step_size=step, structure=structure)
    stop = start + duration if spec["stop"] is None else spec["stop"]
    with simulation as sim:
        if not sim.init(start, PARAMETER_SET):
            raise RuntimeError(f"Ecos init failed: {EcosLib.get_last_error()}")
        if sim.get_real(payload) != spec["payload"]:
            raise RuntimeError(f"Ecos did not apply {payload} = {spec['payload']} (reads {sim.get_real(payload)})")
        t, x, y = [sim.get_time()], [sim.get_real(tip[0])], [sim.get_real(tip[1])]
        for _ in range(round((stop - start) / step)):
            t.append(sim.step())
            x.append(sim.get_real(tip[0]))
            y.append(sim.get_real(tip[1]))
        sim.terminate()
    return t, x, y, True


def _container_description(plant_name: str, controller_name: str, connections) -> str:
    """The toolbox CSV of the loop: both FMUs, the ``connections`` linked, the plant's tip as OUTPUTs and
    its ``payload_mass`` as an INPUT (a parameter of the container)."""
    files = {"plant": plant_name, "controller": controller_name}
    rows = ["rule;from_fmu;from_port;to_fmu;to_port"] + [f"FMU;{files[role]};;;" for role in interface.ROLES]
    rows += [f"LINK;{files[source]};{output};{files[target]};{input_}"
             for source, output, target, input_ in connections]
    rows += [f"OUTPUT;{files['plant']};{name};;{name}" for name in TIP]
    rows += [f"INPUT;;payload_mass;{files['plant']};payload_mass"]
    return "\n".join(rows) + "\n"


def _container(spec):
    from fmpy import simulate_fmu
    from fmu_manipulation_toolbox.assembly import Assembly

    work = Path(spec["work"])
    names = {role: Path(spec[role]).name for role in interface.ROLES}
    if names["plant"] == names["controller"]:
        raise ValueError("the plant and controller FMUs need different file names in a container")
    for role in interface.ROLES:
        shutil.copyfile(spec[role], work / names[role])
    description = work / "FlexArmContainer.csv"
    description.write_text(_container_description(names["plant"], names["controller"], _pair_connections(spec)))
    Assembly(description.name, default_sequential=spec["sequential"], fmu_directory=work).make_fmu(
        fmi_version=spec["fmi"])
    container = work / "FlexArmContainer.fmu"
    experiment = read_model_description(str(container)).defaultExperiment
    result = simulate_fmu(str(container), start_values={"payload_mass": spec["payload"]}, output=list(TIP),
                          output_interval=spec["step"], debug_logging=True)  # the embedded FMUs' messages
    reached = abs(result["time"][-1] - float(experiment.stopTime)) <= 0.5 * spec["step"]
    return result["time"], result["tip_x"], result["tip_y"], reached


def _libcosim(spec):
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.WARNING)  # its default, debug, fills the log with the FMI Library's chatter
    step = spec["step"]
    if "ssp" in spec:
        info = read_experiment(spec["ssp"])
        step_ns = None if step is None else round(step * 1e9)
        execution = CosimExecution.from_ssp_file(spec["ssp"], step_size=step_ns)
        plant = execution.slave_index_from_instance_name("plant")
        stop = info["stop_time"] if spec["stop"] is None else spec["stop"]
        step = step or info["step"]
    else:
        execution = CosimExecution.from_step_size(step_size=round(step * 1e9))
        slaves = {role: execution.add_local_slave(CosimLocalSlave(fmu_path=spec[role], instance_name=role))
                  for role in interface.ROLES}
        references = {role: {v.name.decode(): v.reference for v in execution.slave_variables(index)}
                      for role, index in slaves.items()}
        for source, output, target, input_ in _pair_connections(spec):
            execution.connect_real_variables(slaves[source], references[source][output], slaves[target],
                                             references[target][input_])
        plant = slaves["plant"]
        execution.real_initial_value(plant, references["plant"]["payload_mass"], spec["payload"])
        stop = _duration(spec["plant"]) if spec["stop"] is None else spec["stop"]
    reference = {v.name.decode(): v.reference for v in execution.slave_variables(plant)}
    tip = [reference[name] for name in TIP]
    start_ns, stop_ns = execution.status().current_time, round(stop * 1e9)
    n = round((stop_ns - start_ns) / (step * 1e9))
    series, last = CosimObserver.create_time_series(buffer_size=n + 10), CosimObserver.create_last_value()
    execution.add_observer(series)
    execution.add_observer(last)
    for vr in tip:
        series.start_time_series(plant, vr, CosimVariableType.REAL)
    finished = execution.simulate_until(target_time=stop_ns)
    now = execution.status().current_time
    samples = [series.time_series_real_samples(plant, vr, 0, n + 10) for vr in tip]
    t = [time_ns / 1e9 for time_ns in samples[0][0]]
    values = [list(values) for _, _, values in samples]
    if not t or round(t[-1] * 1e9) != now:  # the series drops the last sample: the last-value observer has it
        t.append(now / 1e9)
        for column, value in zip(values, last.last_real_values(plant, tip)):
            column.append(value)
    return t, values[0], values[1], bool(finished) and abs(now - stop_ns) <= 0.5 * step * 1e9
