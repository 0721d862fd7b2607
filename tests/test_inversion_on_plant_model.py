"""Stage 1 on the plant's own model (the quadratic geometry in the plant and in the inversion: `flexarm build
--set geometry=quadratic`) tracks at the model-match level; the paper's linear inversion on that plant does not.
In process, n_e = 2, the robust law (Eq. 8, gains Eq. 30), h = 1 ms, payload known to the controller; and the
adaptive variant (payload estimated online) on that model."""
import numpy as np
import pytest

from flexarm.control_law import ControllerSettings
from flexarm.inversion import build_trajectory, shortest_valid_duration
from flexarm.metrics import tracking_metrics
from flexarm.params import PAPER_ARM
from flexarm.payload import PayloadFamily
from flexarm.reference import CircleTrajectory
from flexarm.simulate import run_variant, simulate_closed_loop

pytestmark = pytest.mark.slow

PLANT = PAPER_ARM.replace(geometry="quadratic")
FAMILY_PAYLOADS = (0.0, 2.5, 5.0)


@pytest.fixture(scope="module")
def quadratic_members():
    """Stage 1 on the quadratic model at T = 12 s, per payload of the adaptive variant's family."""
    return {m: build_trajectory(PLANT.replace(payload_mass=m), CircleTrajectory()) for m in FAMILY_PAYLOADS}


def _tip_error_max(nominal, plant, circle, trajectory=None) -> float:
    trajectory = trajectory or build_trajectory(nominal, circle)
    run = simulate_closed_loop(plant, nominal, trajectory, ControllerSettings(), step=1e-3)
    error = np.asarray(run.tip_error)
    return float((np.linalg.norm(error, axis=-1) if error.ndim > 1 else np.abs(error)).max())


# (T s, payload kg, bound m): measured 0.319, 0.405 and 2.17 um; bounds 3x those (the targets: 1 um at
# T = 12 s, 10 um at 8 s)
@pytest.mark.parametrize("duration, payload, bound", [(12.0, 0.0, 1.0e-6), (12.0, 5.0, 1.2e-6), (8.0, 0.0, 6.5e-6)])
def test_inverting_the_plants_model_tracks_at_model_match(duration, payload, bound, quadratic_members):
    arm = PLANT.replace(payload_mass=payload)
    error = _tip_error_max(arm, arm, CircleTrajectory(duration=duration),
                           quadratic_members[payload] if duration == 12.0 else None)
    print(f"\nT = {duration} s, {payload} kg: tip error max {error * 1e6:.3f} um")
    assert error < bound


def test_inverting_the_plants_model_at_the_shortest_valid_duration():
    """At the shortest duration the 5 % deflection limit allows (measured 6.41 s on the quadratic model): 4.40 um,
    within the issue's 10 um."""
    arm = PLANT.replace(payload_mass=0.0)
    shortest, ratio = shortest_valid_duration(arm, CircleTrajectory())
    error = _tip_error_max(arm, arm, CircleTrajectory(duration=shortest))
    print(f"\nshortest T = {shortest:.3f} s (deflection ratio {ratio:.4f}): tip error max {error * 1e6:.3f} um")
    assert 6.0 < shortest < 7.0 and error < 10e-6


def test_the_papers_linear_inversion_misses_the_quadratic_plant_by_millimetres():
    """Why the inversion should be on the plant's model: the paper's linear inversion on the same plant,
    T = 12 s, 0 kg: measured 1.844 mm (the foreshortening the linear model leaves out)."""
    error = _tip_error_max(PAPER_ARM.replace(payload_mass=0.0), PLANT.replace(payload_mass=0.0), CircleTrajectory())
    print(f"\nlinear inversion on the quadratic plant: tip error max {error * 1e3:.3f} mm")
    assert 1.5e-3 < error < 2.2e-3


@pytest.mark.parametrize("payload", [0.0, 5.0])
def test_adaptive_variant_on_the_quadratic_model(payload, quadratic_members):
    """The payload estimator on the quadratic geometry, whose kernel arrays are not affine in the payload: Eq. 8
    evaluated at 0 and 1 kg and blended (flexarm.payload). Unknown payload, estimated from 0 kg. Measured: 0 kg
    0.27 um (the estimate stays 0); 5 kg 4.74 mm max / 1.89 mm rms, estimate 4.98 kg at t = 3 s, the figures of
    the linear model on the linear plant. Bounds: 3x at 0 kg, 10 % and 1 % at 5 kg."""
    family = PayloadFamily([quadratic_members[m] for m in FAMILY_PAYLOADS])
    run = run_variant("adaptive", payload, quadratic_members[0.0], plant_params=PLANT.replace(payload_mass=payload),
                      family=family)
    metrics = tracking_metrics(run)
    at_3s = float(run.payload_estimate[np.searchsorted(run.times, 3.0)])
    print(f"\nadaptive, quadratic model and plant, {payload} kg: tip error max {metrics['tip_error_max_m']:.4g} m, "
          f"rms {metrics['tip_error_rms_m']:.4g} m; estimate {at_3s:.4g} kg at 3 s")
    if payload == 0.0:
        assert metrics["tip_error_max_m"] < 0.82e-6 and abs(at_3s) < 0.01
    else:
        assert metrics["tip_error_max_m"] < 5.2e-3 and metrics["tip_error_rms_m"] < 2.1e-3
        assert abs(at_3s - 5.0) < 0.05
