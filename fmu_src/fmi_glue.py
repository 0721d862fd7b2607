"""FMI glue shared by the flexarm FMU slaves (vendored into each FMU under a unique module name).

Standard library only at import time: it runs before numpy is importable under a non-Python host.

* ``add_build_site_dirs``: under a C host the embedded interpreter sees only its base prefix; append the
  building interpreter's site-packages (``resources/site_dirs.txt``) when X.Y matches.
* ``pin_source_mtimes``: numba's on-disk cache (``__pycache__/*.nbi``) is keyed by the source file's
  (mtime, size). Unzipping gives the vendored sources a new mtime; setting it back to the build-time value
  lets numba reuse the kernels compiled at build time instead of compiling them again (~12 s).
* ``BulkReals``: outputs and inputs held in arrays, read and written in bulk.
* ``CheckedParameters``: parameter setters that refuse bad values and remember why.
* ``FlexarmSlave``: both mixins, the author and the FMU-state serialisers the two slaves share.
* ``register``: variable registration with a unit. The unit is written as ``[unit]`` at the end of the
  description; the build's model-description post-processing turns it into ``unit=`` + UnitDefinitions.
* ``Reporter``: error reporting that never raises (an exception escaping a slave call is fmi2Fatal).
* ``state_to_bytes`` / ``state_from_bytes``: FMU state (de)serialisation (pickle, numpy arrays copied).
"""

from __future__ import annotations

import math
import os
import pickle
import sys

FIXED_MTIME = 315532800  # 1980-01-01T00:00:00Z: the mtime the build gives the vendored sources


def prepare_resources(slave_file: str, build_config: dict) -> str:
    """What every slave does before importing its vendored flexarm: make the build machine's site-packages
    visible and give the vendored sources their build-time mtimes (so the shipped numba cache is used).
    Returns the resources directory."""
    resources = os.path.dirname(os.path.abspath(slave_file))
    add_build_site_dirs(resources)
    if build_config.get("package"):
        pin_source_mtimes(os.path.join(resources, build_config["package"]))
    return resources


def add_build_site_dirs(resources: str) -> list[str]:
    added = []
    hint = os.path.join(resources, "site_dirs.txt")
    if not os.path.isfile(hint):
        return added
    with open(hint) as f:
        lines = f.read().split()
    if not lines or lines[0] != "%d.%d" % sys.version_info[:2]:
        return added
    for d in lines[1:]:
        if os.path.isdir(d) and d not in sys.path:
            sys.path.append(d)
            added.append(d)
    return added


def pin_source_mtimes(package_dir: str) -> int:
    """Give every .py under package_dir the build-time mtime; returns the number of files changed."""
    changed = 0
    for root, _dirs, files in os.walk(package_dir):
        for name in files:
            if name.endswith(".py"):
                path = os.path.join(root, name)
                try:
                    if int(os.stat(path).st_mtime) != FIXED_MTIME:
                        os.utime(path, (FIXED_MTIME, FIXED_MTIME))
                        changed += 1
                except OSError:  # read-only resources: numba then compiles into its user-wide cache
                    pass
    return changed


def register(slave, kind, name, causality, *, unit=None, description="", getter=None, setter=None,
             variability=None, initial=None, start=None):
    """Register one variable on a pythonfmu slave; the unit goes into the description as ``[unit]``."""
    from pythonfmu import Fmi2Variability

    if variability is None:
        variability = None if kind.__name__ == "Real" else Fmi2Variability.discrete
    text = f"{description} [{unit}]" if unit else description
    kwargs = dict(causality=causality, description=text, getter=getter, setter=setter)
    if variability is not None:
        kwargs["variability"] = variability
    if initial is not None:
        kwargs["initial"] = initial
    if start is not None:
        kwargs["start"] = start
    slave.register_variable(kind(name, **kwargs))


class BulkReals:
    """Mixin for a pythonfmu slave whose Real outputs are slots of one array and whose Real inputs are slots
    of another: ``get_real`` / ``set_real`` serve a request for such variables only with one ``tolist`` /
    one loop of item assignments instead of pythonfmu's checked per-variable getter and setter calls (a few
    microseconds per call in a 1 ms loop). Any other request goes to pythonfmu unchanged.

    After registering, the slave calls ``bind_slots(outputs={name: slot}, inputs={name: slot})`` and
    provides ``_output_array()``, ``_input_array()`` and ``_inputs_changed()``; the registered getters and
    setters stay (pythonfmu uses them for start values, and for mixed requests)."""

    def bind_slots(self, outputs: dict, inputs: dict):
        by_name = {v.name: v.value_reference for v in self.vars.values()}
        self._output_slot = {by_name[name]: slot for name, slot in outputs.items()}
        self._input_slot = {by_name[name]: slot for name, slot in inputs.items()}
        self._requests = {}

    def _slots(self, vrs, table):
        key = (id(table), tuple(vrs))
        slots = self._requests.get(key)
        if slots is None:
            if not all(vr in table for vr in key[1]):
                return None
            if len(self._requests) > 256:  # a host asking ever new combinations: keep it bounded
                self._requests.clear()
            slots = self._requests[key] = [table[vr] for vr in key[1]]
        return slots

    def get_real(self, vrs):
        slots = self._slots(vrs, self._output_slot)
        if slots is None:
            return super().get_real(vrs)
        values = self._output_array().tolist()
        return [values[i] for i in slots]

    def set_real(self, vrs, values):
        slots = self._slots(vrs, self._input_slot)
        if slots is None:
            return super().set_real(vrs, values)
        target = self._input_array()
        for slot, value in zip(slots, values):
            target[slot] = value
        self._inputs_changed()


