"""RobustController: the Eq. 8 robust control law with the stage-1 feedforward as an FMI 2.0 slave.

Thin adapter: the law is ``flexarm.controller.ArmController`` (the component the in-process loop steps), the
variables are the table ``interface.CONTROLLER``, the FMI glue is ``glue``. The stage-1 trajectory is baked
into ``resources/trajectory.npz`` and loaded with ``flexarm.trajectory.load_trajectory`` at initialisation
(checked against the nominal arm), with the payload family's other members from
``resources/payload_family.npz``: the law is ``flexarm.payload.PayloadController``, the feedforward scheduled on
``payload_mass`` or its online estimate (at the nominal payload without estimation: the ArmController of the
trajectory itself, the paper's robust controller). tau is direct feedthrough: it is computed from the inputs q,
dq set last whenever it is read, at the controller's current time, with the same feedforward lead as
``flexarm.simulate.simulate_closed_loop`` (half the DefaultExperiment step).

Several trajectories: a build may bake further tip paths beside the first (``build["trajectories"]``: files
``trajectory_K.npz``, ``payload_family_K.npz``); the Integer parameter ``trajectory_index`` (fixed, default 0)
selects the one loaded at initialisation. An index past the baked ones is refused when set (fmi2Error naming the
variable and value), like any invalid parameter.

The trajectory's clock: the selected trajectory starts at the experiment's start time (fmi2SetupExperiment,
fmi3EnterInitializationMode), shifted by ``time_offset``, so a master may start at 0, -0.5 s or anywhere.

Input timing: masters that exchange every output after the step (fmpy Jacobi, libcosim, Ecos, a parallel FMU
container) hand the controller q, dq of t_k while tau is read at t_{k+1}; a Gauss-Seidel master or a
sequential container hands those of t_{k+1}, with the same calls. The plant's ``measurement_time`` output,
connected by name to the input of that name, says which: one step old inputs are predicted forward to the
controller's time by ``flexarm.prediction.DelayCompensator`` (nominal model, the torque the plant held over that
step), current ones are used as they are. Where measurement_time is not connected (it does not match either),
the inputs are taken as current and the log says so once: a master one step behind then loses accuracy, never
stability. ``input_delay_steps`` = 0 or 1 overrides it.

The torque the plant holds over a step is the first tau read after the controller's last doStep (or its
initialisation): later reads in the same step (Ecos reads every output again after the exchange) return the
value of the inputs then set and change nothing.

FMU state: the slave's clock, input timing and delay predictions, and the payload estimator's state as
``flexarm.payload.state_record`` gives it (records ``estimator.*``), checked by ``flexarm.payload.state_from_record``
when a host hands a state back.
"""

from __future__ import annotations

import math
import os

import numpy as np

import flexarm
from flexarm.control_law import ControllerSettings
from flexarm.interpolation import TrajectoryInterpolator
from flexarm.model import build_model
from flexarm.params import ArmParameters
from flexarm.payload import (PayloadController, PayloadControllerOutputs, PayloadFamily, state_from_record,
                             state_record)
from flexarm.prediction import DelayCompensator
from flexarm.trajectory import TrajectoryFileError, load_family, load_trajectory

from . import glue, interface

# measurement_time matches the controller's time (or the step before) to this fraction of the step: both come
# from the master's clock, which may round differently in the two FMUs (sums of steps, ~1e-12 s)
AGE_TOLERANCE = 1e-6
ESTIMATOR_PREFIX = "estimator."  # the FMU state's records of the payload estimator (flexarm.payload.state_record)


