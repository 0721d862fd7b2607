"""FMI glue shared by the two slaves: the interface table registered with pythonfmu and reached through it only,
every FMI call checked against the FMI 2.0 co-simulation state machine, and no Python exception let out.

:class:`FlexarmSlave` (a pythonfmu ``Fmi2Slave``) registers the variables of ``interface.variables(ROLE, n)``
(n from the arm in the FMU's ``build.json``) and serves every get and set from them:

* Real inputs and outputs are slots of two arrays (the slave's ``_inputs`` and its ``_output_array()``),
  parameters' values in ``parameters`` by signal name (a list for per-joint signals), String outputs in
  ``_strings`` by name. A request for Real outputs or inputs only is served in bulk (one ``tolist``), the way a
  co-simulation master asks every step;
* a parameter is checked against its rule in the table when it is set; a refused value keeps the old one,
  logs fmi2Error naming the variable and the value, and is remembered in ``_rejected`` until a valid value
  is set, so later calls fail with the reason.

Errors. pythonfmu 0.7.0 turns any exception that leaves a slave method into fmi2Fatal and frees the Python
object (the instance is dead). So every method pythonfmu calls is an :func:`fmi_call`: it checks that the call
is allowed in the current mode (:data:`ALLOWED`), runs the slave's hook, and turns any exception into an
fmi2Error log line naming the FMI function. The libpython shim (``shim/fmu_shim.c``) makes the call return the
worst status logged during it. A refused call changes nothing: the instance stays usable.

Fast exchange. The libpython shims serve fmi2GetReal of current outputs and fmi2SetReal of inputs from the
slave's own arrays without entering Python (:class:`FastExchange`, ``shim/fast_exchange.h``): after every call
the slave handles, :func:`fmi_call` publishes which of them the shim may serve until the next one (the
slave's ``_published_outputs`` hook and its mode), so the state machine and every refusal stay the slave's.
The shims also accept a doStep that would only advance the slave's clock (``_step_servable``: the
controller once the step's torque was read); the slave completes it first thing in its next call.

Modes (FMI 2.0 section 4.2.4, co-simulation): ``instantiated`` -> (fmi2EnterInitializationMode)
``initialisation`` -> (fmi2ExitInitializationMode) ``step`` -> (fmi2Terminate) ``terminated``; a failed
initialisation leaves the instance in ``error`` (fmi2Reset, fmi2SetFMUstate or fmi2FreeInstance get it out).
Fixed parameters can be set before fmi2ExitInitializationMode only, tunable ones also in step mode (they
take effect from the next output read or step).

What a concrete slave provides is declared on :class:`FlexarmSlave`: the class attributes ``ROLE``,
``OUTPUTS`` and ``REJECTED_CONSEQUENCE`` (checked when the subclass is defined) and the abstract hook methods
(a slave missing one cannot be instantiated). The FMI 3.0 adapter (``fmi3_slave``) reaches the slave through
its public methods only: the FMI calls, ``interface_variables``, ``start_value`` and the FMU state functions.
"""

from __future__ import annotations

import abc
import functools
import math
import os
import re
import types
import weakref
from collections.abc import Mapping

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability
from pythonfmu import variables as fmi_variables
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

import flexarm

from . import interface, state_format
from .runtime import read_build_config

_TYPES = {"Real": fmi_variables.Real, "Integer": fmi_variables.Integer, "Boolean": fmi_variables.Boolean,
          "String": fmi_variables.String}
_FALLBACK = {"Real": math.nan, "Integer": 0, "Boolean": False, "String": ""}  # what a refused get returns

INSTANTIATED, INITIALISATION, STEP, TERMINATED, ERROR = "instantiated", "initialisation", "step", "terminated", "error"
MODES = (INSTANTIATED, INITIALISATION, STEP, TERMINATED, ERROR)
_GET = {INITIALISATION, STEP, TERMINATED, ERROR}
_SET = {INSTANTIATED, INITIALISATION, STEP}  # which variables: _settable
# FMI function -> the modes it is allowed in (FMI 2.0, table of section 4.2.4). The FMU state functions are
# allowed in every mode; fmi2Reset and fmi2FreeInstance are pythonfmu's (they do not reach the slave).
ALLOWED = {"fmi2SetupExperiment": {INSTANTIATED}, "fmi2EnterInitializationMode": {INSTANTIATED},
           "fmi2ExitInitializationMode": {INITIALISATION}, "fmi2DoStep": {STEP}, "fmi2Terminate": {STEP},
           **{f"fmi2Get{t}": _GET for t in _TYPES}, **{f"fmi2Set{t}": _SET for t in _TYPES},
           "fmi2GetFMUstate": set(MODES), "fmi2SetFMUstate": set(MODES)}
