"""Stage 1: stable inversion of the internal dynamics (paper Eq. 6) and the feedforward torque (Eq. 7).

Given the modified joint trajectory y(t) (from ``flexarm.ik``), substituting q_r = y - Gamma q_f (Eq. 1)
into the elastic rows of Eq. 5 leaves the internal dynamics of Eq. 6,

    r(q_f) := M_rf^T (y'' - Gamma q_f'') + M_ff q_f'' + V_f + g_f + D_ff q_f' + K_ff q_f = 0,

with every matrix evaluated at q = (y - Gamma q_f, q_f). Linearised at rest this is
A0 q_f'' + D q_f' + K q_f = forcing with A0 = M_ff - M_rf^T Gamma non-symmetric and indefinite: the internal
dynamics is hyperbolic but unstable (paper's arm, n_e = 2, slope weight 0.95: 9 unstable and 15 stable
eigenvalues, slowest decay rates 17 and 20 1/s). Integrating Eq. 6 forward diverges; the bounded solution is
non-causal (pre-actuation before t = 0, post-actuation after T).

Iterative learning in the time domain (after De Luca [4]): each trial k evaluates the error of Eq. 6,
e_k(t) = -r(q_f^k)(t), along the whole window [t_start, t_end] and learns q_f^{k+1} = q_f^k + L_k[e_k], where
the learning operator L_k is the bounded (two-sided) inverse of Eq. 6 linearised along a trial,
A_k(t) d'' + D d' + K d = e with A_k(t) = M_ff - M_rf^T Gamma. L_k is one banded linear solve over all samples:
d'' and d' are the 4th-order central differences [-1, 16, -30, 16, -1]/(12 h^2) and [1, -8, 0, 8, -1]/(12 h);
beyond the window ends the solution is written as the bounded rest solutions (dichotomy conditions): a
combination of the unstable modes of the rest linearisation before t_start, of the stable ones after t_end,
whose coefficients are unknowns of the same solve. What L_k leaves out is quadratic in the correction, so the
trials converge fast (measured: 6e-2, 2e-4, 5e-7, 2e-9, 9e-12 m); L_k is refactored only while they contract
slowly. A literal PD learning law d = L_P e + L_D e' (L_P = K^-1, L_D = -K^-1 D K^-1, the low-frequency
expansion of L) contracts only below the slowest zero (~20 rad/s) and diverges above it on sampled signals; L
is that PD law completed to all frequencies.

Exact tip (outer loop). Eq. 2 is an approximation, so after each solution of Eq. 6 the exact tip error e(t) is
mapped back onto y with the minimum-norm correction dy = J^#(y) e (the redundancy resolution of the IK is
kept) and Eq. 6 is solved again from the previous q_f with the same learning operator. The correction is
band-limited before it is differentiated and is held constant beyond the window ends, where the arm rests:
its ghost samples equal the edge samples. (With zero ghosts, as before, every correction put a jump of its
edge value into y'' at the window ends; Eq. 6 answered with an edge transient whose tip error was a few
times larger than the edge value, so the edge error grew ~7x per correction from the 1e-8 m level. Whether
the interior reached the 1e-8 m stopping level before the edge mode overtook it decided success: 14 and 20 s
converged, 9-11 s and 16 s stalled at 0.4-2 mm.)

Choice of the inversion model and the output (``output_candidates``, ``screen_output``). Eq. 6 is well posed
only while its linearisation is uniformly hyperbolic along the path (an exponential dichotomy: no eigenvalue
near the imaginary axis) and its decoupling matrix A = M_ff - M_fr Gamma stays regular (a sign change of det A
is an impasse point). Both are properties of the chosen output and model, not of the arm: with Gamma's slope
weight 0.95 a pair of fast zeros crosses the imaginary axis along the circle for payloads of 0.5-1 kg (the
ILC then diverged), and the nodal FEM tip-chord output has near-singular decoupling that a few cm of
deflection flips (impasse points at T <= 8 s). Candidates, in order of fidelity: the modified joint angles
on the nodal model (n_e <= 2) or on its Craig-Bampton reduction with 2 fixed-interface modes per link (finer
meshes: their nodal zeros grow beyond 1/h), then on the constraint-mode model (``flexarm.reduction``), each
with slope weights from the arm's ``gamma_slope_weight`` down to 0.8; last the exact-tip output on the
constraint-mode model (``_ExactTip``: the exact tip itself is the output, solved without the outer loop;
regular and hyperbolic there, decay >= 27 1/s on the paper's arm). A candidate is admissible when, sampled
along the IK path, the rest linearisation keeps a constant number of unstable eigenvalues, every
|Re lambda| >= ``min_decay_rate`` and |lambda| h <= ``MAX_POLE_STEP``, and det A keeps its sign along the
quasi-static deformation; the first admissible candidate whose learning converges is used. Only when every
admissible candidate meets an impasse is the request refused as having impasse points.

Validity. The linear floating-frame model is trusted up to tip deflections of ``max_deflection_ratio``
(5 %) of each link's length (Sec. 2.2: small deformation). A motion that needs more is refused with the
shortest duration that stays within it (``shortest_valid_duration``), computed, not guessed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numba
import numpy as np
from scipy.linalg import block_diag, lapack
from scipy.signal import butter, filtfilt

from .ik import jacobian
from .model import Model, build_model, dynamics_terms, elastic_forces, frames, partition
from .params import PAPER_ARM, ArmParameters
from .trajectory import Trajectory, make_metadata

# 4th-order central differences at offsets -2..2 (first and second derivative, before dividing by h, h^2).
D1 = np.array([1.0, -8.0, 0.0, 8.0, -1.0]) / 12.0
D2 = np.array([-1.0, 16.0, -30.0, 16.0, -1.0]) / 12.0
_OFFSETS = np.arange(-2, 3)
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
# Earlier exact-tip corrections mixed into the next one (Anderson acceleration, see _anderson).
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
# Outputs whose internal dynamics stage 1 solves (see _ModifiedJointAngles and _ExactTip).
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

    ``modes``: fixed-interface modes per link of a Craig-Bampton inversion model (None: automatic, see the
    module docstring; 2 n_e - 2 or more means the nodal model). ``gamma_slope_weights``: the slope weights of
    Gamma tried, in order (None: the arm's own, then the lower ones of ``GAMMA_SLOPE_WEIGHTS``).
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


@dataclass(frozen=True, eq=False)
class InversionModel:
    """The model stage 1 inverts and its output: the nominal arm's nodal FEM or its Craig-Bampton reduction
    (``fixed_interface_modes``; None = nodal), with Gamma built for ``gamma_slope_weight``, and the output
    whose internal dynamics is solved (``OUTPUTS``). ``basis`` maps its elastic coordinates to the nodal ones
    of ``nodal``: q_f,nodal = q_f @ basis.T."""

    model: Model
    nodal: Model
    basis: np.ndarray
    fixed_interface_modes: int | None
    gamma_slope_weight: float
    output: str = "modified"  # "modified": Eq. 1 + the exact-tip correction; "exact-tip": see _ExactTip

    def to_nodal(self, qf: np.ndarray) -> np.ndarray:
        return np.asarray(qf) @ self.basis.T

    def from_nodal(self, qf_nodal: np.ndarray) -> np.ndarray:
        """The coordinates whose expansion is closest to qf_nodal (exact for qf_nodal in the basis' span)."""
        return np.linalg.lstsq(self.basis, np.asarray(qf_nodal, float).T, rcond=None)[0].T

    def describe(self) -> dict:
        k = self.model.n_link_dof
        return {"model": "nodal" if self.fixed_interface_modes is None else "craig-bampton",
                "n_elements": self.nodal.params.n_elements, "fixed_interface_modes": self.fixed_interface_modes,
                "coordinates_per_link": k, "gamma_slope_weight": self.gamma_slope_weight, "output": self.output}


def inversion_model(params: ArmParameters, modes: int | None = None, gamma_slope_weight: float | None = None,
                    output: str = "modified") -> InversionModel:
    """The inversion model of ``params``: nodal for ``modes`` None or >= 2 n_e - 2, else Craig-Bampton with
    ``modes`` fixed-interface modes per link; Gamma with ``gamma_slope_weight`` (default: the arm's)."""
    if output not in OUTPUTS:
        raise ValueError(f"output = {output!r} must be one of {', '.join(OUTPUTS)}")
    weight = params.gamma_slope_weight if gamma_slope_weight is None else float(gamma_slope_weight)
    arm = params.replace(gamma_slope_weight=weight)
    nodal = build_model(arm)
    if modes is None or modes >= max(nodal.n_link_dof - 2, 0):
        return InversionModel(nodal, nodal, np.eye(nodal.n_elastic), None, weight, output)
    reduced = build_model(arm, modes=int(modes) + 2)  # the two tip constraint modes + the fixed-interface ones
    return InversionModel(reduced, nodal, block_diag(*reduced.basis), int(modes), weight, output)


@dataclass
class InternalDynamicsSolution:
    """Bounded q_f(t) of Eq. 6 on the grid, with the learning history and the operator it last used."""

    qf: np.ndarray
    qf_dot: np.ndarray
    qf_ddot: np.ndarray
    joints: tuple  # q_r, q_r', q_r'' of the output at this q_f
    tails: tuple  # coefficients of the bounded rest solutions beyond the left and right window ends
    trials: int
    history: list = field(default_factory=list)  # max |correction| per trial
    operator: object = None


def _linearised_at_rest(model: Model, q_r, gamma=None):
    """First-order matrix of Eq. 6 linearised at rest at q_r: z' = S z, z = (q_f, q_f'); ``gamma`` is
    -dq_r/dq_f of the output (default: the model's Gamma of Eq. 1)."""
    q = np.zeros(model.n_dof)
    q[model.rigid] = q_r
    _, m_rf, m_ff = partition(model, dynamics_terms(model, q, np.zeros(model.n_dof))[0])
    a0_inv = np.linalg.inv(m_ff - m_rf.T @ (model.gamma if gamma is None else gamma))
    f = model.elastic
    n = a0_inv.shape[0]
    return np.block([[np.zeros((n, n)), np.eye(n)],
                     [-a0_inv @ model.stiffness[f, f], -a0_inv @ model.damping[f, f]]])


def internal_dynamics_poles(model: Model, q_r, gamma=None) -> np.ndarray:
    """Eigenvalues (1/s) of Eq. 6 linearised at rest at the joint configuration q_r."""
    return np.linalg.eigvals(_linearised_at_rest(model, q_r, gamma))


def _tail_basis(model: Model, q_r, h, unstable: bool, gamma=None) -> np.ndarray:
    """Real basis of the rest solutions that stay bounded outside the window, sampled at the window edge.

    Left of t_start the bounded solution is a combination of the UNSTABLE modes (they decay towards -inf),
    right of t_end of the STABLE ones. Returns B (3, m, k): B[j] is the x-part of the basis at offset j h
    outward (j = 0 is the edge sample itself).
    """
    lam, vec = np.linalg.eig(_linearised_at_rest(model, q_r, gamma))
    m = model.n_elastic
    chosen = lam.real > 0 if unstable else lam.real < 0
    sign = -1.0 if unstable else 1.0  # outward direction in time
    offsets = sign * h * np.arange(3)
    columns = []
    for value, v in zip(lam[chosen], vec[:, chosen].T):
        if value.imag < 0:
            continue  # the conjugate's real and imaginary parts span the pair
        samples = v[:m, None] * np.exp(value * offsets)[None, :]
        columns.append(samples.real)
        if value.imag > 0:
            columns.append(samples.imag)
    basis = np.stack(columns, axis=-1)  # (m, 3, k)
    return basis.transpose(1, 0, 2) / np.abs(basis[:, 0, :]).max(axis=0)


def _derivatives(x, h, left, right):
    """4th-order central derivatives along axis 0; left/right are the two ghost samples beyond each end
    (ordered outward)."""
    padded = np.concatenate([left[::-1], x, right])
    n = x.shape[0]
    shifted = [padded[2 + o: 2 + o + n] for o in _OFFSETS]
    d1 = sum(c * s for c, s in zip(D1, shifted)) / h
    d2 = sum(c * s for c, s in zip(D2, shifted)) / h**2
    return d1, d2


class _ModifiedJointAngles:
    """The output of Eq. 1: q_r = y - Gamma q_f for a given y(t) (the IK, plus the exact-tip correction of
    the outer loop), so -dq_r/dq_f = Gamma."""

    def __init__(self, model: Model, y, y_dot, y_ddot):
        self.model, self.y, self.y_dot, self.y_ddot = model, y, y_dot, y_ddot

    def solve_joints(self, qf):
        return self.y - qf @ self.model.gamma.T

    def joints(self, qf, qf_dot, qf_ddot, ghosts=None):
        g = self.model.gamma
        return self.y - qf @ g.T, self.y_dot - qf_dot @ g.T, self.y_ddot - qf_ddot @ g.T

    def gamma(self, q_r, qf, rows=slice(None)):
        return self.model.gamma

    def rest(self, k: int):
        """(q_r, Gamma) at rest (q_f = 0) at sample k."""
        return self.y[k], self.model.gamma


class _ExactTip:
    """The exact FEM tip on the reference (2 rows) and the IK's redundancy resolution (n - 2 rows: the
    component of the modified joint angles q_r + Gamma q_f in the null space N(t) of J(y_IK(t)) equals that
    of y_IK), the output whose stable inverse is the exact-tip inverse itself, with no outer loop.

    Given q_f, q_r solves tip(q_r, q_f) = r_d and N^T (q_r + Gamma q_f - y_IK) = 0 at every sample (Newton,
    tip Jacobians from the frames: turning joint i rotates the arm beyond it about joint i; a link's tip
    deflection translates the rest along its frame's y axis, its tip slope rotates it about the next joint);
    dq_r/dq_f = -[F_r; N^T]^-1 [F_f; N^T Gamma] = -Gamma_eff(t). On the constraint-mode model its internal
    dynamics is regular and hyperbolic (paper arm: 6 unstable / 6 stable, decay >= 27 1/s, |zeros| <= 256
    1/s), while on finer models it has near-singular decoupling and zeros beyond 1/h."""

    def __init__(self, model: Model, ik, desired, step: float):
        self.model, self.ik, self.desired, self.step = model, ik, desired, step
        jac = jacobian(model.lengths, ik.y)
        self.null = np.linalg.svd(jac)[2][:, 2:, :]  # (samples, n - 2, n): rows span the null space of J
        self.q_r = np.asarray(ik.y, float).copy()  # last solution, the next Newton start

    def _jacobians(self, q_r, qf):
        """tip (samples, 2), F_r = dtip/dq_r (samples, 2, n), F_f = dtip/dq_f (samples, 2, m)."""
        model = self.model
        n = model.n_links
        origins, angles = frames(model, np.concatenate([q_r, qf], axis=1))
        tip = origins[:, n]
        arm = tip[:, None, :] - origins[:, :n]  # joint i -> tip
        f_r = np.stack([-arm[..., 1], arm[..., 0]], axis=1)
        beyond = tip[:, None, :] - origins[:, 1:]  # joint i+1 (the tip of link i) -> tip
        by_deflection = np.stack([-np.sin(angles), np.cos(angles)], axis=1)  # (samples, 2, n)
        by_slope = np.stack([-beyond[..., 1], beyond[..., 0]], axis=1)
        f_f = by_deflection @ model.tip_deflection_map + by_slope @ model.tip_slope_map
        return tip, f_r, f_f

    def solve_joints(self, qf, tol: float = 1e-12, iterations: int = 20):
        """q_r on the output for the elastic coordinates qf at every sample (Newton from the last solution,
        one step past ``tol``: q_r'' is differenced from these samples, so their error must be round-off)."""
        g = self.model.gamma
        q_r = self.q_r.copy()
        converged = False
        for _ in range(iterations):
            tip, f_r, _ = self._jacobians(q_r, qf)
            error = np.concatenate([self.desired - tip,
                                    -np.einsum("kij,kj->ki", self.null, q_r + qf @ g.T - self.ik.y)], axis=1)
            q_r = q_r + np.linalg.solve(np.concatenate([f_r, self.null], axis=1), error[..., None])[..., 0]
            if converged:
                return q_r
            converged = np.abs(error).max() <= tol * max(1.0, float(np.abs(self.desired).max()))
        raise InversionError(f"exact-tip joint angles did not converge (kinematic residual "
                             f"{np.abs(error).max():.3g})")

    def joints(self, qf, qf_dot, qf_ddot, ghosts):
        """q_r and its derivatives; beyond the window (q_f there = ``ghosts``, the rest tails) the tip rests on
        the reference, so q_r moves with the tails by -Gamma_eff of the edge sample."""
        self.q_r = q_r = self.solve_joints(qf)
        delta = q_r - self.ik.y
        edges = []
        for k, ghost in ((0, ghosts[0]), (-1, ghosts[1])):
            gamma = self.gamma(q_r[[k]], qf[[k]], [k])[0]
            edges.append(delta[k] - (ghost - qf[k]) @ gamma.T)
        d1, d2 = _derivatives(delta, self.step, *edges)
        return q_r, self.ik.y_dot + d1, self.ik.y_ddot + d2

    def gamma(self, q_r, qf, rows=slice(None)):
        """Gamma_eff(t) = -dq_r/dq_f at the samples ``rows`` (q_r, qf given there)."""
        _, f_r, f_f = self._jacobians(q_r, qf)
        null = self.null[rows]
        return np.linalg.solve(np.concatenate([f_r, null], axis=1),
                               np.concatenate([f_f, null @ self.model.gamma], axis=1))

    def rest(self, k: int):
        """(q_r, Gamma_eff) at rest (q_f = 0) at sample k: with no deformation the exact tip is Eq. 2's,
        so q_r is the IK posture itself."""
        q_r = self.ik.y[[k]]
        return q_r[0], self.gamma(q_r, np.zeros((1, self.model.n_elastic)), [k])[0]


def equations_of_motion_residual(model: Model, q, qd, qdd, tau):
    """Eq. 5 residual M q'' + V + g + D q' + K q - B tau and the inertial part M q'', along samples."""
    M, V, G = dynamics_terms(model, q, qd)
    inertial = np.einsum("kij,kj->ki", M, qdd)
    residual = inertial + V + G + elastic_forces(model, q, qd)
    residual[:, : model.n_links] -= tau
    return residual, inertial


@numba.njit(cache=True)
def _fill_band(ab, kl, ku, a_of_t, d_ff, k_ff, h, left, right):
    """Band storage (LAPACK gb layout) of the learning operator; see ``_LearningOperator``."""
    samples, m, _ = a_of_t.shape
    k_l, k_r = left.shape[2], right.shape[2]
    d = kl + ku  # ab[d + row - col, col] = A[row, col]
    c_right = k_l + samples * m
    last = m + samples * m
    for a in range(m):  # matching rows
        ab[d + a - (k_l + a), k_l + a] += 1.0
        for j in range(k_l):
            ab[d + a - j, j] -= left[0, a, j]
        ab[d + last + a - (k_l + (samples - 1) * m + a), k_l + (samples - 1) * m + a] += 1.0
        for j in range(k_r):
            ab[d + last + a - (c_right + j), c_right + j] -= right[0, a, j]
    for k in range(samples):
        for io in range(5):
            o = io - 2
            c1 = D1[io] / h
            c2 = D2[io] / (h * h)
            j = k + o
            for a in range(m):
                row = m + k * m + a
                for b in range(m):
                    value = a_of_t[k, a, b] * c2 + d_ff[a, b] * c1 + (k_ff[a, b] if o == 0 else 0.0)
                    if 0 <= j < samples:
                        col = k_l + j * m + b
                        ab[d + row - col, col] += value
                    elif j < 0:  # ghost sample before the window: x = left[-j] c_L
                        for c in range(k_l):
                            ab[d + row - c, c] += value * left[-j, b, c]
                    else:  # after the window: x = right[j - samples + 1] c_R
                        for c in range(k_r):
                            ab[d + row - (c_right + c), c_right + c] += value * right[j - samples + 1, b, c]


class _LearningOperator:
    """The banded linear operator of one learning trial and its LU factors.

    Unknowns: [c_L (k_L), x_0 .. x_{N-1} (m each), c_R (k_R)]; equations: [x_0 = B_L[0] c_L (m rows),
    Eq. 6 linearised at every sample (m rows each; ghost samples beyond the ends are B_L[j] c_L, B_R[j] c_R),
    x_{N-1} = B_R[0] c_R (m rows)]. Square because k_L + k_R = 2 m.
    """

    def __init__(self, model: Model, a_of_t, h, left, right):
        samples, m, _ = a_of_t.shape
        k_l, k_r = left.shape[2], right.shape[2]
        if k_l + k_r != 2 * m:
            raise InversionError(f"internal dynamics at rest is not hyperbolic: {k_l} unstable + {k_r} stable "
                                 f"modes for {2 * m} states")
        f = model.elastic
        size = k_l + samples * m + k_r
        # Widest row-column offsets: a sample's rows reach the columns of the samples 2 either side (3 m - 1),
        # shifted by the m matching rows placed before the samples against the k_L tail columns.
        self.kl, self.ku = 3 * m - 1 + max(0, m - k_l), 3 * m - 1 + max(0, k_l - m)
        ab = np.zeros((2 * self.kl + self.ku + 1, size))
        _fill_band(ab, self.kl, self.ku, np.ascontiguousarray(a_of_t), model.damping[f, f].copy(),
                   model.stiffness[f, f].copy(), h, np.ascontiguousarray(left), np.ascontiguousarray(right))
        self.lu, self.piv, info = lapack.dgbtrf(ab, self.kl, self.ku, overwrite_ab=True)
        if info != 0:
            raise InversionError(f"internal-dynamics operator is singular (LAPACK dgbtrf info = {info})")
        self.shape = (k_l, samples, m, k_r)
        self.left, self.right = left, right  # the tails it was built with, reused with it

    def solve(self, residual_f):
        k_l, samples, m, k_r = self.shape
        rhs = np.concatenate([np.zeros(m), -residual_f.ravel(), np.zeros(m)])
        sol, info = lapack.dgbtrs(self.lu, self.kl, self.ku, rhs, self.piv)
        return sol[:k_l], sol[k_l: k_l + samples * m].reshape(samples, m), sol[k_l + samples * m:]


def _check_no_impasse(times, a_of_t):
    """Eq. 6 can be solved for q_f'' only while A = M_ff - M_fr Gamma is regular: a sign change of det A along
    the path is an impasse point (the decoupling matrix of y loses rank) and no bounded solution exists."""
    sign, _ = np.linalg.slogdet(a_of_t)
    flips = np.flatnonzero(sign[1:] != sign[:-1])
    if flips.size:
        raise ImpasseError(f"det(M_ff - M_fr Gamma) changes sign at t = "
                           f"{', '.join(f'{times[k]:.3f}' for k in flips[:4])} s (impasse points)")


def _deflection_ratio(model: Model, qf) -> np.ndarray:
    """max_t |w_i(L_i)| / L_i per link for elastic coordinates qf (samples, n_elastic)."""
    if not model.n_elastic:
        return np.zeros(model.n_links)
    tips = np.abs(qf @ model.tip_deflection_map.T).max(axis=0)
    return np.nan_to_num(tips / model.lengths, nan=np.inf)


def solve_internal_dynamics(model: Model, times, output, settings: ILCSettings = ILCSettings(), initial=None,
                            operator=None, tol: float | None = None, final: bool = True,
                            runaway_ratio: float = 2 * MAX_DEFLECTION_RATIO) -> InternalDynamicsSolution:
    """Bounded q_f(t) of Eq. 6 for ``output`` (``_ModifiedJointAngles`` or ``_ExactTip``) by iterative
    learning (see module docstring).

    The trials stop when the learned correction is below ``tol`` (default ``settings.tol``; or stalls at the
    round-off floor just above it) and, if ``final``, the relative residual of Eq. 6 is below
    ``settings.residual_tol``. ``initial`` (q_f, c_L, c_R) warm-starts them; ``operator`` (from a previous
    solution on the same grid) is reused until they contract slowly. A trial whose tip deflection exceeds
    ``runaway_ratio`` of a link's length ends the learning (MotionTooFastError)."""
    times = np.asarray(times, float)
    h = float(times[1] - times[0])
    if not np.allclose(np.diff(times), h, rtol=1e-9, atol=1e-12):
        raise InversionError("stable inversion needs a uniform time grid")
    samples, m, f, n = times.size, model.n_elastic, model.elastic, model.n_links
    tol = settings.tol if tol is None else tol
    if operator is None:
        first, last = output.rest(0), output.rest(-1)
        fastest = float(np.abs(internal_dynamics_poles(model, *first)).max())
        if fastest * h > MAX_POLE_STEP:
            raise ImpasseError(f"the internal dynamics has zeros up to {fastest:.4g} 1/s, which a {h:g} s grid "
                               f"cannot resolve (|lambda| h <= {MAX_POLE_STEP:g})")
        left = _tail_basis(model, first[0], h, True, first[1])
        right = _tail_basis(model, last[0], h, False, last[1])
    else:
        left, right = operator.left, operator.right
    qf = np.zeros((samples, m)) if initial is None else initial[0].copy()
    c_l = np.zeros(left.shape[2]) if initial is None else initial[1].copy()
    c_r = np.zeros(right.shape[2]) if initial is None else initial[2].copy()
    history = []
    refactored_at, stalls = -1, 0  # trial of the last linearisation; linearisations that did not help
    for _ in range(settings.max_trials + 1):
        ghosts = (left[1:] @ c_l, right[1:] @ c_r)
        qf_dot, qf_ddot = _derivatives(qf, h, *ghosts)
        joints = output.joints(qf, qf_dot, qf_ddot, ghosts)
        q, qd, qdd = (np.concatenate([r, e], axis=1) for r, e in zip(joints, (qf, qf_dot, qf_ddot)))
        M, V, G = dynamics_terms(model, q, qd)
        inertial = np.einsum("kij,kj->ki", M[:, f, :], qdd)
        residual = inertial + V[:, f] + G[:, f] + elastic_forces(model, q, qd)[:, f]
        if history:
            small = history[-1] <= tol or (history[-1] <= ROUND_OFF_FACTOR * tol and len(history) > 1
                                           and history[-1] > 0.5 * history[-2])  # stalled at round-off
            relative = float(np.abs(residual).max() / max(np.abs(inertial).max(), np.finfo(float).tiny))
            if small and (not final or relative <= settings.residual_tol):
                break
            if len(history) > settings.max_trials - 1:
                raise InversionError(f"iterative learning did not converge in {settings.max_trials} trials "
                                     f"(corrections {', '.join(f'{c:.2g}' for c in history)}; relative residual "
                                     f"{relative:.2g})")
            if len(history) > 3 and history[-1] > history[-2] > history[-3] > history[-4]:
                raise InversionError(f"iterative learning diverges (corrections "
                                     f"{', '.join(f'{c:.2g}' for c in history)})")
        # Re-linearise only while the trials contract slowly: the factorisation is the expensive part.
        slow = len(history) > 1 and history[-1] > REFACTOR_RATIO * history[-2]
        if refactored_at == len(history) - 1 and len(history) > 1 and history[-1] > STALL_RATIO * history[-2]:
            stalls += 1  # a fresh linearisation did not restore the contraction
            if stalls >= 2:
                raise InversionError(f"iterative learning stalls at corrections of {history[-1]:.2g} (corrections "
                                     f"{', '.join(f'{c:.2g}' for c in history)}): Eq. 6 is ill-conditioned along "
                                     f"the path for this output")
        if operator is None or slow:
            a_of_t = M[:, f, f] - M[:, f, :n] @ output.gamma(joints[0], qf)
            _check_no_impasse(times, a_of_t)
            operator = _LearningOperator(model, a_of_t, h, left, right)
            refactored_at = len(history)
        d_l, d, d_r = operator.solve(residual)
        qf, c_l, c_r = qf + d, c_l + d_l, c_r + d_r
        history.append(float(np.max(np.abs(d))))
        ratio = _deflection_ratio(model, qf)
        if not np.all(ratio <= runaway_ratio):
            link = int(np.argmax(ratio))
            if initial is None and len(history) == 1:  # the linear response from rest: the motion's own size
                raise MotionTooFastError(f"the tip deflection of link {link + 1} reaches {ratio[link] * 100:.3g} % "
                                         f"of its length", link + 1, float(ratio[link]), float(times[-1] - times[0]))
            raise InversionError(f"iterative learning diverges: the tip deflection of link {link + 1} grows to "
                                 f"{ratio[link] * 100:.3g} % of its length in trial {len(history)}")
    return InternalDynamicsSolution(qf, qf_dot, qf_ddot, joints, (c_l, c_r), len(history), history, operator)


@dataclass
class StableInversion:
    """Bounded stage-1 solution on the grid: Eq. 6 solved, Eq. 1 inverted, Eq. 7 evaluated. q_f in the
    coordinates of ``inversion.model``."""

    inversion: InversionModel
    times: np.ndarray
    y: np.ndarray
    y_dot: np.ndarray
    y_ddot: np.ndarray
    qf: np.ndarray
    qf_dot: np.ndarray
    qf_ddot: np.ndarray
    qr: np.ndarray
    qr_dot: np.ndarray
    qr_ddot: np.ndarray
    tau: np.ndarray
    tip_desired: np.ndarray
    ilc_trials: list  # learning trials of each exact-tip correction
    ilc_history: list  # max |correction| per trial, all corrections
    residual: float  # max |Eq. 5 elastic rows| / max |their inertial terms|
    tip_error: float  # max |exact FEM tip - reference| along the grid (m)
    deflection_ratio: np.ndarray  # max |tip deflection| / length per link
    decay_rate: float  # slowest decay rate of the internal dynamics along the path (1/s)


def stable_inversion(inversion: InversionModel, circle, ik, settings: InversionSettings = InversionSettings(),
                     decay_rate: float = math.nan) -> StableInversion:
    """Stage 1 on one inversion model and output: the IK solution ``ik`` (Eqs. 1-3, on the grid ik.times) ->
    bounded q_f (Eq. 6) -> q_rd, tau_ff (Eq. 7); for the modified joint angles with the exact-tip outer loop
    of the module docstring."""
    from .model import tip_position

    p, model = settings, inversion.model
    times = ik.times
    desired = circle.evaluate(times).position
    n = model.n_links
    if not model.n_elastic:
        output = _ModifiedJointAngles(model, ik.y, ik.y_dot, ik.y_ddot)
        joints = output.joints(*(np.zeros((times.size, 0)),) * 3)
        return _finish(inversion, times, output, joints, (np.zeros((times.size, 0)),) * 3, desired, [], [],
                       decay_rate)
    if inversion.output == "exact-tip":
        output = _ExactTip(model, ik, desired, p.step)
        sol = solve_internal_dynamics(model, times, output, p.ilc, runaway_ratio=2 * p.max_deflection_ratio)
        return _finish(inversion, times, output, sol.joints, (sol.qf, sol.qf_dot, sol.qf_ddot), desired,
                       [sol.trials], sol.history, decay_rate)
    correction = np.zeros((times.size, n))
    previous = operator = None
    trials, history, tip_errors = [], [], []
    steps, images = [], []  # Anderson history: increments f_k and mapped corrections g_k = x_k + f_k
    tip_error = math.inf
    for _ in range(p.max_corrections):
        dy, ddy = _derivatives(correction, p.step, correction[[0, 0]], correction[[-1, -1]])
        output = _ModifiedJointAngles(model, ik.y + correction, ik.y_dot + dy, ik.y_ddot + ddy)
        inner = max(p.ilc.tol, INNER_TOLERANCE_RATIO * min(tip_error, FIRST_TIP_ERROR))
        final = inner <= p.ilc.tol
        sol = solve_internal_dynamics(model, times, output, p.ilc, previous, operator, inner, final,
                                      runaway_ratio=2 * p.max_deflection_ratio)
        previous, operator = (sol.qf, *sol.tails), sol.operator
        trials.append(sol.trials)
        history.extend(sol.history)
        q = np.concatenate([sol.joints[0], sol.qf], axis=1)
        error = desired - tip_position(model, q)
        tip_error = float(np.max(np.linalg.norm(error, axis=1)))
        tip_errors.append(tip_error)
        ratio = _deflection_ratio(model, sol.qf)
        if len(tip_errors) > 1 and ratio.max() > EARLY_REFUSAL * p.max_deflection_ratio:
            link = int(np.argmax(ratio))
            raise MotionTooFastError("deflection beyond the limit", link + 1, float(ratio[link]), circle.duration)
        if tip_error <= p.tip_tol and final:
            return _finish(inversion, times, output, sol.joints, (sol.qf, sol.qf_dot, sol.qf_ddot), desired,
                           trials, history, decay_rate)
        if tip_error <= p.tip_tol:
            continue  # polish Eq. 6 to the final tolerance before stopping
        if len(tip_errors) > 2 and tip_errors[-1] > tip_errors[-2] > tip_errors[-3]:
            raise InversionError(f"exact-tip correction diverges for this output (tip errors "
                                 f"{', '.join(f'{e:.2g}' for e in tip_errors)} m)")
        # Band-limit the correction before it is differentiated: without this, round-off in the tip error is
        # amplified by 1/h^2 in y'' and then by the internal dynamics, and the loop stalls at ~1e-8 m.
        error = filtfilt(*butter(4, p.correction_bandwidth, fs=1.0 / p.step), error, axis=0)
        jac = jacobian(model.lengths, output.y)
        step = np.einsum("kji,kj->ki", jac, np.linalg.solve(jac @ jac.transpose(0, 2, 1), error[..., None])[..., 0])
        correction = _anderson(steps, images, correction, step)
    raise InversionError(f"exact-tip correction did not converge in {p.max_corrections} steps (tip errors "
                         f"{', '.join(f'{e:.2g}' for e in tip_errors)} m)")


def _anderson(steps: list, images: list, x, step, memory: int = ANDERSON_MEMORY):
    """Anderson acceleration of the fixed-point iteration x <- x + step(x) (Walker & Ni 2011, type II): the
    next iterate mixes the last ``memory`` images so that the combined increment is smallest in least squares.
    The exact-tip map contracts linearly, at 1e-2 per step on the paper's arm but 0.5 or slower where the
    modified output is far from the exact tip (4 links, fast double circles); mixing restores fast convergence.
    ``steps`` and ``images`` are the caller's history, updated in place."""
    steps.append(step.ravel())
    images.append((x + step).ravel())
    del steps[:-memory - 1], images[:-memory - 1]
    if len(steps) == 1:
        return x + step
    d_steps = np.diff(np.array(steps), axis=0).T
    d_images = np.diff(np.array(images), axis=0).T
    weights = np.linalg.lstsq(d_steps, steps[-1], rcond=1e-10)[0]
    return (images[-1] - d_images @ weights).reshape(x.shape)


def _finish(inversion: InversionModel, times, output, joints, elastic, desired, trials, history,
            decay_rate) -> StableInversion:
    """Eq. 7 and the acceptance figures of a converged solution."""
    from .model import tip_position

    model = inversion.model
    n, f = model.n_links, model.elastic
    q, qd, qdd = (np.concatenate([r, e], axis=1) for r, e in zip(joints, elastic))
    M, V, G = dynamics_terms(model, q, qd)
    tau = np.einsum("kij,kj->ki", M[:, :n, :], qdd) + V[:, :n] + G[:, :n]  # Eq. 7 (+ g_r, zero by default)
    residual, inertial = equations_of_motion_residual(model, q, qd, qdd, tau)
    rel = float(np.max(np.abs(residual[:, f])) / np.max(np.abs(inertial[:, f]))) if model.n_elastic else 0.0
    tip_error = float(np.max(np.linalg.norm(desired - tip_position(model, q), axis=1)))
    y = q[:, :n] + elastic[0] @ model.gamma.T  # the modified joint angles of Eq. 1
    y_dot, y_ddot = qd[:, :n] + elastic[1] @ model.gamma.T, qdd[:, :n] + elastic[2] @ model.gamma.T
    return StableInversion(inversion, times, y, y_dot, y_ddot, *elastic, *joints, tau, desired, trials, history,
                           rel, tip_error, _deflection_ratio(model, elastic[0]), decay_rate)


# ------------------------------------------------------------------------------------------ output choice

@dataclass
class OutputScreen:
    """Admissibility of one inversion model and output along a path (see ``screen_output``)."""

    inversion: InversionModel
    decay_rate: float  # min over the path of the slowest |Re lambda| of the rest linearisation (1/s)
    fastest: float  # max over the path of |lambda| (1/s)
    quasi_static_ratio: np.ndarray  # max |quasi-static tip deflection| / length per link along the path
    reason: str | None  # why it is not admissible (None: admissible)

    def describe(self) -> dict:
        return {**self.inversion.describe(), "decay_rate_1_s": self.decay_rate, "fastest_zero_1_s": self.fastest,
                "rejected": self.reason}


def quasi_static_deflection(model: Model, y, y_dot, y_ddot) -> np.ndarray:
    """q_f with the elastic forces balancing the inertial load of the rigid motion y(t):
    K q_f = -(M_fr^T y'' + V_f) at q = (y, 0) (no internal dynamics, no deformation feedback)."""
    n, f = model.n_links, model.elastic
    zeros = np.zeros((y.shape[0], model.n_elastic))
    M, V, G = dynamics_terms(model, np.concatenate([y, zeros], 1), np.concatenate([y_dot, zeros], 1))
    load = np.einsum("kij,kj->ki", M[:, f, :n], y_ddot) + V[:, f] + G[:, f]
    return -np.linalg.solve(model.stiffness[f, f], load.T).T


def _output(inversion: InversionModel, ik, desired, step: float):
    model = inversion.model
    if inversion.output == "exact-tip":
        return _ExactTip(model, ik, desired, step)
    return _ModifiedJointAngles(model, ik.y, ik.y_dot, ik.y_ddot)


def screen_output(inversion: InversionModel, path, desired, step: float,
                  settings: InversionSettings = InversionSettings()) -> OutputScreen:
    """Is Eq. 6 for this model and output uniformly hyperbolic and regular along the sampled IK ``path``
    (samples of ``inverse_kinematics``, ``desired`` the tip reference there)?"""
    model = inversion.model
    n, f, m = model.n_links, model.elastic, model.n_elastic
    output = _output(inversion, path, desired, step)
    samples = path.y.shape[0]
    zeros = np.zeros((samples, m))
    M = dynamics_terms(model, np.concatenate([path.y, zeros], 1), np.zeros((samples, model.n_dof)))[0]
    a0 = M[:, f, f] - M[:, f, :n] @ output.gamma(path.y, zeros)
    first = np.linalg.solve(a0, np.broadcast_to(np.concatenate([model.stiffness[f, f], model.damping[f, f]], 1),
                                                (samples, m, 2 * m)))
    system = np.zeros((samples, 2 * m, 2 * m))
    system[:, :m, m:] = np.eye(m)
    system[:, m:, :] = -first
    poles = np.linalg.eigvals(system)
    decay = float(np.abs(poles.real).min())
    fastest = float(np.abs(poles).max())
    unstable = (poles.real > 0).sum(axis=1)
    qs = quasi_static_deflection(model, path.y, path.y_dot, path.y_ddot)
    q_r = output.solve_joints(qs)
    deformed = dynamics_terms(model, np.concatenate([q_r, qs], 1), np.zeros((samples, model.n_dof)))[0]
    sign = np.linalg.slogdet(deformed[:, f, f] - deformed[:, f, :n] @ output.gamma(q_r, qs))[0]
    if np.any(unstable != unstable[0]):
        reason = (f"not hyperbolic along the path: the number of unstable internal-dynamics eigenvalues changes "
                  f"({int(unstable.min())} to {int(unstable.max())})")
    elif decay < settings.min_decay_rate:
        reason = f"internal dynamics decays at only {decay:.3g} 1/s (admissible >= {settings.min_decay_rate:g})"
    elif fastest * step > MAX_POLE_STEP:
        reason = (f"zeros up to {fastest:.4g} 1/s, which a {step:g} s grid cannot resolve (|lambda| h <= "
                  f"{MAX_POLE_STEP:g})")
    elif np.any(sign != np.linalg.slogdet(a0[:1])[0][0]):
        reason = "det(M_ff - M_fr Gamma) changes sign along the quasi-static deformation (impasse points)"
    else:
        reason = None
    return OutputScreen(inversion, decay, fastest, _deflection_ratio(model, qs), reason)


def output_candidates(params: ArmParameters, settings: InversionSettings = InversionSettings()):
    """(modes, gamma_slope_weight, output) in order of preference. First the modified joint angles of Eq. 1
    on the most faithful model whose output is resolvable (the nodal mesh up to n_e = 2, else its
    Craig-Bampton model with ``FAITHFUL_MODES`` fixed-interface modes), then on the constraint-mode model
    (modes 0), largest slope weight first; last the exact-tip output on the constraint-mode model. With
    ``settings.modes``, both outputs on that model. modes None = the nodal model."""
    interior = 2 * params.n_elements - 2  # fixed-interface modes a link has: that many is the nodal model
    weights = settings.gamma_slope_weights or tuple(dict.fromkeys(
        (params.gamma_slope_weight, *(w for w in GAMMA_SLOPE_WEIGHTS if w < params.gamma_slope_weight))))
    if settings.modes is not None:
        models = [None if settings.modes >= interior else int(settings.modes)]
    else:
        models = list(dict.fromkeys([None if interior <= FAITHFUL_MODES else FAITHFUL_MODES,
                                     None if interior == 0 else 0]))
    # The redundancy the exact-tip output keeps from Eq. 1 exists only beyond two links.
    exact_weights = weights if params.n_links > 2 else weights[:1]
    return ([(k, w, "modified") for k in models for w in weights]
            + [(models[-1], w, "exact-tip") for w in exact_weights])


def _screening_path(ik, circle, samples: int = 120):
    """``samples`` IK samples spread over the motion [0, T] and the tip reference there."""
    inside = np.flatnonzero((ik.times >= 0.0) & (ik.times <= circle.duration))
    pick = inside[np.linspace(0, inside.size - 1, min(samples, inside.size)).astype(int)]
    path = type(ik)(*(a[pick] for a in ik))
    return path, circle.evaluate(path.times).position


# ----------------------------------------------------------------------------------------- end to end

def _grid(circle, settings: InversionSettings, pre: float, post: float) -> np.ndarray:
    return np.arange(-pre, circle.duration + post + 0.5 * settings.step, settings.step)


def _solve(params: ArmParameters, circle, damping: float, settings: InversionSettings):
    """The stage-1 solution for the first admissible candidate that converges, and the screens of the
    candidates tried up to it."""
    from .ik import inverse_kinematics

    pre, post = settings.pre_window, settings.post_window
    for _attempt in range(3):  # lengthen the rest windows if the tails have not died out
        times = _grid(circle, settings, pre, post)
        ik = inverse_kinematics(params.lengths, circle, times, damping=damping)
        if params.n_elements == 0:
            return stable_inversion(inversion_model(params), circle, ik, settings), []
        window = replace(settings, pre_window=pre, post_window=post)
        path, desired = _screening_path(ik, circle)
        # Candidates in order of preference, screened one at a time: the first admissible one that converges.
        screens, result, failures, impasses = [], None, 0, 0
        for modes, weight, output in output_candidates(params, window):
            screen = screen_output(inversion_model(params, modes, weight, output), path, desired, settings.step,
                                   window)
            screens.append(screen)
            quasi_static = screen.quasi_static_ratio
            if np.any(quasi_static > QUASI_STATIC_REFUSAL * settings.max_deflection_ratio):
                link = int(np.argmax(quasi_static))
                raise MotionTooFastError("quasi-static deflection beyond the limit", link + 1,
                                         float(quasi_static[link]), circle.duration)
            if screen.reason is not None:
                continue
            try:
                result = stable_inversion(screen.inversion, circle, ik, window, screen.decay_rate)
                break
            except MotionTooFastError:
                raise
            except InversionError as exc:
                screen.reason = f"learning failed: {exc}"
                failures += 1
                impasses += isinstance(exc, ImpasseError)
        if result is None:
            reasons = "; ".join(f"{_label(s)}: {s.reason}" for s in screens)
            if impasses < failures:
                raise InversionError(f"stage 1 did not converge on any admissible output: {reasons}")
            raise ImpasseError(f"Eq. 6 is singular or not hyperbolic along the path for every admissible output "
                               f"(impasse points): {reasons}")
        if np.any(result.deflection_ratio > settings.max_deflection_ratio):
            link = int(np.argmax(result.deflection_ratio))
            raise MotionTooFastError("deflection beyond the limit", link + 1, float(result.deflection_ratio[link]),
                                     circle.duration)
        ends = (np.abs(result.qf[0]).max(initial=0.0), np.abs(result.qf[-1]).max(initial=0.0))
        if max(ends) <= WINDOW_END_TOLERANCE:
            return result, screens
        rate = max(result.decay_rate, settings.min_decay_rate)
        pre += math.log(max(ends[0], WINDOW_END_TOLERANCE) / (1e-2 * WINDOW_END_TOLERANCE)) / rate
        post += math.log(max(ends[1], WINDOW_END_TOLERANCE) / (1e-2 * WINDOW_END_TOLERANCE)) / rate
    raise InversionError(f"elastic coordinates are still {max(ends):.3g} at a window end (limit "
                         f"{WINDOW_END_TOLERANCE:g}) with rest windows of {pre:.3g} / {post:.3g} s")


def _label(screen: OutputScreen) -> str:
    k = screen.inversion.fixed_interface_modes
    model = "nodal model" if k is None else f"Craig-Bampton model with {k} fixed-interface modes"
    return f"{screen.inversion.output} output on the {model}, slope weight {screen.inversion.gamma_slope_weight:g}"


def _circle_text(circle) -> str:
    turns = f"{circle.revolutions:g} revolution{'s' if circle.revolutions != 1 else ''}"
    return f"{turns} of the {circle.diameter:g} m circle"


def shortest_valid_duration(params: ArmParameters, circle, damping: float | None = None,
                            settings: InversionSettings = InversionSettings(), max_steps: int = 8,
                            known_ratio: float | None = None):
    """Shortest duration T (s) of ``circle`` whose stable inversion keeps every link's tip deflection within
    ``settings.max_deflection_ratio`` of its length, and the deflection ratio there.

    Deflection from inertial loads scales like 1/T^2 along a fixed path (every joint acceleration and squared
    rate does); the dynamic part of the response makes it only approximately so. Fixed point
    T <- T sqrt(ratio(T) / (0.99 limit)) on the solved deflection, stopped within 3 % below the limit.
    ``known_ratio``: the deflection ratio already found at ``circle.duration`` (a refusal's), not solved again."""
    from .ik import DEFAULT_DAMPING

    damping = DEFAULT_DAMPING if damping is None else damping
    limit = settings.max_deflection_ratio
    duration, ratio, best = circle.duration, known_ratio, None
    for _ in range(max_steps):
        if ratio is None:
            try:
                result, _ = _solve(params, replace(circle, duration=duration), damping, settings)
                ratio = float(result.deflection_ratio.max())
                best = (duration, ratio) if best is None or duration < best[0] else best
            except MotionTooFastError as exc:
                ratio = exc.ratio
        if best is not None and best[0] == duration and 0.97 * limit <= ratio:
            return best
        last = (duration, ratio)
        duration, ratio = duration * math.sqrt(ratio / (0.99 * limit)), None
    if best is not None:  # valid, if not within 3 % of the limit: the shortest duration that was solved
        return best
    raise InversionError(f"could not bracket the shortest valid duration (last T = {last[0]:.4g} s, deflection "
                         f"{last[1] * 100:.3g} % of a link's length)")


def build_trajectory(params: ArmParameters = PAPER_ARM, circle=None, damping: float | None = None,
                     settings: InversionSettings = InversionSettings()) -> Trajectory:
    """Stage 1 end to end: the trajectory file's content for the nominal arm ``params`` (paper Sec. 4.1).

    Raises ``flexarm.ik.WorkspaceError`` if the circle is out of reach, ``MotionTooFastError`` (with the
    shortest valid duration) if it deforms a link beyond the model's validity, ``ImpasseError`` if no
    admissible output exists."""
    from .ik import DEFAULT_DAMPING
    from .reference import CircleTrajectory

    circle = CircleTrajectory() if circle is None else circle
    damping = DEFAULT_DAMPING if damping is None else damping
    try:
        result, screens = _solve(params, circle, damping, settings)
    except MotionTooFastError as exc:
        shortest, _ = shortest_valid_duration(params, circle, damping, settings, known_ratio=exc.ratio)
        if shortest <= circle.duration:
            raise InversionError(f"stage 1 failed at T = {circle.duration:g} s with link {exc.link} deflecting "
                                 f"{exc.ratio * 100:.3g} % of its length, although T = {shortest:.4g} s stays within "
                                 f"{settings.max_deflection_ratio * 100:g} %") from None
        raise MotionTooFastError(
            f"the motion is too fast for this arm: at T = {circle.duration:g} s ({_circle_text(circle)}) link "
            f"{exc.link} would deflect {exc.ratio * 100:.3g} % of its length; the small-deformation model "
            f"(Sec. 2.2) is valid to {settings.max_deflection_ratio * 100:g} %; the shortest valid T is "
            f"{math.ceil(shortest * 100) / 100:.2f} s", exc.link, exc.ratio, circle.duration, shortest) from None
    inversion = result.inversion
    qf, qf_dot, qf_ddot = (inversion.to_nodal(a) for a in (result.qf, result.qf_dot, result.qf_ddot))
    ends = max(float(np.abs(qf[0]).max(initial=0.0)), float(np.abs(qf[-1]).max(initial=0.0)))
    times = result.times
    metadata = make_metadata(
        params, duration_s=circle.duration,
        circle={"centre": list(circle.centre), "diameter": circle.diameter, "start": list(circle.start),
                "direction": circle.direction, "revolutions": circle.revolutions},
        dls_damping_m=damping,
        ilc={"settings": {"tol": settings.ilc.tol, "residual_tol": settings.ilc.residual_tol,
                          "max_trials": settings.ilc.max_trials},
             "trials": int(sum(result.ilc_trials)), "residual": result.residual,
             "trials_per_tip_correction": result.ilc_trials, "history": result.ilc_history},
        window_s={"pre": float(-times[0]), "post": float(times[-1] - circle.duration)},
        step_s=settings.step, tip_error_m=result.tip_error, window_end_elastic=ends,
        inversion={**inversion.describe(), "decay_rate_1_s": result.decay_rate,
                   "max_deflection_ratio": result.deflection_ratio.tolist(),
                   "candidates": [s.describe() for s in screens]})
    return Trajectory(times, result.qr, result.qr_dot, result.qr_ddot, qf, qf_dot, qf_ddot, result.y, result.tau,
                      result.tip_desired, metadata)


def trajectory_inversion_model(trajectory: Trajectory) -> InversionModel:
    """The inversion model a trajectory was computed on (from its metadata; nodal for older files)."""
    record = trajectory.metadata.get("inversion", {})
    return inversion_model(trajectory.arm, record.get("fixed_interface_modes"), record.get("gamma_slope_weight"),
                           record.get("output", "modified"))


def open_loop_replay(model, trajectory: Trajectory):
    """Exact tip position and its error norm (m) at every sample when ``model`` is driven by tau_ff alone,
    with no feedback.

    ``model`` is a ``Model`` (the nodal FEM: it starts from the file's first state, or its rigid part only if
    the model has another mesh) or an ``InversionModel`` (it starts from the file's state in its own
    coordinates). The plant holds the mid-step torque over each step, which cancels the h/2 lag of a
    zero-order hold."""
    from .integrator import advance, initial_state
    from .model import tip_position

    qf, qf_dot = trajectory.q_f[0], trajectory.q_f_dot[0]
    if isinstance(model, InversionModel):
        if qf.size == model.basis.shape[0]:  # else (a rigid-inverse file) only the rigid part is used
            qf, qf_dot = model.from_nodal(trajectory.q_f[:1])[0], model.from_nodal(trajectory.q_f_dot[:1])[0]
        model = model.model
    q0 = np.concatenate([trajectory.q_rd[0], qf])
    qd0 = np.concatenate([trajectory.q_rd_dot[0], qf_dot])
    if model.n_dof != q0.size:
        q0, qd0 = q0[: model.n_links], None
    state = initial_state(model, q0, qd0, trajectory.tau_ff[0], time=trajectory.t_start)
    tips = np.empty((trajectory.times.size, 2))
    tips[0] = tip_position(model, state.q)
    held = 0.5 * (trajectory.tau_ff[1:] + trajectory.tau_ff[:-1])
    for k, tau in enumerate(held, 1):
        state = advance(model, state, tau, trajectory.step)
        tips[k] = tip_position(model, state.q)
    return tips, np.linalg.norm(tips - trajectory.tip_desired, axis=1)


def solve_payload_family(arm: ArmParameters, payloads, circle=None, settings: InversionSettings | None = None,
                         base: Trajectory | None = None):
    """Stage 1 (``build_trajectory``) for ``arm`` carrying each of ``payloads`` (kg), as a
    ``flexarm.payload.PayloadFamily``; ``base``: an already solved member (its payload is not solved again).
    Here, not in ``flexarm.payload``: the controller FMU vendors that module, and must not import stage 1 (it
    would import scipy.signal and scipy.fft, whose uarray extension crashes an embedded interpreter's
    Py_FinalizeEx)."""
    from .payload import PayloadFamily

    members = [] if base is None else [base]
    done = {tr.arm.payload_mass for tr in members}
    settings = settings or InversionSettings()
    members += [build_trajectory(arm.replace(payload_mass=float(m)), circle, settings=settings)
                for m in sorted(set(map(float, payloads)) - done)]
    return PayloadFamily(members)
