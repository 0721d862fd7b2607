"""Stage-2 control law (flexarm.control_law): Eq. 8 against a hand assembly from dynamics_terms / partition,
Eq. 7 at zero error, the switches, the gains' validation, the lead, interpolation, and the robust-design
bounds measured along a trajectory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flexarm.baseline import rigid_inverse_trajectory
from flexarm.control_law import ControllerSettings, control_law, control_terms
from flexarm.interpolation import TrajectoryInterpolator
from flexarm.model import build_model, dynamics_terms, partition
from flexarm.params import ArmParameters
from flexarm.reference import CircleTrajectory
from flexarm.robust import UncertaintyBounds, gain_lower_bound
from flexarm.trajectory import Trajectory
from flexarm.uncertainty import robust_bounds_along_trajectory

H = 1e-3
Q0 = np.array([1.05168, -0.78776, -0.85509])


def synthetic_trajectory(model, samples=401):
    """Smooth joint and elastic motions with analytic derivatives; tau_ff by Eq. 7 on ``model``."""
    times = -0.1 + H * np.arange(samples)
    n, m = model.n_links, model.n_elastic
    w = 2.0 * np.pi * np.array([0.7, 1.1, 1.9])
    amp = np.array([0.3, -0.2, 0.4])
    s, c = np.sin(np.outer(times, w)), np.cos(np.outer(times, w))
    q_rd, q_rd_dot, q_rd_ddot = Q0 + amp * s, amp * w * c, -amp * w**2 * s
    wf = 2.0 * np.pi * np.linspace(1.3, 3.1, max(m, 1))[:m]
    af = 1e-3 * np.linspace(1.0, -2.0, max(m, 1))[:m]
    sf, cf = np.sin(np.outer(times, wf)), np.cos(np.outer(times, wf))
    q_f, q_f_dot, q_f_ddot = af * sf, af * wf * cf, -af * wf**2 * sf
    q = np.concatenate([q_rd, q_f], axis=1)
    qd = np.concatenate([q_rd_dot, q_f_dot], axis=1)
    qdd = np.concatenate([q_rd_ddot, q_f_ddot], axis=1)
    M, V, G = dynamics_terms(model, q, qd)
    tau_ff = np.einsum("kij,kj->ki", M[:, :n, :], qdd) + V[:, :n] + G[:, :n]
    y = q_rd + q_f @ model.gamma.T
    return Trajectory(times, q_rd, q_rd_dot, q_rd_ddot, q_f, q_f_dot, q_f_ddot, y, tau_ff,
                      np.zeros((samples, 2)), {"arm": model.params.to_dict()})


@pytest.fixture(scope="module")
def flex():
    model = build_model(ArmParameters())
    return model, synthetic_trajectory(model)


@pytest.fixture(scope="module")
def rigid():
    params = ArmParameters(n_elements=0)
    times = -0.2 + 0.01 * np.arange(441)
    return build_model(params), rigid_inverse_trajectory(params, CircleTrajectory(duration=4.0), times)


def hand_eq8(model, traj, k, q_r, qd_r, kp, kv, feedforward=True, feedback=True):
    """Eq. 8 assembled by hand at grid sample k, with q = [q_r, q_f(t_k)], q' = [q_r', q_f'(t_k)]."""
    q = np.concatenate([q_r, traj.q_f[k]])
    qd = np.concatenate([qd_r, traj.q_f_dot[k]])
    M, V, G = dynamics_terms(model, q, qd)
    m_rr, m_rf, _, v_r, _ = partition(model, M, V)
    e, ed = traj.q_rd[k] - q_r, traj.q_rd_dot[k] - qd_r
    acc = np.zeros(model.n_links)
    if feedforward:
        acc = acc + traj.q_rd_ddot[k]
    if feedback:
        acc = acc + kp * e + kv * ed
    tau = m_rr @ acc
    if feedforward:
        tau = tau + m_rf @ traj.q_f_ddot[k] + v_r
    return tau


# ------------------------------------------------------------------------------------------ Eq. 7 / Eq. 8

@pytest.mark.parametrize("which", ["flex", "rigid"])
def test_zero_error_reproduces_tau_ff(which, request):
    model, traj = request.getfixturevalue(which)
    scale = np.abs(traj.tau_ff).max()
    for k in range(0, len(traj.times), 37):
        tau = control_law(model, traj, ControllerSettings(), traj.times[k], traj.q_rd[k], traj.q_rd_dot[k])
        np.testing.assert_allclose(tau, traj.tau_ff[k], rtol=0, atol=1e-12 * scale)


def test_zero_error_with_lead_is_tau_ff_ahead(flex):
    """With the state carried along the reference, the led law at zero error is exactly tau_ff(t + lead)."""
    model, traj = flex
    settings = ControllerSettings(feedforward_lead=3 * H)
    scale = np.abs(traj.tau_ff).max()
    for k in range(0, len(traj.times) - 3, 41):
        tau = control_law(model, traj, settings, traj.times[k], traj.q_rd[k], traj.q_rd_dot[k])
        np.testing.assert_allclose(tau, traj.tau_ff[k + 3], rtol=0, atol=1e-12 * scale)
        assert np.abs(traj.tau_ff[k + 3] - traj.tau_ff[k]).max() > 1e-4 * scale  # the lead matters here


