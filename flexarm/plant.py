"""The arm as a sampled-data component: joint torques in, held over each step; joint states and the exact tip out.

This is what the plant FMU adapts to FMI and what the in-process closed loop steps, so the two differ only by
the FMI layer. It holds the constant ``Model`` and the integrator state (``flexarm.integrator.advance`` over
whatever step is asked); the joint measurement is a view of that state, the full outputs are computed when
first asked for, once per state.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .integrator import IntegratorSettings, PlantState, advance, initial_state
from .kernels import plant_output_vector
from .model import Model

__all__ = ["JointState", "PlantOutputs", "ArmPlant"]


class JointState(NamedTuple):
    """What the joint encoders measure."""

    q: np.ndarray  # joint angles q_r (rad, relative)
    dq: np.ndarray  # joint rates (rad/s)


class PlantOutputs(NamedTuple):
    """Everything the plant reports at one instant (what the plant FMU outputs)."""

    q: np.ndarray  # joint angles q_r (rad, relative)
    dq: np.ndarray  # joint rates (rad/s)
    tip: np.ndarray  # exact FEM end-effector (x, y) (m)
    y: np.ndarray  # modified joint angles of Eq. 1 (rad)
    w_tip: np.ndarray  # elastic tip deflection of each link (m)


class ArmPlant:
    """The FEM arm of ``model`` from rest at ``q0`` (joint angles, or every coordinate including q_f) at
    ``time`` (s)."""

    def __init__(self, model: Model, q0, settings: IntegratorSettings | None = None, time: float = 0.0,
                 sensors=None):
        self.model = model
        self.settings = settings or IntegratorSettings()
        self.sensors = sensors  # flexarm.sensors.NoisySensors, or None: the joint encoders only
        self._output_arguments = (model.gamma, model.tip_deflection_map, model.lengths, model.tip_deflection,
                                  model.tip_slope, model.foreshortening_tip, model.kernel.quadratic)
        self.restore(initial_state(model, q0, time=time))

    def restore(self, state: PlantState) -> None:
        """Continue from ``state`` (a copy of one this plant had)."""
        self.state = state
        self._measurement = self._outputs = self._output_vector = self._readings = None

    def step(self, tau, h: float) -> None:
        """Advance over h with tau held. ValueError (bad tau or h) or IntegratorError leave the plant as it was."""
        self.restore(advance(self.model, self.state, tau, h, self.settings))

    # These are read from the state when first asked for, once per state; their arrays are views of it or new,
    # never written (advance returns a new state), so they stay valid after later steps.
    @property
    def measurement(self) -> JointState:
        if self._measurement is None:
            n = self.model.n_links
            self._measurement = JointState(self.state.q[:n], self.state.qd[:n])
        return self._measurement

    @property
    def readings(self):
        """The strain gauges' and the tip accelerometer's sample at this state (``flexarm.sensors``), None
        without sensors; one noise draw per state."""
        if self._readings is None and self.sensors is not None:
            self._readings = self.sensors.read(self.state.q, self.state.qd, self.state.qdd)
        return self._readings

    @property
    def outputs(self) -> PlantOutputs:
        if self._outputs is None:
            n = self.model.n_links
            flat = self.output_vector
            self._outputs = PlantOutputs(flat[:n], flat[n:2 * n], flat[2 * n:2 * n + 2], flat[2 * n + 2:3 * n + 2],
                                         flat[3 * n + 2:])
        return self._outputs

    @property
    def output_vector(self) -> np.ndarray:
        """The fields of ``outputs`` end to end (4 n + 2 values, ``write_outputs``; read-only)."""
        if self._output_vector is None:
            flat = self.write_outputs(np.empty(4 * self.model.n_links + 2))
            flat.flags.writeable = False
            self._output_vector = flat
        return self._output_vector

    def write_outputs(self, out: np.ndarray) -> np.ndarray:
        """The fields of ``outputs`` end to end written into ``out`` (4 n + 2 float64 values) and returned, in one
        compiled call: what the plant FMU serves from its output block."""
        if out.shape != (4 * self.model.n_links + 2,) or out.dtype != np.float64:
            raise ValueError(f"out must be {4 * self.model.n_links + 2} float64 values, got {out.shape} {out.dtype}")
        plant_output_vector(self.state.q, self.state.qd, *self._output_arguments, out)
        return out
