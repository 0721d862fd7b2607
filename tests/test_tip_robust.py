"""The tip-robust variant (flexarm.tip_robust) in process, on the default build's arm (quadratic geometry in the
plant and in stage 1, T = 12 s), with the plant's noisy strain gauges and tip accelerometer.

Bounds are the measured figures (noted at each assert) with the margin stated there; the noise is seeded, so a
run repeats to the last bit on one machine."""

from __future__ import annotations

import numpy as np
import pytest

from flexarm.inversion import build_trajectory
from flexarm.model import build_model
from flexarm.params import PAPER_ARM
from flexarm.sensors import SensorSettings
from flexarm.simulate import run_variant, simulate_closed_loop
from flexarm.tip_robust import TipRobustController, TipRobustSettings, parameter_names, tip_robust_design

ARM = PAPER_ARM.replace(geometry="quadratic")
# A corner of the uncertainty box: every link 10 % softer and 10 % heavier than the controller's model.
CORNER = ARM.replace(youngs_modulus=tuple(0.9 * v for v in ARM.youngs_modulus),
                     density=tuple(1.1 * v for v in ARM.density))


@pytest.fixture(scope="module")
def trajectory():
    return build_trajectory(ARM)


def tip_error(result) -> tuple[float, float]:
    error = np.linalg.norm(result.tip - result.tip_desired, axis=1)
    return float(error.max()), float(np.sqrt(np.mean(error ** 2)))


def test_material_corner_error_is_cut_tenfold(trajectory):
    """Measured: tip error max 7.33 mm, rms 2.68 mm; the paper's law (robust) on the same plant 75.5 / 29.7 mm."""
    tip_robust = tip_error(run_variant("tip-robust", 0.0, trajectory, plant_params=CORNER))
    robust = tip_error(run_variant("robust", 0.0, trajectory, plant_params=CORNER))
    assert tip_robust[0] < 9e-3 and tip_robust[1] < 3.3e-3  # measured x 1.2
    assert robust[0] > 8 * tip_robust[0]  # measured ratio 10.3


def test_nominal_arm_error_is_the_sensor_noise_floor(trajectory):
    """Model match: the feedback acts on sensor noise only. Measured 0.239 mm max with the default noise levels,
    2.9 um with noise-free sensors (the filter still assuming the least noise, MIN_*_NOISE)."""
    noisy = tip_error(run_variant("tip-robust", 0.0, trajectory, plant_params=ARM))
    exact = tip_error(run_variant("tip-robust", 0.0, trajectory, plant_params=ARM, t_end=6.0,
                                  sensor_settings=SensorSettings(strain_noise=0.0, strain_resolution=0.0,
                                                                 acceleration_noise=0.0,
                                                                 acceleration_resolution=0.0)))
    assert noisy[0] < 0.3e-3  # measured x 1.25
    assert exact[0] < 6e-6  # measured (whole run) x 2
    assert exact[0] < noisy[0] / 20


def test_jacobi_master_delay_keeps_the_loop_stable(trajectory):
    """One step of measurement delay (coupling "jacobi", measurement_delay = 1): measured 7.34 mm max at the
    corner against 7.33 mm under Gauss-Seidel."""
    delayed = tip_error(run_variant("tip-robust", 0.0, trajectory, plant_params=CORNER, coupling="jacobi"))
    assert delayed[0] < 9e-3


def test_payload_is_estimated_and_joint_only_runs_without_the_sensors(trajectory):
    """5 kg unknown: measured tip error max 8.16 mm (robust 50.5 mm), payload estimate 4.27 kg at the end. Without
    the strain and acceleration signals the same law runs on the joints alone and says so (``joint_only``)."""
    nominal = build_model(ARM)
    design = tip_robust_design(nominal, trajectory, TipRobustSettings())
    names = parameter_names(ARM.n_links)
    results = {}
    for label, sensors in (("full", SensorSettings()), ("joints", None)):
        controller = TipRobustController(nominal, trajectory, design)
        result = simulate_closed_loop(ARM, ARM, trajectory, payload=5.0, controller=controller, sensors=sensors)
        results[label] = (tip_error(result), controller)
    (error, controller) = results["full"]
    assert error[0] < 10e-3  # measured x 1.2
    assert not controller.joint_only
    assert abs(controller.parameters[names.index("payload_mass")] - 5.0) < 1.5  # measured 0.73 off
    joints_error, joints = results["joints"]
    assert joints.joint_only
    assert joints_error[0] < 0.1  # bounded: no divergence over the whole run
