"""Validation of the generalized-alpha plant integrator (flexarm.integrator).

Checks: energy behaviour of the undamped arm (bounded drift over 10 s, second-order convergence of the energy
error), equivalence of internal sub-stepping and manual stepping, input validation, no mutation of the input
state, robustness on fine meshes under a torque step (and temporal accuracy there), and exact serialisation
of the plant state.
"""

from __future__ import annotations

import functools
import math
import re

import numpy as np
import pytest

from flexarm import model as fm
from flexarm.integrator import IntegratorSettings, PlantState, advance, initial_state, simulate_open_loop
from flexarm.params import ArmParameters

PAPER = ArmParameters()
Q_R = np.array([0.3, 0.6, 0.9])


def static_deflection(model, tip_loads):
    """q_f = K^-1 f for transverse tip loads: a smooth (cubic) deformation of each link."""
    load = np.asarray(tip_loads, float) @ model.tip_deflection_map
    return np.linalg.solve(model.stiffness[model.elastic, model.elastic], load)


def undamped_model_and_state():
    """Undamped paper arm with joint rates (0.5, 0.3, -0.4) rad/s and tip deflections (2.4, -2.6, 4.1) cm."""
    model = fm.build_model(PAPER.replace(damping_ratio=0.0))
    q0 = np.concatenate([Q_R, static_deflection(model, [100.0, -80.0, 30.0])])
    qd0 = np.concatenate([[0.5, 0.3, -0.4], np.zeros(model.n_elastic)])
    return model, q0, qd0


def zero_torque(t):
    return np.zeros(3)


def smooth_torque(t):
    return np.array([120.0, -60.0, 20.0]) * math.sin(2.0 * math.pi * 0.5 * t)


def max_energy_error(model, q0, qd0, t_end, h, settings=IntegratorSettings()):
    _, q, qd = simulate_open_loop(model, initial_state(model, q0, qd0), zero_torque, t_end, h, settings)
    energy = fm.total_energy(model, q, qd)
    return np.max(np.abs(energy - energy[0])) / energy[0]


# ------------------------------------------------------------------------------------------------ energy

@pytest.mark.parametrize("rho_inf, bound", [(0.9, 1e-3), (1.0, 1e-3)])
def test_energy_drift_over_10s_is_bounded(rho_inf, bound):
    """Undamped, unforced arm integrated for 10 s at h = 1 ms (default settings, and rho_inf = 1): the total
    energy, a first integral of the exact flow, stays within 1e-3 relative (measured 2.5e-4 at the default
    rho_inf = 0.9, whose numerical dissipation of the high modes shows as a slow decrease, and 1.3e-4 at 1)."""
    model, q0, qd0 = undamped_model_and_state()
    drift = max_energy_error(model, q0, qd0, 10.0, 1e-3, IntegratorSettings(rho_inf=rho_inf))
    print(f"rho_inf = {rho_inf}: max relative energy drift over 10 s at h = 1 ms: {drift:.3e}")
    assert drift < bound


def test_energy_error_is_second_order_in_h():
    """Generalized-alpha is second-order accurate: over 1 s the maximal energy error shrinks by ~4 per halving
    of h (h = 1, 0.5, 0.25 ms, fixed steps): fitted order between 1.6 and 2.4."""
    model, q0, qd0 = undamped_model_and_state()
    steps = np.array([1e-3, 5e-4, 2.5e-4])
    fixed = IntegratorSettings(error_tol=1.0)  # error control off: the order of the underlying fixed-step scheme
    errors = np.array([max_energy_error(model, q0, qd0, 1.0, h, fixed) for h in steps])
    order = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    print(f"energy errors {errors} at h = {steps} s; halving ratios {errors[:-1] / errors[1:]}; order {order:.2f}")
    assert np.all(errors[:-1] / errors[1:] > 3.0)
    assert 1.6 < order < 2.4


def test_initial_state_is_consistent():
    """initial_state returns the acceleration of the equations of motion (a^ = a) for the given torque."""
    model, q0, qd0 = undamped_model_and_state()
    tau = np.array([10.0, -3.0, 1.0])
    state = initial_state(model, q0, qd0, tau)
    np.testing.assert_allclose(state.qdd, fm.forward_dynamics(model, q0, qd0, tau), rtol=1e-12,
                               atol=1e-12 * np.abs(state.qdd).max())
    np.testing.assert_array_equal(state.qdd_alpha, state.qdd)
    rest = initial_state(model, Q_R)  # joint angles only: undeformed, at rest
    np.testing.assert_array_equal(rest.q, np.concatenate([Q_R, np.zeros(model.n_elastic)]))
    np.testing.assert_array_equal(rest.qdd, 0.0)


