"""Stage 1 (paper Secs. 2.1, 3, 4.1; Eqs. 1-3, 5-7): the stable-inversion trajectory checked against physics."""

import numpy as np
import pytest
from scipy.integrate import solve_bvp
from scipy.interpolate import CubicSpline

from flexarm.inversion import (WINDOW_END_TOLERANCE, InversionError, build_trajectory, equations_of_motion_residual,
                               internal_dynamics_poles, open_loop_replay)
from flexarm.inversion.learning import _linearised_at_rest
from flexarm.model import build_model, dynamics_terms, tip_deflections
from flexarm.params import PAPER_ARM
from flexarm.reference import CircleTrajectory

PAPER = PAPER_ARM


def _states(trajectory):
    q = np.concatenate([trajectory.q_rd, trajectory.q_f], axis=1)
    qd = np.concatenate([trajectory.q_rd_dot, trajectory.q_f_dot], axis=1)
    qdd = np.concatenate([trajectory.q_rd_ddot, trajectory.q_f_ddot], axis=1)
    return q, qd, qdd


def test_equations_of_motion_hold_along_the_trajectory(paper_trajectory):
    """Verification 1: the elastic rows of Eq. 5 along (q_rd, q_f, tau_ff) are at most 1e-6 of their inertial
    terms, and the rigid rows reproduce tau_ff (Eq. 7)."""
    model = build_model(PAPER)
    q, qd, qdd = _states(paper_trajectory)
    residual, inertial = equations_of_motion_residual(model, q, qd, qdd, paper_trajectory.tau_ff)
    f = model.elastic
    rel = np.abs(residual[:, f]).max() / np.abs(inertial[:, f]).max()
    print(f"elastic rows: max residual / max inertial term = {rel:.2e}")
    assert rel <= 1e-6
    assert np.abs(residual[:, model.rigid]).max() <= 1e-9 * np.abs(paper_trajectory.tau_ff).max()


def test_stored_derivatives_are_the_derivatives_of_the_stored_coordinates(paper_trajectory):
    """q_f', q_f'' and q_rd', q_rd'' in the file are the time derivatives of q_f and q_rd: an independent
    interpolating spline of the samples agrees within its own O(h^2) error."""
    t = paper_trajectory.times
    for name in ("q_f", "q_rd"):
        x = getattr(paper_trajectory, name)
        spline = CubicSpline(t, x)
        inner = slice(50, -50)  # away from the spline end conditions and the 1e-8-level fast tails
        for order, stored in ((1, getattr(paper_trajectory, name + "_dot")),
                              (2, getattr(paper_trajectory, name + "_ddot"))):
            err = np.abs(spline(t, order)[inner] - stored[inner]).max() / np.abs(stored).max()
            print(f"{name} derivative {order}: spline vs stored {err:.1e}")
            assert err < 1e-4


def test_open_loop_replay_draws_the_circle_and_beats_the_rigid_inverse(paper_trajectory):
    """Verification 2: the nominal plant driven by tau_ff alone follows the circle with its exact FEM tip within
    1 mm over the whole window; the rigid inverse (rigid IK + rigid computed torque) misses by >= 10x more."""
    from flexarm.baseline import rigid_inverse_trajectory

    model = build_model(PAPER)
    _, err = open_loop_replay(model, paper_trajectory)
    rigid = rigid_inverse_trajectory(PAPER, CircleTrajectory(), paper_trajectory.times, damping=1e-3)
    _, rigid_err = open_loop_replay(model, rigid)
    print(f"open-loop replay: stable inversion max tip error {err.max() * 1e3:.3f} mm, "
          f"rigid inverse {rigid_err.max() * 1e3:.1f} mm")
    assert err.max() <= 1e-3
    assert rigid_err.max() >= 10 * err.max()


def test_elastic_coordinates_bounded_and_at_rest_at_both_ends(paper_trajectory):
    """Verification 3: bounded deformation (small-deformation regime) that has died out to < 1e-6 at both
    window ends (pre- and post-actuation are complete); the motion happens inside [0, T]."""
    model = build_model(PAPER)
    q, _, _ = _states(paper_trajectory)
    tips = np.abs(tip_deflections(model, q)).max(axis=0)
    print(f"max elastic tip deflection per link {tips} m")
    assert np.all(tips < 0.05 * model.lengths) and tips[0] > 0.01
    assert np.abs(paper_trajectory.q_f[0]).max() < WINDOW_END_TOLERANCE
    assert np.abs(paper_trajectory.q_f[-1]).max() < WINDOW_END_TOLERANCE
    t = paper_trajectory.times
    pre = np.abs(paper_trajectory.q_f[t < 0]).max()
    assert 0 < pre < 1e-2 * np.abs(paper_trajectory.q_f).max()  # pre-actuation exists, and is small


