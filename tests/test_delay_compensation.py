"""Delay compensation (issue 14): the controller under masters that exchange after the step (Jacobi).

In process (flexarm.prediction) and through the FMUs with the fmpy master; libcosim is in test_fmu_host.py."""
import numpy as np
import pytest

import fmuhelp as H
from flexarm.control_law import ControllerSettings
from flexarm.params import PAPER_ARM
from flexarm.simulate import simulate_closed_loop
from flexarm.trajectory import load_trajectory
from harness.closed_loop import fmu_loop

ERROR = 3


@pytest.fixture(scope="module")
def trajectory():
    return load_trajectory(H.paper_trajectory_file(), expected_arm=H.NOMINAL)


def _loop(trajectory, payload, coupling, compensate, seconds=3.0):
    return simulate_closed_loop(PAPER_ARM, H.NOMINAL, trajectory, ControllerSettings(), payload=payload,
                                coupling=coupling, compensate_delay=compensate, t_end=trajectory.t_start + seconds)


@pytest.mark.parametrize("payload,bound", [(0.0, 2e-11), (5.0, 1e-6)])
def test_in_process_compensated_jacobi_loop_follows_gauss_seidel(trajectory, payload, bound):
    """Over the first 3 s (into the motion): the prediction brings the Jacobi loop's tip to the Gauss-Seidel
    loop's. Measured |tip difference| max: 0 kg 1.5e-12 m compensated vs 2.4e-4 m without; 5 kg 2.1e-7 m
    (the nominal model lacks the payload; the miss correction leaves its change over a step) vs 2.4e-4 m.
    Bounds: 13x and 5x the measured figures."""
    gs = _loop(trajectory, payload, "gauss-seidel", False)
    compensated = _loop(trajectory, payload, "jacobi", True)
    plain = _loop(trajectory, payload, "jacobi", False)
    with_prediction = np.abs(compensated.tip - gs.tip).max()
    without = np.abs(plain.tip - gs.tip).max()
    print(f"\n{payload:g} kg, 3 s: |tip Jacobi - Gauss-Seidel| max {with_prediction:.3g} m compensated, "
          f"{without:.3g} m without")
    assert with_prediction < bound
    assert without > 1e-4  # what the prediction removes


def test_fmpy_master_jacobi_meets_the_tip_target(regression_loop):
    """Issue 14: the fmpy master's Jacobi order, paper scenario, 0 kg, whole window: tip within 10 um of its
    reference (measured 0.315 um, the Gauss-Seidel figure; 1.295 mm without the prediction)."""
    run = regression_loop("payload0_jacobi")
    assert run.completed, run.message
    r = run.result
    error = np.hypot(r["plant.tip_x"] - r["controller.tip_ref_x"], r["plant.tip_y"] - r["controller.tip_ref_y"])
    print(f"\nfmpy master Jacobi, whole window: tip error max {error.max():.3g} m")
    assert error.max() < 10e-6
    assert any("one step old (measurement_time" in m for _, _, _, m in run.log)  # the controller says what it did


def test_input_delay_steps_modes(built_fmus, trajectory):
    """Over 1.5 s in Jacobi order: 1 (told) gives what -1 (from measurement_time) gives; 0 (told the inputs are current)
    is the uncompensated loop, which flexarm.simulate reproduces. In Gauss-Seidel order -1 changes nothing
    (the regression references are bit-identical too)."""
    plant, ctrl = built_fmus["plant"]["path"], built_fmus["controller"]["path"]
    runs = {(coupling, mode): fmu_loop(plant, ctrl, coupling=coupling, stop_time=trajectory.t_start + 1.5,
                                       controller_start={"input_delay_steps": mode})
            for coupling, mode in (("jacobi", -1), ("jacobi", 1), ("jacobi", 0), ("gauss-seidel", -1),
                                   ("gauss-seidel", 0))}
    tip = {key: np.stack([r.result["plant.tip_x"], r.result["plant.tip_y"]], axis=1) for key, r in runs.items()}
    assert np.array_equal(tip["jacobi", 1], tip["jacobi", -1])
    assert np.array_equal(tip["gauss-seidel", 0], tip["gauss-seidel", -1])
    plain = _loop(trajectory, 0.0, "jacobi", False, seconds=1.5)
    assert np.abs(tip["jacobi", 0] - plain.tip).max() < 1e-9  # FMU vs in-process agree to ~1e-14 m
    assert np.abs(tip["jacobi", 0] - tip["jacobi", -1]).max() > 1e-5  # the modes differ where it matters


