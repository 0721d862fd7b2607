"""Validation of the floating-frame FEM arm model (flexarm.beam, flexarm.model) against independent physics.

Every test checks a property the model must have whatever its implementation: beam theory for the link FEM,
conservation of energy and the power balance for the equations of motion, Lagrangian structure (Christoffel
symbols, gradient of the potential) for V and g, the independent closed-form rigid arm of
``tests/support/rigid_arm_reference.py`` for the rigid limit and the payload, and the geometry of Eqs. 1-2 for the
kinematics. Long-running integrations use a compiled right-hand side built from the model's own kernel,
checked against ``forward_dynamics`` before use.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import rigid_arm_reference as ref
from flexarm import model as fm
from flexarm.beam import CLAMPED_FREE_BETA_L, clamped_free_frequencies, euler_bernoulli_frequencies, link_fem
from flexarm.integrator import acceleration
from flexarm.params import ArmParameters

PAPER = ArmParameters()
Q_R = np.array([0.3, 0.6, 0.9])  # a generic, non-singular configuration of the 3-link arm

# Arms used by the structural tests: the paper arm at several meshes, a payload/hub-inertia variant and arms
# with a different number of links.
STRUCTURE_CASES = {
    "paper-ne2": ArmParameters(),
    "paper-ne1": ArmParameters(n_elements=1),
    "paper-ne4": ArmParameters(n_elements=4),
    "paper-ne2-payload-hubs": ArmParameters(payload_mass=5.0, hub_inertia=(2.0, 1.0, 0.5)),
    "2-link-ne3": ArmParameters(lengths=(3.0, 2.5), areas=(0.0025, 0.0012), n_elements=3),
    "4-link-ne2": ArmParameters(lengths=(2.0, 1.8, 1.5, 1.2), areas=(0.003, 0.002, 0.0015, 0.001), n_elements=2,
                                payload_mass=2.0),
    "quadratic-ne3-payload-hubs": ArmParameters(n_elements=3, payload_mass=5.0, hub_inertia=(2.0, 1.0, 0.5),
                                                geometry="quadratic"),
    "quadratic-4-link-ne2": ArmParameters(lengths=(2.0, 1.8, 1.5, 1.2), areas=(0.003, 0.002, 0.0015, 0.001),
                                          n_elements=2, payload_mass=2.0, geometry="quadratic"),
}


# ------------------------------------------------------------------------------------------------ helpers

def fast_forward_dynamics(model):
    """A cheap closure q, q', tau -> q'' equivalent to ``fm.forward_dynamics`` (about 6 us instead of 37 us)."""
    data = (model.damping, model.stiffness) + model.kernel

    def acc(q, qd, tau):
        force = np.zeros(model.n_dof)
        force[: model.n_links] = tau
        return acceleration(np.ascontiguousarray(q), np.ascontiguousarray(qd), force, *data)

    return acc


def assert_matches_forward_dynamics(model, acc, states, tau_of_t=None):
    """The fast rhs must equal the public ``forward_dynamics`` (to solver round-off) on the given states."""
    n = model.n_dof
    for k, (t, x) in enumerate(states):
        tau = np.zeros(model.n_links) if tau_of_t is None else tau_of_t(t)
        a_pub = fm.forward_dynamics(model, x[:n], x[n : 2 * n], tau)
        a_fast = acc(x[:n], x[n : 2 * n], tau)
        np.testing.assert_allclose(a_fast, a_pub, rtol=0, atol=1e-11 * max(1.0, np.abs(a_pub).max()),
                                   err_msg=f"fast rhs differs from forward_dynamics at sample {k}")


def static_deflection(model, tip_loads):
    """q_f = K^-1 f for transverse loads at the link tips: a smooth (cubic) deformation of each link."""
    load = np.asarray(tip_loads, float) @ model.tip_deflection_map
    return np.linalg.solve(model.stiffness[model.elastic, model.elastic], load)


def random_state(model, rng, deflection=0.05, rate=1.0):
    """Random q_r in [-pi, pi], elastic coordinates ~ N(0, deflection), rates ~ N(0, rate)."""
    q = np.concatenate([rng.uniform(-np.pi, np.pi, model.n_links), rng.normal(0.0, deflection, model.n_elastic)])
    qd = np.concatenate([rng.normal(0.0, rate, model.n_links), rng.normal(0.0, 0.5 * rate, model.n_elastic)])
    return q, qd


def mass_matrix_gradient(model, q, eps=1e-6):
    """dM[i, j, k] = dM_ij / dq_k by central differences."""
    n = model.n_dof
    dM = np.empty((n, n, n))
    for k in range(n):
        step = np.zeros(n)
        step[k] = eps
        dM[:, :, k] = (fm.mass_matrix(model, q + step) - fm.mass_matrix(model, q - step)) / (2 * eps)
    return dM


