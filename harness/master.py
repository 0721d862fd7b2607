"""fmpy co-simulation master: FMI 2.0 or FMI 3.0 co-simulation FMUs connected by variable name, fixed step.

Couplings at each communication point t_k (then every FMU steps from t_k to t_k + h):

* ``gauss-seidel`` — the components are visited in the given order and each one's outputs are passed to
  their targets before the next component is read, so a direct-feedthrough output (the controller's tau) is
  read after its own inputs were set: plant outputs -> controller inputs -> controller outputs -> plant
  inputs. No delay. List the components in feedthrough order (plant first).
* ``jacobi`` — every connected output is read before any input is set (what libcosim's fixed-step
  algorithm does), so a feedthrough path lags one communication step.

Before the first step both couplings propagate the initial outputs once in Gauss-Seidel order, in
initialization mode, so the first Jacobi step starts from consistent inputs rather than the FMUs' input
start values. ``flexarm.loop.step_closed_loop`` is the same exchange without FMI.

The steps run compiled (``harness.stepping``): the master lays each step's FMI calls out once, through the
function pointers fmpy loaded, and runs them in chunks of ``CHUNK_STEPS`` communication points, checking the
wall-clock limit and reporting progress between chunks.

Results follow fmpy's convention: a structured array with a ``time`` column and one column per recorded
variable named ``<component>.<variable>``, which ``fmpy.util.write_csv``/``read_csv``/``plot_result``
accept. A failing step (discard, error, fatal) ends the run; everything recorded before it is kept and the
result says where and why it stopped (fmpy itself returns a truncated result silently).
"""

from __future__ import annotations

import atexit
import ctypes
import math
import os
import shutil
import tempfile
import time as _time
from ctypes import byref
from dataclasses import dataclass, field

import numpy as np
from numpy.lib.recfunctions import unstructured_to_structured
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2ValueReference
from fmpy.fmi3 import FMU3Slave

from flexarm.loop import check_coupling

from . import stepping


class _Log:
    """One long-lived FMI callback structure shared by every instance of this process.

    fmpy keeps a single process-wide pointer to the last logger it was given; a logger that dies with its
    ``simulate_fmu`` call makes the next FMU message from any instance crash the process. This one lives as
    long as the module and keeps every message for the result."""

    def __init__(self):
        from fmpy.fmi2 import (calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, free)
        from fmpy.logging import addLoggerProxy

        self.messages: list[tuple[str, int, str, str]] = []  # (instance, status, category, message)
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(self.callbacks))

    def _log(self, env, instance, status, category, message):
        decode = lambda b: b.decode(errors="replace") if b else ""  # noqa: E731
        self.messages.append((decode(instance), int(status), decode(category), decode(message)))

    def fmi3_callback(self, instance: str):
        """An FMI 3.0 logMessage callback (no instance name in its arguments) recording into ``messages``."""
        return lambda env, status, category, message: self._log(env, instance.encode(), status, category, message)


_LOG = None


def fmi_log() -> _Log:
    """The process-wide FMI logger: pass ``fmi_log().callbacks`` to every ``FMU2Slave.instantiate``."""
    global _LOG
    if _LOG is None:
        _LOG = _Log()
    return _LOG


@dataclass
class Component:
    """One FMU of the system: a name to connect by, its file, and its start values (parameters, q0, ...)."""

    name: str
    path: str
    start_values: dict = field(default_factory=dict)


@dataclass
class LoopResult:
    result: np.ndarray  # fmpy-style structured array, rows at the communication points
    completed: bool
    stop_time: float
    message: str
    wall_s: float
    log: list

    @property
    def last_time(self) -> float:
        return float(self.result["time"][-1]) if self.result.size else math.nan


def _typed(value, kind: str):
    """A start value (a number, bool or the text of one, e.g. from the command line) as the FMI type, or
    None if it is not one."""
    if kind == "String":
        return str(value)
    if kind == "Boolean":
        if isinstance(value, str):
            return {"true": True, "1": True, "false": False, "0": False}.get(value.strip().lower())
        return bool(value) if isinstance(value, (bool, int)) else None
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    if kind == "Integer":
        return int(number) if number.is_integer() else None
    return number


