"""Tests of the Sec. 3.2 Lyapunov robust gain design (flexarm.robust)."""

import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

from flexarm.robust import (
    PAPER_GAIN_PARAMETER,
    UncertaintyBounds,
    gain_lower_bound,
    robust_gains,
)


def test_paper_bound_is_36_66():
    # 1 + 50·(0.1 + 2·sqrt(0.01 + 0.1·0.12·7)), worked by hand.
    expected = 1.0 + 50.0 * (0.1 + 2.0 * np.sqrt(0.01 + 0.1 * 0.12 * 7.0))
    bound = gain_lower_bound(UncertaintyBounds.paper())
    assert bound == pytest.approx(expected, rel=1e-14)
    assert bound == pytest.approx(36.66, abs=1e-2)


def test_paper_gain_admissible_and_gives_eq30():
    g = robust_gains(PAPER_GAIN_PARAMETER, n=3, bounds=UncertaintyBounds.paper())
    np.testing.assert_array_equal(g.Kp, 152.0 * np.eye(3))
    np.testing.assert_array_equal(g.Kv, 76.0 * np.eye(3))
    np.testing.assert_array_equal(g.K, np.hstack([152.0 * np.eye(3), 76.0 * np.eye(3)]))
    assert g.lower_bound == pytest.approx(36.66, abs=1e-2)


def test_gain_below_bound_rejected_with_both_numbers():
    with pytest.raises(ValueError, match=r"a = 36 .*36\.659"):
        robust_gains(36.0, bounds=UncertaintyBounds.paper())


@pytest.mark.parametrize("a", [1.5, PAPER_GAIN_PARAMETER, 1e3, 1e5])
@pytest.mark.parametrize("n", [1, 3])
def test_lyapunov_identity(a, n):
    g = robust_gains(a, n=n)
    residual = g.A_c.T @ g.P + g.P @ g.A_c + g.Q
    assert np.linalg.norm(residual) <= 1e-9 * np.linalg.norm(g.Q)
    P_indep = solve_continuous_lyapunov(g.A_c.T, -g.Q)
    assert np.linalg.norm(P_indep - g.P) <= 1e-9 * np.linalg.norm(g.P)


@pytest.mark.parametrize("a", [1.5, PAPER_GAIN_PARAMETER, 1e3])
def test_P_Q_positive_definite_and_eq24(a):
    g = robust_gains(a)
    assert np.all(np.linalg.eigvalsh(g.P) > 0.0)
    assert np.all(np.linalg.eigvalsh(g.Q) > 0.0)
    assert np.all(np.linalg.eigvalsh(g.Kv @ g.Kv - g.Kp) > 0.0)


def test_K_is_BtP_and_matches_paper_form():
    g = robust_gains(PAPER_GAIN_PARAMETER)
    B = np.vstack([np.zeros((3, 3)), np.eye(3)])
    np.testing.assert_array_equal(g.K, B.T @ g.P)
    np.testing.assert_allclose(g.K, np.hstack([g.Kv @ g.Kv / g.a, g.Kv]), rtol=1e-15)


def test_closed_loop_poles_paper_gain():
    g = robust_gains(PAPER_GAIN_PARAMETER)
    roots = np.sort(np.roots([1.0, 76.0, 152.0]).real)  # s² + Kv s + Kp
    np.testing.assert_allclose(roots, [-38 - np.sqrt(1292.0), -38 + np.sqrt(1292.0)], rtol=1e-12)
    expected = np.repeat(roots, 3)
    assert np.all(g.poles.real < 0.0)
    np.testing.assert_allclose(np.abs(g.poles.imag), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.sort(g.poles.real), expected, rtol=1e-10)


def test_closed_loop_structure():
    g = robust_gains(PAPER_GAIN_PARAMETER, n=2)
    expected = np.block([[np.zeros((2, 2)), np.eye(2)], [-152.0 * np.eye(2), -76.0 * np.eye(2)]])
    np.testing.assert_array_equal(g.A_c, expected)


def test_eq24_fails_for_a_at_most_one():
    with pytest.raises(ValueError, match="Eq. 24"):
        robust_gains(1.0)
    with pytest.raises(ValueError, match="Eq. 24"):
        robust_gains(0.5)
    robust_gains(1.0 + 1e-6)


