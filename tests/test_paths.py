"""Tip paths besides the circle (flexarm.paths): their derivatives and time laws, the refusals of corners,
curvature jumps and unreachable points with where they are, and stage 1 along them at the corners of the
envelope (short and long moves, both directions, out to 11.57 m of the 12 m reach, a waypoint file)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from flexarm.envelope import check_trajectory
from flexarm.ik import WorkspaceError
from flexarm.inversion import MotionTooFastError, build_trajectory
from flexarm.params import PAPER_ARM
from flexarm.paths import (PathError, SampledPath, SegmentPath, WaypointPath, path_from_metadata, path_metadata,
                           read_path_file)
from flexarm.reference import CircleTrajectory, timing_law
from harness.cli.main import main

WAYPOINTS = ((9.0, 3.0), (8.5, 4.0), (7.5, 4.0), (7.0, 3.0))


def arc_samples(n=121, duration=6.0):
    """A quarter circle of 1.5 m radius about (8, 2), sampled at n times with the rest-to-rest law."""
    t = np.linspace(0.0, duration, n)
    angle = 0.5 * math.pi * timing_law(t, duration)[0]
    return tuple(zip(t, 8.0 + 1.5 * np.cos(angle), 2.0 + 1.5 * np.sin(angle)))


PATHS = {"line": SegmentPath("line", (9.0, 3.0), (7.0, 4.0), 4.0),
         "move": SegmentPath("move", (9.0, 3.0), (7.0, 4.0), 4.0),
         "waypoints": WaypointPath(WAYPOINTS, 4.0),
         "samples": SampledPath(arc_samples(duration=4.0))}


@pytest.mark.parametrize("name", list(PATHS))
def test_derivatives_are_the_derivatives_of_the_position(name):
    """Velocity .. snap against central differences of the order below (h = 1e-4 s); measured relative
    errors <= 1.3e-4 (the samples' snap, a 7th-order spline's 4th derivative), <= 3e-6 elsewhere."""
    path = PATHS[name]
    t = np.linspace(0.0, path.duration, 40001)
    r = path.evaluate(t)
    chain = [r.position, r.velocity, r.acceleration, r.jerk, r.snap]
    for order, (low, high) in enumerate(zip(chain, chain[1:]), 1):
        difference = np.gradient(low, t[1] - t[0], axis=0)[2:-2]
        error = np.abs(difference - high[2:-2]).max() / np.abs(high).max()
        assert error < (1e-3 if order == 4 else 2e-5), f"{name}: derivative {order} off by {error:.2g}"


@pytest.mark.parametrize("name", list(PATHS))
def test_paths_rest_at_both_ends_and_hold_outside(name):
    path = PATHS[name]
    r = path.evaluate(np.array([-1.0, 0.0, path.duration, path.duration + 1.0]))
    for derivative in (r.velocity, r.acceleration, r.jerk):
        np.testing.assert_allclose(derivative, 0.0, atol=1e-12)
    np.testing.assert_allclose(r.position[0], r.position[1], atol=0)
    np.testing.assert_allclose(r.position[2], r.position[3], atol=0)


def test_line_cruises_at_constant_speed_and_the_move_does_not():
    """The line's speed is L / (0.75 T) over the middle half; peak accelerations 13.125 L/T^2 (line) and
    9.372 L/T^2 (the 9th-order law, move)."""
    line, move = PATHS["line"], PATHS["move"]
    length, T = math.dist(line.start, line.end), line.duration
    middle = np.linspace(0.25 * T, 0.75 * T, 101)
    np.testing.assert_allclose(np.linalg.norm(line.evaluate(middle).velocity, axis=1), length / (0.75 * T),
                               rtol=1e-12)
    t = np.linspace(0, T, 20001)
    peak = {p.kind: np.linalg.norm(p.evaluate(t).acceleration, axis=1).max() / (length / T**2) for p in (line, move)}
    assert peak["line"] == pytest.approx(13.125, rel=1e-4) and peak["move"] == pytest.approx(9.372, rel=1e-3)
    np.testing.assert_allclose(line.evaluate([T]).position[0], line.end, atol=1e-15)


def test_duration_rescales_the_time_only():
    for path in PATHS.values():
        slow = replace(path, duration=2 * path.duration)
        t = np.linspace(0, path.duration, 7)
        np.testing.assert_allclose(slow.evaluate(2 * t).position, path.evaluate(t).position, atol=1e-12)
        np.testing.assert_allclose(slow.evaluate(2 * t).velocity, 0.5 * path.evaluate(t).velocity, atol=1e-12)


@pytest.mark.parametrize("path", [*PATHS.values(), CircleTrajectory(duration=5.0)], ids=[*PATHS, "circle"])
def test_metadata_round_trip(path):
    assert path_from_metadata({"duration_s": path.duration, **path_metadata(path)}) == path


def test_waypoint_file_and_its_refusals(tmp_path):
    file = tmp_path / "w.csv"
    file.write_text("# a detour\nx,y\n" + "".join(f"{x},{y}\n" for x, y in WAYPOINTS))
    assert read_path_file(file, 4.0) == PATHS["waypoints"]
    file.write_text("x,y\n9,3\n8,3\n8.9,3.1\n")  # doubles back at waypoint 1
    with pytest.raises(PathError, match=r"turns by 173\.7 deg at waypoint 1 \(8, 3\) m.*up to 120 deg"):
        read_path_file(file, 4.0)
    file.write_text("x,y\n9,3\n9,3\n")
    with pytest.raises(PathError, match="waypoints 0 and 1 coincide"):
        read_path_file(file, 4.0)
    file.write_text("u,v\n9,3\n")
    with pytest.raises(PathError, match="header 'u,v' must be 'x,y'"):
        read_path_file(file)
    file.write_text("x,y\n9,3\n8,a\n")
    with pytest.raises(PathError, match="data row 2 '8,a' is not 2 numbers"):
        read_path_file(file)


def test_sampled_corner_curvature_jump_and_motion_at_the_ends_are_refused_with_where():
    t = np.linspace(0.0, 4.0, 81)
    s = timing_law(t, 4.0)[0]
    corner = [(ti, 9.0 - min(2 * si, 1.0), 3.0 + max(2 * si - 1.0, 0.0)) for ti, si in zip(t, s)]
    with pytest.raises(PathError, match=r"turns by 90\.0 deg at sample 40 \(t = 2 s, \(8, 3\) m\): a corner"):
        SampledPath(corner)
    # a straight run into a quarter arc of 1 m radius at the same speed: the curvature jumps from 0 to 1 1/m
    u = 2.0 * s
    blend = [(ti, 9.0 - ui, 3.0) if ui <= 1 else (ti, 8.0 - math.sin(ui - 1), 2.0 + math.cos(ui - 1))
             for ti, ui in zip(t, u)]
    with pytest.raises(PathError, match=r"curvature jumps from 0 to 0\.5 1/m between sample 39 \(t = 1\.95 s, "
                                        r".*\): more than 25 %"):
        SampledPath(blend)
    moving = [(ti, 9.0 - ti / 4, 3.0) for ti in t]
    with pytest.raises(PathError, match="do not start at rest: 0.25 m/s over their first step"):
        SampledPath(moving)
    with pytest.raises(PathError, match="not strictly increasing: t = 0 s at sample 1"):
        SampledPath(((0.0, 9.0, 3.0), (0.0, 8.0, 3.0)))


# --- stage 1 along the paths -------------------------------------------------------------------------------

STAGE1 = {
    "short move 0.2 m in 1 s": SegmentPath("move", (9.0, 3.0), (8.85, 3.13), 1.0),
    "long line 6.4 m in 8 s, right to left": SegmentPath("line", (10.0, 2.0), (4.0, 4.2), 8.0),
    "move near the workspace edge, outwards": SegmentPath("move", (9.0, 3.0), (11.3, 2.5), 3.0),
    "the same move back, inwards": SegmentPath("move", (11.3, 2.5), (9.0, 3.0), 3.0),
    "waypoints, 4 s": PATHS["waypoints"],
}


@pytest.mark.parametrize("name", list(STAGE1))
def test_stage1_converges_along_paths(name):
    """The circle's acceptance (flexarm.envelope.check_trajectory): exact tip within 1e-6 m, replay within
    1 mm, rigid baseline 10x worse; measured here: tip <= 8e-9 m, replay <= 1.3e-6 m, rigid >= 4 cm."""
    path = STAGE1[name]
    trajectory = build_trajectory(PAPER_ARM, path)
    figures = check_trajectory(PAPER_ARM, path, trajectory)
    print(f"{name}: tip {figures['tip_error_m']:.2g} m, replay {figures['replay_error_m']:.2g} m, rigid "
          f"{figures['rigid_error_m']:.2g} m, deflection {figures['max_deflection_ratio']:.3g}")
    assert figures["failed"] == [], figures
    assert trajectory.metadata["path"] == path.describe()
    np.testing.assert_allclose(trajectory.tip_desired[-1], path.evaluate([path.duration]).position[0], atol=1e-12)


def test_path_out_of_reach_and_through_the_singularity_are_refused_with_where():
    with pytest.raises(WorkspaceError, match=r"point \(12\.5, 3\) m at t = 4 s is 12\.855 m from the base and the "
                                             r"arm reaches 12 m \(100 % along the move\)"):
        build_trajectory(PAPER_ARM, SegmentPath("move", (9.0, 3.0), (12.5, 3.0), 4.0))
    # waypoint 1 is 12.12 m out, and the spline swings out to 12.38 m beyond it
    with pytest.raises(WorkspaceError, match=r"out of reach: its point \(11\.5148, 4\.54448\) m at t = 2\.6 s is "
                                             r"12\.3792 m .* \(between waypoints 1 and 2\)"):
        build_trajectory(PAPER_ARM, WaypointPath(((9.0, 3.0), (11.6, 3.5), (11.0, 5.5)), 4.0))
    edge = 12.0 - 1e-9  # inside the annulus, the arm all but stretched out: J loses rank
    with pytest.raises(WorkspaceError, match=r"kinematic singularity: at t = 1\.999 s .* \(100 % along the line\)"):
        build_trajectory(PAPER_ARM, SegmentPath("line", (9.0, 3.0), (edge * 0.8, edge * 0.6), 2.0))


def test_a_too_fast_move_is_refused_with_its_shortest_valid_duration():
    """3 m in 1.4 s bends link 1 by 8.7 % of its length; the shortest valid T is computed for the move (1.82 s)."""
    with pytest.raises(MotionTooFastError, match=r"at T = 1\.4 s \(rest-to-rest move from \(9, 3\) to \(6, 3\) m "
                                                 r"\(3 m\)\) link 1 would deflect 8\.\d+ % .* shortest valid T is "
                                                 r"1\.8\d s"):
        build_trajectory(PAPER_ARM, SegmentPath("move", (9.0, 3.0), (6.0, 3.0), 1.4))


def test_cli_refuses_bad_path_options_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y\n9,3\n8,3\n8.9,3.1\n")
    cases = [(["trajectory", "--path", str(bad)], "turns by 173.7 deg at waypoint 1"),
             (["trajectory", "--line", "9", "3", "8"], "--line takes X0 Y0 X1 Y1 and an optional duration T"),
             (["trajectory", "--move", "9", "3", "8", "3", "--diameter", "1"], "--diameter describe(s) the circle"),
             (["trajectory", "--move", "9", "3", "8", "3", "--line", "9", "3", "8", "3"], "solves one tip path")]
    for argv, expected in cases:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert expected in err and len(err.strip().splitlines()) == 1, err


def test_build_bakes_the_circle_then_the_paths_in_the_order_given(tmp_path, capsys):
    """flexarm build's trajectories: the circle (index 0), then every --move/--path/--line as given, each with its
    own T or --duration; a bad path file is refused in one line before anything is built."""
    from harness.cli.fmus import build_arguments
    from harness.cli.main import build_parser

    file = tmp_path / "w.csv"
    file.write_text("x,y\n" + "".join(f"{x},{y}\n" for x, y in WAYPOINTS))
    argv = ["build", "--out", str(tmp_path / "out"), "--duration", "10", "--move", "9", "3", "8", "3", "2",
            "--path", str(file), "--line", "9", "3", "8", "3.5"]
    arguments = build_arguments(build_parser().parse_args(argv))
    assert arguments["circle"] == CircleTrajectory(duration=10.0)
    assert arguments["more_paths"] == [SegmentPath("move", (9, 3), (8, 3), 2.0), WaypointPath(WAYPOINTS, 10.0),
                                       SegmentPath("line", (9, 3), (8, 3.5), 10.0)]
    file.write_text("x,y\n9,3\n")
    assert main(["build", "--out", str(tmp_path / "out"), "--path", str(file)]) == 2
    err = capsys.readouterr().err
    assert "a waypoint path needs at least 2 waypoints, got 1" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out" / "RobustController.fmu").exists()


def test_a_circle_sampled_at_45_steps_per_revolution_passes_and_at_44_is_too_sparse():
    """The sample turn limit (20 deg per step) against its documented threshold: the 9th-order law's fastest
    step turns by 2.46 x 360 / N deg, 19.7 deg at N = 45 and 20.1 deg at N = 44."""
    for steps, passes in ((45, True), (44, False)):
        t = np.linspace(0.0, 6.0, steps + 1)
        angle = 2.0 * math.pi * timing_law(t, 6.0)[0]
        samples = tuple(zip(t, 8.0 + np.cos(angle), 3.0 + np.sin(angle)))
        if passes:
            SampledPath(samples)
        else:
            with pytest.raises(PathError, match=r"turns by 20\.1 deg at sample 22 \(t = 3 s, \(7, 3\) m\)"):
                SampledPath(samples)
