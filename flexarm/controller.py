"""The Eq. 8 controller as a sampled-data component: measured joint states in, torque and references out.

This is what the controller FMU adapts to FMI and what the in-process closed loop steps, so the two differ
only by the FMI layer. It holds the nominal model, the stage-1 trajectory (packed for interpolation), the
gains and switches, and the feedforward lead (``flexarm.control_law``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .control_law import ControllerSettings, _gain_vectors, eq8_output_vector
from .interpolation import interpolator
from .model import Model

__all__ = ["ControllerOutputs", "ArmController"]


class ControllerOutputs(NamedTuple):
    """The controller's outputs at one instant."""

    tau: np.ndarray  # joint torques of Eq. 8 (N.m)
    q_ref: np.ndarray  # desired joint angles q_rd (rad)
    tip_ref: np.ndarray  # end-effector reference (x, y) (m)


class ArmController:
    """Eq. 8 on ``nominal_model`` along ``trajectory`` (a Trajectory or a TrajectoryInterpolator).

    ``lead`` (s): how far ahead the feedforward terms are read (see ``flexarm.control_law``); None means
    ``settings.lead()``."""

    def __init__(self, nominal_model: Model, trajectory, settings: ControllerSettings = ControllerSettings(),
                 lead: float | None = None):
        self.model = nominal_model
        self.reference = interpolator(trajectory)
        n, m = nominal_model.n_links, nominal_model.n_elastic
        if self.reference.n_joints != n or self.reference.n_elastic != m:
            raise ValueError(f"trajectory has {self.reference.n_joints} joints and {self.reference.n_elastic} "
                             f"elastic coordinates, the nominal model {n} and {m} "
                             f"(n_elements = {nominal_model.params.n_elements})")
        self.settings = settings
        self.lead = settings.lead() if lead is None else float(lead)
        # output_vector's constant arguments of the compiled law (the settings are frozen)
        self._trajectory_arguments = (self.reference.packed, self.reference.t_start, self.reference.step)
        self._law_arguments = (*_gain_vectors(settings.Kp, settings.Kv, n), settings.feedforward, settings.feedback,
                               settings.predict_state, settings.feedforward_state == "reference")

    def references(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(q_ref, tip_ref) at time t (s)."""
        row = self.reference.row(t)  # TrajectorySample order: q_rd first, tip_desired last
        return row[:self.model.n_links], row[-2:]

    def outputs(self, t: float, q, dq) -> ControllerOutputs:
        """Eq. 8 at time t for the measured joint angles q and rates dq, and the references at t
        (``output_vector`` split into its fields)."""
        n = self.model.n_links
        flat = self.output_vector(t, np.ascontiguousarray(q, float), np.ascontiguousarray(dq, float),
                                  np.empty(2 * n + 2))
        return ControllerOutputs(flat[:n], flat[n:2 * n], flat[2 * n:])

    def output_vector(self, t: float, q: np.ndarray, dq: np.ndarray, out: np.ndarray) -> np.ndarray:
        """The fields of ``outputs`` end to end (tau, q_ref, tip_ref: 2 n + 2 values) written into ``out`` and
        returned, in one compiled call (``flexarm.control_law.control_terms``'s torque and reference). q, dq, out:
        float64 arrays (what the controller FMU serves from its input and output blocks)."""
        n = self.model.n_links
        if not (q.shape == dq.shape == (n,) and out.shape == (2 * n + 2,)
                and q.dtype == dq.dtype == out.dtype == np.float64):
            raise ValueError(f"q, dq must be {n} and out {2 * n + 2} float64 values, got {q.shape} {q.dtype}, "
                             f"{dq.shape} {dq.dtype} and {out.shape} {out.dtype}")
        if not (math.isfinite(t) and math.isfinite(self.lead)):
            raise ValueError(f"t = {t!r} s and lead = {self.lead!r} s must be finite")
        eq8_output_vector(*self._trajectory_arguments, float(t), self.lead, q, dq, *self._law_arguments, out,
                          *self.model.kernel)
        return out