def rigid_reference(params: ArmParameters) -> ref.RigidArmParams:
    """The closed-form rigid arm with the same geometry, density, hubs, payload and gravity."""
    density = set(params.density)
    assert len(density) == 1, "the reference arm has one density"
    return ref.RigidArmParams(lengths=params.lengths, areas=params.areas, density=density.pop(),
                              hub_inertia=params.hub_inertia, payload=params.payload_mass, gravity=params.gravity)


def torque_profile(t):
    """Smooth rest-to-rest-like torque profile (N.m): starts at zero with zero slope, two sign changes."""
    s = math.sin(math.pi * t / 2.0) ** 2
    return np.array([300.0, -150.0, 40.0]) * s * math.cos(math.pi * t)


# ------------------------------------------------------------------------------------- 1. link FEM vs beam

@pytest.mark.parametrize("link", [0, 1, 2])
def test_clamped_free_frequencies_match_euler_bernoulli(link):
    """Each bare link, clamped at its root: the Hermite FEM eigenfrequencies converge to the Euler-Bernoulli
    values (beta L = 1.87510, 4.69409, 7.85476): mode 1 < 0.1 % and mode 2 < 1 % at n_e = 2, mode 3 < 0.1 %
    at n_e = 8. FEM frequencies of a conforming element lie above the exact ones (Rayleigh-Ritz bound)."""
    p = PAPER
    args = (p.lengths[link], p.areas[link], p.youngs_modulus[link], p.density[link], p.second_moments[link])
    exact = euler_bernoulli_frequencies(*args, n_modes=3)
    # The analytical formula itself, from the clamped-free roots (independent of beam.py's constant table).
    np.testing.assert_allclose(CLAMPED_FREE_BETA_L[:3], [1.87510407, 4.69409113, 7.85475744], rtol=1e-8)
    ei, rho_a = args[2] * args[4], args[3] * args[1]
    np.testing.assert_allclose(exact[0], 1.87510407**2 / (2 * np.pi * args[0] ** 2) * np.sqrt(ei / rho_a), rtol=1e-8)

    f2 = clamped_free_frequencies(link_fem(*args, 2))
    f8 = clamped_free_frequencies(link_fem(*args, 8))
    err2 = (f2[:3] - exact) / exact
    err8 = (f8[:3] - exact) / exact
    print(f"link {link + 1}: exact {exact} Hz; n_e=2 rel. err {err2}; n_e=8 rel. err {err8}")
    assert len(f2) == 4 and len(f8) == 16
    assert 0 <= err2[0] < 1e-3
    assert 0 <= err2[1] < 1e-2
    assert 0 <= err8[2] < 1e-3
    assert np.all(err8 >= -1e-12) and np.all(err8 <= err2 + 1e-12)  # upper bound, monotone in the mesh


def test_single_element_per_link_builds_and_works():
    """n_e = 1 (one Hermite element, 2 elastic DOF per link) is a valid model: the first clamped-free mode is
    within 0.5 % of beam theory, M is SPD, forward dynamics and the locked-joint spectrum are finite."""
    p = ArmParameters(n_elements=1)
    model = fm.build_model(p)
    assert model.n_dof == 3 + 3 * 2
    for i, link in enumerate(model.links):
        exact = euler_bernoulli_frequencies(p.lengths[i], p.areas[i], p.youngs_modulus[i], p.density[i],
                                            p.second_moments[i], 1)
        assert abs(clamped_free_frequencies(link)[0] / exact[0] - 1) < 5e-3
    q = np.concatenate([Q_R, static_deflection(model, [100.0, -80.0, 30.0])])
    qd = np.r_[0.5, 0.3, -0.4, np.zeros(model.n_elastic)]
    M = fm.mass_matrix(model, q)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    a = fm.forward_dynamics(model, q, qd, np.array([10.0, -5.0, 1.0]))
    assert a.shape == (model.n_dof,) and np.all(np.isfinite(a))
    f = fm.locked_joint_frequencies(model, Q_R)
    assert f.shape == (6,) and np.all(f > 0) and np.all(np.diff(f) > 0)


# ---------------------------------------------------------------------------------- 2. energy conservation

def energy_initial_condition(model):
    """Joint rates plus a smooth elastic deformation (static deflection under tip loads, tips 2.4/-2.6/4.1 cm)."""
    q0 = np.concatenate([Q_R, static_deflection(model, [100.0, -80.0, 30.0])])
    qd0 = np.concatenate([[0.5, 0.3, -0.4], np.zeros(model.n_elastic)])
    return q0, qd0


