"""The acceptance figures of a stage-1 trajectory, computed once for every report of them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..baseline import rigid_inverse_trajectory
from ..model import build_model, tip_deflections, tip_position
from .learning import internal_dynamics_poles
from .replay import open_loop_replay, trajectory_inversion_model


@dataclass(frozen=True)
class Stage1Figures:
    """What a stage-1 trajectory achieves, on the nominal nodal model of its arm (``trajectory.arm``)."""

    residual: float  # max |Eq. 5 elastic rows| / max |their inertial terms| (from the metadata)
    ilc_trials: int  # learning trials, all exact-tip corrections (from the metadata)
    tip_error_m: float  # max |exact FEM tip - reference| along the grid
    window_end_elastic: float  # max |q_f| at the first and the last sample
    window_s: tuple[float, float]  # (t_start, t_end)
    max_joint_acceleration: float  # max_t |q_rd''(t)| (rad/s^2; the paper assumes c = 7)
    tip_deflection_max_m: np.ndarray  # (n,) max_t |w_i(L_i)| per link
    max_deflection_ratio: float  # max over links of tip_deflection_max_m / L_i
    unstable_poles: int  # eigenvalues of Eq. 6 linearised at rest at the first sample (nodal model, Gamma)
    stable_poles: int
    replay_tip: np.ndarray | None = None  # (N, 2) tip when tau_ff alone drives the inversion model
    replay_error_m: float | None = None  # max tip error of that replay
    rigid_error_m: float | None = None  # max tip error of the rigid-inverse baseline replayed the same way


def stage1_figures(trajectory, path=None, *, replays: bool = True) -> Stage1Figures:
    """The acceptance figures of ``trajectory``; with ``replays``, also the open-loop replays of its tau_ff and
    of the rigid-inverse baseline for ``path`` (the trajectory's reference) on its inversion model."""
    arm = trajectory.arm
    model = build_model(arm)
    q = np.concatenate([trajectory.q_rd, trajectory.q_f], axis=1)
    deflection = np.abs(tip_deflections(model, q)).max(axis=0)
    poles = internal_dynamics_poles(model, trajectory.q_rd[0])
    replay = {}
    if replays:
        if path is None:
            raise ValueError("the replays need the trajectory's path")
        inversion = trajectory_inversion_model(trajectory)
        replay_tip, replay_error = open_loop_replay(inversion, trajectory)
        rigid = rigid_inverse_trajectory(arm, path, trajectory.times, trajectory.metadata["dls_damping_m"])
        _, rigid_error = open_loop_replay(inversion, rigid)
        replay = {"replay_tip": replay_tip, "replay_error_m": float(replay_error.max()),
                  "rigid_error_m": float(rigid_error.max())}
    return Stage1Figures(
        residual=trajectory.metadata["ilc"]["residual"], ilc_trials=trajectory.metadata["ilc"]["trials"],
        tip_error_m=float(np.linalg.norm(tip_position(model, q) - trajectory.tip_desired, axis=1).max()),
        window_end_elastic=max(float(np.abs(trajectory.q_f[0]).max(initial=0.0)),
                               float(np.abs(trajectory.q_f[-1]).max(initial=0.0))),
        window_s=(trajectory.t_start, trajectory.t_end),
        max_joint_acceleration=float(np.linalg.norm(trajectory.q_rd_ddot, axis=1).max()),
        tip_deflection_max_m=deflection, max_deflection_ratio=float((deflection / model.lengths).max()),
        unstable_poles=int((poles.real > 0).sum()), stable_poles=int((poles.real < 0).sum()), **replay)
