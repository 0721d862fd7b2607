"""RobustController: the Eq. 8 robust control law with the stage-1 feedforward as an FMI 2.0 slave.

Thin adapter: the law is ``flexarm.controller.ArmController`` (the component the in-process loop steps), the
variables are the table ``interface.CONTROLLER``, the FMI glue is ``glue``. The stage-1 trajectory is baked
into ``resources/trajectory.npz`` and loaded with ``flexarm.trajectory.load_trajectory`` at initialisation
(checked against the nominal arm), with the payload family's other members from
``resources/payload_family.npz``: the law is ``flexarm.payload.PayloadController``, the feedforward scheduled on
``payload_mass`` or its online estimate (at the nominal payload without estimation: the ArmController of the
trajectory itself, the paper's robust controller). tau is direct feedthrough: it is computed from the inputs q, dq set last
whenever it is read, at the controller's current time (+ time_offset), with the same feedforward lead as
``flexarm.simulate.simulate_closed_loop`` (half the DefaultExperiment step).
"""

from __future__ import annotations

import math
import os

import numpy as np

import flexarm
from flexarm.control import ControllerSettings
from flexarm.params import ArmParameters
from flexarm.payload import PayloadController, PayloadControllerOutputs, PayloadFamily
from flexarm.trajectory import TrajectoryFileError, load_family, load_trajectory

from . import glue


class RobustController(glue.FlexarmSlave):
    ROLE = "controller"
    OUTPUTS = PayloadControllerOutputs
    REJECTED_CONSEQUENCE = "the outputs are NaN and doStep fails until a valid value is set"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.description = ("Robust control law (Eq. 8) with the stable-inversion feedforward (Eq. 7) of the "
                            "paper's circle; tau is direct feedthrough of q, dq")
        self.q, self.dq = self.input_view("q"), self.input_view("dq")
        self._t0 = self._time = float(self.build["start_time"])
        self._init_error = None
        self._reference = None  # PayloadFamily of the baked trajectories, once loaded
        self._controller = None  # PayloadController of the current parameters, built when first needed
        self._outputs = None  # [tau, q_ref, tip_ref, payload_estimate] at the current time and inputs; None = to compute
        self._estimator_state = None  # the estimator's state to resume from (FMU state), else None
        self._reported = set()

    @staticmethod
    def initial_parameters(build) -> dict:
        defaults = ControllerSettings()
        return {"Kp": float(defaults.Kp), "Kv": float(defaults.Kv), "feedforward": True, "feedback": True,
                "time_offset": 0.0, "feedforward_lead": float(defaults.lead(build["step_size"])),
                "payload_mass": float(build["nominal_arm"]["payload_mass"]), "payload_estimation": False}

    def initial_inputs(self, build):
        return np.concatenate([np.array(build["q0"], float), np.zeros(self.n_links)])

    # ------------------------------------------------------------------------------------ glue hooks
    def _inputs_changed(self):
        self._outputs = None

    def _parameters_changed(self):
        self._controller = self._outputs = None
        self._estimator_state = None  # a new controller starts its estimate from payload_mass

    def _output_array(self):
        if self._outputs is None:
            self._outputs = self._compute_outputs()
        return self._outputs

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

    def _compute_outputs(self) -> np.ndarray:
        """[tau, q_ref, tip_ref] at the current time and inputs, computed once per change; NaN where
        unavailable (the reason is logged once)."""
        n = self.n_links
        nan = np.full(n, math.nan)
        unavailable = PayloadControllerOutputs(nan, nan, np.full(2, math.nan), np.full(1, math.nan))
        if not self._ready():
            return self.pack(unavailable)
        p = self.parameters
        if self._controller is None:
            settings = ControllerSettings(Kp=p["Kp"], Kv=p["Kv"], feedforward=p["feedforward"],
                                          feedback=p["feedback"], feedforward_lead=p["feedforward_lead"])
            try:
                self._controller = PayloadController(self._reference, settings, lead=p["feedforward_lead"],
                                                     payload_mass=p["payload_mass"],
                                                     estimation=p["payload_estimation"])
            except ValueError as exc:
                self._error_once(f"outputs unavailable: {exc}")
                return self.pack(unavailable)
            if self._estimator_state is not None:
                self._controller.set_state(self._estimator_state)
        t = self._time + p["time_offset"]
        if all(map(math.isfinite, self._inputs.tolist())):
            try:
                return self.pack(self._controller.outputs(t, self.q, self.dq))
            except Exception as exc:
                self._error_once(f"tau at t = {self._time:.6g} s failed: {type(exc).__name__}: {exc}")
        else:
            bad = [f"{name}[{i + 1}] = {v!r}" for name, values in (("q", self.q), ("dq", self.dq))
                   for i, v in enumerate(values.tolist()) if not math.isfinite(v)]
            self._error_once(f"tau at t = {self._time:.6g} s not computed: input {', '.join(bad)} not finite")
        try:
            return self.pack(PayloadControllerOutputs(nan, *self._controller.references(t),
                                                      np.array([self._controller.estimate])))
        except Exception as exc:
            self._error_once(f"reference at t = {t!r} s failed: {type(exc).__name__}: {exc}")
            return self.pack(unavailable)

    # ------------------------------------------------------------------------------------ FMI calls
    def setup_experiment(self, start_time, stop_time, tolerance):
        self._t0 = self._time = float(start_time)
        self._outputs = None

    def enter_initialization_mode(self):
        self.rep.info(f"flexarm {flexarm.__version__} from {flexarm.__name__}")
        path = os.path.join(self.resources, self.build["trajectory"])
        try:
            nominal = ArmParameters.from_dict(self.build["nominal_arm"])
            trajectory = load_trajectory(path, expected_arm=nominal)
            members = [trajectory]
            if self.build.get("payload_family"):
                members += load_family(os.path.join(self.resources, self.build["payload_family"]), nominal)
            self._reference = PayloadFamily(members)
            self._controller = self._outputs = None
            self._init_error = None
            self.rep.info(f"trajectory {path} loaded: [{trajectory.t_start}, {trajectory.t_end}] s, "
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

    def exit_initialization_mode(self):
        if self._init_error:
            return self.rep.error(self._init_error)
        return True

    def do_step(self, current_time, step_size):
        bad = glue.check_step(current_time, step_size)
        if bad:
            return self.rep.error(f"doStep refused: {bad}")
        if self._rejected or self._reference is None:
            return self.rep.error("doStep refused: " + ("; ".join(self._rejected.values()) if self._rejected
                                                         else self._init_error or "not initialised"))
        self._output_array()  # the estimator takes the evidence of this instant (a master may not have read tau)
        if self._controller is None:
            return self.rep.error("doStep refused: the controller could not be set up (see the log)")
        self._time = float(current_time) + float(step_size)
        self._outputs = None
        return True

    # ------------------------------------------------------------------------------------ FMU state
    def _get_fmu_state(self):
        estimator = self._controller.get_state() if self._controller is not None else self._estimator_state
        return {**self._common_state(), "time": self._time, "t0": self._t0, "estimator": estimator}

    def _set_fmu_state(self, state):
        self._restore_common_state(state)
        self._time, self._t0 = state["time"], state["t0"]
        self._parameters_changed()
        self._estimator_state = state["estimator"]