def test_internal_dynamics_is_a_saddle():
    """Eq. 6 linearised at the start posture is hyperbolic with unstable modes: non-minimum phase, so forward
    integration diverges and the bounded inverse must be non-causal."""
    from flexarm.ik import initial_posture

    poles = internal_dynamics_poles(build_model(PAPER), initial_posture(PAPER.lengths, (9.0, 3.0)))
    assert (poles.real > 0).sum() > 0 and (poles.real < 0).sum() > 0
    assert np.abs(poles.real).min() > 1.0


def test_learning_agrees_with_an_independent_boundary_value_solver(paper_trajectory):
    """Cross-check of the learned q_f with scipy's collocation BVP solver on Eq. 6 (first-order form, the
    unstable rest modes pinned at the end of the window and the stable ones at its start), started from the
    quasi-static guess K q_f = -(M_fr y'' + V_f): agreement within 1 % of max |q_f| (measured ~3e-7)."""
    model = build_model(PAPER)
    n, m, f = model.n_links, model.n_elastic, model.elastic
    t = paper_trajectory.times
    y, y_dot, y_ddot = (CubicSpline(t, a) for a in (paper_trajectory.y, *_y_derivatives(model, paper_trajectory)))
    k_ff, d_ff, gamma = model.stiffness[f, f], model.damping[f, f], model.gamma

    def rhs(tt, z):
        x, xd = z[:m].T, z[m:].T
        q = np.concatenate([y(tt) - x @ gamma.T, x], 1)
        qd = np.concatenate([y_dot(tt) - xd @ gamma.T, xd], 1)
        M, V, G = dynamics_terms(model, q, qd)
        b = -(np.einsum("kij,kj->ki", M[:, f, :n], y_ddot(tt)) + V[:, f] + G[:, f] + xd @ d_ff.T + x @ k_ff.T)
        return np.concatenate([xd, np.linalg.solve(M[:, f, f] - M[:, f, :n] @ gamma, b[..., None])[..., 0]], 1).T

    def pinned(q_r, keep_unstable):
        lam, vec = np.linalg.eig(_linearised_at_rest(model, q_r))
        rows = np.linalg.inv(vec)[lam.real < 0 if keep_unstable else lam.real > 0]
        u, s, vt = np.linalg.svd(np.vstack([rows.real, rows.imag]))
        return vt[: int((s > 1e-10 * s[0]).sum())]

    left, right = pinned(paper_trajectory.y[0], True), pinned(paper_trajectory.y[-1], False)
    mesh = t[::2]
    q0 = np.concatenate([y(mesh), np.zeros((mesh.size, m))], 1)
    qd0 = np.concatenate([y_dot(mesh), np.zeros((mesh.size, m))], 1)
    M, V, _ = dynamics_terms(model, q0, qd0)
    guess = -np.linalg.solve(k_ff, (np.einsum("kij,kj->ki", M[:, f, :n], y_ddot(mesh)) + V[:, f]).T).T
    z0 = np.concatenate([guess, np.gradient(guess, mesh, axis=0)], 1).T
    sol = solve_bvp(rhs, lambda za, zb: np.concatenate([left @ za, right @ zb]), mesh, z0, tol=1e-6,
                    max_nodes=100000)
    assert sol.success, sol.message
    diff = np.abs(sol.sol(t)[:m].T - paper_trajectory.q_f).max() / np.abs(paper_trajectory.q_f).max()
    print(f"solve_bvp vs learning: max |difference| / max |q_f| = {diff:.2e}")
    # measured 3.1e-9 (solve_bvp tol 1e-6); stage 1's own q_f moves by ~3e-9 of max |q_f| between numpy versions
    assert diff < 3e-8


def _y_derivatives(model, trajectory):
    gamma = model.gamma
    return trajectory.q_rd_dot + trajectory.q_f_dot @ gamma.T, trajectory.q_rd_ddot + trajectory.q_f_ddot @ gamma.T


def test_too_fast_motion_is_refused_with_a_clear_error():
    """A 6 s circle bends link 1 by more than 5 % of its length: outside the small-deformation model."""
    with pytest.raises(InversionError, match="too fast.*link 1"):
        build_trajectory(PAPER, CircleTrajectory(duration=6.0))


def test_coarser_mesh_gives_the_same_deformation(paper_trajectory):
    """n_e = 1 solves the same internal dynamics (tip deflections within 1 % of n_e = 2 -- the quasi-static
    bending shape is captured by one element)."""
    coarse = build_trajectory(PAPER.replace(n_elements=1))
    fine = paper_trajectory
    tips = lambda tr, ne: np.abs(tip_deflections(build_model(PAPER.replace(n_elements=ne)),  # noqa: E731
                                                 np.concatenate([tr.q_rd, tr.q_f], 1))).max(0)
    np.testing.assert_allclose(tips(coarse, 1), tips(fine, 2), rtol=0.01)
