"""A controller FMU with several baked trajectories: listed in its model description and documentation,
selected by trajectory_index before initialisation, tracked through the FMUs; a bad index is an fmi2Error
naming the variable and the value."""

import zipfile

import numpy as np
import pytest

import fmuhelp
from harness.closed_loop import fmu_loop, loop_report

MOVE, LINE = fmuhelp.MORE_PATHS


@pytest.fixture
def controller(multi_trajectory_controller):
    return multi_trajectory_controller["controller"]["path"]


def test_the_baked_trajectories_are_listed(controller):
    with zipfile.ZipFile(controller) as fmu:
        description = fmu.read("modelDescription.xml").decode()
        page = fmu.read("documentation/index.html").decode()
        names = set(fmu.namelist())
    assert {"resources/trajectory.npz", "resources/trajectory_1.npz", "resources/trajectory_2.npz"} <= names
    assert ("selected by trajectory_index (0: 1 revolution ccw of the 2 m circle about (8, 3) m in T = 12 s; 1: "
            "rest-to-rest move from (8, 2) to (9.2, 3) m (1.562 m) in T = 2 s; 2: constant-speed line from (9, 3) "
            "to (8, 3.5) m (1.118 m) in T = 3 s)") in description
    assert "3 baked trajectories" in page and "trajectory_index = 1: rest-to-rest move" in page


@pytest.mark.parametrize("index, path", [(1, MOVE), (2, LINE)])
def test_a_selected_trajectory_is_tracked_through_the_fmus(built_fmus, controller, index, path):
    """fmu_loop starts the plant at the selected trajectory's q0 and runs its window; the tip follows that path
    (measured: max 0.58 / 0.86 um for the move / line, the circle is at 0.32 um) and ends at its end point."""
    run = fmu_loop(built_fmus["plant"]["path"], controller, controller_start={"trajectory_index": index})
    report = loop_report(run, 0.0)
    print(f"trajectory {index}: tip error max {report['tip_error_max_m']:.3g} m, rms {report['tip_error_rms_m']:.3g} m")
    assert run.completed, run.message
    assert report["tip_error_max_m"] < 2e-6, report
    final = run.result[-1]
    np.testing.assert_allclose([final["controller.tip_ref_x"], final["controller.tip_ref_y"]], path.end, atol=1e-9)
    np.testing.assert_allclose([final["plant.tip_x"], final["plant.tip_y"]], path.end, atol=2e-6)


def test_an_index_past_the_baked_trajectories_is_an_error_naming_it(controller):
    s, vr, _ = fmuhelp.slave(controller, "bad index")
    since = len(fmuhelp.LOG)
    try:
        status, _ = fmuhelp.call_status(s.setInteger, [vr["trajectory_index"]], [3])
        text = "\n".join(m for _, _, _, m in fmuhelp.messages(since))
        assert status == 3, text  # fmi2Error
        assert "trajectory_index = 3 rejected: this FMU carries 3 trajectories, index 0 .. 2" in text
        status, _ = fmuhelp.call_status(s.setInteger, [vr["trajectory_index"]], [-1])
        assert status == 3
        s.setInteger([vr["trajectory_index"]], [2])  # a valid value clears the refusal
        fmuhelp.init(s, -0.5)
        assert s.getReal([vr["tip_ref_x"], vr["tip_ref_y"]]) == pytest.approx(list(LINE.start), abs=1e-12)
    finally:
        s.terminate()
        s.freeInstance()
