"""The strain gauges and the tip accelerometer (flexarm.sensors) against beam theory and rigid-body kinematics,
and their noise model against its own statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flexarm.model import build_model
from flexarm.params import ArmParameters
from flexarm.sensors import NoisySensors, SensorSettings, exact_readings, strain_map, tip_acceleration

LINK = ArmParameters(lengths=(2.0,), areas=(1.0e-3,), n_elements=4)
EXACT = SensorSettings(strain_noise=0.0, strain_resolution=0.0, acceleration_noise=0.0,
                       acceleration_resolution=0.0)


@pytest.mark.parametrize("modes", [None, 3])
@pytest.mark.parametrize("gauge", [0.0, 0.05, 0.4])
def test_strain_of_a_tip_loaded_cantilever_is_beam_theory(modes, gauge):
    """Static tip force F on the clamped link: eps(x) = c F (L - x) / (E I), c = sqrt(4 I / A). The Hermite
    cubics hold the cubic deflection exactly, and the reduced basis contains the static response to a tip load,
    so both coordinates give it to rounding."""
    model = build_model(LINK, modes=modes)
    force = 50.0  # N, transverse at the tip
    elastic = model.elastic
    q_f = np.linalg.solve(model.stiffness[elastic, elastic], force * model.tip_deflection_map[0])
    p = LINK
    x = gauge * p.lengths[0]
    expected = math.sqrt(4 * p.second_moments[0] / p.areas[0]) * force * (p.lengths[0] - x) / (
        p.youngs_modulus[0] * p.second_moments[0])
    measured = strain_map(model, gauge) @ q_f
    assert measured[0] == pytest.approx(expected, rel=1e-9)


def test_tip_acceleration_of_a_rotating_rigid_link_is_centripetal_and_tangential():
    """Rigid link of length L at angle theta, rate omega, angular acceleration alpha: a = L (-omega^2 e_r +
    alpha e_t); in the tip frame (x along the link) (-omega^2 L, alpha L)."""
    rigid = build_model(ArmParameters(lengths=(3.0,), areas=(1e-3,), n_elements=0))
    theta, omega, alpha = 0.7, 1.3, -0.4
    world = tip_acceleration(rigid, [theta], [omega], [alpha])
    e_r, e_t = np.array([math.cos(theta), math.sin(theta)]), np.array([-math.sin(theta), math.cos(theta)])
    np.testing.assert_allclose(world, 3.0 * (-omega**2 * e_r + alpha * e_t), rtol=0, atol=1e-6)
    local = exact_readings(rigid, strain_map(rigid), [theta], [omega], [alpha]).tip_acceleration
    np.testing.assert_allclose(local, [-omega**2 * 3.0, alpha * 3.0], rtol=0, atol=1e-6)


def test_tip_acceleration_at_rest_is_the_tip_jacobian_times_the_acceleration():
    """q' = 0: the tip acceleration is J(q) q'' (J by central differences of the exact tip)."""
    from flexarm.model import tip_position

    model = build_model(ArmParameters(geometry="quadratic"))
    rng = np.random.default_rng(3)
    q = np.concatenate([[0.3, -0.5, 0.8], 1e-3 * rng.standard_normal(model.n_elastic)])
    qdd = rng.standard_normal(model.n_dof)
    eps = 1e-6
    jac = np.stack([(tip_position(model, q + eps * e) - tip_position(model, q - eps * e)) / (2 * eps)
                    for e in np.eye(model.n_dof)], axis=1)
    np.testing.assert_allclose(tip_acceleration(model, q, np.zeros(model.n_dof), qdd), jac @ qdd,
                               rtol=1e-5, atol=1e-7)


def test_noise_has_the_stated_rms_and_resolution_and_is_reproducible():
    model = build_model(ArmParameters())
    q = np.concatenate([[0.2, 0.4, -0.3], 1e-3 * np.ones(model.n_elastic)])
    qd, qdd = np.zeros(model.n_dof), np.zeros(model.n_dof)
    settings = SensorSettings(seed=7)
    exact = NoisySensors(model, EXACT).read(q, qd, qdd)
    sensors = NoisySensors(model, settings)
    samples = [sensors.read(q, qd, qdd) for _ in range(4000)]
    strain = np.array([s.strain for s in samples]) - exact.strain
    accel = np.array([s.tip_acceleration for s in samples]) - exact.tip_acceleration
    # the sample rms of 4000 draws is within 1.2 % (1 sigma) of the true one: 6 % is 5 sigma
    np.testing.assert_allclose(strain.std(axis=0), settings.strain_noise, rtol=0.06)
    np.testing.assert_allclose(accel.std(axis=0), settings.acceleration_noise, rtol=0.06)
    for values, resolution in ((np.array([s.strain for s in samples]), settings.strain_resolution),
                               (np.array([s.tip_acceleration for s in samples]), settings.acceleration_resolution)):
        steps = values / resolution
        np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-6)
    again = NoisySensors(model, settings).read(q, qd, qdd)
    np.testing.assert_array_equal(again.strain, samples[0].strain)
    np.testing.assert_array_equal(again.tip_acceleration, samples[0].tip_acceleration)


@pytest.mark.parametrize("field, value", [("strain_noise", -1e-6), ("acceleration_resolution", float("nan")),
                                          ("gauge_position", 1.0), ("seed", -1), ("strain_noise", True)])
def test_bad_sensor_settings_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        SensorSettings(**{field: value})