# ------------------------------------------------------------------------------------------ stepping API

@pytest.mark.parametrize("h, max_step", [(4e-3, 1e-3), (2.5e-3, 1e-3), (1e-2, 3e-3)])
def test_max_step_splitting_equals_manual_substeps(h, max_step):
    """advance(h) with max_step < h takes ceil(h / max_step) equal internal steps under the same held torque
    (when error control refines no step); that must be the same computation as calling advance for each
    sub-step (same q, q', a, a^ to round-off)."""
    model = fm.build_model(PAPER)
    start = advance(model, initial_state(model, Q_R), np.array([30.0, -10.0, 5.0]), 2e-3)
    tau = np.array([50.0, -20.0, 8.0])  # a torque jump at the start of the split step
    split = advance(model, start, tau, h, IntegratorSettings(max_step=max_step, error_tol=1.0))
    n_sub = math.ceil(h / max_step)
    manual = start
    for _ in range(n_sub):
        manual = advance(model, manual, tau, h / n_sub, IntegratorSettings(max_step=h, error_tol=1.0))
    for name in ("q", "qd", "qdd", "qdd_alpha", "tau"):
        a, b = getattr(split, name), getattr(manual, name)
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13 * max(1.0, np.abs(b).max()), err_msg=name)
    assert split.time == pytest.approx(start.time + h, abs=1e-15)
    assert manual.time == pytest.approx(split.time, abs=1e-14)
    # Not a trivial identity: one big step differs.
    single = advance(model, start, tau, h, IntegratorSettings(max_step=h, error_tol=1.0))
    assert np.abs(single.q - split.q).max() > 1e-9


@pytest.mark.parametrize("h", [0.0, -1e-3, float("nan"), float("inf"), -float("inf"), True])
def test_advance_rejects_bad_step(h):
    """A step that is not a positive finite number (or is a bool) is refused with ValueError naming it."""
    model = fm.build_model(PAPER)
    state = initial_state(model, Q_R)
    with pytest.raises(ValueError, match=re.escape(repr(h))):
        advance(model, state, np.zeros(3), h)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_advance_rejects_nonfinite_torque(bad):
    """A NaN/inf torque is refused with ValueError naming the offending entry and value; the input state is
    untouched."""
    model = fm.build_model(PAPER)
    state = initial_state(model, Q_R)
    before = state.to_vector()
    # The value may be printed as the bare float or as numpy's repr, np.float64(nan).
    with pytest.raises(ValueError, match=rf"tau\[2\] = (np\.float64\()?{re.escape(repr(bad))}\b"):
        advance(model, state, np.array([1.0, bad, 0.0]), 1e-3)
    np.testing.assert_array_equal(state.to_vector(), before)
    with pytest.raises(ValueError, match="shape"):
        advance(model, state, np.zeros(2), 1e-3)


@pytest.mark.parametrize("h", [np.float32(1e-3), np.int64(1), np.float64(1e-3), 1], ids=["float32", "int64",
                                                                                        "float64", "int"])
def test_advance_accepts_numpy_scalar_step(h):
    """A positive finite real scalar (Python or numpy, any width) is a valid step size."""
    model = fm.build_model(PAPER)
    state = initial_state(model, Q_R)
    new = advance(model, state, np.zeros(3), h)
    assert new.time == pytest.approx(float(h))


def test_advance_does_not_mutate_input_state():
    """advance returns a new state and leaves its input bit-for-bit unchanged, including across a torque jump
    (which restarts the acceleration) and internal sub-steps; the new state shares no arrays with it."""
    model = fm.build_model(PAPER)
    state = advance(model, initial_state(model, Q_R), np.array([20.0, 0.0, 0.0]), 1e-3)
    before = state.to_vector().copy()
    new = advance(model, state, np.array([50.0, -30.0, 10.0]), 5e-3)
    np.testing.assert_array_equal(state.to_vector(), before)
    for name in ("q", "qd", "qdd", "qdd_alpha", "tau"):
        assert not np.shares_memory(getattr(new, name), getattr(state, name)), name
    assert new.time == pytest.approx(state.time + 5e-3)
    assert np.abs(new.q - state.q).max() > 0


# ----------------------------------------------------------------------- fine meshes under a torque step

TORQUE_STEP = np.full(3, 50.0)  # N.m on every joint, applied to the arm at rest


