"""PNG figures like the paper's: Figs. 3-6 (stage-1 trajectory) and Figs. 7-10 (closed-loop errors).

Each PNG carries its title in a ``Title`` text chunk as well (read back with :func:`figure_title`), so a
page that embeds it can say what it shows."""

from __future__ import annotations

import struct
import textwrap
import zlib
from pathlib import Path

import numpy as np

VARIANT_TITLES = {"rigid": "Rigid-inverse baseline", "feedforward": "Stable-inversion feedforward only",
                  "robust": "Robust feedback", "adaptive": "Adaptive feedforward"}
# the paper's Figs. 7-10: the robust controller's (joint error, end-effector error) without and with 5 kg
PAPER_FIGURES = {("robust", 0.0): (7, 8), ("robust", 5.0): (9, 10)}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only, never a window
    import matplotlib.pyplot as plt

    return plt


def run_title(variant: str, payload_kg: float, master: str | None = None) -> str:
    """What a closed-loop run is, in words: "Robust feedback, 5 kg payload unknown to the controller"."""
    if payload_kg == 0:
        payload = "no payload"
    elif variant == "adaptive":
        payload = f"{payload_kg:g} kg payload estimated online"
    else:
        payload = f"{payload_kg:g} kg payload unknown to the controller"
    return f"{VARIANT_TITLES.get(variant, variant)}, {payload}" + (f", {master}" if master else "")


def _png_chunks(path):
    """(type, data) of each chunk of the PNG file at ``path``."""
    data = Path(path).read_bytes()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path} is not a PNG file")
    at = 8
    while at + 8 <= len(data):
        length, kind = struct.unpack(">I4s", data[at:at + 8])
        yield kind, data[at + 8:at + 8 + length]
        at += 12 + length  # length, type, data, CRC


def figure_size(path) -> tuple[int, int]:
    """(width, height) of a PNG in pixels."""
    _, header = next(_png_chunks(path))  # IHDR comes first
    return struct.unpack(">II", header[:8])


def figure_title(path) -> str:
    """The title a figure of this module was saved with (its file name for other PNGs)."""
    for kind, data in _png_chunks(path):
        if kind == b"tEXt":  # keyword NUL Latin-1 text
            keyword, _, text = data.partition(b"\0")
            if keyword == b"Title":
                return text.decode("latin-1")
        elif kind == b"iTXt":  # keyword NUL flag method language NUL translated keyword NUL UTF-8 text
            keyword, _, rest = data.partition(b"\0")
            if keyword == b"Title":
                compressed, text = rest[0], rest[2:].split(b"\0", 2)[2]
                return (zlib.decompress(text) if compressed else text).decode("utf-8")
    return Path(path).stem


def _save(plt, fig, path, title: str) -> Path:
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120, metadata={"Title": title})
    plt.close(fig)
    return path


def _mark_motion_end(ax, motion_end):
    """A dotted vertical line where the trajectory ends and the held rest begins."""
    if motion_end is None:
        return
    ax.axvline(motion_end, color="0.35", ls=":", lw=1.2)
    ax.annotate("end of motion", xy=(motion_end, 1.0), xycoords=("data", "axes fraction"), xytext=(-3, -3),
                textcoords="offset points", ha="right", va="top", fontsize=8, color="0.25",
                bbox={"boxstyle": "square,pad=0.1", "facecolor": "white", "edgecolor": "none", "alpha": 0.8})


def _figure_title(what: str, quantity: str, paper_figure: int | None, width_in: float = 6.4) -> str:
    """The run on the first line(s), wrapped to the figure's width (~11 characters an inch at 11 pt), then
    the quantity shown."""
    run = textwrap.fill(what, int(11 * width_in))
    return f"{run}\n{quantity}" + (f" (paper Fig. {paper_figure})" if paper_figure else "")


def _joint_figure(plt, times, values, ylabel, title, path, motion_end=None):
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for i in range(values.shape[1]):
        ax.plot(times, values[:, i], label=f"joint {i + 1}")
    _mark_motion_end(ax, motion_end)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=11)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=9)
    return _save(plt, fig, path, title)


