"""Task-space reference of stage 1: the end-effector circle of paper Sec. 4.1.

The tip follows a circle of 2 m diameter that starts at (X, Y) = (9, 3) and returns there after one
counter-clockwise revolution. The paper does not state the centre or the duration; defaults here are the
centre (8, 3) and ``DEFAULT_DURATION`` seconds, both parameters of :class:`CircleTrajectory`.

The phase along the circle follows a rest-to-rest timing law s(t) (see :func:`timing_law`) whose first four
time derivatives vanish at both ends, so position, velocity, acceleration, jerk and snap of the reference are
continuous across the rest windows before t = 0 and after t = T.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

DEFAULT_DURATION = 12.0
"""Duration T of the circle in seconds (not given in the paper; a parameter of CircleTrajectory).

12 s makes the flexibility matter while staying inside the small-deformation model: the stable inversion
then has elastic tip deflections of 6.4 / 2.3 / 1.5 cm (1.4 % of link 1's length), and the rigid-inverse
baseline misses the tip by centimetres. The deflection grows like 1/T^2: at T = 6 s link 1 would bend
by 5.6 % of its length, beyond the small-deformation model; stage 1 accepts T >= 6.39 s on this arm
(``flexarm.inversion.shortest_valid_duration``). The paper's c = 7 rad/s^2 (max |q_rd''|) would need T of about 3 s, i.e. metre-scale
deflections of the Table 1 links with a solid circular section; with T = 12 s max |q_rd''| = 0.44 rad/s^2.
"""


def timing_law(t, duration: float) -> np.ndarray:
    """Rest-to-rest timing law s(t) and its time derivatives up to the 4th order.

    s(tau) = 126 tau^5 - 420 tau^6 + 540 tau^7 - 315 tau^8 + 70 tau^9 with tau = t / T clipped to [0, 1]:
    the unique 9th-order polynomial from 0 to 1 whose derivatives 1..4 vanish at both ends. Its derivative
    is ds/dtau = 630 tau^4 (1 - tau)^4; the derivatives are evaluated in the factored forms below so that
    they are exactly zero at (and outside) the ends.

    Returns an array of shape (5,) + shape(t): rows s, ds/dt, d2s/dt2, d3s/dt3, d4s/dt4.
    """
    tau = np.clip(np.asarray(t, dtype=float) / duration, 0.0, 1.0)
    u, v = tau, 1.0 - tau
    uv = u * v
    w = v - u
    s = u**5 * (126.0 + u * (-420.0 + u * (540.0 + u * (-315.0 + 70.0 * u))))
    d1 = 630.0 * uv**4
    d2 = 2520.0 * uv**3 * w
    d3 = 2520.0 * uv**2 * (3.0 * w * w - 2.0 * uv)
    d4 = 15120.0 * uv * w * (w * w - 3.0 * uv)
    return np.stack([s, d1 / duration, d2 / duration**2, d3 / duration**3, d4 / duration**4])


class ReferenceSample(NamedTuple):
    """Reference tip trajectory at N times; every field has shape (N, 2) in m, m/s, m/s^2, m/s^3, m/s^4."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    snap: np.ndarray


def _point(value, name: str) -> tuple[float, float]:
    point = tuple(float(c) for c in value)
    if len(point) != 2 or not all(math.isfinite(c) for c in point):
        raise ValueError(f"{name} = {value!r} must be a finite (X, Y) pair")
    return point


@dataclass(frozen=True)
class CircleTrajectory:
    """End-effector circle of paper Sec. 4.1, traversed with the rest-to-rest law :func:`timing_law`.

    Fields: ``centre`` and ``start`` (m, base frame), ``diameter`` (m), ``direction`` (+1 counter-clockwise,
    -1 clockwise), ``duration`` T (s; default ``DEFAULT_DURATION``, a tuning parameter since the paper gives
    none), ``revolutions`` (> 0). The phase is phi(t) = phi0 + direction 2 pi revolutions s(t), phi0 the angle
    of start - centre. Before t = 0 the tip rests at ``start``; after t = T it rests at the end point, which is
    ``start`` again for a whole number of revolutions.
    """

    centre: tuple[float, float] = (8.0, 3.0)
    diameter: float = 2.0
    start: tuple[float, float] = (9.0, 3.0)
    direction: int = 1
    duration: float = DEFAULT_DURATION
    revolutions: float = 1.0

    def __post_init__(self):
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen dataclass)
        set_("centre", _point(self.centre, "centre"))
        set_("start", _point(self.start, "start"))
        for name in ("diameter", "duration", "revolutions"):
            value = getattr(self, name)
            if not (isinstance(value, numbers.Real) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} = {value!r} must be a positive finite number")
            set_(name, float(value))
        if self.direction not in (1, -1):
            raise ValueError(f"direction = {self.direction!r} must be +1 (counter-clockwise) or -1 (clockwise)")
        set_("direction", int(self.direction))
        radius = math.dist(self.start, self.centre)
        if abs(radius - self.radius) > 1e-9 * self.radius:
            raise ValueError(
                f"start = {self.start!r} is {radius!r} m from centre = {self.centre!r}, "
                f"not on the circle of diameter = {self.diameter!r} m"
            )

    @property
    def radius(self) -> float:
        return 0.5 * self.diameter

    def evaluate(self, t) -> ReferenceSample:
        """Reference tip position and its time derivatives up to the 4th at times t (s), shape (N,).

        A scalar t counts as N = 1. With theta(t) = direction 2 pi revolutions s(t), the radius vector is
        rho = Rot(theta) (start - centre) and its perpendicular tau = Rot(pi/2) rho; differentiating
        p = centre + rho with d(rho)/dt = theta' tau, d(tau)/dt = -theta' rho gives the closed forms below.
        Rotating the start vector (rather than using centre + R [cos phi, sin phi]) makes p(0) = start exactly.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if t.ndim != 1:
            raise ValueError(f"t must be a scalar or a 1-D array of times, got shape {t.shape}")
        th0, th1, th2, th3, th4 = (2.0 * math.pi * self.direction * self.revolutions) * timing_law(t, self.duration)
        cx, cy = self.centre
        r0x, r0y = self.start[0] - cx, self.start[1] - cy
        c, s = np.cos(th0), np.sin(th0)
        rho = np.stack([c * r0x - s * r0y, s * r0x + c * r0y], axis=-1)
        perp = np.stack([-rho[:, 1], rho[:, 0]], axis=-1)

        def combine(along_perp, along_rho):
            return along_perp[:, None] * perp + along_rho[:, None] * rho

        return ReferenceSample(
            position=rho + np.array([cx, cy]),
            velocity=th1[:, None] * perp,
            acceleration=combine(th2, -th1**2),
            jerk=combine(th3 - th1**3, -3.0 * th1 * th2),
            snap=combine(th4 - 6.0 * th1**2 * th2, -(4.0 * th1 * th3 + 3.0 * th2**2 - th1**4)),
        )