@functools.lru_cache(maxsize=None)
def torque_step_response(n_elements, max_step, t_end=0.1):
    """(model, state) after t_end s of TORQUE_STEP from rest at Q_R, in 10 ms communication steps (cached:
    callers must not modify the returned state)."""
    model = fm.build_model(PAPER.replace(n_elements=n_elements))
    state = initial_state(model, Q_R)
    for _ in range(int(round(t_end / 1e-2))):
        state = advance(model, state, TORQUE_STEP, 1e-2, IntegratorSettings(max_step=max_step))
    return model, state


@pytest.mark.parametrize("n_elements", [2, 4, 8, 16])
def test_torque_step_runs_on_fine_meshes(n_elements):
    """A 50 N.m step on every joint from rest, 0.1 s at the default max_step = 1 ms: the stiff modes of the
    fine meshes (highest locked-joint mode 123 Hz at n_e = 2, ~8 kHz at n_e = 16) get large accelerations, the
    modified Newton contracts poorly and the full-Newton fallback must take over. The step must succeed, stay
    finite, and move every joint in the direction of its torque at first (the rigid-body response)."""
    model, state = torque_step_response(n_elements, 1e-3)
    assert state.time == pytest.approx(0.1)
    assert np.all(np.isfinite(state.to_vector()))
    early = advance(model, initial_state(model, Q_R), TORQUE_STEP, 2e-3)
    print(f"n_e = {n_elements}: joint displacement after 0.1 s {state.q[:3] - Q_R} rad, "
          f"tip deflections {fm.tip_deflections(model, state.q)} m")
    assert np.all(early.q[:3] - Q_R > 0)
    assert np.abs(fm.tip_deflections(model, state.q)).max() < 0.1


@pytest.mark.parametrize("n_elements", [2, 4, 8, 16])
def test_torque_step_response_is_time_converged_at_default_step(n_elements):
    """Temporal accuracy of the same torque-step response: the joint displacements after 0.1 s at the default
    settings agree with a 10x finer max_step within 3 % of the largest displacement. At n_e = 16 this needs the
    error-controlled step halving (with fixed 1 ms steps joint 2 came out -4.2e-4 rad instead of +8.1e-4)."""
    _, coarse = torque_step_response(n_elements, 1e-3)
    _, fine = torque_step_response(n_elements, 1e-4)
    dq_coarse, dq_fine = coarse.q[:3] - Q_R, fine.q[:3] - Q_R
    err = np.abs(dq_coarse - dq_fine).max() / np.abs(dq_fine).max()
    print(f"n_e = {n_elements}: dq(0.1 s) at max_step 1 ms {dq_coarse}, at 0.1 ms {dq_fine}; rel. error {err:.2e}")
    assert err < 0.03


def test_torque_step_response_is_mesh_converged_at_fine_step():
    """With a time-converged step (max_step = 0.1 ms) the joint response to the torque step is a property of
    the physics, not of the mesh: n_e = 2, 4, 8 agree with n_e = 16 within 2 % of the largest displacement
    (and n_e = 8 within 0.2 %)."""
    dq = {ne: torque_step_response(ne, 1e-4)[1].q[:3] - Q_R for ne in (2, 4, 8, 16)}
    scale = np.abs(dq[16]).max()
    errors = {ne: np.abs(dq[ne] - dq[16]).max() / scale for ne in (2, 4, 8)}
    print(f"dq(0.1 s) at max_step 0.1 ms: {dq}; deviation from n_e = 16: {errors}")
    assert max(errors.values()) < 0.02
    assert errors[8] < 2e-3


# ------------------------------------------------------------------------------------------ serialisation

