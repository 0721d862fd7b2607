"""FMUs of 2- and 4-link arms: built from the one interface table, run through the master, and equal to the
in-process components they wrap (the two paths differ only by FMI).

Each controller bakes in its arm's own stage-1 trajectory (``flexarm.inversion.build_trajectory``, saved and
given to ``flexarm build --trajectory FILE``): Table 1 links (a fourth of 3 m), the paper motors, n_e = 2, a
12 s circle the arm can reach; the runs cover its first 2 s.
"""

import numpy as np
import pytest
from fmpy.validation import validate_fmu

import fmuhelp as H
from flexarm.control_law import ControllerSettings
from flexarm.inversion import build_trajectory
from flexarm.model import build_model
from flexarm.params import ArmParameters
from flexarm.plant import ArmPlant
from flexarm.reference import CircleTrajectory
from flexarm.simulate import simulate_closed_loop
from flexarm.trajectory import save_trajectory
from flexarm_fmu import interface
from harness.cli import main
from harness.closed_loop import fmu_loop, loop_trace
from harness.master import Component, simulate_system

pytestmark = pytest.mark.fmu

STEP = 1e-3
STOP = 2.0  # s: the window starts at -0.5 s, the motion at 0
# The robust loop on the arm's own stage-1 trajectory keeps the exact FEM tip on the circle: measured
# 4.1e-7 m (2 links), 2.0e-8 m (4 links) over the first 2.5 s; limits 3x that.
TIP_LIMIT = {2: 1.2e-6, 4: 6e-8}
ARMS = {
    2: (ArmParameters(lengths=(4.5, 4.0), areas=(0.0028, 0.0020), motor_inertia=(2000.0, 400.0)),
        CircleTrajectory(centre=(5.0, 3.0), start=(6.0, 3.0), duration=12.0)),
    4: (ArmParameters(lengths=(4.5, 4.0, 3.5, 3.0), areas=(0.0028, 0.0020, 0.0008, 0.0006),
                      motor_inertia=(2000.0, 400.0, 40.0, 10.0)), CircleTrajectory(duration=12.0)),
}


@pytest.fixture(scope="module", params=sorted(ARMS), ids=lambda n: f"{n}-link")
def arm(request, tmp_path_factory):
    """(n, plant arm, trajectory, plant FMU, controller FMU), built with ``flexarm build --trajectory``."""
    n = request.param
    params, circle = ARMS[n]
    out = tmp_path_factory.mktemp(f"links{n}")
    trajectory = build_trajectory(params, circle)
    save_trajectory(trajectory, out / "trajectory.npz")
    assert main(["build", "--trajectory", str(out / "trajectory.npz"), "--elements", "2", "--plant-geometry", "linear",
                 "--out", str(out),
                 "--cache", str(H.CACHE)]) == 0
    return n, params.replace(n_elements=2), trajectory, str(out / "FlexArmPlant.fmu"), str(out / "RobustController.fmu")


def test_model_descriptions_follow_the_table(arm):
    from fmpy import read_model_description

    n, _, _, plant, controller = arm
    for role, fmu in (("plant", plant), ("controller", controller)):
        assert validate_fmu(fmu) == [], role
        md = read_model_description(fmu)
        expected = interface.variables(role, n)
        assert [v.name for v in md.modelVariables] == [v.name for v in expected]
        assert [v.unit for v in md.modelVariables if v.type == "Real"] == \
               [v.signal.unit or None for v in expected if v.signal.type == "Real"]
    md = read_model_description(controller)
    tau = [v for v in md.outputs if v.variable.name.startswith("tau[")]
    assert len(tau) == n
    assert all(sorted(d.name for d in u.dependencies) == sorted(interface.names("controller", "q", n)
                                                                 + interface.names("controller", "dq", n)
                                                                 + ["measurement_time"]) for u in tau)
    assert f"Planar {n}-link" in read_model_description(plant).description


def test_plant_open_loop_through_the_master_is_the_in_process_plant(arm):
    """The plant FMU alone under constant torques through the master: the same numbers, to the last bit, as
    flexarm.plant.ArmPlant stepped in process."""
    n, params, trajectory, plant_fmu, _ = arm
    tau = 200.0 * np.array([(-1.0) ** i / (i + 1) for i in range(n)])
    start = {name: float(value) for name, value in zip(interface.names("plant", "tau", n), tau)}
    outputs = [v.name for v in interface.variables("plant", n) if v.signal.causality == "output"
               and v.signal.type == "Real"]
    run = simulate_system([Component("plant", plant_fmu, start)], [], step=STEP, stop_time=-0.2,
                          record={"plant": outputs})
    assert run.completed, run.message
    plant = ArmPlant(build_model(params), trajectory.q_rd[0], time=trajectory.t_start)
    rows = [np.concatenate([*plant.outputs, [plant.state.time]])]  # the FMU's outputs end with measurement_time
    for _ in range(len(run.result) - 1):
        plant.step(tau, STEP)
        rows.append(np.concatenate([*plant.outputs, [plant.state.time]]))
    fmu_rows = np.stack([run.result[f"plant.{name}"] for name in outputs], axis=1)
    assert np.array_equal(fmu_rows, np.array(rows))
    assert np.ptp(run.result["plant.q[1]"]) > 1e-3  # the torques really moved it


def test_closed_loop_through_the_master_matches_the_in_process_loop(arm):
    n, params, trajectory, plant_fmu, controller_fmu = arm
    run = fmu_loop(plant_fmu, controller_fmu, stop_time=STOP)
    assert run.completed, run.message
    fmu = loop_trace(run)
    ref = simulate_closed_loop(params, trajectory.arm, trajectory, ControllerSettings(), t_end=STOP)
    assert np.array_equal(fmu.times, ref.times)
    tip_diff = np.abs(fmu.tip - ref.tip).max()
    print(f"\n{n} links: FMU loop vs in-process loop, max |tip diff| = {tip_diff:.3g} m over {STOP + 0.5:g} s; "
          f"tip error max {fmu.tip_error.max():.3g} m")
    assert tip_diff < 1e-12  # measured 8.9e-16 (2 links), 2.7e-15 m (4 links): the FMI clock's rounding
    assert np.abs(fmu.tip_error).max() < TIP_LIMIT[n], f"{n} links: tip error {fmu.tip_error.max():.3g} m"
    assert np.abs(fmu.q_rd - ref.q_rd).max() == 0.0  # the same trajectory read at the same times