# doStep accepts a currentCommunicationPoint this close to the FMU's own time (s, relative to max(1, |t|)):
# a host's t0 + k h and the FMU's t0 + h + ... + h differ by rounding, ~k ulp (1e-12 s after 10^4 steps at 10 s).
TIME_TOLERANCE = 1e-9
# Largest communication step (s): the plant integrates it in 1 ms sub-steps, so this bounds one doStep's work
# (10^4 sub-steps, ~0.3 s at the default mesh); the loop is designed for 1 ms.
MAX_COMMUNICATION_STEP = 10.0


# pythonfmu 0.7.0 keeps a reference to the text and the category of every message it passes on (its
# clearLogBuffer never releases the PyObject_GetAttr results): each new string object logged stays allocated
# for the life of the process. Repeated messages (an instance's start-up lines, the same refusal) are
# therefore logged as one shared string object each, which costs a reference count instead of memory; the
# table is bounded so that varying texts cannot grow it without limit (beyond it they leak).
_MESSAGES: dict[str, str] = {}
_MAX_MESSAGES = 4096
_CATEGORIES = {status: (f"logStatus{status.name.capitalize()}" if f"logStatus{status.name.capitalize()}" in
                         Fmi2Slave.log_categories else "logAll") for status in Fmi2Status}  # as Fmi2Slave.log


def _shared(text: str) -> str:
    if len(_MESSAGES) < _MAX_MESSAGES:
        return _MESSAGES.setdefault(text, text)
    return _MESSAGES.get(text, text)


class Reporter:
    """Log through the FMU logger with a status; the status also decides what the call returns (the
    libpython shim returns the worst status logged during a call, e.g. fmi2Error from a setter)."""

    def __init__(self, slave, name: str):
        self.slave = weakref.proxy(slave)  # no reference cycle: the slave is freed when pythonfmu drops it
        self.name = name

    def _log(self, msg, status):
        self._send(f"{self.name}: {msg}", status)

    def _send(self, text, status):
        try:
            self.slave.log(_shared(text), status, _CATEGORIES[status])
        except Exception:  # logging must never turn into fmi2Fatal
            pass

    def info(self, msg):
        self._log(msg, Fmi2Status.ok)

    def discard(self, msg):
        self._log(msg, Fmi2Status.discard)
        return False

    def error(self, msg):
        self._log(msg, Fmi2Status.error)
        return False

    def error_said_before(self):
        """fmi2Error for a refusal already explained: a message without text, which the libpython shims
        count for the call's status and do not pass on."""
        self._send("", Fmi2Status.error)
        return False