def test_plant_state_vector_round_trip_is_bit_exact():
    """PlantState.to_vector / from_vector is an exact (bitwise) round trip of time, q, q', a, a^, tau, the step
    refinement and M^-1 B, and from_vector rejects a vector of the wrong length or a refinement that is not an
    integer in [0, 20]."""
    model = fm.build_model(PAPER)
    state = advance(model, initial_state(model, Q_R), np.array([50.0, -20.0, 5.0]), 7e-3)
    state.time = 0.1 + 0.2  # a float that is not a short decimal
    state.q[4] = -0.0
    state.qd[5] = 5e-324  # denormal
    vector = state.to_vector()
    assert vector.shape == (2 + 4 * model.n_dof + model.n_links + model.n_dof * model.n_links,)
    back = PlantState.from_vector(vector, model.n_dof, model.n_links)
    assert back.time == state.time and isinstance(back.time, float)
    for name in ("q", "qd", "qdd", "qdd_alpha", "tau", "refinement", "inertia_input"):
        assert getattr(back, name).tobytes() == getattr(state, name).tobytes(), name
    assert back.to_vector().tobytes() == vector.tobytes()
    assert not np.shares_memory(back.q, vector)
    # Continuing from the restored state gives the identical trajectory.
    a = advance(model, state, np.array([50.0, -20.0, 5.0]), 3e-3)
    b = advance(model, back, np.array([50.0, -20.0, 5.0]), 3e-3)
    assert a.to_vector().tobytes() == b.to_vector().tobytes()
    with pytest.raises(ValueError, match="shape"):
        PlantState.from_vector(vector[:-1], model.n_dof, model.n_links)
    refinement_index = 1 + 4 * model.n_dof + model.n_links
    for bad in (-1.0, 0.5, 21.0, float("nan"), float("inf")):
        hostile = vector.copy()
        hostile[refinement_index] = bad
        with pytest.raises(ValueError, match="refinement"):
            PlantState.from_vector(hostile, model.n_dof, model.n_links)


def test_simulate_open_loop_grid_and_held_torque():
    """simulate_open_loop samples tau at the start of each step and holds it: identical to calling advance on
    the grid; the returned grid starts at the state time with spacing h."""
    model = fm.build_model(PAPER)
    state = initial_state(model, Q_R)
    t, q, qd = simulate_open_loop(model, state, smooth_torque, 0.05, 1e-3)
    assert t.shape == (51,) and q.shape == (51, model.n_dof) and qd.shape == q.shape
    np.testing.assert_allclose(np.diff(t), 1e-3, rtol=1e-9)
    manual = state
    for k in range(50):
        manual = advance(model, manual, smooth_torque(t[k]), 1e-3)
    np.testing.assert_array_equal(q[-1], manual.q)
    np.testing.assert_array_equal(qd[-1], manual.qd)



@pytest.mark.parametrize("rho_inf", [0.9, 1.0, 0.5])
def test_coefficients_are_chung_hulberts(rho_inf):
    """Generalized-alpha for second-order systems (Chung & Hulbert 1993, Eqs. 25 and 17): alpha_m =
    (2 rho - 1) / (rho + 1), alpha_f = rho / (rho + 1), gamma = 1/2 - alpha_m + alpha_f, beta = 1/4
    (1 - alpha_m + alpha_f)^2, written out here and pinned at the default rho_inf = 0.9 (alpha_m = 8/19,
    alpha_f = 9/19, gamma = 21/38, beta = 0.25 (20/19)^2): second order, unconditionally stable, and
    the high-frequency dissipation rho_inf."""
    alpha_m, alpha_f, beta, gamma = IntegratorSettings(rho_inf=rho_inf).coefficients
    assert alpha_m == pytest.approx((2 * rho_inf - 1) / (rho_inf + 1), rel=1e-15)
    assert alpha_f == pytest.approx(rho_inf / (rho_inf + 1), rel=1e-15)
    assert gamma == pytest.approx(0.5 - alpha_m + alpha_f, rel=1e-15)
    assert beta == pytest.approx(0.25 * (1 - alpha_m + alpha_f) ** 2, rel=1e-15)
    if rho_inf == 0.9:
        assert (alpha_m, alpha_f, gamma, beta) == pytest.approx((8 / 19, 9 / 19, 21 / 38, 0.25 * (20 / 19) ** 2),
                                                               rel=1e-15)


