"""The kinematics on a ``flexarm.model.Model``: the frames and the exact tip of the deformed arm, the modified
joint angles of Eq. 1 and the approximate tip of Eq. 2."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .kernels import _frames

if TYPE_CHECKING:
    from .model import Model


def frames(model: Model, q):
    """Joint positions and exact tip, shape (..., n+1, 2), and frame angles theta_i, shape (..., n)."""
    q = np.asarray(q, float)
    batch = np.ascontiguousarray(q.reshape(-1, model.n_dof))
    origins = np.empty((batch.shape[0], model.n_links + 1, 2))
    angles = np.empty((batch.shape[0], model.n_links))
    _frames(batch, model.lengths, model.tip_deflection, model.tip_slope, model.foreshortening_tip,
            model.kernel.quadratic, origins, angles)
    return origins.reshape(q.shape[:-1] + origins.shape[1:]), angles.reshape(q.shape[:-1] + (model.n_links,))


def tip_position(model: Model, q) -> np.ndarray:
    """Exact end-effector position from joint angles and FEM deformation, shape (..., 2)."""
    return frames(model, q)[0][..., -1, :]


def modified_joint_angles(model: Model, q) -> np.ndarray:
    """y = q_r + Gamma q_f (Eq. 1)."""
    q = np.asarray(q, float)
    return q[..., model.rigid] + q[..., model.elastic] @ model.gamma.T


def joint_angles_from_modified(model: Model, y, qf) -> np.ndarray:
    """Inverse of Eq. 1: q_r = y - Gamma q_f."""
    return np.asarray(y, float) - np.asarray(qf, float) @ model.gamma.T


def approximate_tip(model: Model, y) -> np.ndarray:
    """r(y) of Eq. 2 with absolute chord angles Y = cumsum(y)."""
    big_y = np.cumsum(np.asarray(y, float), axis=-1)
    return np.stack([(model.lengths * np.cos(big_y)).sum(-1), (model.lengths * np.sin(big_y)).sum(-1)], -1)


def tip_deflections(model: Model, q) -> np.ndarray:
    """Elastic tip deflection w_i(L_i) of each link (m), shape (..., n)."""
    return np.asarray(q, float)[..., model.elastic] @ model.tip_deflection_map.T
