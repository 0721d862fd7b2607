"""The stage-1 trajectory read at any time: linear interpolation on its uniform grid, packed for the control loop.

:class:`TrajectoryInterpolator` gives the same values as ``Trajectory.interpolate(t)`` (linear on the uniform
grid, exact at the samples, held outside the window where the trajectory is at rest) with the arrays packed
once, so one call in the control loop costs one row blend instead of nine dict entries. Its grid arithmetic
is ``flexarm.trajectory.grid_index``, the function behind ``Trajectory.sample_index``, so both give the same
numbers (tested).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .compiled import compiled_kernel
from .trajectory import Trajectory, grid_index

__all__ = ["TrajectorySample", "TrajectoryInterpolator", "interpolator", "grid_row"]


class TrajectorySample(NamedTuple):
    """Trajectory values at one time (1-D arrays)."""

    q_rd: np.ndarray
    q_rd_dot: np.ndarray
    q_rd_ddot: np.ndarray
    q_f: np.ndarray
    q_f_dot: np.ndarray
    q_f_ddot: np.ndarray
    tau_ff: np.ndarray
    tip_desired: np.ndarray


_FIELDS = TrajectorySample._fields


class TrajectoryInterpolator:
    """Linear interpolation of a :class:`Trajectory` on its uniform grid (exact at the grid points).

    Outside [t_start, t_end] the first / last sample is held. ``packed`` holds every field side by side in
    :class:`TrajectorySample` order (one row per sample), read with the compiled :func:`grid_row`.
    """

    def __init__(self, trajectory: Trajectory):
        if np.ndim(trajectory.times) != 1 or len(trajectory.times) < 2:
            raise ValueError("trajectory needs at least two samples")
        trajectory.check_time_grid()  # the row blend relies on it
        self.trajectory = trajectory
        self.t_start = float(trajectory.t_start)
        self.step = float(trajectory.step)
        arrays = [np.asarray(getattr(trajectory, name), float).reshape(len(trajectory.times), -1)
                  for name in _FIELDS]
        widths = [a.shape[1] for a in arrays]
        edges = np.concatenate([[0], np.cumsum(widths)])
        self._slices = [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]
        self.packed = np.ascontiguousarray(np.concatenate(arrays, axis=1))
        self.n_joints = widths[0]
        self.n_elastic = widths[3]

    def row(self, t: float) -> np.ndarray:
        """Every field at time t, packed in :class:`TrajectorySample` order (one 1-D array)."""
        if not math.isfinite(t):
            raise ValueError(f"t = {t!r} must be a finite time (s)")
        out = np.empty(self.packed.shape[1])
        grid_row(self.packed, self.t_start, self.step, float(t), out)
        return out

    def __call__(self, t: float) -> TrajectorySample:
        row = self.row(t)
        return TrajectorySample(*(row[part] for part in self._slices))


def interpolator(trajectory) -> TrajectoryInterpolator:
    """``trajectory`` itself if it is already a :class:`TrajectoryInterpolator`, else one built for it."""
    return trajectory if isinstance(trajectory, TrajectoryInterpolator) else TrajectoryInterpolator(trajectory)


@compiled_kernel
def grid_row(packed, t_start, step, t, out):
    """out = the packed samples at t: ``grid_index`` (snap within GRID_TOLERANCE of a sample, held outside
    the grid) and the same (1 - w) a + w b blend as ``Trajectory.interpolate``."""
    k, w = grid_index(t_start, step, packed.shape[0] - 1, t)
    if w == 0.0:
        out[:] = packed[k]
    else:
        for j in range(out.shape[0]):
            out[j] = (1.0 - w) * packed[k, j] + w * packed[k + 1, j]