def test_error_control_resolves_torque_reversals_on_the_bare_arm():
    """The local error control is what keeps the plant accurate where torque jumps ring the stiff modes: the bare
    Table 1 arm (no motors, no damping), n_e = 2, a 2000 (1, 0.4, 0.1) N.m square wave reversing every 20 ms,
    0.2 s in 1 ms communication steps, against the same model on 10 us steps. Measured: 1.0e-3 (m or rad, any
    coordinate) with the default error_tol = 1e-6; 5.8e-2 with error_tol = 1e-3, i.e. with the error control
    practically off. The bound is 3x the measured error."""
    model = fm.build_model(ArmParameters(n_elements=2, damping_ratio=0.0))
    q0 = np.zeros(model.n_dof)
    q0[:3] = (0.3, 0.6, 0.9)

    def run(settings):
        state = initial_state(model, q0)
        for k in range(200):
            tau = 2000.0 * np.array([1.0, 0.4, 0.1]) * (1.0 if (k // 20) % 2 == 0 else -1.0)
            state = advance(model, state, tau, 1e-3, settings)
        return state.q

    reference = run(IntegratorSettings(max_step=1e-5, error_tol=1e-9))
    error = np.abs(run(IntegratorSettings()) - reference).max()
    assert error <= 3e-3, f"default integrator {error:.3g} from the 10 us reference (measured 1.0e-3)"


def test_torque_jump_restart_is_the_equations_of_motion():
    """A torque jump restarts a from the cached M(q)^-1 B instead of a new evaluation of M, V, g: the restarted
    acceleration must be the one of the equations of motion under the new torque (forward dynamics at the
    state), to the Newton tolerance. Measured relative difference ~1e-13."""
    model = fm.build_model(ArmParameters(n_elements=4, geometry="quadratic"), modes=4)
    state = initial_state(model, Q_R)
    for k in range(30):
        state = advance(model, state, smooth_torque(k * 1e-3), 1e-3)
    np.testing.assert_allclose(state.inertia_input, np.linalg.solve(fm.mass_matrix(model, state.q),
                                                                    fm.input_matrix(model)), rtol=1e-9, atol=0)
    jumped = np.array([300.0, -200.0, 50.0])
    restarted = state.qdd + state.inertia_input @ (jumped - state.tau)
    exact = fm.forward_dynamics(model, state.q, state.qd, jumped)
    error = np.abs(restarted - exact).max() / np.abs(exact).max()
    print(f"restart from the cached M^-1 B vs forward dynamics: {error:.2e} relative")
    assert error < 1e-9


def test_refinement_carries_over_between_calls():
    """Where the error control refines, the next advance starts at the refined step instead of retrying the
    full one: the bare arm under a 2000 N.m torque reversal refines, and the state says by how much; an arm at
    rest under no torque needs no refinement and stays at 0. The result matches a fresh start from the same
    state (the carried refinement changes the cost, not the accuracy, beyond the error tolerance)."""
    model = fm.build_model(ArmParameters(n_elements=2, damping_ratio=0.0))
    state = initial_state(model, np.concatenate([Q_R, np.zeros(model.n_elastic)]))
    for k in range(5):
        state = advance(model, state, np.array([2000.0, 800.0, 200.0]) * (-1) ** k, 1e-3)
    assert state.refinement[0] >= 1
    fresh = state.copy()
    fresh.refinement[:] = 0
    tau = np.array([2000.0, 800.0, 200.0])
    carried, restarted = advance(model, state, tau, 1e-3), advance(model, fresh, tau, 1e-3)
    assert np.abs(carried.q - restarted.q).max() < 1e-5  # a few error_tol (1e-6) per step
    rest = advance(model, initial_state(model, Q_R), np.zeros(3), 1e-3)
    assert rest.refinement[0] == 0


@pytest.mark.parametrize("geometry", ["linear", "quadratic"])
def test_plant_outputs_are_the_state_and_its_tip(geometry):
    """``ArmPlant.write_outputs`` (what the plant FMU serves, one compiled call): the joint states, the exact tip
    of ``flexarm.model.tip_position`` to the last bit, y = q_r + Gamma q_f (Eq. 1) and the tip deflections, after
    steps that deform the arm; a block of the wrong size or type is refused."""
    from flexarm.model import build_model, tip_position
    from flexarm.params import PAPER_ARM
    from flexarm.plant import ArmPlant

    model = build_model(PAPER_ARM.replace(geometry=geometry))
    plant = ArmPlant(model, [0.3, 0.6, 0.9])
    for _ in range(20):
        plant.step(np.array([300.0, -150.0, 60.0]), 1e-3)
    q, qd, n = plant.state.q, plant.state.qd, model.n_links
    out = plant.write_outputs(np.empty(4 * n + 2))
    assert np.array_equal(out[:2 * n], np.concatenate([q[:n], qd[:n]]))
    assert np.array_equal(out[2 * n:2 * n + 2], tip_position(model, q))
    assert np.allclose(out[2 * n + 2:3 * n + 2], q[:n] + model.gamma @ q[n:], rtol=0, atol=1e-15)
    assert np.allclose(out[3 * n + 2:], model.tip_deflection_map @ q[n:], rtol=0, atol=1e-15)
    assert np.abs(out[3 * n + 2:]).max() > 1e-6  # the torques did deform the links
    assert np.array_equal(plant.output_vector, out)
    for bad in (np.empty(4 * n + 1), np.empty(4 * n + 2, np.float32)):
        with pytest.raises(ValueError, match="float64 values"):
            plant.write_outputs(bad)