@pytest.mark.slow  # DOP853 over seconds of motion: 30-46 s
def test_energy_conserved_without_damping_and_torque():
    """Undamped, unforced arm: the total energy T + U is a first integral of the equations of motion, so an
    accurate integration of forward_dynamics (DOP853, rtol 1e-10, atol 1e-12, 10 s) keeps it: measured 5.9e-12
    relative, asserted < 5e-11 (8x; DOP853's own error at this rtol). A wrong V (not the Christoffel form of M)
    or a K/M inconsistency shows up as a secular drift."""
    model = fm.build_model(PAPER.replace(damping_ratio=0.0))
    n = model.n_dof
    q0, qd0 = energy_initial_condition(model)
    np.testing.assert_allclose(fm.tip_deflections(model, q0), [0.0236, -0.0260, 0.0409], atol=1e-3)
    acc = fast_forward_dynamics(model)
    zero = np.zeros(model.n_links)

    def rhs(t, x):
        return np.concatenate([x[n:], acc(x[:n], x[n:], zero)])

    start = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, 10.0), np.concatenate([q0, qd0]), method="DOP853", rtol=1e-10, atol=1e-12)
    wall = time.perf_counter() - start
    assert sol.success, sol.message
    assert_matches_forward_dynamics(model, acc, list(zip(sol.t[:: max(1, len(sol.t) // 7)],
                                                         sol.y.T[:: max(1, len(sol.t) // 7)])))
    energy = fm.total_energy(model, sol.y[:n].T, sol.y[n:].T)
    strain = fm.potential_energy(model, sol.y[:n].T)
    drift = np.max(np.abs(energy - energy[0])) / energy[0]
    print(f"E0 = {energy[0]:.6g} J (strain {strain[0]:.4g} J, strain range {strain.min():.3g}..{strain.max():.3g} J)"
          f", max relative drift over 10 s = {drift:.3e}, {sol.nfev} rhs calls, {wall:.2f} s")
    assert strain.max() - strain.min() > 0.5  # energy really is exchanged between the rigid and elastic parts
    assert drift < 5e-11


def test_power_balance_with_torque_damping_and_payload():
    """With structural damping (zeta = 1 %), a 5 kg payload and a smooth torque profile, the work-energy
    theorem  E(t) - E(0) = int tau . q_r' dt - int q'^T D q' dt  holds: measured 1.2e-13 relative, asserted
    < 1e-12 (8x). The two power integrals are integrated with the state (augmented ODE), so there is no
    quadrature error."""
    model = fm.build_model(PAPER.replace(payload_mass=5.0))
    n = model.n_dof
    acc = fast_forward_dynamics(model)
    damping = model.damping

    def rhs(t, x):
        q, qd = x[:n], x[n : 2 * n]
        tau = torque_profile(t)
        return np.concatenate([qd, acc(q, qd, tau), [tau @ qd[: model.n_links], qd @ damping @ qd]])

    q0 = np.concatenate([Q_R, static_deflection(model, [50.0, -40.0, 15.0])])
    qd0 = np.concatenate([[0.2, -0.1, 0.3], np.zeros(model.n_elastic)])
    sol = solve_ivp(rhs, (0.0, 3.0), np.concatenate([q0, qd0, [0.0, 0.0]]), method="DOP853", rtol=1e-10,
                    atol=1e-12)
    assert sol.success, sol.message
    assert_matches_forward_dynamics(model, acc, [(t, x) for t, x in zip(sol.t[::50], sol.y.T[::50])],
                                    torque_profile)
    q, qd = sol.y[:n].T, sol.y[n : 2 * n].T
    work, dissipated = sol.y[2 * n], sol.y[2 * n + 1]
    energy = fm.total_energy(model, q, qd)
    # The integrand of the dissipation integral is model.dissipated_power.
    np.testing.assert_allclose(fm.dissipated_power(model, qd), np.einsum("ti,ij,tj->t", qd, damping, qd),
                               rtol=1e-13)
    residual = (energy - energy[0]) - (work - dissipated)
    scale = max(np.max(np.abs(work)), np.max(np.abs(energy - energy[0])))
    rel = np.max(np.abs(residual)) / scale
    print(f"work {work[-1]:.6g} J, dissipated {dissipated[-1]:.6g} J, dE {energy[-1] - energy[0]:.6g} J, "
          f"max |balance residual| / {scale:.4g} J = {rel:.3e}")
    assert dissipated[-1] > 1e-3 * scale  # the damping really does work
    assert rel < 1e-12


@pytest.mark.slow  # DOP853 over seconds of motion: 30-46 s
def test_power_balance_under_gravity():
    """Same balance with a non-zero in-plane gravity: E includes the gravity potential, so the g(q) of the
    dynamics must be consistent with potential_energy (1 s, zeta = 1 %, no torque): measured 2.1e-15
    relative, asserted < 2e-14."""
    model = fm.build_model(PAPER.replace(gravity=(0.5, -2.0)))
    n = model.n_dof
    acc = fast_forward_dynamics(model)
    zero = np.zeros(model.n_links)

    def rhs(t, x):
        q, qd = x[:n], x[n : 2 * n]
        return np.concatenate([qd, acc(q, qd, zero), [qd @ model.damping @ qd]])

    q0 = np.concatenate([Q_R, np.zeros(model.n_elastic)])
    sol = solve_ivp(rhs, (0.0, 1.0), np.concatenate([q0, np.zeros(n), [0.0]]), method="DOP853", rtol=1e-10,
                    atol=1e-12)
    assert sol.success, sol.message
    q, qd, dissipated = sol.y[:n].T, sol.y[n : 2 * n].T, sol.y[2 * n]
    energy = fm.total_energy(model, q, qd)
    kinetic = fm.kinetic_energy(model, q, qd)
    rel = np.max(np.abs(energy - energy[0] + dissipated)) / np.max(kinetic)
    print(f"kinetic energy gained {kinetic[-1]:.5g} J, dissipated {dissipated[-1]:.4g} J, balance error {rel:.3e}")
    assert kinetic[-1] > 10.0  # the arm really falls
    assert rel < 2e-14


# ------------------------------------------------------------------------- 4. Lagrangian structure of M, V, g

@pytest.mark.parametrize("case", list(STRUCTURE_CASES))
def test_coriolis_vector_is_christoffel_form_of_mass_matrix(case):
    """V(q, q') must be the Coriolis/centrifugal vector of the kinetic energy 1/2 q'^T M(q) q':
    V_i = sum_jk Gamma_ijk q'_j q'_k with Gamma_ijk = 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i), the derivatives
    of M taken by central differences (eps = 1e-6): measured 3e-10 to 9e-10 relative at random states (the
    differences' truncation and round-off), asserted < 5e-9."""
    model = fm.build_model(STRUCTURE_CASES[case])
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(3):
        q, qd = random_state(model, rng)
        dM = mass_matrix_gradient(model, q)
        christoffel = 0.5 * (dM + dM.transpose(0, 2, 1) - dM.transpose(2, 0, 1))
        v_fd = np.einsum("ijk,j,k->i", christoffel, qd, qd)
        v = fm.coriolis_centrifugal(model, q, qd)
        worst = max(worst, np.linalg.norm(v - v_fd) / np.linalg.norm(v))
    print(f"{case}: n_dof {model.n_dof}, max relative error of V vs Christoffel form {worst:.2e}")
    assert worst < 5e-9


@pytest.mark.parametrize("case", list(STRUCTURE_CASES))
def test_mass_matrix_symmetric_positive_definite(case):
    """M(q) is a kinetic-energy metric: symmetric and positive definite at random states (incl. deformed)."""
    model = fm.build_model(STRUCTURE_CASES[case])
    rng = np.random.default_rng(2)
    qs = np.array([random_state(model, rng, deflection=0.2)[0] for _ in range(20)])
    Ms = fm.mass_matrix(model, qs)  # batched evaluation
    for q, M in zip(qs, Ms):
        np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-13 * np.abs(M).max())
        np.testing.assert_array_equal(M, fm.mass_matrix(model, q))  # batch == single evaluation
        eig = np.linalg.eigvalsh(M)
        assert eig[0] > 0, f"M not positive definite, smallest eigenvalue {eig[0]}"
    # kinetic_energy is 1/2 q'^T M q' and positive for any non-zero rate.
    qd = rng.normal(size=model.n_dof)
    assert fm.kinetic_energy(model, qs[0], qd) == pytest.approx(0.5 * qd @ Ms[0] @ qd, rel=1e-13)


@pytest.mark.parametrize("case", ["paper-ne2", "paper-ne2-payload-hubs", "2-link-ne3", "4-link-ne2",
                                  "quadratic-ne3-payload-hubs", "quadratic-4-link-ne2"])
def test_gravity_forces_are_gradient_of_potential(case):
    """With a non-zero in-plane gravity vector, g(q) + K q equals the gradient of potential_energy (gravity
    potential plus strain energy), by central differences (relative error < 1e-7)."""
    model = fm.build_model(STRUCTURE_CASES[case].replace(gravity=(3.0, -9.81)))
    rng = np.random.default_rng(3)
    for _ in range(3):
        q, _ = random_state(model, rng)
        eps = 1e-6
        grad = np.array([(fm.potential_energy(model, q + eps * e) - fm.potential_energy(model, q - eps * e)) / (2 * eps)
                         for e in np.eye(model.n_dof)])
        analytic = fm.gravity_forces(model, q) + model.stiffness @ q
        assert np.abs(fm.gravity_forces(model, q)).max() > 1.0
        np.testing.assert_allclose(analytic, grad, rtol=0, atol=1e-7 * np.abs(grad).max())
    # nonlinear_effects = V + g
    q, qd = random_state(model, rng)
    np.testing.assert_allclose(fm.nonlinear_effects(model, q, qd),
                               fm.coriolis_centrifugal(model, q, qd) + fm.gravity_forces(model, q), rtol=1e-14)


# ----------------------------------------------------------------------------- 5/6. rigid limit and payload

@pytest.mark.parametrize("changes", [{}, {"hub_inertia": (3.0, 2.0, 0.7)}, {"payload_mass": 5.0},
                                     {"gravity": (1.0, -9.81), "payload_mass": 5.0}],
                         ids=["bare", "hub-inertia", "payload", "payload-gravity"])
def test_rigid_model_terms_match_closed_form_reference(changes):
    """n_e = 0 is the rigid arm: M(q), V(q, q') and g(q) equal the independent closed-form rigid model
    (uniform rods, hub rotors, tip point mass) to round-off at random states."""
    params = ArmParameters(n_elements=0, **changes)
    model = fm.build_model(params)
    rp = rigid_reference(params)
    assert model.n_dof == 3
    rng = np.random.default_rng(4)
    for _ in range(5):
        q, qd = rng.uniform(-np.pi, np.pi, 3), rng.normal(size=3)
        M, V, G = fm.dynamics_terms(model, q, qd)
        Mr = ref.mass_matrix(q, rp)
        np.testing.assert_allclose(M, Mr, rtol=0, atol=1e-13 * np.abs(Mr).max())
        np.testing.assert_allclose(V, ref.coriolis(q, qd, rp), rtol=0, atol=1e-12 * np.abs(Mr).max())
        np.testing.assert_allclose(G, ref.gravity(q, rp), rtol=0, atol=1e-12 * (1 + np.abs(G).max()))
        assert fm.potential_energy(model, q) == pytest.approx(ref.potential_energy(q, rp), rel=1e-13, abs=1e-9)


@pytest.mark.parametrize("changes", [{}, {"hub_inertia": (3.0, 2.0, 0.7)}, {"payload_mass": 5.0}],
                         ids=["bare", "hub-inertia", "payload"])
def test_flexible_mass_matrix_rigid_block_at_zero_deformation(changes):
    """At q_f = 0, the rigid block M_rr of the flexible model (any n_e) is the rigid-arm inertia: the FEM shape
    integrals add nothing to the joint inertia of the undeformed arm."""
    params = ArmParameters(**changes)
    model = fm.build_model(params)
    rp = rigid_reference(params)
    rng = np.random.default_rng(5)
    for _ in range(3):
        q_r = rng.uniform(-np.pi, np.pi, 3)
        M = fm.mass_matrix(model, np.concatenate([q_r, np.zeros(model.n_elastic)]))
        Mr = ref.mass_matrix(q_r, rp)
        np.testing.assert_allclose(fm.partition(model, M)[0], Mr, rtol=0, atol=1e-12 * np.abs(Mr).max())


def test_rigid_model_motion_with_payload_matches_reference():
    """n_e = 0 with a 5 kg payload: forward_dynamics integrated under the torque profile (2 s) reproduces the
    reference rigid arm's joint motion (both DOP853 at rtol 1e-10; agreement < 1e-8 rad)."""
    params = ArmParameters(n_elements=0, payload_mass=5.0)
    model = fm.build_model(params)
    t_eval = np.linspace(0.0, 2.0, 101)
    qd0 = np.array([0.1, -0.2, 0.3])
    _, q_ref, _ = ref.simulate(Q_R, qd0, lambda t, q, qd: torque_profile(t), (0.0, 2.0), rigid_reference(params),
                               t_eval=t_eval)
    sol = solve_ivp(lambda t, x: np.concatenate([x[3:], fm.forward_dynamics(model, x[:3], x[3:], torque_profile(t))]),
                    (0.0, 2.0), np.concatenate([Q_R, qd0]), method="DOP853", rtol=1e-10, atol=1e-12, t_eval=t_eval)
    err = np.abs(sol.y[:3].T - q_ref).max()
    print(f"joint motion {np.ptp(q_ref, axis=0)} rad, max deviation from reference {err:.2e} rad")
    assert np.ptp(q_ref, axis=0).min() > 0.1
    assert err < 1e-8


@pytest.mark.parametrize("payload", [0.0, 5.0])
def test_flexible_model_rigid_limit_matches_reference(payload):
    """With E scaled by 1e6 the links are effectively rigid (tip deflections ~1e-8 m, modes at ~kHz..100 kHz):
    the flexible model's joint motion under the torque profile over 2 s, integrated with the project's
    generalized-alpha integrator (stiff-stable, h = 1 ms, torque sampled at mid-step), matches the closed-form
    rigid 3-link arm within 1e-4 rad (measured ~2e-6, the zero-order-hold error of the torque)."""
    from flexarm.integrator import initial_state, simulate_open_loop

    params = ArmParameters(youngs_modulus=206.0e9 * 1e6, payload_mass=payload)
    model = fm.build_model(params)
    h, t_end = 1e-3, 2.0
    t_eval = np.linspace(0.0, t_end, 201)
    _, q_ref, _ = ref.simulate(Q_R, np.zeros(3), lambda t, q, qd: torque_profile(t), (0.0, t_end),
                               rigid_reference(params), t_eval=t_eval)
    t, q, _ = simulate_open_loop(model, initial_state(model, Q_R), lambda t: torque_profile(t + h / 2), t_end, h)
    q_r = np.array([np.interp(t_eval, t, q[:, i]) for i in range(3)]).T
    err = np.abs(q_r - q_ref).max()
    deflection = np.abs(fm.tip_deflections(model, q)).max()
    print(f"payload {payload} kg: joint travel {np.ptp(q_ref, axis=0)} rad, max |tip deflection| "
          f"{deflection:.2e} m, max joint deviation {err:.2e} rad")
    assert np.ptp(q_ref, axis=0).min() > 0.1
    assert deflection < 1e-6
    assert err < 1e-4


# --------------------------------------------------------------------------------------------- 7. kinematics

def test_tip_position_of_undeformed_arm_is_rigid_forward_kinematics():
    """q_f = 0: joint positions and tip are the rigid forward kinematics sum_j L_j (cos th_j, sin th_j) with
    th_j = q_1 + ... + q_j; the frame angles are th_j."""
    model = fm.build_model(PAPER)
    rng = np.random.default_rng(6)
    q_r = rng.uniform(-np.pi, np.pi, (10, 3))
    q = np.concatenate([q_r, np.zeros((10, model.n_elastic))], -1)
    th = np.cumsum(q_r, -1)
    L = np.asarray(PAPER.lengths)
    links = L[:, None] * np.stack([np.cos(th), np.sin(th)], -1)  # (10, 3, 2)
    joints = np.concatenate([np.zeros((10, 1, 2)), np.cumsum(links, 1)], 1)
    origins, angles = fm.frames(model, q)
    np.testing.assert_allclose(origins, joints, rtol=0, atol=1e-13)
    np.testing.assert_allclose(angles, th, rtol=0, atol=1e-13)
    np.testing.assert_allclose(fm.tip_position(model, q), joints[:, -1], rtol=0, atol=1e-13)
    np.testing.assert_allclose(fm.approximate_tip(model, fm.modified_joint_angles(model, q)), joints[:, -1],
                               rtol=0, atol=1e-13)


def test_tip_position_with_deformation_geometry():
    """A deformed link i ends at o_i + R(th_i) (L_i, w_i(L_i)) and the next frame turns by w_i'(L_i): check
    frames against an independent evaluation from the FEM shape functions."""
    model = fm.build_model(PAPER.replace(n_elements=3))
    rng = np.random.default_rng(7)
    q = np.concatenate([rng.uniform(-np.pi, np.pi, 3), rng.normal(0, 0.05, model.n_elastic)])
    me = model.n_link_dof
    o, th = np.zeros(2), 0.0
    for i, link in enumerate(model.links):
        th += q[i]
        qf = q[3 + i * me : 3 + (i + 1) * me]
        w_tip = (link.shape_functions(np.array([link.length])) @ qf)[0]
        slope = (link.shape_functions(np.array([link.length * (1 - 1e-7)])) @ qf
                 - link.shape_functions(np.array([link.length * (1 - 2e-7)])) @ qf)[0] / (link.length * 1e-7)
        assert w_tip == pytest.approx(qf[-2], abs=1e-14)  # the tip node carries (w, w')
        assert slope == pytest.approx(qf[-1], abs=1e-6)
        o = o + np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]) @ [link.length, w_tip]
        th += qf[-1]
    np.testing.assert_allclose(fm.tip_position(model, q), o, rtol=0, atol=1e-13)


def test_modified_joint_angles_give_tip_to_second_order():
    """Eqs. 1-2: with y = q_r + Gamma q_f, the absolute chord angle of link i equals y_1 + ... + y_i up to
    O(w^3) (atan(w/L) - w/L) and r(y) equals the exact tip up to the chord shortening O(w^2 / L). Scaling the
    deformation by s, the tip error must scale like s^2 (ratio 4 per halving) and the chord-angle error like
    s^3 (ratio 8). This holds for the first-order-exact slope weight alpha = 1 of Gamma."""
    model = fm.build_model(PAPER.replace(gamma_slope_weight=1.0))
    rng = np.random.default_rng(8)
    q_r = np.array([0.4, -0.7, 1.1])
    shape = static_deflection(model, [300.0, -250.0, 60.0]) + 0.3 * rng.normal(0, 0.02, model.n_elastic)
    tip_err, chord_err = [], []
    scales = [0.4, 0.2, 0.1, 0.05]
    for s in scales:
        q = np.concatenate([q_r, s * shape])
        y = fm.modified_joint_angles(model, q)
        tip_err.append(np.linalg.norm(fm.approximate_tip(model, y) - fm.tip_position(model, q)))
        origins, _ = fm.frames(model, q)
        chord = np.diff(origins, axis=0)
        chord_angle = np.arctan2(chord[:, 1], chord[:, 0])
        chord_err.append(np.abs(np.angle(np.exp(1j * (chord_angle - np.cumsum(y))))).max())
    tip_ratio = np.array(tip_err[:-1]) / tip_err[1:]
    chord_ratio = np.array(chord_err[:-1]) / chord_err[1:]
    print(f"tip errors {np.array(tip_err)} m, halving ratios {tip_ratio}; chord-angle errors {np.array(chord_err)}"
          f" rad, ratios {chord_ratio}")
    assert tip_err[0] > 1e-5  # the deformation is not trivially small
    np.testing.assert_allclose(tip_ratio, 4.0, rtol=0.05)
    np.testing.assert_allclose(chord_ratio, 8.0, rtol=0.1)


def test_slope_weight_below_one_leaves_the_predicted_first_order_chord_error():
    """With alpha < 1 (the default 0.95) cumsum(y) misses the chord angle of link i by exactly
    (1 - alpha) sum_{j<i} (w_j'(L_j) - w_j(L_j)/L_j), up to the O(w^3) of the first-order chord angle."""
    alpha = PAPER.gamma_slope_weight
    assert alpha < 1.0
    model = fm.build_model(PAPER)
    q = np.concatenate([[0.4, -0.7, 1.1], 0.1 * static_deflection(model, [300.0, -250.0, 60.0])])
    origins, _ = fm.frames(model, q)
    chord = np.diff(origins, axis=0)
    chord_angle = np.arctan2(chord[:, 1], chord[:, 0])
    tips = q[3:].reshape(3, -1)
    gap = tips[:, -1] - tips[:, -2] / model.lengths  # w' - w/L at each tip
    predicted = (1 - alpha) * np.concatenate([[0.0], np.cumsum(gap[:-1])])
    error = chord_angle - np.cumsum(fm.modified_joint_angles(model, q))
    assert np.abs(predicted).max() > 1e-5
    np.testing.assert_allclose(error, predicted, rtol=0, atol=1e-3 * np.abs(predicted).max())


def test_joint_angles_from_modified_inverts_modified_joint_angles():
    """q_r = y - Gamma q_f inverts Eq. 1 exactly (batched and single), and Gamma touches only tip DOFs."""
    model = fm.build_model(PAPER.replace(n_elements=3))
    rng = np.random.default_rng(9)
    q = np.concatenate([rng.uniform(-np.pi, np.pi, (5, 3)), rng.normal(0, 0.05, (5, model.n_elastic))], -1)
    y = fm.modified_joint_angles(model, q)
    np.testing.assert_allclose(fm.joint_angles_from_modified(model, y, q[:, 3:]), q[:, :3], rtol=0, atol=1e-15)
    np.testing.assert_allclose(fm.joint_angles_from_modified(model, y[0], q[0, 3:]), q[0, :3], rtol=0, atol=1e-15)
    me = model.n_link_dof
    tips = {i * me + me - 2 for i in range(3)} | {i * me + me - 1 for i in range(3)}
    assert set(np.flatnonzero(np.any(model.gamma != 0, axis=0))) <= tips


def test_locked_joint_frequencies_spectrum():
    """Joints locked at (0.3, 0.6, 0.9), undeformed: the elastic spectrum of the whole arm (n_e = 2, 12 modes)
    is positive and ascending, its highest mode is ~123 Hz, and it converges from above as the mesh is
    refined (n_e = 8 lowest modes within 0.1 % of n_e = 4)."""
    f2 = fm.locked_joint_frequencies(fm.build_model(PAPER), Q_R)
    f4 = fm.locked_joint_frequencies(fm.build_model(PAPER.replace(n_elements=4)), Q_R)
    f8 = fm.locked_joint_frequencies(fm.build_model(PAPER.replace(n_elements=8)), Q_R)
    print(f"n_e=2 locked-joint spectrum (Hz): {np.round(f2, 3)}")
    assert f2.shape == (12,)
    assert np.all(f2 > 0) and np.all(np.diff(f2) > 0)
    assert f2[-1] == pytest.approx(123.0, abs=1.0)
    assert np.all(f2[:6] >= f4[:6] - 1e-9) and np.all(f4[:6] >= f8[:6] - 1e-9)
    np.testing.assert_allclose(f8[:3], f4[:3], rtol=1e-3)
    # The first mode of the arm lies below the first clamped-free mode of link 1 (the arm is longer/heavier).
    assert f2[0] < clamped_free_frequencies(fm.build_model(PAPER).links[0])[0]


# ------------------------------------------------------------- 7. constants of build_model, independently

@pytest.mark.parametrize("n_elements", [1, 2, 4])
def test_static_tip_deflection_is_the_cantilever_formula(n_elements):
    """The assembled elastic stiffness of each link (E, I, L as build_model passes them) against the
    cantilever's static tip deflection under a unit tip force, L^3 / (3 E I): cubic Hermite elements are exact
    for it, so it holds to round-off (measured <= 3.3e-14 relative); a 1 % error in E, I or L is 1e-2 to 3e-2."""
    params = PAPER.replace(n_elements=n_elements)
    model = fm.build_model(params)
    f = model.elastic
    compliance = np.linalg.inv(model.stiffness[f, f])
    for i in range(model.n_links):
        load = model.tip_deflection_map[i]  # virtual work of a unit force at the tip of link i
        deflection = model.tip_deflection_map[i] @ compliance @ load
        exact = params.lengths[i] ** 3 / (3.0 * params.youngs_modulus[i] * params.second_moments[i])
        assert deflection == pytest.approx(exact, rel=1e-12)


def test_payload_is_a_point_mass_at_the_exact_tip():
    """M(q) with a tip payload m_p minus M(q) without it is m_p J^T J, J the Jacobian of the exact FEM tip
    (tip_position, differentiated by central differences here): every payload term of build_model at once.
    Measured agreement 2.5e-10 of ||m_p J^T J|| (the differences' truncation); asserted 1e-8."""
    rng = np.random.default_rng(3)
    base = fm.build_model(PAPER)
    loaded = fm.build_model(PAPER.replace(payload_mass=5.0))
    for _ in range(3):
        q = np.concatenate([rng.uniform(-1.0, 1.0, base.n_links), rng.normal(0.0, 0.02, base.n_elastic)])
        eps = 1e-6
        jac = np.stack([(fm.tip_position(base, q + eps * e) - fm.tip_position(base, q - eps * e)) / (2 * eps)
                        for e in np.eye(base.n_dof)], axis=1)
        added = fm.mass_matrix(loaded, q) - fm.mass_matrix(base, q)
        expected = 5.0 * jac.T @ jac
        assert np.abs(added - expected).max() < 1e-8 * np.abs(expected).max()


def test_motor_inertia_adds_the_reflected_rotor_on_each_joint_rate():
    """Geared motors add exactly diag(motor_inertia) to M (on the relative joint rates), wherever the arm is."""
    from flexarm.params import PAPER_ARM

    rng = np.random.default_rng(4)
    bare = fm.build_model(PAPER_ARM.replace(motor_inertia=(0.0, 0.0, 0.0)))
    geared = fm.build_model(PAPER_ARM)
    for _ in range(3):
        q = np.concatenate([rng.uniform(-1.0, 1.0, bare.n_links), rng.normal(0.0, 0.02, bare.n_elastic)])
        added = fm.mass_matrix(geared, q) - fm.mass_matrix(bare, q)
        expected = np.zeros_like(added)
        expected[:3, :3] = np.diag(PAPER_ARM.motor_inertia)
        np.testing.assert_allclose(added, expected, rtol=0, atol=1e-9 * max(PAPER_ARM.motor_inertia))
