"""RobustController: the Eq. 8 robust control law with the stage-1 feedforward as an FMI 2.0 slave.

Thin adapter: the law is ``flexarm.controller.ArmController`` (the component the in-process loop steps), the
variables are the table ``interface.CONTROLLER``, the FMI glue is ``glue``. The stage-1 trajectory is baked
into ``resources/trajectory.npz`` and loaded with ``flexarm.trajectory.load_trajectory`` at initialisation
(checked against the nominal arm). tau is direct feedthrough: it is computed from the inputs q, dq set last
whenever it is read, at the controller's current time (+ time_offset), with the same feedforward lead as
``flexarm.simulate.simulate_closed_loop`` (half the DefaultExperiment step).

Masters that exchange every output after the step (libcosim, Jacobi order) read tau at t_k while q, dq are
still the plant's outputs of t_{k-1}. ``input_delay_steps`` says how old the inputs are: 1 = one step, and
the controller evaluates Eq. 8 on the joint state ``flexarm.prediction.DelayCompensator`` predicts for t_k
from them and the torque the master last read (held by the plant over that step); 0 = current; -1 (default)
= detect: one step when tau is computed after a doStep before any input was set since, else current. A
Gauss-Seidel master sets q, dq before it reads tau, so it gets exactly what it got without the parameter.
"""

from __future__ import annotations

import math
import os

import numpy as np

import flexarm
from flexarm.control import ControllerSettings
from flexarm.controller import ArmController, ControllerOutputs
from flexarm.interpolation import TrajectoryInterpolator
from flexarm.model import build_model
from flexarm.params import ArmParameters
from flexarm.prediction import DelayCompensator
from flexarm.trajectory import TrajectoryFileError, load_trajectory

from . import glue