def test_bad_input_delay_steps_is_refused(built_fmus):
    C, cv, _ = H.slave(built_fmus["controller"]["path"], "bad-delay")
    C.setupExperiment(startTime=-0.5)
    mark = len(H.LOG)
    status, _ = H.call_status(C.setInteger, [cv["input_delay_steps"]], [2])
    assert status == ERROR
    text = "\n".join(m for _, _, _, m in H.messages(mark))
    assert "input_delay_steps = 2" in text and "rejected" in text, text
    C.freeInstance()


def test_state_restores_the_delay_compensation(built_fmus):
    """Jacobi exchange by raw calls; the controller's saved state covers what it predicts from (held torque,
    last prediction, whether the inputs are current), so a restored or deserialised run repeats exactly."""
    plant, ctrl = built_fmus["plant"]["path"], built_fmus["controller"]["path"]
    P, pv, _ = H.slave(plant, "p-jstate")
    C, cv, _ = H.slave(ctrl, "c-jstate")
    H.init(P, -0.5)
    H.init(C, -0.5)
    y_vrs, u_vrs = [pv[x] for x in H.MEASURED], [cv[x] for x in H.MEASURED]

    def drive(t0, n, h=1e-3):
        out = []
        for k in range(n):
            y, tau = P.getReal(y_vrs), C.getReal([cv[x] for x in H.TAU])  # every output first
            C.setReal(u_vrs, y)
            P.setReal([pv[x] for x in H.TAU], tau)
            P.doStep(t0 + k * h, h)
            C.doStep(t0 + k * h, h)
            out.append(y + tau)
        return t0 + n * h, np.array(out)

    t1, _ = drive(-0.5, 600)
    sp, sc = P.getFMUstate(), C.getFMUstate()
    _, a = drive(t1, 200)
    P.setFMUstate(sp)
    C.setFMUstate(sc)
    _, b = drive(t1, 200)
    assert np.array_equal(a, b)
    C.setFMUstate(C.deSerializeFMUstate(C.serializeFMUstate(sc)))
    P.setFMUstate(sp)
    _, c = drive(t1, 200)
    assert np.array_equal(a, c)
    for s in (P, C):
        s.terminate()
        s.freeInstance()


def test_reading_the_outputs_again_after_the_exchange_changes_nothing(built_fmus):
    """Ecos' exchange: every output read, the inputs set, every output read again, then doStep. The second read
    of tau is for the inputs then set (measurement_time: current) and changes nothing: the plant holds the
    first, and the run equals the plain Jacobi exchange bit for bit (1 s into the motion)."""
    plant, ctrl = built_fmus["plant"]["path"], built_fmus["controller"]["path"]

    def run(read_again, name):
        P, pv, _ = H.slave(plant, f"p-{name}")
        C, cv, _ = H.slave(ctrl, f"c-{name}")
        H.init(P, -0.5)
        H.init(C, -0.5)
        y_vrs, u_vrs = [pv[x] for x in H.MEASURED], [cv[x] for x in H.MEASURED]
        tau_c, tau_p = [cv[x] for x in H.TAU], [pv[x] for x in H.TAU]
        tips, first, second = [], [], []
        for k in range(1500):
            y, tau = P.getReal(y_vrs), C.getReal(tau_c)
            C.setReal(u_vrs, y)
            P.setReal(tau_p, tau)
            if read_again:
                first.append(tau)
                second.append(C.getReal(tau_c))
            P.doStep(-0.5 + k * 1e-3, 1e-3)
            C.doStep(-0.5 + k * 1e-3, 1e-3)
            tips.append(P.getReal([pv["tip_x"], pv["tip_y"]]))
        for s in (P, C):
            s.terminate()
            s.freeInstance()
        return np.array(tips), np.array(first), np.array(second)

    plain, _, _ = run(False, "once")
    twice, first, second = run(True, "twice")
    assert np.array_equal(plain, twice)
    # the second read is tau from the current inputs, the first from the one-step-old inputs predicted: they
    # differ by what the prediction misses (measured 3.1e-7 N.m of 20 N.m)
    miss = np.abs(second - first).max()
    print(f"\n|tau second read - first read| max {miss:.3g} N.m of |tau| max {np.abs(first).max():.3g} N.m")
    assert 0 < miss < 1e-6