_UNZIPPED: dict[tuple, str] = {}  # FMU file (path, size, mtime) -> its unzipped copy


def unzipped(path) -> str:
    """The FMU file unzipped once per process, removed when the process exits: a Python FMU's modules stay
    imported after its instance is freed, and are imported from there (a portable FMU unzips to ~300 MB, which
    an unzip per run left behind in the temporary directory)."""
    status = os.stat(path)
    key = (os.path.abspath(path), status.st_size, status.st_mtime_ns)
    if key not in _UNZIPPED:
        if not _UNZIPPED:
            atexit.register(lambda: [shutil.rmtree(d, ignore_errors=True) for d in _UNZIPPED.values()])
        _UNZIPPED[key] = extract(str(path), unzipdir=tempfile.mkdtemp(prefix="flexarm_fmu_"))
    return _UNZIPPED[key]


_DESCRIPTIONS: dict[tuple, object] = {}  # FMU file (path, size, mtime) -> its model description, parsed once


def model_description(path):
    """fmpy's ``read_model_description`` of an FMU file, parsed once per process and file version."""
    status = os.stat(path)
    key = (os.path.abspath(path), status.st_size, status.st_mtime_ns)
    if key not in _DESCRIPTIONS:
        _DESCRIPTIONS[key] = read_model_description(str(path))
    return _DESCRIPTIONS[key]


class _Instance:
    """An instantiated FMU in initialisation mode with its start values set (``start``): fresh, or, with
    ``pooled``, put back to the FMU state it had when it first entered initialisation (``InstancePool``)."""

    def __init__(self, component: Component, start_time: float, stop_time: float, pooled: bool = False):
        self.name = component.name
        self.path = component.path
        self.window = (start_time, stop_time)
        self.description = model_description(component.path)
        self.variables = {v.name: v for v in self.description.modelVariables}
        self.fmi3 = self.description.fmiVersion.startswith("3.")  # fmpy's FMU3Slave
        slave_class = FMU3Slave if self.fmi3 else FMU2Slave
        self.slave = slave_class(guid=self.description.guid, unzipDirectory=unzipped(component.path),
                                 modelIdentifier=self.description.coSimulation.modelIdentifier,
                                 instanceName=component.name)
        if self.fmi3:  # fmpy keeps this callback with the slave; messages join the FMI 2.0 ones
            self.slave.instantiate(loggingOn=True, logMessage=fmi_log().fmi3_callback(component.name))
        else:
            self.slave.instantiate(loggingOn=True, callbacks=fmi_log().callbacks)
        self.initial_state = None
        seen = len(fmi_log().messages)
        try:
            if not self.fmi3:
                self.slave.setupExperiment(startTime=start_time, stopTime=stop_time)
            if not pooled:  # a pooled instance gets them after each restore (start)
                self._apply_start_values(component.start_values)
            if self.fmi3:
                self.slave.enterInitializationMode(startTime=start_time, stopTime=stop_time)
            else:
                self.slave.enterInitializationMode()
            if pooled:
                self.initial_state = self.slave.getFMUState() if self.fmi3 else self.slave.getFMUstate()
        except ValueError:
            self.slave.freeInstance()
            raise
        except FMICallException as exc:
            self.slave.freeInstance()  # not fatal: the instance is still valid and must not leak
            raise self._refusal(exc, seen) from exc

    def start(self, start_values: dict):
        """A pooled instance back to the state saved at its first initialisation, with ``start_values`` set
        (a fresh one has them already)."""
        if self.initial_state is None:
            return
        seen = len(fmi_log().messages)
        try:
            (self.slave.setFMUState if self.fmi3 else self.slave.setFMUstate)(self.initial_state)
            self._apply_start_values(start_values)
        except FMICallException as exc:
            raise self._refusal(exc, seen) from exc

    def _refusal(self, exc, seen: int) -> ValueError:
        """The failed call ``exc``, with what the FMU logged as discard or worse since message ``seen``."""
        said = "; ".join(m for _, status, _, m in fmi_log().messages[seen:] if status >= 2)
        return ValueError(f"{self.name} refused its start values: {exc}" + (f" ({said})" if said else ""))

    def vr(self, name: str) -> int:
        if name not in self.variables:
            raise ValueError(f"{self.name} has no variable {name!r}")
        return self.variables[name].valueReference

    def _apply_start_values(self, values: dict):
        for name, value in values.items():
            variable = self.variables.get(name)
            if variable is None:
                raise ValueError(f"{self.name} has no variable {name!r}")
            kind, vr = _FMI2_TYPES.get(variable.type, variable.type), [variable.valueReference]
            typed = _typed(value, kind)
            if typed is None:
                raise ValueError(f"{self.name}.{name} = {value!r} is not a valid {kind} value")
            if self.fmi3:
                setters = {"Real": self.slave.setFloat64, "Integer": self.slave.setInt32,
                           "Boolean": self.slave.setBoolean, "String": self.slave.setString}
            else:
                setters = {"Real": self.slave.setReal, "Integer": self.slave.setInteger,
                           "Boolean": self.slave.setBoolean, "String": self.slave.setString}
            setters[kind](vr, [typed])

    def free(self):
        try:
            if self.initial_state is not None:
                (self.slave.freeFMUState if self.fmi3 else self.slave.freeFMUstate)(self.initial_state)
            self.slave.terminate()
        finally:
            self.slave.freeInstance()


