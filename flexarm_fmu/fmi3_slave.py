"""The flexarm slaves as FMI 3.0 co-simulation slaves (pythonfmu3), without a second copy of them.

:func:`adapter` returns a ``pythonfmu3.Fmi3Slave`` subclass that holds an instance of the FMI 2.0 slave class
(a ``glue.FlexarmSlave``: plant or controller) and forwards every call to its public methods: the same
variables in the same order (so the same value references), Float64/Int32/Boolean/String for
Real/Integer/Boolean/String, every array element a scalar variable as in FMI 2.0 (``q[1]``, ``q[2]``, ...),
plus the independent variable ``time`` that FMI 3.0 requires (pythonfmu3 0.3.4 writes none), registered
last. Log messages of the inner slave reach the host through this slave's logger; a doStep the inner slave
refuses returns the status it logged (error), not pythonfmu3's default discard; a doStep the shim accepted
(``glue.FastExchange``) moves this slave's clock when the inner slave completes it.
"""

from __future__ import annotations

import numpy as np
from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Status, Fmi3Variability
from pythonfmu3 import variables as fmi3_variables
from pythonfmu3.default_experiment import DefaultExperiment
from pythonfmu3.fmi3slave import Fmi3StepResult

from . import interface
from .runtime import load_slave

# pythonfmu3 0.3.4 drops fmi3EnterInitializationMode's startTime; the shim (shim/fmu_shim3.c) hands it over just
# before, as fmi3SetFloat64 of this value reference, which no variable has and which it refuses from a host
START_TIME_VR = 2**31 - 1
_STEP_DONE = Fmi3StepResult()  # a completed doStep's result (immutable: one for every step)
_TYPES = {"Real": fmi3_variables.Float64, "Integer": fmi3_variables.Int32, "Boolean": fmi3_variables.Boolean,
          "String": fmi3_variables.String}


def adapter(resources: str, config: dict) -> type:
    """The FMI 3.0 slave class around the FMI 2.0 slave of the FMU whose resources are ``resources``."""
    inner_class = load_slave(resources, config)

    class Fmi3Adapter(Fmi3Slave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.slave = inner_class(instance_name=kwargs["instance_name"], resources=kwargs.get("resources"))
            self.slave.log = self._log_from_slave
            self.slave.step_completed = self._step_completed
            component = interface.COMPONENTS[self.slave.ROLE]
            self.modelName = component.model_identifier
            self.author, self.description = self.slave.author, self.slave.description
            build = self.slave.build
            self.default_experiment = DefaultExperiment(start_time=build["start_time"], stop_time=build["stop_time"],
                                                        step_size=build["step_size"])
            self.time = float(build["start_time"])
            variables = self.slave.interface_variables()
            for vr in sorted(variables):
                v = variables[vr]
                variable = _TYPES[v.signal.type](v.name, causality=Fmi3Causality[v.signal.causality],
                                                 variability=Fmi3Variability[v.signal.variability],
                                                 description=v.description, getter=lambda: None)
                self.register_variable(variable)
                if variable.value_reference != vr:
                    raise RuntimeError(f"{v.name}: FMI 3.0 value reference {variable.value_reference} != {vr}")
            self.time_vr = len(self.vars)
            self.register_variable(fmi3_variables.Float64("time", causality=Fmi3Causality.independent,
                                                          variability=Fmi3Variability.continuous,
                                                          getter=lambda: self.time))
            self._worst = Fmi3Status.ok

        def _Fmi3SlaveBase__apply_start_value(self, var):  # overrides the name-mangled private method
            # pythonfmu3 reads start values through get_float64 & co. while the FMU is instantiated, where the
            # FMI call sequence refuses them (the slave's guarded getters give NaN there): the FMI 2.0 slave's
            # start value, as in the FMI 2.0 model description
            if var.value_reference == self.time_vr:
                var.start = self.time
                return
            var.start = self.slave.start_value(var.value_reference)

        def _step_completed(self, current_time, step_size):  # a doStep the shim accepted
            self.time = float(current_time) + float(step_size)

        def _log_from_slave(self, msg, status=Fmi3Status.ok, category=None, debug=False):
            status = Fmi3Status(int(status))
            self._worst = max(self._worst, status)
            self.log(msg, status, category, debug)

        # ------------------------------------------------------------------------ values
        def get_float64(self, vrs):
            if self.time_vr in vrs:
                self.slave.complete_accepted_step()  # the clock of a doStep the shim accepted
                return [self.time if vr == self.time_vr else self.slave.get_real([vr])[0] for vr in vrs]
            return self.slave.get_real(vrs)

        def set_float64(self, vrs, values):
            if list(vrs) == [START_TIME_VR]:  # the shim hands over fmi3EnterInitializationMode's startTime
                self.setup_experiment(values[0])
                return
            self.slave.set_real(vrs, values)

        def get_int32(self, vrs):
            return self.slave.get_integer(vrs)

        def set_int32(self, vrs, values):
            self.slave.set_integer(vrs, values)

        def get_boolean(self, vrs):
            return self.slave.get_boolean(vrs)

        def set_boolean(self, vrs, values):
            self.slave.set_boolean(vrs, values)

        def get_string(self, vrs):
            return self.slave.get_string(vrs)

        def set_string(self, vrs, values):
            self.slave.set_string(vrs, values)

        # ------------------------------------------------------------------------ life cycle
        def enter_initialization_mode(self):
            return self.slave.enter_initialization_mode()

        def setup_experiment(self, start_time):
            if self.slave.setup_experiment(start_time, None, None):
                self.time = float(start_time)

        def exit_initialization_mode(self):
            return self.slave.exit_initialization_mode()

        def do_step(self, current_time, step_size):
            self._worst = Fmi3Status.ok
            ok = self.slave.do_step(current_time, step_size)
            if ok:
                self.time = float(current_time) + float(step_size)
                return _STEP_DONE
            return Fmi3StepResult(status=max(self._worst, Fmi3Status.discard))

        def terminate(self):
            return self.slave.terminate()

        # ------------------------------------------------------------------------ state
        def _get_fmu_state(self):
            state = self.slave.get_fmu_state()  # a state_format.SavedState (None if refused, logged)
            if state is not None:
                state.values["fmi3/time"] = np.array([self.time])  # beside the slave's own records
            return state

        def _set_fmu_state(self, state):
            saved = getattr(state, "values", {}).get("fmi3/time")
            restored = self.slave.set_fmu_state(state)  # checks everything else; changes nothing if refused
            if restored is True and isinstance(saved, np.ndarray) and saved.shape == (1,) and np.isfinite(saved[0]):
                self.time = float(saved[0])
            return restored

        @staticmethod
        def _fmu_state_to_bytes(state):
            return inner_class.serialize_fmu_state(state)

        @staticmethod
        def _fmu_state_from_bytes(data):
            return inner_class.deserialize_fmu_state(data)

    return Fmi3Adapter