@pytest.mark.parametrize("feedforward,feedback", [(True, True), (False, True), (True, False), (False, False)])
def test_switches_against_hand_assembled_eq8(flex, feedforward, feedback):
    model, traj = flex
    rng = np.random.default_rng(3)
    settings = ControllerSettings(feedforward=feedforward, feedback=feedback, feedforward_lead=0.0)
    for k in (0, 57, 200, 399):
        q_r = traj.q_rd[k] + rng.normal(0, 0.02, 3)
        qd_r = traj.q_rd_dot[k] + rng.normal(0, 0.1, 3)
        expected = hand_eq8(model, traj, k, q_r, qd_r, 152.0, 76.0, feedforward, feedback)
        terms = control_terms(model, traj, settings, traj.times[k], q_r, qd_r)
        np.testing.assert_allclose(terms.tau, expected, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(terms.tau, terms.feedforward + terms.feedback, rtol=1e-14, atol=1e-12)
        if not feedforward:
            assert not terms.feedforward.any()
        if not feedback:
            assert not terms.feedback.any()
    # feedforward + feedback parts separately: each is the hand-assembled law with the other switched off
    k, q_r, qd_r = 123, traj.q_rd[123] + 0.01, traj.q_rd_dot[123] - 0.05
    terms = control_terms(model, traj, ControllerSettings(feedforward_lead=0.0), traj.times[k], q_r, qd_r)
    np.testing.assert_allclose(terms.feedforward, hand_eq8(model, traj, k, q_r, qd_r, 152, 76, True, False),
                               rtol=1e-12)
    np.testing.assert_allclose(terms.feedback, hand_eq8(model, traj, k, q_r, qd_r, 152, 76, False, True),
                               rtol=1e-12)


def test_vector_gains_are_diagonal(flex):
    model, traj = flex
    kp, kv = np.array([100.0, 152.0, 210.0]), np.array([50.0, 76.0, 5.0])
    settings = ControllerSettings(Kp=tuple(kp), Kv=list(kv), feedforward_lead=0.0)
    k = 250
    q_r, qd_r = traj.q_rd[k] + [0.01, -0.02, 0.03], traj.q_rd_dot[k] + [0.1, 0.0, -0.2]
    np.testing.assert_allclose(control_law(model, traj, settings, traj.times[k], q_r, qd_r),
                               hand_eq8(model, traj, k, q_r, qd_r, kp, kv), rtol=1e-12)


def test_reference_state_option_is_pure_feedforward(flex):
    """feedforward_state='reference' with feedback off ignores the measurement: the law is tau_ff."""
    model, traj = flex
    settings = ControllerSettings(feedback=False, feedforward_state="reference", feedforward_lead=0.0)
    k = 300
    tau = control_law(model, traj, settings, traj.times[k], traj.q_rd[k] + 0.3, traj.q_rd_dot[k] - 1.0)
    np.testing.assert_allclose(tau, traj.tau_ff[k], rtol=1e-12)


def test_shape_mismatch_is_refused(flex, rigid):
    model, traj = flex
    rigid_model, _ = rigid
    with pytest.raises(ValueError, match="elastic coordinates"):
        control_law(rigid_model, traj, ControllerSettings(), 0.0, Q0, np.zeros(3))
    with pytest.raises(ValueError, match="shape"):
        control_law(model, traj, ControllerSettings(), 0.0, Q0[:2], np.zeros(3))


# ---------------------------------------------------------------------------------------------- gains

@pytest.mark.parametrize("field,value", [("Kp", -1.0), ("Kv", -0.5), ("Kp", math.nan), ("Kv", math.inf),
                                         ("Kp", [152.0, -1.0, 3.0]), ("Kv", [1.0, math.nan]), ("Kp", "152"),
                                         ("Kp", [[1.0, 2.0]]), ("Kv", True), ("Kp", []),
                                         ("Kv", ["a", 1.0, 2.0]), ("Kp", None)])
def test_gain_validation_names_field_and_value(field, value):
    with pytest.raises(ValueError, match=rf"^{field} = "):
        ControllerSettings(**{field: value})


@pytest.mark.parametrize("kwargs,pattern", [({"feedforward_lead": -1e-3}, "feedforward_lead = -0.001"),
                                            ({"feedforward_lead": math.nan}, "feedforward_lead = nan"),
                                            ({"feedforward": "yes"}, "feedforward = 'yes'"),
                                            ({"feedback": 1}, "feedback = 1"),
                                            ({"feedforward_state": "estimated"}, "feedforward_state")])
def test_other_settings_validated(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        ControllerSettings(**kwargs)


def test_gain_vector_length_checked_against_joints(flex):
    model, traj = flex
    settings = ControllerSettings(Kp=(1.0, 2.0))
    with pytest.raises(ValueError, match="Kp has 2 entries, expected one per joint \\(3\\)"):
        control_law(model, traj, settings, 0.0, Q0, np.zeros(3))


def test_defaults_and_robust_design():
    s = ControllerSettings()
    assert (s.Kp, s.Kv, s.feedforward, s.feedback, s.feedforward_lead) == (152.0, 76.0, True, True, None)
    r = ControllerSettings.from_robust_design(38.0, UncertaintyBounds.paper())
    assert (r.Kp, r.Kv) == (152.0, 76.0)
    kp, kv = r.gains(3)
    np.testing.assert_array_equal(kp, [152.0] * 3)
    np.testing.assert_array_equal(kv, [76.0] * 3)
    assert ControllerSettings.from_robust_design(10.0, feedback=False).Kp == 40.0
    with pytest.raises(ValueError, match="Eq. 27"):
        ControllerSettings.from_robust_design(30.0, UncertaintyBounds.paper())  # bound 36.66
    with pytest.raises(ValueError, match="Eq. 24"):
        ControllerSettings.from_robust_design(0.5)
    assert s.lead() == 0.0 and s.lead(1e-3) == 5e-4
    assert ControllerSettings(feedforward_lead=0.0).lead(1e-3) == 0.0


# ----------------------------------------------------------------------------------------- interpolation

def test_interpolator_matches_trajectory_interpolate(flex):
    _, traj = flex
    ref = TrajectoryInterpolator(traj)
    rng = np.random.default_rng(0)
    for t in np.concatenate([rng.uniform(-0.2, 0.4, 20), traj.times[[0, 1, 200, -1]], [-5.0, 5.0]]):
        sample = ref(t)
        expected = traj.interpolate(t)
        for name in sample._fields:
            np.testing.assert_allclose(getattr(sample, name), expected[name], rtol=1e-14, atol=1e-15)
        # independently of both: np.interp per column (holds the end samples outside the grid too)
        np.testing.assert_allclose(sample.q_f, [np.interp(t, traj.times, c) for c in traj.q_f.T], rtol=1e-13,
                                   atol=1e-15)
    # exact at the samples, linear between, held outside
    np.testing.assert_array_equal(ref(traj.times[17]).q_rd, traj.q_rd[17])
    np.testing.assert_allclose(ref(traj.times[17] + 0.25 * H).q_f, 0.75 * traj.q_f[17] + 0.25 * traj.q_f[18],
                               rtol=1e-12)
    np.testing.assert_array_equal(ref(traj.t_end + 1.0).tau_ff, traj.tau_ff[-1])
    np.testing.assert_array_equal(ref(traj.t_start - 1.0).q_rd_dot, traj.q_rd_dot[0])


def test_interpolator_refuses_non_uniform_grid(flex):
    _, traj = flex
    bad = Trajectory(**{**traj.__dict__, "times": traj.times + np.linspace(0, 1e-4, len(traj.times)) ** 2})
    with pytest.raises(ValueError, match="uniform"):
        TrajectoryInterpolator(bad)


# ------------------------------------------------------------------------------------- robust bounds

def test_robust_bounds_along_trajectory(rigid):
    _, traj = rigid
    params = ArmParameters()  # n_e = 2 plant; the rigid trajectory has no q_f -> undeformed estimate
    out = robust_bounds_along_trajectory(params, traj, payloads=[0.0, 2.5, 5.0], every=20)
    assert out["samples"] == len(range(0, len(traj.times), 20))
    assert out["c_measured"] == pytest.approx(np.linalg.norm(traj.q_rd_ddot, axis=1).max(), rel=1e-15)
    first = out["per_payload"][0]
    for key in ("full", "joint_block", "joint_effective"):
        assert first[key]["delta_norm_max"] <= 1e-10  # no payload: plant == nominal (round-off, cond(M) ~ 1e4)
        deltas = [e[key]["delta_norm_max"] for e in out["per_payload"]]
        assert deltas[0] < deltas[1] < deltas[2]
        b = out["bounds"][key]
        assert 0 < b["mu1"] <= b["mu2"] <= b["eig_max_max"]
        expected = gain_lower_bound(UncertaintyBounds(b["mu1"], b["mu2"], 0.1, 0.1, 0.1, out["c_measured"]))
        assert b["a_lower_bound"] == pytest.approx(expected, rel=1e-14)
    # Eq. 17 (||Delta|| < 1) holds for the joint block up to 5 kg, just (0.97), and fails for the full M (~40):
    # its smallest eigenvalue is the tiny inertia of an elastic slope coordinate.
    assert out["bounds"]["joint_block"]["delta_norm_max"] < 1.0 < out["bounds"]["full"]["delta_norm_max"]
    # Interlacing: lambda_min(M) <= lambda_min(Schur complement) <= lambda_min(M_rr)
    for entry in out["per_payload"]:
        full, eff, block = (entry[k]["inv_norm"]["max"] for k in ("full", "joint_effective", "joint_block"))
        assert full >= eff >= block
    # The arm's joint inertia is tens to thousands of kg m^2: 3 to 5 orders above the paper's mu's.
    assert out["bounds"]["joint_block"]["mu1"] > 10.0 and out["bounds"]["joint_block"]["eig_max_max"] > 1e3
    assert out["paper"]["a_lower_bound"] == pytest.approx(36.66, abs=0.01)