class RobustController(glue.FlexarmSlave):
    ROLE = "controller"
    OUTPUTS = ControllerOutputs
    REJECTED_CONSEQUENCE = "the outputs are NaN and doStep fails until a valid value is set"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.description = ("Robust control law (Eq. 8) with the stable-inversion feedforward (Eq. 7) of the "
                            "paper's circle; tau is direct feedthrough of q, dq")
        self.q, self.dq = self.input_view("q"), self.input_view("dq")
        self._t0 = self._time = float(self.build["start_time"])
        self._init_error = None
        self._reference = None  # TrajectoryInterpolator of the baked trajectory, once loaded
        self._nominal = None
        self._controller = None  # ArmController of the current parameters, built when first needed
        self._outputs = None  # [tau, q_ref, tip_ref] at the current time and inputs; None = to compute
        self._reported = set()
        self._compensator = None  # DelayCompensator of the nominal model and trajectory, once loaded
        self._tau_vrs = frozenset(vr for vr, v in self._variables.items() if v.signal.name == "tau")
        self._reset_delay_tracking()

    def _reset_delay_tracking(self):
        self._inputs_current = True  # q, dq set since the last doStep (or the start values before the first)
        self._last_step = None  # size of the last doStep (s): how old inputs not set since are
        self._tau_read = None  # tau as the master last read it: what the plant holds over the next step
        self._held_tau = None  # tau read before the last doStep: what the plant held over it

    @staticmethod
    def initial_parameters(build) -> dict:
        defaults = ControllerSettings()
        return {"Kp": float(defaults.Kp), "Kv": float(defaults.Kv), "feedforward": True, "feedback": True,
                "time_offset": 0.0, "feedforward_lead": float(defaults.lead(build["step_size"])),
                "input_delay_steps": -1}

    def initial_inputs(self, build):
        return np.concatenate([np.array(build["q0"], float), np.zeros(self.n_links)])

    # ------------------------------------------------------------------------------------ glue hooks
    def _inputs_changed(self):
        self._outputs = None
        self._inputs_current = True

    def _parameters_changed(self):
        self._controller = self._outputs = None

    def _output_array(self):
        if self._outputs is None:
            self._outputs = self._compute_outputs()
        return self._outputs

    def get_real(self, vrs):
        values = super().get_real(vrs)
        if not self._tau_vrs.isdisjoint(vrs):
            self._tau_read = self._output_array()[:self.n_links].copy()
        return values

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
        if not self._ready():
            return self.pack(ControllerOutputs(nan, nan, np.full(2, math.nan)))
        p = self.parameters
        if self._controller is None:
            settings = ControllerSettings(Kp=p["Kp"], Kv=p["Kv"], feedforward=p["feedforward"],
                                          feedback=p["feedback"], feedforward_lead=p["feedforward_lead"])
            self._controller = ArmController(self._nominal, self._reference, settings, lead=p["feedforward_lead"])
        t = self._time + p["time_offset"]
        if all(map(math.isfinite, self._inputs.tolist())):
            try:
                return self.pack(self._controller.outputs(t, *self._joint_state(t)))
            except Exception as exc:
                self._error_once(f"tau at t = {self._time:.6g} s failed: {type(exc).__name__}: {exc}")
        else:
            bad = [f"{name}[{i + 1}] = {v!r}" for name, values in (("q", self.q), ("dq", self.dq))
                   for i, v in enumerate(values.tolist()) if not math.isfinite(v)]
            self._error_once(f"tau at t = {self._time:.6g} s not computed: input {', '.join(bad)} not finite")
        try:
            return self.pack(ControllerOutputs(nan, *self._controller.references(t)))
        except Exception as exc:
            self._error_once(f"reference at t = {t!r} s failed: {type(exc).__name__}: {exc}")
            return self.pack(ControllerOutputs(nan, nan, np.full(2, math.nan)))

    def _joint_state(self, t):
        """(q, dq) for Eq. 8 at t: the inputs, or the state predicted from them if they are a step old."""
        mode = self.parameters["input_delay_steps"]
        late = mode == 1 or (mode == -1 and not self._inputs_current)
        if not late or self._held_tau is None:  # before the first step the inputs are the initial state
            return self.q, self.dq
        if mode == -1:
            self._info_once(f"tau read after doStep before q, dq were set: they are taken as measured one step "
                            f"({self._last_step:g} s) earlier and the joint state is predicted (input_delay_steps = -1)")
        return self._compensator.current_state(t, self._last_step, self.q, self.dq, self._held_tau)

    def _info_once(self, msg):
        if msg not in self._reported:
            self._reported.add(msg)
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
        path = os.path.join(self.resources, self.build["trajectory"])
        try:
            nominal = ArmParameters.from_dict(self.build["nominal_arm"])
            trajectory = load_trajectory(path, expected_arm=nominal)
            self._reference = TrajectoryInterpolator(trajectory)
            self._nominal = build_model(nominal)
            self._compensator = DelayCompensator(self._nominal, self._reference)
            self._controller = self._outputs = None
            self._init_error = None
            self.rep.info(f"trajectory {path} loaded: [{trajectory.t_start}, {trajectory.t_end}] s, "
                          f"{len(trajectory.times)} samples, arm hash {nominal.parameter_hash()[:16]}")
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
        self._time = float(current_time) + float(step_size)
        self._outputs = None
        self._inputs_current = False
        return True

    # ------------------------------------------------------------------------------------ FMU state
    def _save(self):
        predictions = self._compensator.state() if self._compensator is not None else ()
        return {"time": np.array([self._time]), "t0": np.array([self._t0]),
                "inputs_current": np.array([self._inputs_current]),
                "last_step": np.array([math.nan if self._last_step is None else self._last_step]),
                "tau_read": self._tau_read, "held_tau": self._held_tau,
                "prediction_times": np.array([time for time, _ in predictions], float),
                "prediction_q": np.array([p.q for _, p in predictions], float).reshape(-1, self.n_links),
                "prediction_dq": np.array([p.dq for _, p in predictions], float).reshape(-1, self.n_links)}

    def _restore(self, values):
        times = [values["time"], values["t0"], values["last_step"]]
        if not all(isinstance(t, np.ndarray) and t.dtype.kind == "f" and t.shape == (1,) for t in times) \
                or not np.isfinite(times[0]).all() or not np.isfinite(times[1]).all():
            raise ValueError(f"time, t0, last_step = {times!r} are not numbers")
        current = values["inputs_current"]
        if not (isinstance(current, np.ndarray) and current.shape == (1,)):
            raise ValueError(f"inputs_current = {current!r} is not one Boolean")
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
        if self._mode != glue.INSTANTIATED and self._reference is None and not self._load_trajectory():
            raise ValueError(self._init_error)
        self._time, self._t0 = float(times[0][0]), float(times[1][0])
        self._last_step = None if math.isnan(times[2][0]) else float(times[2][0])
        self._inputs_current = bool(current[0])
        self._tau_read, self._held_tau = (None if t is None else t.copy() for t in torques)
        if self._compensator is not None:
            self._compensator.restore(list(zip(stamps.tolist(), zip(pq.reshape(-1, n), pdq.reshape(-1, n)))))
