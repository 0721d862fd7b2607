"""The learning operator of stage 1: Eq. 6 linearised along a trial and solved as one banded system.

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
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import lapack

from ..compiled import compiled_kernel
from ..model import Model, dynamics_terms, elastic_forces, partition
from .settings import (MAX_DEFLECTION_RATIO, MAX_POLE_STEP, REFACTOR_RATIO, ROUND_OFF_FACTOR, STALL_RATIO,
                       ILCSettings, ImpasseError, InversionError, MotionTooFastError)

# 4th-order central differences at offsets -2..2 (first and second derivative, before dividing by h, h^2).
D1 = np.array([1.0, -8.0, 0.0, 8.0, -1.0]) / 12.0
D2 = np.array([-1.0, 16.0, -30.0, 16.0, -1.0]) / 12.0
_OFFSETS = np.arange(-2, 3)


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


@compiled_kernel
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
    learning (module docstring).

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