class InstancePool:
    """FMU instances kept loaded between co-simulations of one process (``simulate_system(..., pool=)``): each
    component is instantiated once, initialised once and its FMU state saved there; a later run with the same
    FMU file, name and window restores that state and sets its start values, instead of loading and
    initialising the FMU again. A run that fails drops its instances (freed); ``close`` frees the rest."""

    def __init__(self):
        self._idle: dict[tuple, _Instance] = {}

    def acquire(self, component: Component, start_time: float, stop_time: float) -> _Instance:
        instance = self._idle.pop(_pool_key(component.name, component.path, start_time, stop_time), None)
        if instance is None:
            instance = _Instance(component, start_time, stop_time, pooled=True)
        try:
            instance.start(component.start_values)
        except Exception:
            _free_quietly(instance)
            raise
        return instance

    def release(self, instance: _Instance, healthy: bool) -> None:
        key = _pool_key(instance.name, instance.path, *instance.window)
        if healthy and key not in self._idle:
            self._idle[key] = instance
        else:
            _free_quietly(instance)

    def close(self) -> None:
        for instance in self._idle.values():
            _free_quietly(instance)
        self._idle.clear()


def _pool_key(name: str, path, start_time: float, stop_time: float) -> tuple:
    """What a pooled instance serves: the component's name, its FMU file and the experiment window."""
    return name, os.path.abspath(path), start_time, stop_time


def _free_quietly(instance: _Instance) -> None:
    try:
        instance.free()
    except Exception:  # an instance that failed fatally may refuse terminate/free
        pass


_FMI2_TYPES = {"Float64": "Real", "Int32": "Integer"}  # the FMI 3.0 types these FMUs use, by FMI 2.0 name


class _FmiCallFailed(Exception):
    def __init__(self, instance: str, function: str, status: int):
        label = {2: "discard", 3: "error", 4: "fatal"}.get(status, "illegal return code")
        super().__init__(f"{instance}.{function} returned status {status} ({label})")
        self.function = function


def _address(function) -> int:
    return ctypes.cast(function, ctypes.c_void_p).value


# Wall-clock limit of a co-simulation, so that an FMU whose physics crawls ends the run instead of hanging it:
# WALL_LIMIT_S plus, per communication step, the larger of WALL_LIMIT_PER_STEP_S (50x the ~0.2 ms a step of the
# paper FMUs takes) and STEP_COST_FACTOR times the step cost measured on this machine now, over steps
# 100-300 (after the first steps' compilation and caching): a loaded machine gets a proportionally longer limit.
WALL_LIMIT_S = 30.0
WALL_LIMIT_PER_STEP_S = 10e-3
STEP_COST_FACTOR = 50.0
_MEASURED_STEPS = (100, 300)
CHUNK_STEPS = 100  # communication points per compiled run between the wall-clock and progress checks


