"""Physical parameters of the planar flexible-link arm (paper Table 1) and the choices the paper leaves open.

Open choices, each a parameter:

* ``second_moments`` — the paper gives no second moment of area. Default: solid circular section,
  I = A^2 / (4 pi), the only section fixed by A alone (link 1: 6.24e-7 m^4, first clamped-free mode 2.06 Hz).
* ``damping_ratio`` — structural damping D_ff of Eq. 5 is not specified. Default: stiffness-proportional
  (Rayleigh) damping D_ff = beta_i K_ff,i on each link, beta_i chosen so that the first clamped-free mode of
  the bare link has 1 % of critical damping (typical of welded/bolted steel structures). Higher modes get
  proportionally more damping, zeta_k = zeta_1 omega_k / omega_1, which is what makes Rayleigh damping a
  physically sensible model of the unresolved high-frequency content.
* ``payload_mass`` — tip point mass M_p (paper Sec. 4.3: 0 or 5 kg); ``hub_inertia`` — rotor inertia
  spinning with each link's root frame (default 0); ``motor_inertia`` — reflected inertia of a geared motor,
  on the relative joint rate (default 0; the paper scenario ``PAPER_ARM`` needs it, see there);
  ``gravity`` — the arm moves in a horizontal plane, so the default is zero.
* ``gamma_slope_weight`` (alpha) — Gamma of Eq. 1 is "derived from the link geometry" [4] but not given.
  y_{i+1} = q_r,i+1 + w_{i+1}/L_{i+1} + alpha (w_i' - w_i/L_i): alpha = 1 makes cumsum(y) the exact chord
  angles to first order, alpha = 0 is the per-link tip angle of De Luca's one-link output. alpha = 1 puts the
  decoupling matrix of y almost exactly on a singularity for this FEM arm (smallest normalised singular value
  of M_ff^-1 (M_ff - M_fr Gamma) 1.6e-5 at rest), and a few mm of deformation make det(M_ff - M_fr Gamma)
  change sign, so Eq. 6 has impasse points and no bounded solution can be computed. Default alpha = 0.95: the
  largest weight tried that keeps the decoupling non-singular along the paper's circle with margin (no sign
  change up to 1.75x the default trajectory's deformation). The first-order error it leaves in Eq. 2 (~0.5 mm
  per cm of tip deflection) is removed by the stable inversion's exact-tip correction, so the exact FEM tip
  still tracks the circle. It is the output of the plant's ``y`` and the first one stage 1 tries; stage 1
  falls back to lower weights (and other inversion models) where this one is not uniformly hyperbolic or
  regular along the motion (``flexarm.inversion``, e.g. payloads of 0.5-1 kg) and records its choice.
* ``geometry`` — the paper's floating-frame model is linear in the deformation ("linear"): a bent link keeps
  its length along the root frame's x axis, so it has no foreshortening and no centrifugal (geometric)
  stiffening, which makes a fast-spinning link soften without bound. "quadratic" adds the foreshortening of
  the inextensible link, u(x) = -1/2 int_0^x w'^2, to the kinematics (see ``flexarm.model``). Default
  "linear": the paper's model, and the model stage 1 inverts.
"""

from __future__ import annotations

import hashlib
import json
import math
import numbers
from dataclasses import asdict, dataclass


GEOMETRIES = ("linear", "quadratic")
# Largest mesh per link: building the model costs O(n_e^3) time and memory (the quadratic geometry's mass-point
# sums; measured 0.12 s at 16 elements, 0.9 s at 32, 7.6 s and 150 MB at 64) and the nodal model's step grows
# like n_e^2 or faster; up to this the plant runs in reduced coordinates at a step cost independent of the
# mesh (flexarm.model.plant_modes), whose low modes are converged long before it.
MAX_ELEMENTS = 32


def _per_link(value, n: int, name: str) -> tuple[float, ...]:
    """Broadcast a scalar to n links, or check a sequence has n entries."""
    if isinstance(value, (int, float)):
        return (float(value),) * n
    values = tuple(float(v) for v in value)
    if len(values) != n:
        raise ValueError(f"{name} has {len(values)} entries, expected one per link ({n})")
    return values