class FastExchange:
    """The block the libpython shims serve Real inputs and outputs from without entering Python
    (``shim/fast_exchange.h``, whose layout this mirrors): a header (flags, then each value reference's input
    slot and output slot, -1 where the shim must not serve), the slave's input array itself and a copy of its
    outputs. The slave announces the block's addresses once (``announcement``, logged in ``CATEGORY``, which
    the shims take out of the log) and ``publish``es after each call it handles what the shim may serve until
    the next one."""

    CATEGORY = "flexarmFastExchange"
    MAGIC = 0x31756D6678656C66
    (_MAGIC, _SELF, _GET_READY, _SET_READY, _SET_CLEARS_GET, _GENERATION, _WATCHED_VR, _WATCHED_SET,
     _N_VR, _STEP_READY, _TIME, _MAX_STEP, _TIME_TOLERANCE, _PENDING, _PENDING_T, _PENDING_H, _HEADER) = range(17)

    def __init__(self, inputs: np.ndarray, n_outputs: int, input_slots: Mapping[int, int],
                 output_slots: Mapping[int, int], inputs_change_outputs: bool, watched_vr: int | None):
        if not (inputs.dtype == np.float64 and inputs.flags.c_contiguous):
            raise ValueError("the input array must be contiguous float64")
        n_vr = max([*input_slots, *output_slots], default=-1) + 1
        header = np.full(self._HEADER + 2 * n_vr, -1, np.int64)
        header[:self._HEADER] = 0
        for table, base in ((input_slots, self._HEADER), (output_slots, self._HEADER + n_vr)):
            for vr, slot in table.items():
                header[base + vr] = slot
        header[[self._MAGIC, self._SELF, self._N_VR, self._SET_CLEARS_GET, self._WATCHED_VR]] = (
            self.MAGIC, header.ctypes.data, n_vr, int(inputs_change_outputs), -1 if watched_vr is None else watched_vr)
        numbers = header.view(np.float64)
        numbers[[self._MAX_STEP, self._TIME_TOLERANCE]] = MAX_COMMUNICATION_STEP, TIME_TOLERANCE
        self._arrays = (header, inputs, np.zeros(n_outputs))  # kept alive: the shim points into them
        self._flags = memoryview(header)  # scalar access without numpy's per-item cost
        self._numbers = memoryview(numbers)
        self.outputs = self._arrays[2]
        self.announced = False

    def announcement(self) -> str:
        return " ".join(f"{a.ctypes.data:x}" for a in self._arrays)

    def publish(self, outputs, inputs_settable: bool, step_from: float | None = None) -> None:
        """Let the shim serve reads of ``outputs`` (None: none), writes of inputs (``inputs_settable``) and a doStep
        from the time ``step_from`` (None: none; the slave then takes it with ``take_pending_step``)."""
        flags = self._flags
        flags[self._GET_READY] = flags[self._SET_READY] = flags[self._STEP_READY] = 0  # what a failure below leaves
        if outputs is not None:
            if outputs is not self.outputs:  # a slave may compute its outputs into the block itself
                self.outputs[:] = outputs
            flags[self._GET_READY] = 1
        flags[self._SET_READY] = int(inputs_settable)
        if step_from is not None:
            self._numbers[self._TIME] = step_from
            flags[self._STEP_READY] = 1

    @property
    def pending(self) -> bool:
        """Whether the shim accepted a doStep that the slave has not completed yet."""
        return bool(self._flags[self._PENDING])

    def take_pending_step(self) -> tuple[float, float]:
        """(currentCommunicationPoint, communicationStepSize) of the step the shim accepted, which is then no
        longer pending."""
        self._flags[self._PENDING] = 0
        return self._numbers[self._PENDING_T], self._numbers[self._PENDING_H]

    @property
    def generation(self) -> int:
        """Counts the writes of inputs (the shim's and the slave's own)."""
        return self._flags[self._GENERATION]

    def inputs_written(self, vrs) -> None:
        flags = self._flags
        flags[self._GENERATION] += 1
        if flags[self._WATCHED_VR] in vrs:
            flags[self._WATCHED_SET] = 1

    @property
    def watched_set(self) -> bool:
        """Whether the watched input has been written (by the shim or the slave)."""
        return bool(self._flags[self._WATCHED_SET])

    @watched_set.setter
    def watched_set(self, value: bool) -> None:
        self._flags[self._WATCHED_SET] = int(value)


def check_step(current_time, step_size) -> str | None:
    """None if (current_time, step_size) is a valid doStep request, else the reason."""
    if not is_finite_number(current_time):
        return f"currentCommunicationPoint = {current_time!r} s is not finite"
    if not (is_finite_number(step_size) and step_size > 0.0):
        return f"communicationStepSize = {step_size!r} s must be a positive finite number"
    if step_size > MAX_COMMUNICATION_STEP:
        return f"communicationStepSize = {step_size!r} s exceeds the limit of {MAX_COMMUNICATION_STEP} s"
    return None


def is_finite_number(value) -> bool:
    if type(value) is float:  # what pythonfmu passes: one test
        return math.isfinite(value)
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def fmi_call(function: str, refused=lambda self, *args: False):
    """The FMI entry point ``function``: refused with fmi2Error (returning ``refused(self, *args)``) in a mode
    :data:`ALLOWED` does not list, and any exception logged as fmi2Error instead of escaping to pythonfmu."""
    allowed = ALLOWED[function]

    def wrap(method):
        @functools.wraps(method)
        def call(self, *args):
            try:
                self.complete_accepted_step()  # before anything else
                if self._mode not in allowed:
                    self.rep.error(f"{function} in {self._mode} mode is not allowed "
                                   f"(allowed in: {', '.join(m for m in MODES if m in allowed)})")
                    return refused(self, *args)
                return method(self, *args)
            except Exception as exc:  # a bug or an argument no check foresaw: the call fails, the instance lives
                try:
                    self.rep.error(f"{function} failed: {type(exc).__name__}: {exc}")
                    return refused(self, *args)
                except Exception:
                    return refused(None, *args)
            finally:
                try:
                    self._publish()
                except Exception:  # publish clears the flags first: the shim then passes every call on
                    pass
        return call
    return wrap


def _fallback(kind):
    return lambda self, vrs: [_FALLBACK[kind]] * len(vrs)


def _forget_repeated_path(resources: str):
    """pythonfmu 0.7.0 inserts the resources directory at the front of sys.path at every instantiation: keep
    the first copy only, so that sys.path (searched by every import) does not grow with each instance."""
    import sys

    if sys.path.count(resources) > 1:
        first = sys.path.index(resources)
        sys.path[first + 1:] = [p for p in sys.path[first + 1:] if p != resources]


