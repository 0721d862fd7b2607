"""Stage 1 on the plant's own model (the quadratic geometry in the plant and in the inversion: `flexarm build
--set geometry=quadratic`) tracks at the model-match level; the paper's linear inversion on that plant does not.
In process, n_e = 2, the robust law (Eq. 8, gains Eq. 30), h = 1 ms, payload known to the controller."""
import numpy as np
import pytest

from flexarm.control import ControllerSettings
from flexarm.inversion import build_trajectory, shortest_valid_duration
from flexarm.params import PAPER_ARM
from flexarm.reference import CircleTrajectory
from flexarm.simulate import simulate_closed_loop

PLANT = PAPER_ARM.replace(geometry="quadratic")


def _tip_error_max(nominal, plant, circle) -> float:
    trajectory = build_trajectory(nominal, circle)
    run = simulate_closed_loop(plant, nominal, trajectory, ControllerSettings(), step=1e-3)
    error = np.asarray(run.tip_error)
    return float((np.linalg.norm(error, axis=-1) if error.ndim > 1 else np.abs(error)).max())


# (T s, payload kg, bound m): measured 0.319, 0.405 and 2.17 um; bounds 3x those (the targets: 1 um at
# T = 12 s, 10 um at 8 s)
@pytest.mark.parametrize("duration, payload, bound", [(12.0, 0.0, 1.0e-6), (12.0, 5.0, 1.2e-6), (8.0, 0.0, 6.5e-6)])
def test_inverting_the_plants_model_tracks_at_model_match(duration, payload, bound):
    arm = PLANT.replace(payload_mass=payload)
    error = _tip_error_max(arm, arm, CircleTrajectory(duration=duration))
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
