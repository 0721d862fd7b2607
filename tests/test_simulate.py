"""Sampled-data closed loop (flexarm.simulate) on the rigid-inverse baseline (flexarm.baseline).

Short scenario for speed: the circle in T = 4 s with 0.5 s rest windows on a 1 ms grid, h = 1 ms.
Thresholds are the measured figures (noted at each assert) with the margin stated there.
"""

from __future__ import annotations

import numpy as np
import pytest

from flexarm.baseline import rigid_inverse_trajectory
from flexarm.control_law import ControllerSettings
from flexarm.integrator import IntegratorSettings, initial_state, simulate_open_loop
from flexarm.model import all_terms, build_model, tip_position
from flexarm.metrics import tracking_metrics
from flexarm.params import PAPER_ARM, ArmParameters
from flexarm.reference import CircleTrajectory
from flexarm.simulate import ClosedLoopError, run_variant, simulate_closed_loop

H = 1e-3
RIGID = ArmParameters(n_elements=0)
CIRCLE = CircleTrajectory(duration=4.0)


@pytest.fixture(scope="module")
def trajectory():
    times = -0.5 + H * np.arange(5001)  # [-0.5, 4.5] s
    return rigid_inverse_trajectory(RIGID, CIRCLE, times)


@pytest.fixture(scope="module")
def exact(trajectory):
    """Rigid plant = nominal model, M_p = 0, Eq. 8 with Kp = 152, Kv = 76, lead h/2 (defaults)."""
    return run_variant("rigid", 0.0, trajectory, plant_params=RIGID, circle=CIRCLE)


@pytest.fixture(scope="module")
def payload(trajectory):
    return run_variant("rigid", 5.0, trajectory, plant_params=RIGID, circle=CIRCLE)


@pytest.fixture(scope="module")
def drift(trajectory):
    """Feedback off, 5 kg: the rigid trajectory used as the 'feedforward' variant's trajectory."""
    return run_variant("feedforward", 5.0, trajectory, plant_params=RIGID)


def test_baseline_trajectory(trajectory):
    model = build_model(RIGID)
    assert trajectory.q_f.shape == (5001, 0)
    np.testing.assert_allclose(tip_position(model, trajectory.q_rd), trajectory.tip_desired, atol=1e-8)
    np.testing.assert_allclose(trajectory.tip_desired, CIRCLE.evaluate(trajectory.times).position)
    assert trajectory.metadata["kind"] == "rigid_inverse"
    assert trajectory.metadata["arm"]["n_elements"] == 0
    assert trajectory.metadata["window_s"] == {"pre": 0.5, "post": pytest.approx(0.5)}
    trajectory.validate()


def test_metrics_keys(exact):
    m = tracking_metrics(exact)
    for key in ("tip_error_max_m", "tip_error_rms_m", "joint_error_max_rad", "joint_error_rms_rad", "wall_s", "rtf",
                "max_tip_deflection_m"):
        assert key in m
    assert len(m["joint_error_max_rad"]) == len(m["joint_error_rms_rad"]) == len(m["max_tip_deflection_m"]) == 3
    assert exact.variant == "rigid" and exact.payload_kg == 0.0 and m["rtf"] > 0
    assert exact.times[0] == -0.5 and exact.times[-1] == pytest.approx(4.5) and exact.motion_end == 4.0
    with pytest.raises(ValueError, match="fraction"):
        exact.error_growth(fraction=0.9)


