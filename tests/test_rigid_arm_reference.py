"""Self-checks of the independent rigid-arm reference model (tests/support/rigid_arm_reference.py)."""

import numpy as np
import pytest
from scipy.integrate import simpson

from rigid_arm_reference import (
    RigidArmParams,
    christoffel,
    coriolis,
    forward_dynamics,
    gravity,
    kinetic_energy,
    mass_matrix,
    mass_matrix_derivative,
    potential_energy,
    simulate,
)

TABLE1 = RigidArmParams()
LOADED = RigidArmParams(hub_inertia=(3.0, 2.0, 1.0), payload=5.0)
VERTICAL = RigidArmParams(hub_inertia=(3.0, 2.0, 1.0), payload=5.0, gravity=(0.0, -9.81))
CASES = [TABLE1, LOADED, VERTICAL]
RNG = np.random.default_rng(1234)
CONFIGS = [np.zeros(3), np.array([0.3, -1.2, 2.5]), *RNG.uniform(-np.pi, np.pi, size=(4, 3))]


def test_table1_masses():
    np.testing.assert_allclose(TABLE1.masses, [8253 * 0.0028 * 4.5, 8253 * 0.0020 * 4.0, 8253 * 0.0008 * 3.5])


@pytest.mark.parametrize("p", CASES)
@pytest.mark.parametrize("q", CONFIGS)
def test_mass_matrix_symmetric_positive_definite(p, q):
    M = mass_matrix(q, p)
    np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-14 * np.abs(M).max())
    assert np.linalg.eigvalsh(M).min() > 0.0


@pytest.mark.parametrize("payload", [0.0, 7.5])
@pytest.mark.parametrize("hub", [0.0, 2.0])
def test_single_rod_about_its_end(payload, hub):
    p = RigidArmParams(lengths=(2.0,), areas=(0.001,), density=7800.0, hub_inertia=(hub,), payload=payload)
    m, L = 7800.0 * 0.001 * 2.0, 2.0
    for q in (0.0, 1.0, -2.7):
        M = mass_matrix([q], p)
        assert M.shape == (1, 1)
        assert M[0, 0] == pytest.approx(m * L**2 / 3.0 + hub + payload * L**2, rel=1e-14)
        assert coriolis([q], [3.0], p) == pytest.approx([0.0], abs=1e-12)