def _solid_circle(areas) -> tuple[float, ...]:
    """Second moments I = A^2 / (4 pi) of solid circular sections."""
    return tuple(a * a / (4.0 * math.pi) for a in areas)


# Fields with one value per link (besides ``lengths``, which sets the number of links).
PER_LINK_FIELDS = ("areas", "youngs_modulus", "density", "second_moments", "hub_inertia", "motor_inertia")


def _check_positive(name: str, values) -> None:
    for i, v in enumerate(values):
        if not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"{name}[{i + 1}] = {v!r} must be a positive finite number")


@dataclass(frozen=True)
class ArmParameters:
    """Parameters of an n-link planar flexible arm; defaults are the paper's 3-link arm (Table 1)."""

    lengths: tuple[float, ...] = (4.5, 4.0, 3.5)  # m
    areas: tuple[float, ...] = (0.0028, 0.0020, 0.0008)  # m^2
    youngs_modulus: tuple[float, ...] | float = 206.0e9  # Pa (206000 MPa)
    density: tuple[float, ...] | float = 8253.0  # kg/m^3
    second_moments: tuple[float, ...] | None = None  # m^4; None -> solid circle A^2/(4 pi)
    n_elements: int = 2  # Hermite beam elements per link (paper Sec. 4); 0 = rigid arm
    damping_ratio: float = 0.01  # of critical, first clamped-free mode of each bare link
    payload_mass: float = 0.0  # kg, point mass at the tip of the last link
    hub_inertia: tuple[float, ...] | float = 0.0  # kg m^2, rotor inertia at each joint
    motor_inertia: tuple[float, ...] | float = 0.0  # kg m^2, reflected geared-motor inertia, relative joint rate
    gravity: tuple[float, float] = (0.0, 0.0)  # m/s^2, in the plane of motion
    gamma_slope_weight: float = 0.95  # weight of the previous link's tip slope in Gamma (Eq. 1), see model.py
    geometry: str = "linear"  # "linear" (the paper's floating-frame model) or "quadratic" (foreshortening), model.py

    def __post_init__(self):
        n = len(self.lengths)
        if n < 1:
            raise ValueError("lengths must name at least one link")
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen dataclass)
        set_("lengths", _per_link(self.lengths, n, "lengths"))
        set_("areas", _per_link(self.areas, n, "areas"))
        set_("youngs_modulus", _per_link(self.youngs_modulus, n, "youngs_modulus"))
        set_("density", _per_link(self.density, n, "density"))
        if self.second_moments is None:
            set_("second_moments", _solid_circle(self.areas))
        else:
            set_("second_moments", _per_link(self.second_moments, n, "second_moments"))
        set_("hub_inertia", _per_link(self.hub_inertia, n, "hub_inertia"))
        set_("motor_inertia", _per_link(self.motor_inertia, n, "motor_inertia"))
        set_("gravity", tuple(float(g) for g in self.gravity))
        for name in ("damping_ratio", "payload_mass", "gamma_slope_weight"):  # 1 and 1.0 hash alike
            value = getattr(self, name)
            if isinstance(value, numbers.Real) and not isinstance(value, bool):
                set_(name, float(value))
        for name in ("lengths", "areas", "youngs_modulus", "density", "second_moments"):
            _check_positive(name, getattr(self, name))
        if isinstance(self.n_elements, bool) or int(self.n_elements) != self.n_elements or self.n_elements < 0:
            raise ValueError(f"n_elements = {self.n_elements!r} must be an integer >= 0 (0 = rigid arm)")
        if self.n_elements > MAX_ELEMENTS:
            raise ValueError(f"n_elements = {self.n_elements!r} exceeds the limit of {MAX_ELEMENTS} elements per link "
                             f"(model build time and memory grow like n_e^3; the plant's reduced coordinates are "
                             f"converged far below it)")
        set_("n_elements", int(self.n_elements))
        if not (math.isfinite(self.damping_ratio) and 0.0 <= self.damping_ratio < 1.0):
            raise ValueError(f"damping_ratio = {self.damping_ratio!r} must be in [0, 1)")
        if not (math.isfinite(self.payload_mass) and self.payload_mass >= 0.0):
            raise ValueError(f"payload_mass = {self.payload_mass!r} kg must be >= 0")
        for name in ("hub_inertia", "motor_inertia"):
            for i, j in enumerate(getattr(self, name)):
                if not (math.isfinite(j) and j >= 0.0):
                    raise ValueError(f"{name}[{i + 1}] = {j!r} kg m^2 must be >= 0")
        if not (math.isfinite(self.gamma_slope_weight) and 0.0 <= self.gamma_slope_weight <= 1.0):
            raise ValueError(f"gamma_slope_weight = {self.gamma_slope_weight!r} must be in [0, 1]")
        if self.geometry not in GEOMETRIES:
            raise ValueError(f"geometry = {self.geometry!r} must be one of {', '.join(map(repr, GEOMETRIES))}")
        if len(self.gravity) != 2 or not all(math.isfinite(g) for g in self.gravity):
            raise ValueError(f"gravity = {self.gravity!r} must be two finite numbers (m/s^2)")

    @property
    def n_links(self) -> int:
        return len(self.lengths)

    def replace(self, **changes) -> "ArmParameters":
        """A copy with ``changes``. A new number of ``lengths`` resizes the per-link fields not given:
        existing links keep their values, added links repeat the last one's. Second moments that follow
        the solid-circle rule keep following it when the areas change."""
        data = {**asdict(self), **changes}
        if "second_moments" not in changes and self.second_moments == _solid_circle(self.areas):
            data["second_moments"] = None
        n = len(_per_link(data["lengths"], 1, "lengths") if isinstance(data["lengths"], (int, float))
                else tuple(data["lengths"]))
        if n != self.n_links:
            for name in PER_LINK_FIELDS:
                if name not in changes and data[name] is not None:
                    values = tuple(data[name])
                    data[name] = values[:n] + values[-1:] * (n - len(values))
        return ArmParameters(**data)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> "ArmParameters":
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown arm parameter(s): {', '.join(sorted(unknown))}")
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()})

    def parameter_hash(self) -> str:
        """SHA-256 of the canonical JSON of all parameters (floats by repr, so the hash is exact)."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


PAPER_ARM = ArmParameters(motor_inertia=(2000.0, 400.0, 40.0))
"""The paper's scenario: the 3-link arm of Table 1, n_e = 2 elements per link (Sec. 4), with geared joint
motors.