class CheckedParameters:
    """Mixin: parameter setters that refuse a bad value (fmi2Error from the setter, a log message naming
    the variable and the value) and keep the old one. The refusal is remembered in ``self._rejected``
    {label: message} until a valid value is set, so the slave can fail later calls with the reason.

    The slave defines ``REJECTED_CONSEQUENCE`` (what happens until then) and ``_parameters_changed()``."""

    RULES = {">0": ("a positive finite number", lambda v: v > 0.0),
             ">=0": ("a finite number >= 0", lambda v: v >= 0.0),
             "finite": ("a finite number", lambda v: True),
             "[0,1)": ("a finite number in [0, 1)", lambda v: 0.0 <= v < 1.0)}

    def _checked(self, label, v, rule, unit, old) -> bool:
        text, ok = self.RULES[rule]
        if is_finite_number(v) and ok(v):
            self._rejected.pop(label, None)
            return True
        msg = f"{label} = {v!r} {unit} rejected: must be {text} (keeping {old!r}; {self.REJECTED_CONSEQUENCE})"
        self._rejected[label] = msg
        self.rep.error(msg)
        return False

    def set_scalar(self, name, v, rule, unit):
        if self._checked(name, v, rule, unit, getattr(self, name)):
            setattr(self, name, float(v))
        self._parameters_changed()

    def set_item(self, name, i, v, rule, unit):
        if self._checked(f"{name}[{i + 1}]", v, rule, unit, getattr(self, name)[i]):
            getattr(self, name)[i] = float(v)
        self._parameters_changed()


class FlexarmSlave(BulkReals, CheckedParameters):
    """What both flexarm slaves share besides pythonfmu's Fmi2Slave (listed after this in their bases)."""

    author = "flexarm-fmu"

    @staticmethod
    def _fmu_state_to_bytes(state):
        return state_to_bytes(state)

    @staticmethod
    def _fmu_state_from_bytes(data):
        return state_from_bytes(data)


def default_experiment(config: dict):
    """The DefaultExperiment the build wrote into the slave's BUILD_CONFIG (window and step)."""
    from pythonfmu.default_experiment import DefaultExperiment

    return DefaultExperiment(start_time=config.get("start_time", 0.0), stop_time=config.get("stop_time", 1.0),
                             step_size=config.get("step_size", 1e-3))


def is_finite_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


class Reporter:
    """Log through the FMU logger with a status; the status also decides what the call returns (the
    libpython shim returns the worst status logged during a call, e.g. fmi2Error from a setter)."""

    def __init__(self, slave, name: str):
        self.slave = slave
        self.name = name

    def _log(self, msg, status):
        try:
            self.slave.log(f"{self.name}: {msg}", status)
        except Exception:  # logging must never turn into fmi2Fatal
            pass

    def info(self, msg):
        from pythonfmu.enums import Fmi2Status
        self._log(msg, Fmi2Status.ok)

    def warning(self, msg):
        from pythonfmu.enums import Fmi2Status
        self._log(msg, Fmi2Status.warning)

    def discard(self, msg):
        from pythonfmu.enums import Fmi2Status
        self._log(msg, Fmi2Status.discard)
        return False

    def error(self, msg):
        from pythonfmu.enums import Fmi2Status
        self._log(msg, Fmi2Status.error)
        return False


def check_step(current_time, step_size) -> str | None:
    """None if (current_time, step_size) is a valid doStep request, else the reason."""
    if not is_finite_number(current_time):
        return f"currentCommunicationPoint = {current_time!r} s is not finite"
    if not (is_finite_number(step_size) and step_size > 0.0):
        return f"communicationStepSize = {step_size!r} s must be a positive finite number"
    return None


def state_to_bytes(state) -> bytes:
    return pickle.dumps(state, protocol=4)


def state_from_bytes(data: bytes):
    return pickle.loads(bytes(data))