def simulate_system(components: list[Component], connections, step: float = 1e-3, start_time=None,
                    stop_time=None, coupling: str = "gauss-seidel", record=None, progress=None,
                    max_wall_s: float | None = None, pool: InstancePool | None = None) -> LoopResult:
    """Co-simulate ``components`` (visited in this order) coupled by ``connections`` =
    [(source component, output, target component, input), ...] with a fixed communication ``step``.

    start/stop time default to the first component's DefaultExperiment. ``record`` = {component: [names]}
    (default: every connected variable); each row holds the outputs as they were read for that
    communication point's exchange, i.e. the values passed on. ``progress`` is an optional callable(t)
    called every 1000 steps. A failing call (status discard, error or fatal) ends the run with
    ``completed`` False, the rows before it kept and ``message`` naming the component, function and time;
    so does running longer than ``max_wall_s`` (default: from WALL_LIMIT_S and the measured step cost, see
    WALL_LIMIT_S). ``pool``: take the instances from it and give them back (``InstancePool``) instead of
    loading and freeing them.
    """
    check_coupling(coupling)
    if not (isinstance(step, (int, float)) and math.isfinite(step) and step > 0):
        raise ValueError(f"communication step = {step!r} s must be a positive number")
    experiment = model_description(components[0].path).defaultExperiment
    start_time = float(experiment.startTime if start_time is None else start_time)
    stop_time = float(experiment.stopTime if stop_time is None else stop_time)
    n_steps = int(round((stop_time - start_time) / step))
    if n_steps < 1:
        raise ValueError(f"[{start_time}, {stop_time}] s is shorter than one step of {step} s")
    if record is None:
        record = {}
        for source, output, target, input_ in connections:
            record.setdefault(source, []).append(output)
    instances = {}
    healthy = False
    try:
        for component in components:
            instances[component.name] = (_Instance(component, start_time, stop_time) if pool is None
                                         else pool.acquire(component, start_time, stop_time))
        order = [instances[c.name] for c in components]
        for name in list(record) + [c[0] for c in connections] + [c[2] for c in connections]:
            if name not in instances:
                raise ValueError(f"no component named {name!r}")
        # per component: the outputs it reads each step (connected first, then recorded), into its stretch of
        # the loop's value array; then one set per (source, target) pair, gathering its values from there
        reads = {inst.name: [] for inst in order}
        for source, output, _, _ in connections:
            if output not in reads[source]:
                reads[source].append(output)
        for source, names in record.items():
            reads[source] += [v for v in names if v not in reads[source]]
        offsets, n_values = {}, 0
        for inst in order:
            offsets[inst.name], n_values = n_values, n_values + len(reads[inst.name])
        pairs = {}
        for source, output, target, input_ in connections:
            picks, vrs = pairs.setdefault((source, target), ([], []))
            picks.append(offsets[source] + reads[source].index(output))
            vrs.append(instances[target].vr(input_))
        keep = []  # the ctypes arrays the plan points into
        gets, sets = {}, {inst.name: [] for inst in order}

        def vr_array(vrs):
            keep.append((fmi2ValueReference * len(vrs))(*vrs))
            return ctypes.addressof(keep[-1])

        for inst in order:  # (call, component, FMI function) of the plan
            if reads[inst.name]:
                function = inst.slave.dll.fmi3GetFloat64 if inst.fmi3 else inst.slave.dll.fmi2GetReal
                gets[inst.name] = (stepping.Call(stepping.GET_FLOAT64 if inst.fmi3 else stepping.GET_REAL,
                                                 _address(function), inst.slave.component,
                                                 vr_array([inst.vr(v) for v in reads[inst.name]]),
                                                 len(reads[inst.name]), offsets[inst.name]),
                                   inst.name, "fmi3GetFloat64" if inst.fmi3 else "fmi2GetReal")
        for (source, target), (picks, vrs) in pairs.items():
            inst = instances[target]
            function = inst.slave.dll.fmi3SetFloat64 if inst.fmi3 else inst.slave.dll.fmi2SetReal
            consecutive = picks == list(range(picks[0], picks[0] + len(picks)))
            offset = picks[0] if consecutive else n_values  # a gathering set has values of its own
            n_values += 0 if consecutive else len(picks)
            sets[source].append((stepping.Call(stepping.SET_FLOAT64 if inst.fmi3 else stepping.SET_REAL,
                                               _address(function), inst.slave.component, vr_array(vrs), len(vrs),
                                               offset, None if consecutive else np.array(picks)),
                                 target, "fmi3SetFloat64" if inst.fmi3 else "fmi2SetReal"))
        seidel = []  # each component's outputs reach their targets before the next one is read
        for inst in order:
            if inst.name in gets:
                seidel += [gets[inst.name]] + sets[inst.name]
        jacobi = list(gets.values()) + [entry for inst in order for entry in sets[inst.name]]  # every output read first
        steps = [(stepping.Call(stepping.DO_STEP_FMI3 if inst.fmi3 else stepping.DO_STEP,
                                _address(inst.slave.dll.fmi3DoStep if inst.fmi3 else inst.slave.dll.fmi2DoStep),
                                inst.slave.component), inst.name, "fmi3DoStep" if inst.fmi3 else "fmi2DoStep")
                 for inst in order]
        plan = (jacobi if coupling == "jacobi" else seidel) + steps
        position = {id(entry): i for i, entry in enumerate(plan)}
        columns = [(c, offsets[c] + reads[c].index(v), f"{c}.{v}") for c, names in record.items() for v in names]
        loop = stepping.StepLoop([call for call, _, _ in plan], n_values, [j for _, j, _ in columns], n_steps,
                                 start_time, step)
        message, completed, kept = "completed", True, n_steps + 1
        # consistent initial inputs (initialization mode), whatever the coupling
        failed, status = loop.exchange([position[id(entry)] for entry in seidel])
        try:
            if failed >= 0:
                raise _FmiCallFailed(plan[failed][1], plan[failed][2], status)
            for instance in order:
                instance.slave.exitInitializationMode()
        except (_FmiCallFailed, FMICallException) as exc:
            raise ValueError(f"initialisation failed: {exc}") from exc
        loop.compile()
        wall = _time.perf_counter()
        deadline = wall + (WALL_LIMIT_S + WALL_LIMIT_PER_STEP_S * n_steps if max_wall_s is None else max_wall_s)
        k = 0
        if progress is not None:
            progress(start_time)
        while True:  # chunks of CHUNK_STEPS communication points, the checks between them
            k_last = min(k + CHUNK_STEPS - 1, n_steps)
            k, failed, status = loop.run(k, k_last)
            if failed >= 0:
                call, name, function = plan[failed]
                completed = False
                message = f"{_FmiCallFailed(name, function, status)} at t = {start_time + k * step:.6g} s"
                # a failed step leaves row k recorded, a failed exchange leaves it incomplete
                kept = k + 1 if call.kind in (stepping.DO_STEP, stepping.DO_STEP_FMI3) else k
                break
            if k == n_steps:
                break
            k += 1
            if progress is not None and k % 1000 == 0:
                progress(start_time + k * step)
            now = _time.perf_counter()
            if max_wall_s is None and k == _MEASURED_STEPS[0]:
                measured_from = now
            elif max_wall_s is None and k == _MEASURED_STEPS[1]:
                per_step = max(WALL_LIMIT_PER_STEP_S, STEP_COST_FACTOR * (now - measured_from) /
                               (_MEASURED_STEPS[1] - _MEASURED_STEPS[0]))
                deadline = max(deadline, now + WALL_LIMIT_S + per_step * (n_steps - k))
            if now > deadline:
                completed, message, kept = False, (f"wall-clock limit of {deadline - wall:.3g} s exceeded at "
                                                   f"t = {start_time + k * step:.6g} s (step {k} of {n_steps})"), k
                break
        rows = loop.rows
        wall = _time.perf_counter() - wall
        healthy = completed
    finally:
        for instance in instances.values():
            if pool is None:
                _free_quietly(instance)
            else:
                pool.release(instance, healthy)
    dtype = [("time", float)] + [(name, float) for _, _, name in columns]
    result = unstructured_to_structured(rows[:kept], dtype=np.dtype(dtype))
    return LoopResult(result, completed, stop_time, message, wall, list(fmi_log().messages))
