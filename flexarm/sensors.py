"""The sensors a flexible arm carries besides its joint encoders: bending-strain gauges near each link root and
a two-axis accelerometer at the tip, each with a noise model.

* Strain: a gauge on the surface of link i at ``gauge_position`` x_g (fraction of its length from the root)
  reads eps_i = c_i w_i''(x_g), the bending strain of the outer fibre at distance c_i = sqrt(4 I_i / A_i) from
  the neutral axis (the radius of the solid circular section ``flexarm.params`` assumes). The curvature is the
  FEM's own, N''(x_g) q_f,i, so a reduced plant reads its reduced coordinates through their nodal shapes.
* Tip acceleration: the second time derivative of the exact FEM tip (``flexarm.kinematics.tip_position``) at
  the current q, q' and q'' (the integrator's true acceleration, with the torque held over the last step),
  resolved in the tip's own frame (x along the deformed last link's tangent at its tip, y normal to it), which
  is where a body-mounted accelerometer measures it. The arm moves in a horizontal plane: gravity is
  perpendicular to both axes and enters neither.

Noise (``SensorSettings``): each reading adds Gaussian white noise of the stated rms, then is quantised to the
stated resolution. Defaults and their sources:

* strain: 1 microstrain rms, resolution 0.1 microstrain. A full-bridge foil gauge (gauge factor 2) gives
  0.5 uV/V per microstrain; a 24-bit bridge amplifier at a 1 kHz sample rate has a noise of about 0.2-0.5 uV/V
  rms (HBM QuantumX MX1615B data sheet), i.e. 0.4-1 microstrain: the upper end is taken.
* tip acceleration: 22.5 ug/sqrt(Hz) noise density over the 500 Hz Nyquist band of a 1 kHz sampling, 4.9e-3 m/s^2
  rms, resolution 3.9 ug (3.8e-5 m/s^2), the Analog Devices ADXL355 at +-2 g (data sheet Rev. D).

The noise is drawn from a seeded generator (``seed``), one draw per reading, so a run is reproducible; a
noise level of zero gives the exact signal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .beam import _shape_matrix
from .kinematics import frames

__all__ = ["SensorSettings", "SensorReadings", "strain_map", "tip_acceleration", "tip_tangent_angle",
           "exact_readings", "NoisySensors"]

G0 = 9.80665  # m/s^2, standard gravity (accelerometer data sheets quote ug)


@dataclass(frozen=True)
class SensorSettings:
    """Sensor placement and noise; SI units (strain dimensionless, acceleration m/s^2)."""

    gauge_position: float = 0.05  # fraction of each link's length from its root
    strain_noise: float = 1.0e-6  # rms
    strain_resolution: float = 1.0e-7
    acceleration_noise: float = 22.5e-6 * G0 * math.sqrt(500.0)  # rms, ADXL355 density over 500 Hz
    acceleration_resolution: float = 3.9e-6 * G0
    seed: int = 0

    def __post_init__(self):
        if not (math.isfinite(self.gauge_position) and 0.0 <= self.gauge_position < 1.0):
            raise ValueError(f"gauge_position = {self.gauge_position!r} must be in [0, 1) (fraction of the link "
                             "length from its root)")
        for name in ("strain_noise", "strain_resolution", "acceleration_noise", "acceleration_resolution"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} = {value!r} must be a finite number >= 0")
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"seed = {self.seed!r} must be an integer >= 0")


class SensorReadings:
    """One sample of the extra sensors: ``strain`` (n,) at the gauges, ``tip_acceleration`` (2,) in the tip
    frame (m/s^2)."""

    __slots__ = ("strain", "tip_acceleration")

    def __init__(self, strain, tip_acceleration):
        self.strain = strain
        self.tip_acceleration = tip_acceleration


def strain_map(model, gauge_position: float = SensorSettings.gauge_position) -> np.ndarray:
    """S (n x n_elastic): the gauge strains eps = S q_f of ``model``'s elastic coordinates (module docstring)."""
    p = model.params
    n, k = model.n_links, model.n_link_dof
    out = np.zeros((n, n * k))
    for i in range(n):
        if p.n_elements == 0:
            continue
        curvature = _shape_matrix(np.array([gauge_position * p.lengths[i]]), p.lengths[i], p.n_elements)[2][0]
        fibre = math.sqrt(4.0 * p.second_moments[i] / p.areas[i])
        out[i, i * k:(i + 1) * k] = fibre * (curvature @ model.basis[i])
    return out


def tip_tangent_angle(model, q) -> np.ndarray:
    """World angle of the deformed last link's tangent at its tip (rad), shape (...,)."""
    q = np.asarray(q, float)
    _, angles = frames(model, q)
    n, k = model.n_links, model.n_link_dof
    slope = q[..., model.elastic][..., (n - 1) * k:] @ model.tip_slope[n - 1]
    if model.kernel.quadratic:
        return angles[..., -1] + np.arctan2(slope, 1.0 - 0.5 * slope * slope)
    return angles[..., -1] + slope


def tip_acceleration(model, q, qd, qdd, step: float = 1e-4) -> np.ndarray:
    """World acceleration of the exact tip at (q, q', q''), by the central second difference of the tip along
    the path q(s) = q + s q' + s^2/2 q'' (error O(step^2) relative to the tip's third derivative)."""
    q, qd, qdd = (np.asarray(v, float) for v in (q, qd, qdd))
    base = q + 0.5 * step * step * qdd
    points = np.stack([base + step * qd, q, base - step * qd])
    tips = frames(model, points)[0][:, -1, :]
    return (tips[0] - 2.0 * tips[1] + tips[2]) / (step * step)


def exact_readings(model, strains: np.ndarray, q, qd, qdd) -> SensorReadings:
    """The noise-free readings at one state; ``strains`` is ``strain_map(model, ...)``."""
    q = np.asarray(q, float)
    world = tip_acceleration(model, q, qd, qdd)
    angle = float(tip_tangent_angle(model, q))
    c, s = math.cos(angle), math.sin(angle)
    local = np.array([c * world[0] + s * world[1], -s * world[0] + c * world[1]])
    return SensorReadings(strains @ q[model.elastic], local)


class NoisySensors:
    """The sensors of ``model`` with the noise of ``settings``: ``read(q, qd, qdd)`` draws one sample."""

    def __init__(self, model, settings: SensorSettings = SensorSettings()):
        self.model = model
        self.settings = settings
        self.strains = strain_map(model, settings.gauge_position)
        self.rng = np.random.default_rng(int(settings.seed))

    def read(self, q, qd, qdd) -> SensorReadings:
        exact = exact_readings(self.model, self.strains, q, qd, qdd)
        s = self.settings
        noise = self.rng.standard_normal(self.model.n_links + 2)
        n = self.model.n_links
        return SensorReadings(_quantise(exact.strain + s.strain_noise * noise[:n], s.strain_resolution),
                              _quantise(exact.tip_acceleration + s.acceleration_noise * noise[n:],
                                        s.acceleration_resolution))


def _quantise(values: np.ndarray, resolution: float) -> np.ndarray:
    return values if resolution == 0.0 else resolution * np.round(values / resolution)