def plot_trajectory(trajectory, directory, replay_tip=None, *, motion_end=None) -> list[Path]:
    """Figs. 3-6: tip reference (and the open-loop replay's exact tip, if given), q_rd, q_rd', q_rd''.
    ``motion_end`` (s, default the trajectory's duration T from its metadata) is marked in Figs. 4-6."""
    plt = _pyplot()
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    if motion_end is None and isinstance(trajectory.metadata, dict):
        motion_end = trajectory.metadata.get("duration_s")
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(trajectory.tip_desired[:, 0], trajectory.tip_desired[:, 1], "k-", lw=2, label="reference")
    if replay_tip is not None:
        ax.plot(replay_tip[:, 0], replay_tip[:, 1], "r--", lw=1, label="exact FEM tip, open loop")
    start, end = trajectory.tip_desired[0], trajectory.tip_desired[-1]
    closed = bool(np.allclose(start, end, atol=1e-9))  # the circle returns to its start; lines and moves do not
    ax.plot(*start, "go", label="start / end" if closed else "start")
    if not closed:
        ax.plot(*end, "bs", label="end")
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    title = "Stage 1: end-effector reference path (paper Fig. 3)"
    ax.set_title(title, fontsize=11)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=9)
    paths = [_save(plt, fig, out / "fig3_tip_path.png", title)]
    t = trajectory.times
    for number, values, ylabel, quantity, name in (
            (4, trajectory.q_rd, "q_rd (rad)", "joint reference position q_rd", "fig4_joint_position"),
            (5, trajectory.q_rd_dot, "q_rd' (rad/s)", "joint reference velocity q_rd'", "fig5_joint_velocity"),
            (6, trajectory.q_rd_ddot, "q_rd'' (rad/s^2)", "joint reference acceleration q_rd''",
             "fig6_joint_acceleration")):
        paths.append(_joint_figure(plt, t, values, ylabel, f"Stage 1: {quantity} (paper Fig. {number})",
                                   out / f"{name}.png", motion_end))
    return paths


def plot_closed_loop(result, directory, tag: str, *, variant: str | None = None, payload_kg: float = 0.0,
                     master: str | None = None, motion_end=None) -> list[Path]:
    """Figs. 7-10 of a ``flexarm.metrics.LoopTrace`` (in process or through the FMUs): joint tracking error,
    exact tip tracking error, and the tip path against the circle; files named after ``tag``.

    ``variant`` and ``payload_kg`` (and ``master``, e.g. "through the FMUs (fmpy master)") title the figures
    with what they show (:func:`run_title`) and the paper's figure number where there is one; without
    ``variant`` the titles name the tag. ``motion_end`` (s): the trajectory's end, marked in the time plots."""
    plt = _pyplot()
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    what = run_title(variant, payload_kg, master) if variant else tag
    joint_figure, tip_figure = PAPER_FIGURES.get((variant, float(payload_kg)), (None, None))
    t = np.asarray(result.times)
    paths = [_joint_figure(plt, t, np.asarray(result.e_r), "e_r (rad)",
                           _figure_title(what, "joint tracking error e_r", joint_figure),
                           out / f"joint_error_{tag}.png", motion_end)]
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.plot(t, np.asarray(result.tip_error) * 1e3)
    _mark_motion_end(ax, motion_end)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|tip error| (mm)")
    title = _figure_title(what, "end-effector tracking error (exact FEM tip)", tip_figure)
    ax.set_title(title, fontsize=11)
    ax.grid(True, alpha=0.3)
    paths.append(_save(plt, fig, out / f"tip_error_{tag}.png", title))
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(*np.asarray(result.tip_desired).T, "k-", lw=2, label="reference")
    ax.plot(*np.asarray(result.tip).T, "r--", lw=1, label="exact FEM tip")
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    title = _figure_title(what, "tip path against the reference", None, width_in=5)
    ax.set_title(title, fontsize=11)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=9)
    paths.append(_save(plt, fig, out / f"tip_path_{tag}.png", title))
    return paths


def plot_payload_estimate(times, estimate, truth_kg: float, path, *, master: str | None = None,
                          motion_end=None) -> Path:
    """The online payload estimate's time history against the plant's payload (PNG at ``path``); ``master``
    and ``motion_end`` as in :func:`plot_closed_loop`."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.plot(times, estimate, label="estimate")
    ax.axhline(truth_kg, color="k", ls="--", lw=0.8, label=f"plant payload {truth_kg:g} kg")
    ax.axhspan(0.98 * truth_kg, 1.02 * truth_kg, color="0.85", label="+-2 %")
    _mark_motion_end(ax, motion_end)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("payload (kg)")
    title = _figure_title(run_title("adaptive", truth_kg, master), "online payload estimate against the plant's payload", None)
    ax.set_title(title, fontsize=11)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=9)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return _save(plt, fig, path, title)