def test_delta_bound_is_worst_case_for_scalar_nominal():
    b = UncertaintyBounds.paper()
    assert b.delta_bound == pytest.approx(2.0 / 3.0, rel=1e-15)
    m_bar = b.nominal_inertia
    rng = np.random.default_rng(0)
    worst = 0.0
    for i in range(200):
        Qr, _ = np.linalg.qr(rng.standard_normal((3, 3)))
        lam = rng.uniform(b.mu1, b.mu2, size=3)
        if i % 10 == 0:  # include the extreme inertias, where the bound is attained
            lam[:2] = b.mu1, b.mu2
        M = Qr @ np.diag(lam) @ Qr.T
        Delta = np.linalg.solve(M, m_bar * np.eye(3)) - np.eye(3)
        worst = max(worst, np.linalg.norm(Delta, 2))
    assert worst == pytest.approx(b.delta_bound, rel=1e-12)  # never exceeded, and attained
    # Attained at both extremes of the inertia interval.
    assert abs(m_bar / b.mu1 - 1.0) == pytest.approx(b.delta_bound, rel=1e-14)
    assert abs(m_bar / b.mu2 - 1.0) == pytest.approx(b.delta_bound, rel=1e-14)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(mu1=0.0), r"mu1 must be > 0, got 0\.0"),
        (dict(mu2=-1.0), r"mu2 must be > 0, got -1\.0"),
        (dict(beta1=-0.1), r"beta1 must be >= 0, got -0\.1"),
        (dict(c=float("nan")), r"c must be a finite real number, got nan"),
        (dict(beta0=True), r"beta0 must be a finite real number, got True"),
        (dict(mu1=0.2), r"mu1 must be <= mu2, got mu1=0\.2 > mu2=0\.1"),
    ],
)
def test_bounds_validation(kwargs, match):
    base = dict(mu1=0.02, mu2=0.1, beta0=0.1, beta1=0.1, beta2=0.1, c=7.0)
    with pytest.raises(ValueError, match=match):
        UncertaintyBounds(**{**base, **kwargs})


def test_bounds_are_frozen():
    b = UncertaintyBounds.paper()
    with pytest.raises(AttributeError):
        b.mu1 = 1.0


@pytest.mark.parametrize("a, n", [(-1.0, 3), (float("inf"), 3), (38.0, 0), (38.0, 2.0), (True, 3)])
def test_gain_argument_validation(a, n):
    with pytest.raises(ValueError):
        robust_gains(a, n=n)


def test_measured_bounds_on_the_paper_trajectory(paper_trajectory):
    """The README's robust-bound figures on the paper trajectory (stage 1, T = 12 s), computed here from the
    joint block of M directly (eigenvalues of M_rr at 0 and 5 kg, the extremes: the payload only adds
    inertia) and Eq. 27 written out, against flexarm.uncertainty and the pinned figures mu1 = 103,
    mu2 = 147 kg m^2, ||Delta|| <= 0.67, c = 0.44 rad/s^2, a > 1.07 (README rounding)."""
    import math

    from flexarm.model import build_model, dynamics_terms
    from flexarm.params import PAPER_ARM
    from flexarm.uncertainty import robust_bounds_along_trajectory

    every = 20
    q = np.concatenate([paper_trajectory.q_rd, paper_trajectory.q_f], axis=1)[::every]
    n = PAPER_ARM.n_links
    blocks = {}
    for payload in (0.0, 5.0):
        model = build_model(PAPER_ARM.replace(payload_mass=payload))
        blocks[payload] = dynamics_terms(model, q, np.zeros_like(q))[0][:, :n, :n]
    lam_min = {p: np.linalg.eigvalsh(m)[:, 0] for p, m in blocks.items()}
    mu1, mu2 = lam_min[0.0].min(), lam_min[5.0].max()  # 1 / max ||M_rr^-1||, 1 / min ||M_rr^-1||
    delta = np.linalg.norm(np.linalg.solve(blocks[5.0], blocks[0.0]) - np.eye(n), ord=2, axis=(1, 2)).max()
    c = np.linalg.norm(paper_trajectory.q_rd_ddot, axis=1).max()
    beta = 0.1
    a_bound = 1.0 + (beta + 2.0 * math.sqrt(beta * beta + beta * (mu1 + mu2) * c)) / mu1  # Eq. 27

    out = robust_bounds_along_trajectory(PAPER_ARM, paper_trajectory, every=every)["bounds"]["joint_block"]
    # the library's sweep over 0, 1, ..., 5 kg has the same extremes (round-off: measured <= 1e-15 relative)
    for mine, theirs in ((mu1, out["mu1"]), (mu2, out["mu2"]), (delta, out["delta_norm_max"]),
                         (a_bound, out["a_lower_bound"])):
        assert mine == pytest.approx(theirs, rel=1e-12)
    # pinned figures at the README's rounding (they move with stage 1 by ~1e-8 relative, measured)
    assert mu1 == pytest.approx(103, abs=0.5) and mu2 == pytest.approx(147, abs=0.5)
    assert delta == pytest.approx(0.67, abs=0.005) and delta < 1.0  # Eq. 17 holds
    assert c == pytest.approx(0.44, abs=0.005)
    assert a_bound == pytest.approx(1.07, abs=0.005) and a_bound < 38.0  # the design's a = 38 is admissible
