"""Delay compensation: the joint state at the current communication point predicted from a measurement one
step old.

A co-simulation master that exchanges every output after the step (libcosim, SSP in libcosim, FMU
containers in parallel mode, the fmpy master's Jacobi order) hands the controller at t_k the plant's
measurement of t_{k-1}. Eq. 8 on that stale measurement compares q(t_{k-1}) with q_rd(t_k), a tracking
error of about h q_rd' that is not there; on the paper scenario the tip error is then 1.3 mm instead of
0.3 um.

The controller knows what happened over [t_{k-1}, t_k]: the plant held the torque the controller output
at t_{k-1}. :func:`predict_joint_state` advances the nominal model (Eq. 4, the controller's own model) over
that step from the measured joints, the elastic coordinates taken from the stage-1 trajectory as in Eq. 8
(they are not measured). What the nominal model gets wrong (an unmodelled payload; the elastic state's
distance from the stage-1 solution) shows one step later as the distance between the measurement and the
prediction made for it; :class:`DelayCompensator` adds that last miss to the next prediction, so only its
change over one step is left. Measured on the paper scenario (1 ms, in-process Jacobi loop): tip error
0.315 um at 0 kg and 50.87 mm at 5 kg, the Gauss-Seidel loop's 0.315 um and 50.87 mm, where the
uncompensated Jacobi loop has 1.295 mm and 51.19 mm; without the miss correction 5 kg gives 52.39 mm.
"""

from __future__ import annotations

import math

import numpy as np

from .integrator import IntegratorSettings, advance, initial_state
from .interpolation import interpolator
from .model import Model
from .plant import JointState

__all__ = ["predict_joint_state", "DelayCompensator", "DelayCompensatedController"]


def predict_joint_state(nominal_model: Model, trajectory, t: float, q_r, qd_r, tau, h: float,
                        settings: IntegratorSettings = IntegratorSettings()) -> JointState:
    """The joint state at t + h of ``nominal_model`` started at t from the measured joints (q_r, qd_r) and the
    stage-1 elastic state q_f(t), q_f'(t) of ``trajectory``, with ``tau`` held over [t, t + h].

    ValueError for a bad tau or h and ``flexarm.integrator.IntegratorError`` if the step fails."""
    sample = interpolator(trajectory)(t)
    q0 = np.concatenate([np.asarray(q_r, float), sample.q_f])
    qd0 = np.concatenate([np.asarray(qd_r, float), sample.q_f_dot])
    state = advance(nominal_model, initial_state(nominal_model, q0, qd0, tau=tau, time=t), tau, h, settings)
    n = nominal_model.n_links
    return JointState(state.q[:n], state.qd[:n])


class DelayCompensator:
    """The current joint state from a measurement one step old: :func:`predict_joint_state` plus the miss of
    the previous prediction (the measurement now at hand minus what was predicted for its time), when that
    prediction was made for exactly that time. Its only memory is that last prediction (``state`` /
    ``restore`` for FMU state saving)."""

    def __init__(self, nominal_model: Model, trajectory):
        self.model = nominal_model
        self.reference = interpolator(trajectory)
        self.restore(())

    def current_state(self, t: float, h: float, q_r, qd_r, held_tau) -> JointState:
        """The joint state at t for (q_r, qd_r) measured at t - h, ``held_tau`` applied over [t - h, t]."""
        q_r, qd_r = np.asarray(q_r, float), np.asarray(qd_r, float)
        measured_at = t - h
        predicted = predict_joint_state(self.model, self.reference, measured_at, q_r, qd_r, held_tau, h)
        earlier = self._prediction_for(measured_at)
        # keep the one made for t - h too, so asking again at t (new parameters) gives the same estimate
        self._predictions = [p for p in self._predictions if self._same_time(p[0], measured_at)] + [(float(t), predicted)]
        if earlier is None:
            return predicted
        return JointState(predicted.q + (q_r - earlier.q), predicted.dq + (qd_r - earlier.dq))

    @staticmethod
    def _same_time(a: float, b: float) -> bool:
        return math.isclose(a, b, rel_tol=0.0, abs_tol=1e-9 * max(1.0, abs(b)))

    def _prediction_for(self, t: float):
        return next((p for time, p in self._predictions if self._same_time(time, t)), None)

    def state(self) -> tuple:
        """The kept predictions, ((time, JointState), ...): what ``restore`` takes."""
        return tuple(self._predictions)

    def restore(self, state) -> None:
        self._predictions = [(float(time), JointState(*(np.array(a, float) for a in p))) for time, p in state]


class DelayCompensatedController:
    """An ``flexarm.controller.ArmController`` for a loop whose measurement arrives one communication step
    (``step``) late: from the second call on, ``outputs(t, q, dq)`` takes (q, dq) as measured at t - step and
    evaluates Eq. 8 at t on :class:`DelayCompensator`'s estimate, with the torque this controller output at
    the previous call. The first call (t_0, where a master has passed the initial outputs before any step)
    uses the measurement as it is."""

    def __init__(self, controller, step: float):
        self.controller = controller
        self.step = float(step)
        self.compensator = DelayCompensator(controller.model, controller.reference)
        self._held_tau = None  # the torque output at the previous call: held by the plant since

    def outputs(self, t: float, q, dq):
        if self._held_tau is not None:
            q, dq = self.compensator.current_state(t, self.step, q, dq, self._held_tau)
        command = self.controller.outputs(t, q, dq)
        self._held_tau = command.tau
        return command