def test_zero_order_hold(trajectory):
    """tau is evaluated at t_k only and held over [t_k, t_k + h]: replaying the recorded torques as a
    piecewise-constant input on a 4x finer grid reproduces the closed-loop states, and each recorded torque is
    the law at the recorded state of its own step."""
    settings = IntegratorSettings(max_step=H / 4)
    res = simulate_closed_loop(RIGID, RIGID, trajectory, ControllerSettings(), payload=5.0,
                               integrator_settings=settings, t_end=0.5)
    plant = build_model(RIGID.replace(payload_mass=5.0))
    state = initial_state(plant, res.q[0], time=res.times[0])

    def held(t):
        return res.tau[int(np.floor((t - res.times[0]) / H + 1e-9))]

    times, qs, qds = simulate_open_loop(plant, state, held, res.times[-1], H / 4, settings)
    np.testing.assert_allclose(qs[::4], res.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(qds[::4], res.qd, rtol=0, atol=1e-10)
    nominal = build_model(RIGID)
    for k in (550, 750, 999):  # in motion (t >= 0); Eq. 8 assembled here, not through control_law's compiled path
        expected = hand_assembled_eq8(nominal, trajectory, res.times[k], res.q_r[k], res.qd[k, :3], lead=H / 2)
        # round-off of the two summation orders: measured <= 6e-14 of the largest torque, asserted 1e-12
        assert np.abs(expected).max() > 0.05  # N.m: the arm is accelerating
        np.testing.assert_allclose(res.tau[k], expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    assert np.abs(np.diff(res.tau[500:], axis=0)).max() > 0  # the torque does change from step to step


def hand_assembled_eq8(nominal, trajectory, t, q_r, qd_r, lead, kp=152.0, kv=76.0):
    """Eq. 8 on a rigid nominal model from its parts: errors at t, the reference read at t + lead by np.interp,
    the measured state carried along the reference (q_rd(t + lead) - e), tau = M (q_rd'' + Kp e + Kv e') + V + g."""
    def at(field, time):
        return np.array([np.interp(time, trajectory.times, column) for column in getattr(trajectory, field).T])

    e, e_dot = at("q_rd", t) - q_r, at("q_rd_dot", t) - qd_r
    q, qd = at("q_rd", t + lead) - e, at("q_rd_dot", t + lead) - e_dot
    M, V, G = all_terms(q, qd, *nominal.kernel)
    return M @ (at("q_rd_ddot", t + lead) + kp * e + kv * e_dot) + V + G


def test_exact_model_tracks_to_sampling_error(exact):
    """Model match, so only the sampled-data error remains. Measured (lead h/2, state carried along):
    joint 2.0e-7 rad, tip 1.27e-6 m max; asserted with a 5x / 4x margin."""
    m = tracking_metrics(exact)
    assert max(m["joint_error_max_rad"]) < 1e-6
    assert m["tip_error_max_m"] < 5e-6
    assert m["max_tip_deflection_m"] == [0.0, 0.0, 0.0]


def test_feedforward_lead(trajectory, exact):
    """Without the lead the held torque lags h/2: O(h) error. Measured: no lead 2.07e-5 rad / 1.10e-4 m;
    file terms led only 6.4e-6 rad / 3.0e-5 m; with the state carried along 2.0e-7 rad / 1.3e-6 m."""
    no_lead = simulate_closed_loop(RIGID, RIGID, trajectory, ControllerSettings(feedforward_lead=0.0))
    refs_only = simulate_closed_loop(RIGID, RIGID, trajectory, ControllerSettings(predict_state=False))
    e_none, e_refs, e_full = (max(tracking_metrics(r)["joint_error_max_rad"]) for r in (no_lead, refs_only, exact))
    assert e_none > 20 * e_full and e_none > 1e-5
    assert e_full < e_refs < e_none
    assert no_lead.lead == 0.0 and exact.lead == H / 2


def test_payload_error_bounded_and_not_growing(exact, payload):
    """5 kg unmodelled payload: measured max joint error 8.0e-3 rad, tip 2.5 cm; in the 0.5 s rest window the
    error decays (last third / first third = 0.50, the slow closed-loop pole s = -2.06 1/s)."""
    m = tracking_metrics(payload)
    assert 1e-3 < max(m["joint_error_max_rad"]) < 2e-2
    assert max(m["joint_error_max_rad"]) > 1e3 * max(tracking_metrics(exact)["joint_error_max_rad"])
    assert 5e-3 < m["tip_error_max_m"] < 5e-2
    growth = payload.error_growth()
    assert growth["window"] == (4.0, pytest.approx(4.5))
    assert growth["ratio"] < 0.8


def test_feedback_off_drifts(payload, drift):
    """Feedback off with the 5 kg payload: the joint error keeps growing after the motion (measured ratio
    1.45 over the rest window, 0.22 rad max, 0.62 m at the tip)."""
    assert drift.variant == "feedforward" and drift.info["settings"]["feedback"] is False
    growth = drift.error_growth()
    assert growth["ratio"] > 1.2
    assert growth["last"] > 30 * payload.error_growth()["last"]
    assert max(tracking_metrics(drift)["joint_error_max_rad"]) > 0.05


def test_feedback_off_exact_model_is_small(trajectory):
    """Sanity for the drift test: without payload the feedforward alone is accurate to 3.1e-6 rad (O(h^2))."""
    res = run_variant("feedforward", 0.0, trajectory, plant_params=RIGID)
    assert max(tracking_metrics(res)["joint_error_max_rad"]) < 2e-5


def test_flexible_plant_at_1ms_diverges(trajectory):
    """Finding: the M_rr-scaled PD of Eq. 8 at a 1 ms hold is unstable on the FEM plant (n_e = 2). The joints
    of the flexible arm have an instantaneous inertia ((M^-1)_rr)^-1 of 0.1-1.4 kg m^2, while M_rr Kv reaches
    4e5 N.m.s/rad: the sampled derivative loop has gain ~h Kv M_rr / 0.1 >> 2 (linearised ZOH spectral radius
    ~300 at 1 ms; stable only below ~5 us). It is caught and reported as ClosedLoopError within a few steps."""
    with pytest.raises(ClosedLoopError, match=r"diverged at t = 0\.0"):  # measured: t = 0.006 s
        run_variant("rigid", 0.0, trajectory, plant_params=ArmParameters(), circle=CIRCLE)


def test_flexible_plant_pure_feedforward_rigid_torque(trajectory):
    """The rigid computed torque replayed on the FEM plant (feedback off, reference-state feedforward, M_p = 0):
    measured tip error 14.5 cm max (6.7 cm rms), link tip deflections 59 / 20 / 13 cm, joint error 0.17 rad.
    (With the measured-state feedforward of Eq. 8 the same run diverges at t = 1.70 s: V_r(q, q') at the
    measured rates is itself a sampled feedback path into the light joints.)"""
    settings = ControllerSettings(feedback=False, feedforward_state="reference")
    res = simulate_closed_loop(ArmParameters(), RIGID, trajectory, settings, t_end=4.0)
    m = tracking_metrics(res)
    assert 0.05 < m["tip_error_max_m"] < 0.5
    assert max(m["max_tip_deflection_m"]) > 0.2


def test_run_variant_arguments(trajectory):
    with pytest.raises(ValueError, match="variant"):
        run_variant("pid", 0.0, trajectory)
    with pytest.raises(ValueError, match="trajectory_si"):
        run_variant("robust", 0.0)
    with pytest.raises(ValueError, match="elastic coordinates"):
        simulate_closed_loop(RIGID, ArmParameters(), trajectory, ControllerSettings(), t_end=0.0 + 1e-3)


def test_record_every_subsamples_the_same_run(trajectory):
    full = simulate_closed_loop(RIGID, RIGID, trajectory, ControllerSettings(), payload=5.0, t_end=0.5)
    thin = simulate_closed_loop(RIGID, RIGID, trajectory, ControllerSettings(), payload=5.0, t_end=0.5,
                                record_every=7)
    kept = np.append(np.arange(0, 1001, 7), 1000)
    np.testing.assert_array_equal(thin.times, full.times[kept])
    np.testing.assert_array_equal(thin.q, full.q[kept])
    np.testing.assert_array_equal(thin.tau, full.tau[kept])
    with pytest.raises(ValueError, match="record_every"):
        simulate_closed_loop(RIGID, RIGID, trajectory, ControllerSettings(), t_end=0.5, record_every=0)


def test_the_wall_clock_limit_starts_after_the_first_step(monkeypatch, paper_trajectory):
    """A first step as slow as a cold numba compile does not count against the limit, which is measured on the
    machine at run time (what made the first demo on a busy machine fail at a fixed 115 s); a budget of no
    evaluations per step stops the run at once."""
    import time

    import flexarm.simulate as simulate
    from flexarm.plant import ArmPlant

    step, slept = ArmPlant.step, []

    def slow_first_step(self, tau, h):
        if not slept:
            slept.append(time.sleep(2.0))  # beyond the whole 200-step run's limit counted from the start
        step(self, tau, h)

    monkeypatch.setattr(ArmPlant, "step", slow_first_step)
    monkeypatch.setattr(simulate, "WALL_LIMIT_S", 0.5)
    t_end = paper_trajectory.t_start + 0.2
    result = simulate.simulate_closed_loop(PAPER_ARM, None, paper_trajectory, t_end=t_end)
    assert slept and result.wall_s > 2.0 and result.times[-1] == pytest.approx(t_end)
    monkeypatch.setattr(simulate, "EVALUATIONS_PER_STEP", 0)
    monkeypatch.setattr(simulate, "WALL_LIMIT_S", 0.0)
    with pytest.raises(simulate.ClosedLoopError, match="wall-clock limit"):
        simulate.simulate_closed_loop(PAPER_ARM, None, paper_trajectory, t_end=t_end)