class RobustController(glue.FlexarmSlave):
    ROLE = "controller"
    OUTPUTS = PayloadControllerOutputs
    REJECTED_CONSEQUENCE = "the outputs are NaN and doStep fails until a valid value is set"
    INPUTS_CHANGE_OUTPUTS = True  # tau is direct feedthrough of q, dq
    WATCHED_INPUT = "measurement_time"  # set by the master: its start value is no measurement (_stamp_set)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._baked = self.build["trajectories"]
        listing = "; ".join(f"{k}: {entry['path']} in T = {entry['duration_s']:g} s"
                            for k, entry in enumerate(self._baked))
        self.description = ("Robust control law (Eq. 8) with the stable-inversion feedforward (Eq. 7) of the baked "
                            f"trajectories, selected by trajectory_index ({listing}); tau is direct feedthrough of "
                            "q, dq")
        self.q, self.dq = self.input_view("q"), self.input_view("dq")
        self.measurement_time = self.input_view("measurement_time")
        self._t0 = self._time = float(self.build["start_time"])
        self._init_error = None
        self._reference = None  # PayloadFamily of the baked trajectories, once loaded
        self._controller = None  # PayloadController of the current parameters, built when first needed
        self._outputs = None  # [tau, q_ref, tip_ref, payload_estimate] at the current time and inputs; None = to compute
        self._outputs_generation = -1  # FastExchange.generation the outputs were computed at
        self._estimator_state = None  # the estimator's state to resume from (FMU state), else None
        self._reported = set()
        self._compensator = None  # DelayCompensator of the nominal model and trajectory, once a delay is seen
        self._nominal_trajectory = None  # (nominal arm, stage-1 trajectory) the compensator is built from
        self._t_start = float(self.build["start_time"])  # the loaded trajectory's first sample time (s)
        variables = self.interface_variables().items()
        self._tau_vrs = frozenset(vr for vr, v in variables if v.signal.name == "tau")
        self._reset_delay_tracking()

    def _reset_delay_tracking(self):
        self._last_step = None  # size of the last doStep (s): how old one-step-old inputs are
        self._tau_read = None  # tau as the master first read it since the last doStep: what the plant holds next
        self._held_tau = None  # tau read before the last doStep: what the plant held over it

    @staticmethod
    def initial_parameters(build) -> dict:
        defaults = ControllerSettings()
        return {"Kp": float(defaults.Kp), "Kv": float(defaults.Kv), "feedforward": True, "feedback": True,
                "time_offset": 0.0, "feedforward_lead": float(defaults.lead(build["step_size"])),
                "input_delay_steps": -1,
                "payload_mass": float(build["nominal_arm"]["payload_mass"]), "payload_estimation": False,
                "trajectory_index": 0}

    def initial_inputs(self, build):
        return np.concatenate([np.array(build["q0"], float), np.zeros(self.n_links), [build["start_time"]]])

    # ------------------------------------------------------------------------------------ glue hooks
    def _set_parameter(self, v, value):
        count = len(self._baked)
        if v.signal.name == "trajectory_index" and interface.accepts(v.signal, value) and value >= count:
            msg = (f"{v.name} = {value!r} rejected: this FMU carries {count} trajectories, index 0 .. {count - 1} "
                   f"(keeping {self.parameters[v.name]!r}; {self.REJECTED_CONSEQUENCE})")
            self._rejected[v.name] = msg
            self.rep.error(msg)
            self._parameters_changed()
            return
        super()._set_parameter(v, value)
        if v.signal.name == "trajectory_index" and self._reference is not None:
            self._reference = None  # another trajectory: loaded at the end of initialisation
            self._init_error = None

    def _parameters_changed(self):
        self._controller = self._outputs = None
        self._estimator_state = None  # a new controller starts its estimate from payload_mass

    def _current_outputs(self) -> np.ndarray | None:
        """The outputs computed at the current time and inputs, None if none are (an input written since, by the
        shim or the slave, counts FastExchange.generation up)."""
        return self._outputs if self._outputs_generation == self._fx.generation else None

    def _output_array(self):
        if self._current_outputs() is None:
            self._outputs, self._outputs_generation = self._compute_outputs(), self._fx.generation
        return self._outputs

    def _outputs_read(self, vrs):
        if self._tau_read is None and not self._tau_vrs.isdisjoint(vrs):
            self._tau_read = self._output_array()[:self.n_links].copy()

    def _step_servable(self):
        # the torque held over the step was read and the law is set up: a doStep only advances the clock (_step)
        return (self._tau_read is not None and not self._rejected and self._reference is not None
                and self._controller is not None)

    def _published_outputs(self):
        # a read after tau was first read changes nothing (module docstring): the shim may serve it
        return None if self._tau_read is None else self._current_outputs()

    @property
    def _stamp_set(self) -> bool:
        """The master has set measurement_time: its start value is no measurement."""
        return self._fx.watched_set

    @_stamp_set.setter
    def _stamp_set(self, value: bool):
        self._fx.watched_set = value

    # ------------------------------------------------------------------------------------ law
    def _error_once(self, msg):
        if msg not in self._reported:
            self._reported.add(msg)
            self.rep.error(msg)

    def _ready(self) -> bool:
        if self._rejected:
            self._error_once("outputs unavailable: invalid parameter(s): " + "; ".join(self._rejected.values()))
            return False
        if self._reference is None:
            self._error_once(f"outputs unavailable: {self._init_error or 'the trajectory is not loaded'}")
            return False
        return True

    def _built_controller(self) -> PayloadController | None:
        """The PayloadController of the current parameters (built when first needed, resumed from a restored
        estimator state); None if the parameters do not fit the baked family (logged once)."""
        if self._controller is None:
            p = self.parameters
            settings = ControllerSettings(Kp=p["Kp"], Kv=p["Kv"], feedforward=p["feedforward"],
                                          feedback=p["feedback"], feedforward_lead=p["feedforward_lead"])
            try:
                self._controller = PayloadController(self._reference, settings, lead=p["feedforward_lead"],
                                                     payload_mass=p["payload_mass"],
                                                     estimation=p["payload_estimation"])
            except ValueError as exc:
                self._error_once(f"outputs unavailable: {exc}")
                return None
            if self._estimator_state is not None:
                self._controller.set_state(self._estimator_state)
        return self._controller

    def _compute_outputs(self) -> np.ndarray:
        """[tau, q_ref, tip_ref] at the current time and inputs, computed once per change; NaN where
        unavailable (the reason is logged once)."""
        if not self._ready() or self._built_controller() is None:
            return self._unavailable()
        t = self._trajectory_time()
        joints = self._inputs[:2 * self.n_links].tolist()
        if math.isfinite(sum(joints)) or all(map(math.isfinite, joints)):  # the sum first: one test when all are
            try:  # into the fast-exchange block, served from there without a copy
                return self._controller.output_vector(t, *self._joint_state(t), self._fx.outputs)
            except Exception as exc:
                self._error_once(f"tau at t = {self._time:.6g} s failed: {type(exc).__name__}: {exc}")
        else:
            bad = [f"{name}[{i + 1}] = {v!r}" for name, values in (("q", self.q), ("dq", self.dq))
                   for i, v in enumerate(values.tolist()) if not math.isfinite(v)]
            self._error_once(f"tau at t = {self._time:.6g} s not computed: input {', '.join(bad)} not finite")
        try:
            return self.pack(PayloadControllerOutputs(np.full(self.n_links, math.nan), *self._controller.references(t),
                                                      np.array([self._controller.estimate])))
        except Exception as exc:
            self._error_once(f"reference at t = {t!r} s failed: {type(exc).__name__}: {exc}")
            return self._unavailable()

    def _unavailable(self) -> np.ndarray:
        return np.full(self._n_outputs, math.nan)

    def _trajectory_time(self) -> float:
        """The controller's time on the trajectory's clock: the trajectory starts at the experiment's start."""
        return self._time - self._t0 + self._t_start + self.parameters["time_offset"]

    def _joint_state(self, t):
        """(q, dq) for Eq. 8 at t: the inputs, or the state predicted from them if they are a step old."""
        if not self._inputs_one_step_old():
            return self.q, self.dq
        return self._delay_compensator().current_state(t, self._last_step, self.q, self.dq, self._held_tau)

    def _inputs_one_step_old(self) -> bool:
        """Whether q, dq are of the previous communication point: as input_delay_steps says, else as
        measurement_time says (current where it fits neither; logged once)."""
        if self._held_tau is None:  # before the first step the inputs are the initial state
            return False
        mode = self.parameters["input_delay_steps"]
        if mode != -1:
            return mode == 1
        if not self._stamp_set:
            self._info_once("unknown age", "measurement_time is not connected: q, dq are taken as current "
                            "(connect the plant's measurement_time output to this input, or set input_delay_steps)")
            return False
        stamp = float(self.measurement_time[0])
        age = self._time - stamp
        tolerance = AGE_TOLERANCE * self._last_step
        if abs(age) <= tolerance:
            return False
        if abs(age - self._last_step) <= tolerance:
            self._info_once("one step old", f"q, dq are one step old (measurement_time = {stamp!r} s at the "
                            f"controller's time {self._time!r} s): the joint state is predicted to its time")
            return True
        self._info_once("unknown age", f"measurement_time = {stamp!r} s fits neither the controller's time "
                        f"{self._time!r} s nor the step before: q, dq are taken as current (connect the plant's "
                        f"measurement_time output to this input, or set input_delay_steps)")
        return False

    def _delay_compensator(self) -> DelayCompensator:
        # built when a master one step behind is first seen: a Gauss-Seidel master never needs its model
        if self._compensator is None:
            nominal, trajectory = self._nominal_trajectory
            self._compensator = DelayCompensator(build_model(nominal), TrajectoryInterpolator(trajectory))
        return self._compensator

    def _info_once(self, key, msg):
        if key not in self._reported:
            self._reported.add(key)
            self.rep.info(msg)

    # ------------------------------------------------------------------------------------ FMI hooks
    def _setup(self, start_time, stop_time, tolerance):
        self._t0 = self._time = start_time
        self._outputs = None
        self._reset_delay_tracking()
        if self._compensator is not None:
            self._compensator.restore(())
        return True

    def _enter_initialisation(self):
        self.rep.info(f"flexarm {flexarm.__version__} from {flexarm.__name__}")
        return self._load_trajectory()

    def _load_trajectory(self):
        index = self.parameters["trajectory_index"]
        baked = self._baked[index]
        path = os.path.join(self.resources, baked["trajectory"])
        try:
            nominal = ArmParameters.from_dict(self.build["nominal_arm"])
            trajectory = load_trajectory(path, expected_arm=nominal)
            members = [trajectory]
            if baked["payload_family"]:
                members += load_family(os.path.join(self.resources, baked["payload_family"]), nominal)
            self._reference = PayloadFamily(members)
            # the one-step prediction for masters one step behind runs on the nominal model and the
            # nominal trajectory's elastic state (it corrects itself by the last prediction's miss)
            self._nominal_trajectory, self._compensator = (nominal, trajectory), None
            self._controller = self._outputs = None
            self._init_error = None
            self._t_start = trajectory.t_start
            self.rep.info(f"trajectory {index} ({baked['path']}) {path} loaded: [{trajectory.t_start}, "
                          f"{trajectory.t_end}] s, "
                          f"{len(trajectory.times)} samples, arm hash {nominal.parameter_hash()[:16]}; payload "
                          f"family {self._reference.payloads.tolist()} kg")
        except TrajectoryFileError as exc:
            self._reference = self._outputs = None
            self._init_error = f"trajectory not loaded: {exc}"
            return self.rep.error(self._init_error)
        except Exception as exc:
            self._reference = self._outputs = None
            self._init_error = f"trajectory not loaded: {type(exc).__name__}: {exc}"
            return self.rep.error(self._init_error)
        return True

    def _exit_initialisation(self):
        if self._init_error:
            return self.rep.error(self._init_error)
        if self._reference is None and not self._rejected:  # trajectory_index set again in initialisation mode
            return self._load_trajectory()
        return True

    def _fmu_time(self):
        return self._time

    def _step(self, current_time, step_size):
        if self._rejected or self._reference is None:
            return self.rep.error("doStep refused: " + ("; ".join(self._rejected.values()) if self._rejected
                                                         else self._init_error or "not initialised"))
        if self._tau_read is None:  # not read at this point: the plant holds what it would have read
            self._tau_read = self._output_array()[:self.n_links].copy()
        self._held_tau, self._last_step, self._tau_read = self._tau_read, float(step_size), None
        if self._built_controller() is None:
            return self.rep.error("doStep refused: the controller could not be set up (see the log)")
        self._time = float(current_time) + float(step_size)
        self._outputs = None
        return True

    # ------------------------------------------------------------------------------------ FMU state
    def _save(self):
        predictions = self._compensator.state() if self._compensator is not None else ()
        return {"time": np.array([self._time]), "t0": np.array([self._t0]), "stamp_set": np.array([self._stamp_set]),
                "last_step": np.array([math.nan if self._last_step is None else self._last_step]),
                "tau_read": self._tau_read, "held_tau": self._held_tau,
                "prediction_times": np.array([time for time, _ in predictions], float),
                "prediction_q": np.array([p.q for _, p in predictions], float).reshape(-1, self.n_links),
                "prediction_dq": np.array([p.dq for _, p in predictions], float).reshape(-1, self.n_links),
                **self._estimator_records()}

    def _estimator_records(self) -> dict:
        state = self._controller.get_state() if self._controller is not None else self._estimator_state
        return {ESTIMATOR_PREFIX + name: value for name, value in state_record(state).items()}

    def _restore(self, values):
        times = [values["time"], values["t0"], values["last_step"]]
        if not all(isinstance(t, np.ndarray) and t.dtype.kind == "f" and t.shape == (1,) for t in times) \
                or not np.isfinite(times[0]).all() or not np.isfinite(times[1]).all():
            raise ValueError(f"time, t0, last_step = {times!r} are not numbers")
        stamp_set = values["stamp_set"]
        if not (isinstance(stamp_set, np.ndarray) and stamp_set.dtype.kind == "b" and stamp_set.shape == (1,)):
            raise ValueError(f"stamp_set = {stamp_set!r} is not one Boolean")
        n = self.n_links
        torques = [values["tau_read"], values["held_tau"]]
        if not all(t is None or (isinstance(t, np.ndarray) and t.dtype.kind == "f" and t.shape == (n,))
                   for t in torques):
            raise ValueError(f"tau_read, held_tau = {torques!r} are not None or {n} numbers")
        stamps, pq, pdq = values["prediction_times"], values["prediction_q"], values["prediction_dq"]
        if not all(isinstance(a, np.ndarray) and a.dtype.kind == "f" for a in (stamps, pq, pdq)) \
                or pq.size != stamps.size * n or pdq.size != stamps.size * n:
            raise ValueError(f"{stamps.size} prediction times with {pq.size} / {pdq.size} joint values "
                             f"({n} links)")
        estimator = state_from_record({name[len(ESTIMATOR_PREFIX):]: value for name, value in values.items()
                                       if name.startswith(ESTIMATOR_PREFIX)}, n, self.parameters["payload_estimation"])
        if self._mode != glue.INSTANTIATED and self._reference is None and not self._load_trajectory():
            raise ValueError(self._init_error)
        self._time, self._t0 = float(times[0][0]), float(times[1][0])
        self._last_step = None if math.isnan(times[2][0]) else float(times[2][0])
        self._stamp_set = bool(stamp_set[0])
        self._tau_read, self._held_tau = (None if t is None else t.copy() for t in torques)
        if stamps.size:
            self._delay_compensator().restore(list(zip(stamps.tolist(), zip(pq.reshape(-1, n), pdq.reshape(-1, n)))))
        elif self._compensator is not None:
            self._compensator.restore(())
        self._estimator_state = estimator

