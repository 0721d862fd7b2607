"""PNG figures like the paper's: Figs. 3-6 (stage-1 trajectory) and Figs. 7-10 (closed-loop errors)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only, never a window
    import matplotlib.pyplot as plt

    return plt


def _joint_figure(plt, times, values, ylabel, title, path):
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for i in range(values.shape[1]):
        ax.plot(times, values[:, i], label=f"joint {i + 1}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_trajectory(trajectory, directory, replay_tip=None) -> list[Path]:
    """Figs. 3-6: tip reference (and the open-loop replay's exact tip, if given), q_rd, q_rd', q_rd''."""
    plt = _pyplot()
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(trajectory.tip_desired[:, 0], trajectory.tip_desired[:, 1], "k-", lw=2, label="reference")
    if replay_tip is not None:
        ax.plot(replay_tip[:, 0], replay_tip[:, 1], "r--", lw=1, label="exact FEM tip, open loop")
    ax.plot(*trajectory.tip_desired[0], "go", label="start / end")
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.set_title("Fig. 3: end-effector reference")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    paths = [out / "fig3_tip_path.png"]
    fig.savefig(paths[0], dpi=120)
    plt.close(fig)
    t = trajectory.times
    paths.append(_joint_figure(plt, t, trajectory.q_rd, "q_rd (rad)", "Fig. 4: joint reference position",
                               out / "fig4_joint_position.png"))
    paths.append(_joint_figure(plt, t, trajectory.q_rd_dot, "q_rd' (rad/s)", "Fig. 5: joint reference velocity",
                               out / "fig5_joint_velocity.png"))
    paths.append(_joint_figure(plt, t, trajectory.q_rd_ddot, "q_rd'' (rad/s^2)",
                               "Fig. 6: joint reference acceleration", out / "fig6_joint_acceleration.png"))
    return paths


def plot_closed_loop(result, directory, tag: str) -> list[Path]:
    """Figs. 7-10 of a ``flexarm.metrics.LoopTrace`` (in process or through the FMUs): joint tracking error,
    exact tip tracking error, and the tip path against the circle."""
    plt = _pyplot()
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    t = np.asarray(result.times)
    paths = [_joint_figure(plt, t, np.asarray(result.e_r), "e_r (rad)",
                           f"Joint tracking error ({tag})", out / f"joint_error_{tag}.png")]
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.plot(t, np.asarray(result.tip_error) * 1e3)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|tip error| (mm)")
    ax.set_title(f"End-effector tracking error ({tag})")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    paths.append(out / f"tip_error_{tag}.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(*np.asarray(result.tip_desired).T, "k-", lw=2, label="reference")
    ax.plot(*np.asarray(result.tip).T, "r--", lw=1, label="exact FEM tip")
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.set_title(f"Tip path ({tag})")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    paths.append(out / f"tip_path_{tag}.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths


def plot_payload_estimate(times, estimate, truth_kg: float, path) -> Path:
    """The online payload estimate's time history against the plant's payload (PNG at ``path``)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.plot(times, estimate, label="estimate")
    ax.axhline(truth_kg, color="k", ls="--", lw=0.8, label=f"plant payload {truth_kg:g} kg")
    ax.axhspan(0.98 * truth_kg, 1.02 * truth_kg, color="0.85", label="+-2 %")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("payload (kg)")
    ax.set_title("online payload estimate (adaptive variant)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