The paper models no actuators. Without them Eq. 8 cannot run as a sampled-data controller: it multiplies
Kv = 76 1/s by M_rr (4934 / 1028 / 94 kg m^2 at the start posture), while the instantaneous inertia a joint
torque meets on the FEM arm, 1/(M^-1)_ii, is only 1.4 / 0.34 / 0.10 kg m^2 (the beam root, not the link),
so with a 1 ms zero-order hold the velocity loop has a gain of Kv h M_rr,ii / (1/(M^-1)_ii) = 274 / 227 /
69 per step and diverges within a few steps (stable only below h ~ 5 us). Any real joint has the reflected
rotor inertia N^2 J_rotor of its gear motor on the relative joint rate. 2000 / 400 / 40 kg m^2 (rotors of
0.08 / 0.016 / 0.0016 kg m^2 behind 160:1 gears, heavy-duty servo motors for a 12 m arm) bring that gain to
Kv h (1 + M_rr,ii / J_m) ~ 0.26, so the loop is also stable with the one-step delay of a Jacobi
co-simulation (libcosim), which needs a gain below 1: with a quarter of these values (gain ~0.84) the
Gauss-Seidel loop works but the Jacobi loop diverges within 0.1 s (measured).
``ArmParameters()`` stays the bare Table 1 arm (no motors)."""

__all__ = ["ArmParameters", "PAPER_ARM"]
