"""Rigid-inverse baseline: the trajectory a controller designed on the rigid arm would follow.

The joint path is the rigid inverse kinematics of the tip path (q_rd = y of ``flexarm.ik.inverse_kinematics``,
no elastic coordinates, q_f = 0 of width 0) and the feedforward torque is the rigid computed torque of the
n_e = 0 model with the same links, tau = M(q) q'' + V(q, q') (+ g(q)). It is what Eq. 8 reduces to when the
links are assumed rigid, and the reference point the stable-inversion design is compared against.
"""

from __future__ import annotations

import numpy as np

from .ik import DEFAULT_DAMPING, inverse_kinematics
from .model import build_model, dynamics_terms
from .paths import path_metadata
from .params import ArmParameters
from .trajectory import Trajectory, make_metadata

__all__ = ["rigid_inverse_trajectory"]


def rigid_inverse_trajectory(params: ArmParameters, path, times, damping: float = DEFAULT_DAMPING) -> Trajectory:
    """Rigid-arm joint trajectory and computed torque for the tip ``path`` (the circle or any path of
    ``flexarm.paths``) at ``times`` (uniform grid, s).

    ``params`` gives the links (and payload, normally 0 for a nominal design); ``n_elements`` is replaced by 0.
    """
    times = np.asarray(times, float)
    rigid = params.replace(n_elements=0)
    model = build_model(rigid)
    ik = inverse_kinematics(rigid.lengths, path, times, damping=damping)
    M, V, G = dynamics_terms(model, ik.y, ik.y_dot)
    tau = np.einsum("kij,kj->ki", M, ik.y_ddot) + V + G
    empty = np.zeros((times.size, 0))
    metadata = make_metadata(
        rigid, duration_s=path.duration, **path_metadata(path), dls_damping_m=float(damping),
        ilc={"settings": {}, "trials": 0, "residual": 0.0},
        window_s={"pre": max(0.0, -float(times[0])), "post": max(0.0, float(times[-1]) - path.duration)},
        kind="rigid_inverse", ik_residual_max_m=float(ik.residual.max()))
    return Trajectory(times=times, q_rd=ik.y.copy(), q_rd_dot=ik.y_dot.copy(), q_rd_ddot=ik.y_ddot.copy(),
                      q_f=empty, q_f_dot=empty.copy(), q_f_ddot=empty.copy(), y=ik.y.copy(), tau_ff=tau,
                      tip_desired=path.evaluate(times).position, metadata=metadata)
