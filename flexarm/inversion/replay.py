"""Replay of a stage-1 trajectory: its inversion model, and tau_ff driving a model open loop."""

from __future__ import annotations

import numpy as np

from ..integrator import advance, initial_state
from ..model import tip_position
from ..trajectory import Trajectory
from .outputs import InversionModel, inversion_model

def trajectory_inversion_model(trajectory: Trajectory) -> InversionModel:
    """The inversion model a trajectory was computed on (from its metadata; nodal for older files)."""
    record = trajectory.metadata.get("inversion", {})
    return inversion_model(trajectory.arm, record.get("fixed_interface_modes"), record.get("gamma_slope_weight"),
                           record.get("output", "modified"))


def open_loop_replay(model, trajectory: Trajectory):
    """Exact tip position and its error norm (m) at every sample when ``model`` is driven by tau_ff alone,
    with no feedback.

    ``model`` is a ``Model`` (the nodal FEM: it starts from the file's first state, or its rigid part only if
    the model has another mesh) or an ``InversionModel`` (it starts from the file's state in its own
    coordinates). The plant holds the mid-step torque over each step, which cancels the h/2 lag of a
    zero-order hold."""
    qf, qf_dot = trajectory.q_f[0], trajectory.q_f_dot[0]
    if isinstance(model, InversionModel):
        if qf.size == model.basis.shape[0]:  # else (a rigid-inverse file) only the rigid part is used
            qf, qf_dot = model.from_nodal(trajectory.q_f[:1])[0], model.from_nodal(trajectory.q_f_dot[:1])[0]
        model = model.model
    q0 = np.concatenate([trajectory.q_rd[0], qf])
    qd0 = np.concatenate([trajectory.q_rd_dot[0], qf_dot])
    if model.n_dof != q0.size:
        q0, qd0 = q0[: model.n_links], None
    state = initial_state(model, q0, qd0, trajectory.tau_ff[0], time=trajectory.t_start)
    tips = np.empty((trajectory.times.size, 2))
    tips[0] = tip_position(model, state.q)
    held = 0.5 * (trajectory.tau_ff[1:] + trajectory.tau_ff[:-1])
    for k, tau in enumerate(held, 1):
        state = advance(model, state, tau, trajectory.step)
        tips[k] = tip_position(model, state.q)
    return tips, np.linalg.norm(tips - trajectory.tip_desired, axis=1)
