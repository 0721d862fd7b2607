"""The inversion model and output of stage 1, and the screening that picks an admissible one.

Eq. 6 is well posed only while its linearisation is uniformly hyperbolic along the path (an exponential
dichotomy: no eigenvalue near the imaginary axis) and its decoupling matrix A = M_ff - M_fr Gamma stays
regular (a sign change of det A is an impasse point). Both are properties of the chosen output and model, not
of the arm: with Gamma's slope weight 0.95 a pair of fast zeros crosses the imaginary axis along the circle for
payloads of 0.5-1 kg (the learning diverges there), and the nodal FEM tip-chord output has near-singular
decoupling that a few cm of deflection flips (impasse points at T <= 8 s). Candidates
(``output_candidates``), in order of fidelity: the modified joint angles on the nodal model (n_e <= 2) or on
its Craig-Bampton reduction with 2 fixed-interface modes per link (finer meshes: their nodal zeros grow beyond
1/h), then on the constraint-mode model (``flexarm.reduction``), each with slope weights from the arm's
``gamma_slope_weight`` down to 0.8; last the exact-tip output on the constraint-mode model (``_ExactTip``: the
exact tip itself is the output, solved without the outer loop; regular and hyperbolic there, decay >= 27 1/s
on the paper's arm). A candidate is admissible (``screen_output``) when, sampled along the IK path, the rest
linearisation keeps a constant number of unstable eigenvalues, every |Re lambda| >= ``min_decay_rate`` and
|lambda| h <= ``MAX_POLE_STEP``, and det A keeps its sign along the quasi-static deformation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import block_diag

from ..ik import jacobian
from ..model import Model, build_model, dynamics_terms, frames
from ..params import ArmParameters
from .learning import _deflection_ratio, _derivatives
from .settings import FAITHFUL_MODES, GAMMA_SLOPE_WEIGHTS, MAX_POLE_STEP, OUTPUTS, InversionError, InversionSettings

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


def _screening_path(ik, reference, samples: int = 120):
    """``samples`` IK samples spread over the motion [0, T] and the tip reference there."""
    inside = np.flatnonzero((ik.times >= 0.0) & (ik.times <= reference.duration))
    pick = inside[np.linspace(0, inside.size - 1, min(samples, inside.size)).astype(int)]
    path = type(ik)(*(a[pick] for a in ik))
    return path, reference.evaluate(path.times).position


def _label(screen: OutputScreen) -> str:
    k = screen.inversion.fixed_interface_modes
    model = "nodal model" if k is None else f"Craig-Bampton model with {k} fixed-interface modes"
    return f"{screen.inversion.output} output on the {model}, slope weight {screen.inversion.gamma_slope_weight:g}"