def test_two_link_textbook_closed_form():
    # Standard two-link result for uniform rods (lc = L/2), with hubs and a tip mass.
    L1, L2, A1, A2, rho, Jh1, Jh2, Mp = 1.3, 0.9, 0.002, 0.001, 2700.0, 0.4, 0.2, 1.5
    p = RigidArmParams(lengths=(L1, L2), areas=(A1, A2), density=rho, hub_inertia=(Jh1, Jh2), payload=Mp)
    m1, m2 = rho * A1 * L1, rho * A2 * L2
    I1, I2 = m1 * L1**2 / 12, m2 * L2**2 / 12
    for q2 in (0.0, 0.7, 2.9):
        c = np.cos(q2)
        M11 = I1 + Jh1 + m1 * (L1 / 2) ** 2 + I2 + Jh2 + m2 * (L1**2 + (L2 / 2) ** 2 + L1 * L2 * c)
        M11 += Mp * (L1**2 + L2**2 + 2 * L1 * L2 * c)
        M12 = I2 + Jh2 + m2 * ((L2 / 2) ** 2 + L1 * (L2 / 2) * c) + Mp * (L2**2 + L1 * L2 * c)
        M22 = I2 + Jh2 + m2 * (L2 / 2) ** 2 + Mp * L2**2
        np.testing.assert_allclose(mass_matrix([0.4, q2], p), [[M11, M12], [M12, M22]], rtol=1e-13)
        # Textbook two-link terms: C = [−h(2q̇1q̇2 + q̇2²), h q̇1²], h = (m2 L1 L2/2 + Mp L1 L2) sin q2.
        h = (m2 * L1 * L2 / 2 + Mp * L1 * L2) * np.sin(q2)
        qd = np.array([1.1, -0.6])
        expected = [-h * (2 * qd[0] * qd[1] + qd[1] ** 2), h * qd[0] ** 2]
        np.testing.assert_allclose(coriolis([0.4, q2], qd, p), expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("p", [LOADED])
@pytest.mark.parametrize("q", CONFIGS)
def test_mass_matrix_derivative_vs_finite_difference(p, q):
    h = 1e-6
    fd = np.stack(
        [(mass_matrix(q + h * e, p) - mass_matrix(q - h * e, p)) / (2 * h) for e in np.eye(3)], axis=-1
    )
    D = mass_matrix_derivative(q, p)
    np.testing.assert_allclose(D, fd, rtol=0, atol=1e-7 * np.abs(mass_matrix(q, p)).max())


@pytest.mark.parametrize("q", CONFIGS)
def test_coriolis_vs_finite_difference_christoffel(q):
    p = LOADED
    h = 1e-6
    D = np.stack([(mass_matrix(q + h * e, p) - mass_matrix(q - h * e, p)) / (2 * h) for e in np.eye(3)], axis=-1)
    n = 3
    gamma_fd = np.empty((n, n, n))
    for i in range(n):
        for j in range(n):
            for k in range(n):
                gamma_fd[i, j, k] = 0.5 * (D[i, j, k] + D[i, k, j] - D[j, k, i])
    scale = np.abs(mass_matrix(q, p)).max()
    np.testing.assert_allclose(christoffel(q, p), gamma_fd, rtol=0, atol=1e-7 * scale)
    qd = np.array([0.8, -1.5, 2.2])
    c_fd = np.einsum("ijk,j,k->i", gamma_fd, qd, qd)
    np.testing.assert_allclose(coriolis(q, qd, p), c_fd, rtol=0, atol=1e-6 * scale)


@pytest.mark.parametrize("q", CONFIGS)
def test_skew_symmetry_of_Mdot_minus_2C(q):
    # Passivity: q̇ᵀ(Ṁ − 2C(q, q̇)) q̇ = 0, with C q̇ = coriolis.
    qd = np.array([0.5, 1.7, -0.9])
    Mdot = mass_matrix_derivative(q, LOADED) @ qd
    assert qd @ Mdot @ qd - 2 * qd @ coriolis(q, qd, LOADED) == pytest.approx(0.0, abs=1e-9 * np.abs(Mdot).max())


@pytest.mark.parametrize("q", CONFIGS)
def test_gravity_is_gradient_of_potential(q):
    h = 1e-6
    fd = [(potential_energy(q + h * e, VERTICAL) - potential_energy(q - h * e, VERTICAL)) / (2 * h) for e in np.eye(3)]
    np.testing.assert_allclose(gravity(q, VERTICAL), fd, rtol=1e-8, atol=1e-6)
    np.testing.assert_array_equal(gravity(q, TABLE1), np.zeros(3))


def test_static_equilibrium_holding_torque():
    q = np.array([0.2, -0.4, 0.9])
    qdd = forward_dynamics(q, np.zeros(3), gravity(q, VERTICAL), VERTICAL)
    np.testing.assert_allclose(qdd, 0.0, atol=1e-12)


@pytest.mark.parametrize("p", CASES)
def test_energy_conserved_without_torque(p):
    q0, qd0 = np.array([0.1, 0.8, -0.5]), np.array([0.6, -0.9, 1.2])
    t_eval = np.linspace(0.0, 5.0, 501)
    t, q, qd = simulate(q0, qd0, lambda t, q, qd: np.zeros(3), (0.0, 5.0), p, t_eval=t_eval)
    T = np.array([kinetic_energy(a, b, p) for a, b in zip(q, qd)])
    E = T + np.array([potential_energy(a, p) for a in q])
    # Drift relative to the largest kinetic energy: the potential has an
    # arbitrary datum, and without gravity max T is just T(0).
    assert np.abs(E - E[0]).max() / T.max() < 1e-9
    # The motion must be nontrivial for the check to mean anything.
    assert np.ptp(q[:, 2]) > 0.5


@pytest.mark.parametrize("p", [LOADED, VERTICAL])
def test_power_balance_with_torque(p):
    def tau_fn(t, q, qd):
        return np.array([400.0 * np.sin(2.0 * t), -150.0 * np.cos(3.0 * t), 60.0 * np.sin(5.0 * t + 0.3)])

    q0, qd0 = np.array([0.0, 0.5, -0.3]), np.array([0.2, 0.0, -0.4])
    t_eval = np.linspace(0.0, 2.0, 4001)
    t, q, qd = simulate(q0, qd0, tau_fn, (0.0, 2.0), p, t_eval=t_eval)
    power = np.array([tau_fn(ti, qi, qdi) @ qdi for ti, qi, qdi in zip(t, q, qd)])
    work = simpson(power, x=t)
    dE = kinetic_energy(q[-1], qd[-1], p) + potential_energy(q[-1], p)
    dE -= kinetic_energy(q0, qd0, p) + potential_energy(q0, p)
    assert abs(work) > 1.0
    assert work == pytest.approx(dE, rel=1e-8)


def test_simulate_output_shapes():
    t, q, qd = simulate([0.0, 0.0, 0.0], [0.1, 0.0, 0.0], lambda t, q, qd: np.zeros(3), (0.0, 0.1), TABLE1, t_eval=[0.0, 0.05, 0.1])
    assert t.shape == (3,) and q.shape == (3, 3) and qd.shape == (3, 3)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(lengths=(1.0, 2.0), areas=(0.1,)),
        dict(lengths=(1.0,), areas=(0.1,), hub_inertia=(1.0, 2.0)),
        dict(lengths=(0.0,), areas=(0.1,)),
        dict(lengths=(1.0,), areas=(0.1,), payload=-1.0),
        dict(lengths=(1.0,), areas=(0.1,), gravity=(0.0, 0.0, -9.81)),
    ],
)
def test_params_validation(kwargs):
    with pytest.raises(ValueError):
        RigidArmParams(**kwargs)
