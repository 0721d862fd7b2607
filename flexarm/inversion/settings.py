"""Stage-1 settings, tuning constants and the errors that name the physical limit a request meets."""

from __future__ import annotations

import math
from dataclasses import dataclass

# Largest tip deflection / link length the linear floating-frame model is trusted with.
MAX_DEFLECTION_RATIO = 0.05
# A trial whose correction shrank by less than this factor triggers a new linearisation.
REFACTOR_RATIO = 0.05
# A trial right after a new linearisation that shrinks the correction by less than this factor is a stall.
STALL_RATIO = 0.5
# Largest |eigenvalue| x step of the internal dynamics the 4th-order stencils are trusted with.
MAX_POLE_STEP = 2.0
# Each exact-tip correction solves Eq. 6 to this fraction of the tip error it is about to correct.
INNER_TOLERANCE_RATIO = 1e-3
# Corrections that stop shrinking below this multiple of the ILC tolerance are at the residual's round-off
# floor (h^-2 times the round-off of q_f in the 4th-order stencils; measured 2e-11 m with a 5 kg payload).
ROUND_OFF_FACTOR = 10.0
# Earlier exact-tip corrections mixed into the next one (Anderson acceleration, exact_tip._anderson).
ANDERSON_MEMORY = 3
# Tip error assumed before the first exact-tip correction (m): sets how far the first pass solves Eq. 6.
FIRST_TIP_ERROR = 1e-3
# The quasi-static deflection (a lower estimate of the dynamic one) this far beyond the limit is refused at once.
QUASI_STATIC_REFUSAL = 1.25
# After the first exact-tip correction the deflection is within 0.3 % of its converged value (measured on
# 4-link arms near their shortest valid duration): this far beyond the limit the motion is refused without
# converging the tip to tip_tol, which would take 20 more corrections there.
EARLY_REFUSAL = 1.02
# Elastic coordinates must have died out to this level at both window ends (m or rad).
WINDOW_END_TOLERANCE = 1e-6
# Slope weights of Gamma (Eq. 1) tried below the arm's own, in order.
GAMMA_SLOPE_WEIGHTS = (0.95, 0.9, 0.85, 0.8)
# Fixed-interface modes per link of the Craig-Bampton model that stands in for the nodal one beyond n_e = 2
# (its motion stays within 2e-6 m of the nodal model's on the paper's circle, n_e = 4..16).
FAITHFUL_MODES = 2
# Outputs whose internal dynamics stage 1 solves (``flexarm.inversion.outputs``).
OUTPUTS = ("modified", "exact-tip")



class InversionError(RuntimeError):
    """Stage 1 failed; the subclasses say which physical limit the request meets."""


class MotionTooFastError(InversionError):
    """The motion deforms a link beyond the validity of the small-deformation model."""

    def __init__(self, message: str, link: int, ratio: float, duration: float, shortest: float | None = None):
        super().__init__(message)
        self.link, self.ratio, self.duration, self.shortest = link, ratio, duration, shortest


class ImpasseError(InversionError):
    """No admissible output: Eq. 6 is singular or not hyperbolic along the path for every candidate."""


@dataclass(frozen=True)
class ILCSettings:
    tol: float = 1e-11  # m / rad: largest learned correction at which the trials stop
    residual_tol: float = 1e-7  # and max |Eq. 6 residual| / max |its inertial terms| they must reach (the
    # exact-tip output differences q_r from samples: its round-off floor is ~1e-8)
    max_trials: int = 30

    def __post_init__(self):
        if not (self.tol > 0 and self.residual_tol > 0):
            raise ValueError(f"ILC tol = {self.tol!r} and residual_tol = {self.residual_tol!r} must be positive")
        if self.max_trials < 1:
            raise ValueError(f"ILC max_trials = {self.max_trials!r} must be >= 1")


@dataclass(frozen=True)
class InversionSettings:
    """Grid, stopping rules and output choice of the stage-1 computation.

    ``modes``: fixed-interface modes per link of a Craig-Bampton inversion model (None: automatic, see
    ``flexarm.inversion.outputs``; 2 n_e - 2 or more means the nodal model). ``gamma_slope_weights``: the slope
    weights of Gamma tried, in order (None: the arm's own, then the lower ones of ``GAMMA_SLOPE_WEIGHTS``).
    """

    step: float = 1e-3  # s, sampling of the trajectory file
    pre_window: float = 0.5  # s of rest before the motion (pre-actuation), lengthened if the tails need it
    post_window: float = 0.5  # s of rest after it (post-actuation), likewise
    tip_tol: float = 1e-8  # m, exact-tip error at which the outer correction stops
    max_corrections: int = 30  # the paper's arm needs 5; 4-link arms near their shortest valid T up to 20
    correction_bandwidth: float = 10.0  # Hz, low-pass of the exact-tip correction (motion content < 1 Hz)
    ilc: ILCSettings = ILCSettings()
    modes: int | None = None
    gamma_slope_weights: tuple[float, ...] | None = None
    min_decay_rate: float = 5.0  # 1/s, slowest admissible decay of the internal dynamics
    max_deflection_ratio: float = MAX_DEFLECTION_RATIO

    def __post_init__(self):
        for name in ("step", "tip_tol", "correction_bandwidth", "min_decay_rate", "max_deflection_ratio"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} = {value!r} must be a positive finite number")
        for name in ("pre_window", "post_window"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} = {value!r} s must be a finite number >= 0")
        if self.modes is not None and (isinstance(self.modes, bool) or int(self.modes) != self.modes
                                       or self.modes < 0):
            raise ValueError(f"modes = {self.modes!r} must be None (automatic) or an integer >= 0")
        if self.gamma_slope_weights is not None:
            weights = tuple(float(w) for w in self.gamma_slope_weights)
            if not weights or not all(0.0 <= w <= 1.0 for w in weights):
                raise ValueError(f"gamma_slope_weights = {self.gamma_slope_weights!r} must be values in [0, 1]")
            object.__setattr__(self, "gamma_slope_weights", weights)
