"""What the PNG figures show: titles that say what is plotted, the end of the motion marked in the time plots,
and the batch summary's title and log-axis labels. Read from the matplotlib figures as they are saved."""
import re
from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.figure import Figure

from flexarm.metrics import LoopTrace
from flexarm.plots import figure_title, plot_closed_loop, plot_payload_estimate, plot_trajectory
from harness.batch import plot_summary

MOTION_END_S = 0.8


@pytest.fixture
def saved(monkeypatch):
    """Each figure saved from now on, drawn: its axes, as the PNG shows them."""
    figures = []
    save = Figure.savefig

    def draw_and_save(fig, *args, **kwargs):
        fig.canvas.draw()
        figures.append(fig)
        return save(fig, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", draw_and_save)
    return figures


def _trace():
    t = np.linspace(0.0, 1.0, 50)
    circle = np.stack([np.cos(t), np.sin(t)], axis=1)
    zeros = np.zeros((50, 3))
    return LoopTrace(times=t, q_r=zeros + 1e-3, qd_r=zeros, q_rd=zeros, tip=circle * 1.001, tip_desired=circle,
                     tau=zeros, tip_deflection=zeros, wall_s=0.5)


def _motion_end_marks(ax):
    """x of the vertical lines spanning the axes that carry an "end of motion" label."""
    lines = [line.get_xdata()[0] for line in ax.get_lines() if list(line.get_ydata()) == [0, 1]
             and line.get_xdata()[0] == line.get_xdata()[1]]
    labels = [text for text in ax.texts if text.get_text() == "end of motion"]
    return lines if labels else []


def test_closed_loop_figures_say_what_they_show(tmp_path, saved):
    paths = plot_closed_loop(_trace(), tmp_path, "robust_5kg", variant="robust", payload_kg=5.0,
                             motion_end=MOTION_END_S)
    titles = [fig.axes[0].get_title() for fig in saved]
    assert titles == [figure_title(p) for p in paths]  # the PNG carries the title it shows
    assert titles[0] == ("Robust feedback, 5 kg payload unknown to the controller\n"
                         "joint tracking error e_r (paper Fig. 9)")
    assert titles[1].endswith("end-effector tracking error (exact FEM tip) (paper Fig. 10)")
    assert not [t for t in titles if "robust_5kg" in t]
    joint, tip, path = (fig.axes[0] for fig in saved)
    assert _motion_end_marks(joint) == [MOTION_END_S] and _motion_end_marks(tip) == [MOTION_END_S]
    assert _motion_end_marks(path) == []  # an X-Y plot has no time axis


def test_payload_estimate_and_stage1_mark_the_end_of_motion(tmp_path, saved):
    t = np.linspace(0.0, 1.0, 50)
    plot_payload_estimate(t, 5 * t, 5.0, tmp_path / "estimate.png", motion_end=MOTION_END_S)
    trajectory = SimpleNamespace(times=t, q_rd=np.zeros((50, 3)), q_rd_dot=np.zeros((50, 3)),
                                 q_rd_ddot=np.zeros((50, 3)), tip_desired=np.ones((50, 2)),
                                 metadata={"duration_s": MOTION_END_S})
    plot_trajectory(trajectory, tmp_path)  # the end from the trajectory's metadata
    estimate, tip_path, *joints = (fig.axes[0] for fig in saved)
    assert "online payload estimate" in estimate.get_title() and _motion_end_marks(estimate) == [MOTION_END_S]
    assert [_motion_end_marks(ax) for ax in joints] == [[MOTION_END_S]] * 3
    assert [ax.get_title()[-14:] for ax in [tip_path] + joints] == [f"(paper Fig. {n})" for n in (3, 4, 5, 6)]


def test_old_calls_still_work(tmp_path, saved):
    assert len(plot_closed_loop(_trace(), tmp_path, "tag")) == 3
    assert all(_motion_end_marks(fig.axes[0]) == [] for fig in saved)


def _batch_rows(n, payloads, spread):
    """``n`` Monte Carlo cases of two variants (errors ``spread`` apart) and a failed one."""
    rng = np.random.default_rng(0)
    rows = []
    for _ in range(n):
        m = rng.uniform(*payloads)
        for variant, base in (("robust", 1e-2), ("adaptive", 1e-2 / spread)):
            e = base * (0.1 + m) * rng.uniform(0.9, 1.1)
            rows.append({"variant": variant, "payload_mass": m, "youngs_modulus": rng.uniform(2e11, 2.1e11),
                         "density": 8253, "tip_error_max_m": e, "tip_error_rms_m": e / 1.5, "status": "ok"})
    return rows + [{"variant": "robust", "payload_mass": 4.0, "status": "failed"}]


# errors within half a decade (where matplotlib labels minor ticks as 2x10^k beside 10^k), ~2 and ~5 decades
@pytest.mark.parametrize("payloads, spread", [((4, 5), 1.0), ((0, 5), 3.0), ((0, 5), 1e4)])
def test_batch_plot_has_a_title_and_plain_log_labels(tmp_path, saved, payloads, spread):
    plot_summary(_batch_rows(20, payloads, spread), tmp_path / "summary.png", seed=7)
    ax = saved[0].axes[0]
    assert ax.get_title() == "Exact tip error against payload: 41 runs, 1 failed, seed 7"
    low, high = ax.get_ylim()
    shown = [tick.label1.get_text() for tick in ax.yaxis.get_major_ticks() + ax.yaxis.get_minor_ticks()
             if low <= tick.get_loc() <= high and tick.label1.get_text()]
    assert len(shown) >= 3 and all(re.fullmatch(r"\d+(\.\d+)?", label) for label in shown), shown