def _model_guid(resources: str) -> str:
    """The GUID in the FMU's modelDescription.xml (beside resources/), "" outside an FMU."""
    try:
        with open(os.path.join(resources, os.pardir, "modelDescription.xml"), encoding="utf-8") as f:
            found = re.search(r'\sguid="([^"]*)"', f.read())
        return found.group(1) if found else ""
    except OSError:
        return ""


class FlexarmSlave(Fmi2Slave):
    """What both flexarm slaves share (see the module docstring); a subclass sets the class attributes below and
    implements the abstract hooks."""

    author = "flexarm-fmu"
    ROLE: str  # the component in interface.COMPONENTS
    OUTPUTS: type  # the library component's outputs (a NamedTuple): its fields are the Real output signals
    REJECTED_CONSEQUENCE: str  # what a refused parameter value entails, appended to the refusal
    INPUTS_CHANGE_OUTPUTS: bool  # direct feedthrough: writing an input makes the outputs stale
    WATCHED_INPUT: str | None = None  # the input signal whose first write the slave needs to know of (watched_set)

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        role = getattr(cls, "ROLE", None)
        if role not in interface.COMPONENTS:
            raise TypeError(f"{cls.__name__}.ROLE = {role!r} is not one of {tuple(interface.COMPONENTS)}")
        if not (isinstance(getattr(cls, "REJECTED_CONSEQUENCE", None), str) and cls.REJECTED_CONSEQUENCE):
            raise TypeError(f"{cls.__name__}.REJECTED_CONSEQUENCE must say what a refused parameter value entails")
        outputs = tuple(s.name for s in interface.COMPONENTS[role].signals
                        if s.causality == "output" and s.type == "Real")
        if not isinstance(getattr(cls, "INPUTS_CHANGE_OUTPUTS", None), bool):
            raise TypeError(f"{cls.__name__}.INPUTS_CHANGE_OUTPUTS must say whether its outputs depend on its inputs")
        if getattr(getattr(cls, "OUTPUTS", None), "_fields", None) != outputs:
            raise TypeError(f"{cls.__name__}.OUTPUTS must be a NamedTuple with the {role}'s Real output signals "
                            f"{outputs} of the interface table as fields, not {getattr(cls, 'OUTPUTS', None)!r}")
        cls._live = weakref.WeakSet()  # the class's instances (their GUIDs: which saved states are foreign)

    # ---------------------------------------------------------------------------------------- hooks
    @staticmethod
    @abc.abstractmethod
    def initial_parameters(build: dict) -> dict:
        """The parameters' start values {signal name: value, a list for per-joint signals} from ``build.json``."""

    @abc.abstractmethod
    def initial_inputs(self, build: dict):
        """The start values of the Real inputs, in the order of their slots."""

    @abc.abstractmethod
    def _output_array(self) -> np.ndarray:
        """The Real outputs at the current time and inputs, in the order of their slots (see ``pack``)."""

    @abc.abstractmethod
    def _published_outputs(self) -> np.ndarray | None:
        """The Real outputs the shim may serve until the next call the slave handles: current, and read without
        side effect; None when a read must reach the slave."""

    def _outputs_read(self, vrs) -> None:
        """Called after Real outputs ``vrs`` were served by the slave (not by the shim)."""

    def _step_servable(self) -> bool:
        """Whether the next doStep from the FMU's time over a valid step would only advance the slave's clock, so
        that the shim may accept it and the slave complete it at its next call (``FastExchange``)."""
        return False

    @abc.abstractmethod
    def _parameters_changed(self) -> None:
        """Called after a parameter was set or refused, and after an FMU state restored the parameters."""

    @abc.abstractmethod
    def _setup(self, start_time: float, stop_time, tolerance) -> bool:
        """fmi2SetupExperiment with a finite start time: True, or the Reporter's False."""

    @abc.abstractmethod
    def _enter_initialisation(self) -> bool:
        """fmi2EnterInitializationMode: True, or the Reporter's False (the instance is then in error mode)."""

    @abc.abstractmethod
    def _exit_initialisation(self) -> bool:
        """fmi2ExitInitializationMode: True, or the Reporter's False (the instance is then in error mode)."""

    @abc.abstractmethod
    def _fmu_time(self) -> float:
        """The FMU's own time (s): where the next doStep must start."""

    @abc.abstractmethod
    def _step(self, current_time: float, step_size: float) -> bool:
        """fmi2DoStep from the FMU's time over a checked step: True, or the Reporter's False."""

    @abc.abstractmethod
    def _save(self) -> dict:
        """The slave's part of the FMU state: {name: float/int/bool ndarray, str or None} (``state_format``)."""

    @abc.abstractmethod
    def _restore(self, values: dict) -> None:
        """Restore what ``_save`` saved; ``values`` come from a host: check them, ValueError if they do not fit."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        _forget_repeated_path(self.resources)
        self._mode = INSTANTIATED
        self.build = read_build_config(self.resources)
        self.guid = _model_guid(self.resources)
        self.n_links = len(self.build["arm"]["lengths"])
        component = interface.COMPONENTS[self.ROLE]
        self.rep = Reporter(self, component.model_identifier)
        self.default_experiment = DefaultExperiment(start_time=self.build["start_time"],
                                                    stop_time=self.build["stop_time"],
                                                    step_size=self.build["step_size"])
        self._rejected = {}  # variable name -> message, for parameters refused by a setter
        self.parameters = self.initial_parameters(self.build)
        self._inputs = np.array(self.initial_inputs(self.build), float)
        self._strings = {interface.VERSION.name: flexarm.__version__}
        self._variables = {}  # value reference -> interface.Variable: the one route to every variable
        for v in interface.variables(self.ROLE, self.n_links):
            s = v.signal
            variable = _TYPES[s.type](v.name, causality=Fmi2Causality[s.causality],
                                      variability=Fmi2Variability[s.variability], description=v.description,
                                      getter=_through_get_set, setter=_through_get_set)
            self.register_variable(variable)
            self._variables[variable.value_reference] = v
        self._real_slots = {kind: {vr: v.slot for vr, v in self._variables.items()
                                   if v.signal.causality == kind and v.signal.type == "Real"}
                            for kind in ("input", "output")}
        self._n_outputs = len(self._real_slots["output"])
        watched = [vr for vr, v in self._variables.items() if v.signal.name == self.WATCHED_INPUT
                   and v.signal.causality == "input"]
        self._fx = FastExchange(self._inputs, self._n_outputs, self._real_slots["input"], self._real_slots["output"],
                                self.INPUTS_CHANGE_OUTPUTS, watched[0] if watched else None)
        self._requests = {}
        self._refused_at = None  # the FMU's time when its last doStep was refused, else None
        self._stuck_at = None  # (FMU time, requested time) of the last doStep refused for another time
        type(self)._live.add(self)

    def to_xml(self, model_options=None):
        """The model description (pythonfmu's builder): it reads the start values through the getters, which
        FMI forbids in instantiated mode, so they are served as in initialisation mode meanwhile."""
        mode, self._mode = self._mode, INITIALISATION
        try:
            return super().to_xml(model_options or {})
        finally:
            self._mode = mode

    # ---------------------------------------------------------------------------------------- for adapters
    def interface_variables(self) -> Mapping[int, interface.Variable]:
        """{value reference: interface variable} of every registered variable (read-only)."""
        return types.MappingProxyType(self._variables)

    def start_value(self, vr: int):
        """The value of variable ``vr`` as a model description's start value: read in any mode, where FMI's
        getters are refused before initialisation."""
        kind = self._variables[vr].signal.type
        return self._get(f"fmi2Get{kind}", [vr], kind)[0]

    # ---------------------------------------------------------------------------------------- layout
    def input_view(self, signal: str) -> np.ndarray:
        """The slots of input ``signal`` in the input array (a view)."""
        slots = [v.slot for v in self._variables.values() if v.signal.name == signal and v.signal.causality == "input"]
        return self._inputs[slots[0]:slots[-1] + 1]

    def _publish(self):
        """After each call: what the shim may serve until the next (``FastExchange``); the block is announced
        at the first call, whose log the shim reads at its end."""
        fx, mode = self._fx, self._mode
        if not fx.announced:
            fx.announced = True
            self.log(fx.announcement(), Fmi2Status.ok, FastExchange.CATEGORY)
        fx.publish(self._published_outputs() if mode in _GET else None, mode in _SET,
                   self._fmu_time() if mode == STEP and self._step_servable() else None)

    def complete_accepted_step(self) -> None:
        """The doStep the shim accepted, if there is one (it checked what ``do_step`` checks): what ``do_step``
        does then. Every FMI call of the slave starts with it."""
        if not self._fx.pending:
            return
        current_time, step_size = self._fx.take_pending_step()
        ok = self._step(current_time, step_size)
        self._refused_at = None if ok else current_time
        if ok:
            self.step_completed(current_time, step_size)

    def step_completed(self, current_time: float, step_size: float) -> None:
        """Called when a doStep the shim accepted has been completed (an FMI 3.0 adapter keeps its clock by it)."""

    def pack(self, outputs) -> np.ndarray:
        """The Real output array from ``outputs`` (an ``OUTPUTS``: its fields are the table's Real output
        signals in order, checked when the slave is created)."""
        out = np.concatenate(outputs)
        if out.size != self._n_outputs:
            raise ValueError(f"outputs have {out.size} values, the interface {self._n_outputs}")
        return out

    # ---------------------------------------------------------------------------------------- get / set
    def _bulk(self, vrs, kind):
        """The slots of ``vrs`` if they are all Real variables of ``kind`` (input/output), else None."""
        key = (kind, tuple(vrs))
        slots = self._requests.get(key)
        if slots is None:
            table = self._real_slots[kind]
            if not all(vr in table for vr in key[1]):
                return None
            if len(self._requests) > 256:  # a host asking ever new combinations: keep it bounded
                self._requests.clear()
            slots = self._requests[key] = [table[vr] for vr in key[1]]
        return slots

    def _variable(self, function, vr, kind):
        """The variable of value reference ``vr`` if it is a ``kind``, else None (the reason logged)."""
        v = self._variables.get(vr)
        if v is None:
            self.rep.error(f"{function}: unknown value reference {vr} (this FMU has "
                           f"{min(self._variables)}..{max(self._variables)})")
        elif v.signal.type != kind:
            self.rep.error(f"{function}: variable {v.name} (valueReference {vr}) is a {v.signal.type}, not "
                           f"a{'n' if kind[0] in 'IA' else ''} {kind}")
            v = None
        return v

    def _parameter(self, v):
        value = self.parameters[v.signal.name]
        return value[v.index] if isinstance(value, list) else value

    def _get(self, function, vrs, kind):
        out = []
        for vr in vrs:
            v = self._variable(function, vr, kind)
            if v is None:
                out.append(_FALLBACK[kind])
            elif v.signal.causality == "parameter":
                out.append(self._parameter(v))
            elif kind == "String":
                out.append(self._strings[v.name])
            else:
                out.append((self._inputs if v.signal.causality == "input" else self._output_array())[v.slot])
        cast = {"Real": float, "Integer": int, "Boolean": bool, "String": str}[kind]
        return [cast(value) for value in out]

    def _settable(self, function, v, value) -> bool:
        """Whether ``v`` may be set in the current mode (else logged): inputs and parameters before the end of
        initialisation, inputs and tunable parameters in step mode; never outputs."""
        s = v.signal
        if s.causality == "output":
            return self.rep.error(f"{function}: {v.name} is an output and cannot be set")
        if self._mode == STEP and s.causality == "parameter" and s.variability != "tunable":
            return self.rep.error(f"{function} on {s.variability} parameter {v.name} in step mode is not allowed "
                                  f"(value {value!r} refused; {v.name} stays {self._parameter(v)!r})")
        return True

    def _set(self, function, vrs, values, kind):
        """Set ``vrs`` to ``values`` if every one of them may be set (else none is, the reasons logged)."""
        if len(vrs) != len(values):
            return self.rep.error(f"{function}: {len(vrs)} value references, {len(values)} values")
        targets = [self._variable(function, vr, kind) for vr in vrs]
        if not all(v is not None and self._settable(function, v, value) for v, value in zip(targets, values)):
            return False
        inputs = False
        for v, value in zip(targets, values):
            if v.signal.causality == "input":
                self._inputs[v.slot] = value  # checked where it is used (a setter cannot refuse a step)
                inputs = True
            else:
                self._set_parameter(v, value)
        if inputs:
            self._fx.inputs_written(vrs)  # outputs computed before are stale (FastExchange.generation)
        return True

    def _set_parameter(self, v, value):
        old = self._parameter(v)
        if interface.accepts(v.signal, value):
            self._rejected.pop(v.name, None)
            if isinstance(self.parameters[v.signal.name], list):
                self.parameters[v.signal.name][v.index] = _typed(value, v.signal.type)
            else:
                self.parameters[v.signal.name] = _typed(value, v.signal.type)
        else:
            unit = f" {v.signal.unit}" if v.signal.unit else ""
            msg = (f"{v.name} = {value!r}{unit} rejected: must be {interface.requirement(v.signal)} "
                   f"(keeping {old!r}; {self.REJECTED_CONSEQUENCE})")
            self._rejected[v.name] = msg
            self.rep.error(msg)
        self._parameters_changed()

    @fmi_call("fmi2GetReal", _fallback("Real"))
    def get_real(self, vrs):
        slots = self._bulk(vrs, "output")
        if slots is not None:
            values = self._output_array().tolist()
            values = [values[i] for i in slots]
        else:
            values = self._get("fmi2GetReal", vrs, "Real")
        self._outputs_read(vrs)
        return values

    @fmi_call("fmi2SetReal")
    def set_real(self, vrs, values):
        slots = self._bulk(vrs, "input")
        if slots is None or len(values) != len(slots):
            return self._set("fmi2SetReal", vrs, values, "Real")
        for slot, value in zip(slots, values):
            self._inputs[slot] = value
        self._fx.inputs_written(vrs)

    @fmi_call("fmi2GetInteger", _fallback("Integer"))
    def get_integer(self, vrs):
        return self._get("fmi2GetInteger", vrs, "Integer")

    @fmi_call("fmi2SetInteger")
    def set_integer(self, vrs, values):
        self._set("fmi2SetInteger", vrs, values, "Integer")

    @fmi_call("fmi2GetBoolean", _fallback("Boolean"))
    def get_boolean(self, vrs):
        return self._get("fmi2GetBoolean", vrs, "Boolean")

    @fmi_call("fmi2SetBoolean")
    def set_boolean(self, vrs, values):
        self._set("fmi2SetBoolean", vrs, values, "Boolean")

    @fmi_call("fmi2GetString", _fallback("String"))
    def get_string(self, vrs):
        return self._get("fmi2GetString", vrs, "String")

    @fmi_call("fmi2SetString")
    def set_string(self, vrs, values):
        self._set("fmi2SetString", vrs, values, "String")

    # ---------------------------------------------------------------------------------------- life cycle
    @fmi_call("fmi2SetupExperiment")
    def setup_experiment(self, start_time, stop_time, tolerance):
        if not is_finite_number(start_time):
            return self.rep.error(f"fmi2SetupExperiment: startTime = {start_time!r} s is not finite")
        return self._setup(float(start_time), stop_time, tolerance)

    @fmi_call("fmi2EnterInitializationMode")
    def enter_initialization_mode(self):
        ok = self._enter_initialisation()
        self._mode = INITIALISATION if ok else ERROR
        return ok

    @fmi_call("fmi2ExitInitializationMode")
    def exit_initialization_mode(self):
        ok = self._exit_initialisation()
        self._mode = STEP if ok else ERROR
        return ok

    @fmi_call("fmi2DoStep")
    def do_step(self, current_time, step_size):
        bad = check_step(current_time, step_size)
        if bad:
            return self.rep.error(f"doStep refused: {bad}")
        t = self._fmu_time()
        if abs(current_time - t) > TIME_TOLERANCE * max(1.0, abs(t)):
            return self._clock_mismatch(current_time, t)
        ok = self._step(current_time, step_size)
        self._refused_at = None if ok else t
        return ok

    def _clock_mismatch(self, current_time, t):
        """doStep from another time than the FMU's: refused; said once while the FMU's clock stays at t and the
        master's goes on (each request later than the one before), as a master that ignores the error does."""
        stuck, self._stuck_at = self._stuck_at, (t, current_time)
        if stuck is not None and stuck[0] == t and current_time > stuck[1]:
            return self.rep.error_said_before()
        why = (f"its doStep from {t!r} s was refused and the master went on after the error" if self._refused_at == t
               else "the master's clock and the FMU's differ")
        return self.rep.error(f"doStep: currentCommunicationPoint {current_time!r} s differs from the FMU's time "
                              f"{t!r} s ({why}): the FMU's clock does not advance and its outputs stay those of "
                              f"{t!r} s; every doStep from another time is refused (fmi2Error), said once")

    @fmi_call("fmi2Terminate")
    def terminate(self):
        self._mode = TERMINATED

    # ---------------------------------------------------------------------------------------- state
    @fmi_call("fmi2GetFMUstate", lambda self: None)
    def get_fmu_state(self):
        """The FMU state (a ``state_format.SavedState``), None if refused (logged)."""
        values = {"mode": self._mode, "inputs": self._inputs.copy()}
        for signal in interface.COMPONENTS[self.ROLE].signals:
            if signal.causality == "parameter":
                values[f"parameter/{signal.name}"] = _stored(self.parameters[signal.name])
        values.update({f"rejected/{name}": msg for name, msg in self._rejected.items()})
        values.update({f"{self.ROLE}/{name}": value for name, value in self._save().items()})
        return state_format.SavedState(self.ROLE, self.guid, values)

    @fmi_call("fmi2SetFMUstate")
    def set_fmu_state(self, state):
        """Restore ``state``: True, or False if refused (logged; every value is checked first and a state that
        does not fit changes nothing)."""
        if not isinstance(state, state_format.SavedState):
            return self.rep.error(f"fmi2SetFMUstate: {type(state).__name__} is not an FMU state of this FMU")
        if state.problem:
            return self.rep.error(f"fmi2SetFMUstate: {state.problem}")
        if state.role != self.ROLE or state.guid != self.guid:
            return self.rep.error(f"fmi2SetFMUstate: the state was saved by the {state.role} FMU with GUID "
                                  f"{state.guid}, this is the {self.ROLE} FMU with GUID {self.guid}")
        values = dict(state.values)
        try:
            restored = self._decoded(values)
        except (KeyError, ValueError, TypeError) as exc:
            return self.rep.error(f"fmi2SetFMUstate: the state does not fit this FMU: {exc}")
        before = self.get_fmu_state()
        try:
            self._mode, self.parameters, self._rejected = restored
            self._inputs[:] = values.pop("inputs")
            self._parameters_changed()
            self._fx.inputs_written(())
            # before the slave's part, which may restore what _parameters_changed resets
            prefix = f"{self.ROLE}/"
            self._restore({name[len(prefix):]: value for name, value in values.items() if name.startswith(prefix)})
        except Exception as exc:
            self.set_fmu_state(before)
            return self.rep.error(f"fmi2SetFMUstate: the state was not restored ({type(exc).__name__}: {exc}); "
                                  "the FMU is as before the call")
        return True

    def _decoded(self, values):
        """(mode, parameters, rejected) of a saved state's values, each checked against the interface table."""
        mode = values.get("mode")
        if mode not in MODES:
            raise ValueError(f"mode {mode!r} is not one of {MODES}")
        inputs = values.get("inputs")
        if not (isinstance(inputs, np.ndarray) and inputs.dtype.kind == "f" and inputs.shape == self._inputs.shape):
            raise ValueError(f"inputs must be {self._inputs.size} float64 values")
        parameters = {}
        for signal in interface.COMPONENTS[self.ROLE].signals:
            if signal.causality == "parameter":
                parameters[signal.name] = _loaded(signal, values.get(f"parameter/{signal.name}"),
                                                  len(self.parameters[signal.name])
                                                  if isinstance(self.parameters[signal.name], list) else None)
        rejected = {name[len("rejected/"):]: msg for name, msg in values.items() if name.startswith("rejected/")}
        if not all(isinstance(msg, str) for msg in rejected.values()):
            raise ValueError("rejected-parameter messages must be text")
        return mode, parameters, rejected

    @staticmethod
    def serialize_fmu_state(state) -> bytes:
        """The bytes of ``state`` (``state_format``), b"" if it cannot be encoded."""
        try:
            return state_format.encode(state)
        except Exception:  # pythonfmu calls this on the class (no instance to log to); the shim checks handles
            return b""

    @classmethod
    def deserialize_fmu_state(cls, data):
        """The state in bytes from a host; a refused one carries the reason in ``problem`` (set_fmu_state
        refuses it)."""
        try:
            state = state_format.decode(data, cls.ROLE)
        except Exception as exc:
            return state_format.SavedState(cls.ROLE, "", {}, f"not decoded: {type(exc).__name__}: {exc}")
        guids = {slave.guid for slave in list(cls._live)}
        if state.problem is None and state.guid not in guids:
            state.problem = (f"saved by the {cls.ROLE} FMU with GUID {state.guid}, not by this one "
                             f"({', '.join(sorted(guids))})")
        return state

    # pythonfmu's C++ calls the FMU state functions by these names
    _get_fmu_state, _set_fmu_state = get_fmu_state, set_fmu_state
    _fmu_state_to_bytes, _fmu_state_from_bytes = serialize_fmu_state, deserialize_fmu_state


def _through_get_set(*_):
    """The per-variable getter and setter pythonfmu wants: never called, get_real & co. serve every variable.
    Given explicitly so that register_variable does not probe the slave for attributes named like each
    variable (each probe of a new name string leaves it in the interpreter's type-attribute cache)."""
    raise NotImplementedError("variables are read and written through get_*/set_*")


def _typed(value, kind):
    return {"Real": float, "Integer": int, "Boolean": bool, "String": str}[kind](value)


def _stored(value):
    """A parameter value as the state format stores it: an array (a list, a number, a flag) or text."""
    if isinstance(value, str):
        return value
    if isinstance(value, bool):
        return np.array([value])
    if isinstance(value, int):
        return np.array([value], np.int64)
    return np.array(value if isinstance(value, list) else [value], float)


def _loaded(signal, value, size):
    """The parameter value of ``signal`` from its stored form (``size``: the list length, None for a scalar),
    refused (ValueError) unless it is of the declared type and size and satisfies the table's rule."""
    if signal.type == "String":
        items = [value] if isinstance(value, str) else None
    else:
        kind = {"Real": "f", "Integer": "i", "Boolean": "b"}[signal.type]
        ok = isinstance(value, np.ndarray) and value.dtype.kind == kind and value.size == (size or 1)
        items = [_typed(v, signal.type) for v in value.tolist()] if ok else None
    if items is None or not all(interface.accepts(signal, v) for v in items):
        raise ValueError(f"parameter {signal.name} = {value!r} is not {size or 1} value(s) of "
                         f"{interface.requirement(signal)}")
    return items if size is not None else items[0]
