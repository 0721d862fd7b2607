"""Stage-1 inverse kinematics on the modified joint angles (paper Eqs. 1-3).

Convention: ``y`` holds the n relative modified joint angles (rad); the absolute link (chord) angles are
Y = cumsum(y), and the tip of Eq. 2 is r(y) = sum_i L_i [cos Y_i, sin Y_i]. With the suffix sums
S_j = sum_{i>=j} L_i [cos Y_i, sin Y_i] (S_1 = r), column j of the Jacobian J = dr/dy is Rot(pi/2) S_j.

Redundancy (n > 2 joints, 2-D position task) is resolved by the minimum-norm rate law
y' = J^# r_d', J^# = J^T (J J^T)^-1: the lambda -> 0 limit of the damped least-squares (DLS) iteration of
Eq. 3, every step of which lies in range(J^T). :func:`inverse_kinematics` integrates that law sample to
sample and corrects every sample with Eq. 3 DLS steps, so the joint path is one smooth branch whose analytic
derivatives agree with the samples.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.optimize import brentq, minimize

from .compiled import compiled_kernel

class WorkspaceError(ValueError):
    """The requested tip path is not one the arm can follow: it leaves the reachable annulus or passes through
    a kinematic singularity (the arm stretched out or folded back). ``time``: where on the path (s), if known."""

    def __init__(self, message: str, time: float | None = None):
        super().__init__(message)
        self.time = time


def check_reachable(lengths, points, times=None) -> None:
    """WorkspaceError unless every point lies strictly inside the arm's reachable annulus
    r_min < |p| < r_max, r_max = sum L_i, r_min = max(0, 2 max L_i - sum L_i)."""
    lengths = np.asarray(lengths, dtype=float)
    points = np.atleast_2d(np.asarray(points, dtype=float))
    reach, inner = float(lengths.sum()), max(0.0, float(2.0 * lengths.max() - lengths.sum()))
    distance = np.hypot(points[:, 0], points[:, 1])
    outside = np.flatnonzero((distance >= reach) | (distance <= inner))
    if outside.size:
        k = int(outside[np.argmax(np.abs(distance[outside] - 0.5 * (reach + inner)))])
        where = "" if times is None else f" at t = {float(np.asarray(times)[k]):.3g} s"
        side = f"the arm reaches {reach:.6g} m" if distance[k] >= reach else f"the arm cannot come closer than {inner:.6g} m"
        raise WorkspaceError(f"the path is out of reach: its point ({points[k, 0]:.6g}, {points[k, 1]:.6g}) m{where} "
                             f"is {distance[k]:.6g} m from the base and {side}",
                             None if times is None else float(np.asarray(times)[k]))


DEFAULT_DAMPING = 1e-3
"""DLS damping lambda of Eq. 3, in m (lambda^2 is added to J J^T, in m^2).

On the paper's circle the singular values of J stay within 3.4-11.8 m/rad, so lambda^2 / sigma^2 <= 1e-7 and
the corrector converges at the Gauss-Newton rate; only near a singularity (sigma comparable to lambda) does
the damping act, bounding the step. It is also the singularity margin checked by inverse_kinematics.
"""


def _suffix_sums(lengths, y) -> np.ndarray:
    """S_j = sum_{i>=j} L_i [cos Y_i, sin Y_i], shape y.shape + (2,)."""
    big_y = np.cumsum(y, axis=-1)
    links = np.asarray(lengths, dtype=float)[:, None] * np.stack([np.cos(big_y), np.sin(big_y)], axis=-1)
    return np.flip(np.cumsum(np.flip(links, axis=-2), axis=-2), axis=-2)


def _perp(vectors: np.ndarray) -> np.ndarray:
    """Rot(pi/2) applied to the trailing 2-vectors, returned as shape (..., 2, n) from (..., n, 2)."""
    return np.stack([-vectors[..., 1], vectors[..., 0]], axis=-2)


def forward_kinematics(lengths, y) -> np.ndarray:
    """Tip position r(y) of Eq. 2 for y of shape (n,) or (N, n); returns (2,) or (N, 2) in m."""
    return _suffix_sums(lengths, np.asarray(y, dtype=float))[..., 0, :]


def jacobian(lengths, y) -> np.ndarray:
    """J = dr/dy (m/rad) for y of shape (n,) or (N, n); returns (2, n) or (N, 2, n)."""
    return _perp(_suffix_sums(lengths, np.asarray(y, dtype=float)))


def jacobian_derivative(lengths, y, ydot) -> np.ndarray:
    """Analytic time derivative of J along y(t) with rate ydot; shapes as in :func:`jacobian`.

    Column j of J is sum_{i>=j} L_i t_i with t_i = [-sin Y_i, cos Y_i], and dt_i/dt = -Y_i' [cos Y_i, sin Y_i],
    where Y' = cumsum(ydot).
    """
    y = np.asarray(y, dtype=float)
    big_y, big_ydot = np.cumsum(y, axis=-1), np.cumsum(np.asarray(ydot, dtype=float), axis=-1)
    scale = -np.asarray(lengths, dtype=float) * big_ydot
    links = np.stack([scale * np.cos(big_y), scale * np.sin(big_y)], axis=-2)
    return np.flip(np.cumsum(np.flip(links, axis=-1), axis=-1), axis=-1)


def _jacobian_second_derivative(lengths, y, ydot, yddot) -> np.ndarray:
    """d2J/dt2: column j is sum_{i>=j} L_i (-Y_i'' [cos Y_i, sin Y_i] - Y_i'^2 [-sin Y_i, cos Y_i])."""
    big_y = np.cumsum(y, axis=-1)
    big_ydot, big_yddot = np.cumsum(ydot, axis=-1), np.cumsum(yddot, axis=-1)
    lengths = np.asarray(lengths, dtype=float)
    c, s = np.cos(big_y), np.sin(big_y)
    a, b = lengths * big_yddot, lengths * big_ydot**2
    links = np.stack([-a * c + b * s, -a * s - b * c], axis=-2)
    return np.flip(np.cumsum(np.flip(links, axis=-1), axis=-1), axis=-1)


def dls_step(lengths, y, target, damping: float = DEFAULT_DAMPING) -> np.ndarray:
    """One damped least-squares step of Eq. 3; returns the updated posture y + dy.

    dy minimises ||J dy - e||^2 + lambda^2 ||dy||^2 with e = target - r(y), i.e.
    dy = J^T (J J^T + lambda^2 I)^-1 e. Accepts y (n,) with target (2,), or stacked (N, n) with (N, 2).
    """
    if not damping > 0:
        raise ValueError(f"damping = {damping!r} must be > 0 (m)")
    y = np.asarray(y, dtype=float)
    sums = _suffix_sums(lengths, y)
    error = np.asarray(target, dtype=float) - sums[..., 0, :]
    jac = _perp(sums)
    gram = jac @ np.swapaxes(jac, -1, -2) + damping**2 * np.eye(2)
    return y + np.einsum("...ij,...i->...j", jac, np.linalg.solve(gram, error[..., None])[..., 0])


def _log_manipulability(lengths, y):
    """log det(J J^T) and its gradient in y (for the initial-posture optimisation)."""
    sums = _suffix_sums(lengths, y)
    jac = _perp(sums)
    gram = jac @ jac.T
    n = len(y)
    # dJ[:, j]/dy_k = -S_max(j,k): moving joint k rotates every link from k on.
    index = np.maximum.outer(np.arange(n), np.arange(n))
    djac = -np.moveaxis(sums[index], -1, 1)  # (k, 2, j)
    weighted = np.linalg.solve(gram, jac)
    return math.log(np.linalg.det(gram)), 2.0 * np.einsum("ij,kij->k", weighted, djac)


def _arc_posture(lengths, target, bend_sign: float) -> np.ndarray:
    """Equal relative bends beta at joints 2..n, beta solved so the tip reaches ``target`` exactly."""
    lengths = np.asarray(lengths, dtype=float)
    distance = math.hypot(*target)
    powers = np.arange(len(lengths))

    def reach(beta):
        return abs(np.sum(lengths * np.exp(1j * powers * beta))) - distance

    betas = np.linspace(0.0, math.pi, 721)
    gaps = np.abs(np.exp(1j * np.outer(betas, powers)) @ lengths) - distance
    inside = np.flatnonzero(gaps <= 0.0)
    if gaps[0] <= 0.0 or inside.size == 0:
        raise ValueError(
            f"target = {tuple(float(c) for c in target)!r}, {distance:.6g} m from the base, is not strictly "
            f"inside the workspace covered by initial_posture (reach {lengths.sum():.6g} m)"
        )
    beta = brentq(reach, betas[inside[0] - 1], betas[inside[0]], xtol=1e-15)
    bend = bend_sign * beta
    tip = np.sum(lengths * np.exp(1j * powers * bend))
    y = np.full(len(lengths), bend)
    y[0] = math.atan2(target[1], target[0]) - np.angle(tip)
    return y


def initial_posture(lengths, target=(9.0, 3.0), elbow: str = "up", tol: float = 1e-13) -> np.ndarray:
    """Initial redundant posture y0 (rad) with r(y0) = target, for the start of the circle (Sec. 4.1).

    Choice: among all postures that put the tip at ``target``, the one that maximises Yoshikawa's
    manipulability sqrt(det(J J^T)), i.e. the posture farthest from kinematic singularities, so that the
    minimum-norm law of :func:`inverse_kinematics` starts with the best-conditioned J and the most room in
    every task-space direction. The maximiser is unique only up to the mirror image about the base-target
    line; ``elbow`` fixes the branch by the sign of the relative angles y_2..y_n:

    * ``"up"``: y_j <= 0 for j >= 2 (each joint bends clockwise), so the joints lie on the counter-clockwise
      side of the base-to-tip line, i.e. above it for the paper's target (9, 3);
    * ``"down"``: y_j >= 0, the mirror image.

    For the paper's arm (L = 4.5, 4.0, 3.5 m) and target (9, 3) with elbow up this gives
    y0 = (1.05168, -0.78776, -0.85509) rad, sqrt(det(J J^T)) = 40.154 m^2.

    Method: start from the equal-bend arc that reaches the target exactly, maximise log det(J J^T) subject
    to r(y) = target with SLSQP (analytic gradients, sign bounds above), then polish the position with Eq. 3
    DLS steps (tiny damping) until |r(y) - target| <= tol (m). For n = 2 the solution is the closed-form
    two-link posture of the chosen elbow.
    """
    if elbow not in ("up", "down"):
        raise ValueError(f"elbow = {elbow!r} must be 'up' or 'down'")
    lengths = np.asarray(lengths, dtype=float)
    target = np.asarray(target, dtype=float)
    n = len(lengths)
    if n < 2:
        raise ValueError(f"initial_posture needs at least 2 links, got {n}")
    sign = -1.0 if elbow == "up" else 1.0
    y = _arc_posture(lengths, target, sign)
    if n > 2:
        bounds = [(None, None)] + [(-math.pi, 0.0) if sign < 0 else (0.0, math.pi)] * (n - 1)

        def objective(q):
            value, grad = _log_manipulability(lengths, q)
            return -value, -grad

        result = minimize(
            objective, y, jac=True, method="SLSQP", bounds=bounds,
            constraints={"type": "eq", "fun": lambda q: forward_kinematics(lengths, q) - target,
                         "jac": lambda q: jacobian(lengths, q)},
            options={"ftol": 1e-15, "maxiter": 500},
        )
        # ftol is at round-off, so SLSQP can use up its iterations at the optimum: that posture is kept (the
        # DLS polish below makes its position exact), any other failure is not.
        stalled = result.status == 9 and np.linalg.norm(forward_kinematics(lengths, result.x) - target) < 1e-6
        if not (result.success or stalled):
            raise RuntimeError(f"initial_posture: manipulability optimisation failed: {result.message}")
        y = result.x
    for _ in range(20):
        if np.linalg.norm(forward_kinematics(lengths, y) - target) <= tol:
            return y
        y = dls_step(lengths, y, target, damping=1e-9)
    raise RuntimeError(f"initial_posture: position residual above tol = {tol!r} m after 20 DLS steps")


class IKSolution(NamedTuple):
    """Joint trajectory of stage 1 at the sample times.

    ``y``, ``y_dot``, ``y_ddot``, ``y_dddot``: relative modified joint angles (rad) and their 1st..3rd time
    derivatives, shape (N, n); ``residual``: |r(y_k) - r_d(t_k)| in m, shape (N,).
    """

    times: np.ndarray
    y: np.ndarray
    y_dot: np.ndarray
    y_ddot: np.ndarray
    y_dddot: np.ndarray
    residual: np.ndarray


@compiled_kernel
def _tip_and_jacobian(lengths, y, jac):
    """Tip r(y) of Eq. 2 for one posture; fills jac (2, n) with J = dr/dy."""
    n = y.shape[0]
    angle = 0.0
    xs = np.empty(n)
    ys = np.empty(n)
    for i in range(n):
        angle += y[i]
        xs[i] = lengths[i] * math.cos(angle)
        ys[i] = lengths[i] * math.sin(angle)
    sx = 0.0
    sy = 0.0
    for i in range(n - 1, -1, -1):
        sx += xs[i]
        sy += ys[i]
        jac[0, i] = -sy
        jac[1, i] = sx
    return sx, sy


@compiled_kernel
def _pseudo_solve(jac, ex, ey, damping_sq, out):
    """out = J^T (J J^T + damping_sq I)^-1 e for one posture, the 2x2 system solved in closed form."""
    n = jac.shape[1]
    a = damping_sq
    c = damping_sq
    b = 0.0
    for i in range(n):
        a += jac[0, i] * jac[0, i]
        c += jac[1, i] * jac[1, i]
        b += jac[0, i] * jac[1, i]
    det = a * c - b * b
    wx = (c * ex - b * ey) / det
    wy = (a * ey - b * ex) / det
    for i in range(n):
        out[i] = jac[0, i] * wx + jac[1, i] * wy


@compiled_kernel
def _path(lengths, y0, steps, targets, rates, mid_rates, damping_sq, tol, max_iterations, path):
    """Predictor-corrector along the samples (see inverse_kinematics); returns -1 on success, else the index
    of the sample whose DLS corrector did not reach tol (path[k] then holds the last iterate)."""
    n = y0.shape[0]
    jac = np.empty((2, n))
    y = y0.copy()
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    stage = np.empty(n)
    dy = np.empty(n)
    for k in range(targets.shape[0]):
        if k:
            h = steps[k - 1]
            _tip_and_jacobian(lengths, y, jac)
            _pseudo_solve(jac, rates[k - 1, 0], rates[k - 1, 1], 0.0, k1)
            for i in range(n):
                stage[i] = y[i] + 0.5 * h * k1[i]
            _tip_and_jacobian(lengths, stage, jac)
            _pseudo_solve(jac, mid_rates[k - 1, 0], mid_rates[k - 1, 1], 0.0, k2)
            for i in range(n):
                stage[i] = y[i] + 0.5 * h * k2[i]
            _tip_and_jacobian(lengths, stage, jac)
            _pseudo_solve(jac, mid_rates[k - 1, 0], mid_rates[k - 1, 1], 0.0, k3)
            for i in range(n):
                stage[i] = y[i] + h * k3[i]
            _tip_and_jacobian(lengths, stage, jac)
            _pseudo_solve(jac, rates[k, 0], rates[k, 1], 0.0, k4)
            for i in range(n):
                y[i] = y[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        converged = False
        for _ in range(max_iterations + 1):
            px, py = _tip_and_jacobian(lengths, y, jac)
            ex = targets[k, 0] - px
            ey = targets[k, 1] - py
            if math.hypot(ex, ey) <= tol:
                converged = True
                break
            _pseudo_solve(jac, ex, ey, damping_sq, dy)
            for i in range(n):
                y[i] += dy[i]
        path[k] = y
        if not converged:
            return k
    return -1


def inverse_kinematics(lengths, trajectory, times, damping: float = DEFAULT_DAMPING, y0=None,
                       tol: float = 1e-9, max_iterations: int = 50) -> IKSolution:
    """Joint trajectory y(t) that puts the tip on ``trajectory`` (the Sec. 4.1 circle or any path of
    ``flexarm.paths``) at ``times``.

    ``trajectory`` is anything with ``evaluate(times)`` returning position, velocity, acceleration and jerk
    of shape (N, 2) (see :class:`flexarm.reference.CircleTrajectory`); ``times`` must be strictly
    increasing. ``y0`` (default :func:`initial_posture` at r_d(times[0])) is corrected onto r_d(times[0]).

    Algorithm. The path is the solution of the minimum-norm rate law y' = J^#(y) r_d'(t) (the lambda -> 0
    limit of the Eq. 3 DLS iteration), a smooth single-branch function of time. Sample k is predicted from
    sample k-1 by one classic RK4 step of that ODE, with the reference's analytic r_d' at the stage times,
    and then corrected by Eq. 3 DLS steps (damping ``damping``, m) until |r(y_k) - r_d(t_k)| <= tol (m);
    RuntimeError if ``max_iterations`` steps do not get there. The derivatives are the analytic ones of that
    law, vectorised over all samples, with A = J J^T and w = A^-1 r_d':

        y'   = J^T w
        y''  = J'^T w + J^T A^-1 (r_d'' - J' J^T w - J J'^T w)         (= J^# r_d'' + (J^#)' r_d')
        y''' = J^T A^-1 (r_d''' - J'' y' - 2 J' y'' - J (J''^T w + 2 J'^T w')) + J''^T w + 2 J'^T w'

    (the last from differentiating J y' = r_d' twice, with w' = A^-1 (r_d'' - J' J^T w - J J'^T w)).
    The law is not cyclic: on the paper's circle the arm rests after T about 3e-3 rad (max over joints) away
    from y0, the known drift of pseudoinverse redundancy resolution.

    WorkspaceError if a point is out of reach or the path comes within ``damping`` of a singularity
    (smallest singular value of J), where
    J^# is ill-conditioned and the damped corrector no longer tracks exactly.
    """
    if not damping > 0:
        raise ValueError(f"damping = {damping!r} must be > 0 (m)")
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or times.size < 1 or np.any(np.diff(times) <= 0):
        raise ValueError("times must be a non-empty, strictly increasing 1-D array")
    lengths = np.asarray(lengths, dtype=float)
    ref = trajectory.evaluate(times)
    check_reachable(lengths, ref.position, times)
    mid_rate = trajectory.evaluate(0.5 * (times[1:] + times[:-1])).velocity
    if y0 is None:
        y0 = initial_posture(lengths, ref.position[0])
    y0 = np.asarray(y0, dtype=float)
    if y0.shape != lengths.shape:
        raise ValueError(f"y0 has shape {y0.shape}, expected {lengths.shape} (one angle per link)")

    path = np.empty((times.size, lengths.size))
    failed = _path(lengths, y0, np.diff(times), np.ascontiguousarray(ref.position),
                   np.ascontiguousarray(ref.velocity), np.ascontiguousarray(mid_rate), damping**2, tol,
                   max_iterations, path)
    if failed >= 0:
        residual = float(np.linalg.norm(forward_kinematics(lengths, path[failed]) - ref.position[failed]))
        raise RuntimeError(
            f"inverse_kinematics: DLS corrector did not reach tol = {tol!r} m within "
            f"{max_iterations} iterations at t = {float(times[failed])!r} s (residual {residual!r} m)"
        )

    sums = _suffix_sums(lengths, path)
    jac = _perp(sums)
    gram = jac @ np.swapaxes(jac, -1, -2)
    sigma_min = np.sqrt(np.linalg.eigvalsh(gram)[:, 0])
    if sigma_min.min() < damping:
        k = int(np.argmin(sigma_min))
        raise WorkspaceError(
            f"the path passes through a kinematic singularity: at t = {times[k]:.4g} s the smallest singular "
            f"value of the Jacobian is {sigma_min[k]:.3g} m/rad, below the DLS damping {damping:g} m (the arm is "
            f"stretched out or folded back there)", float(times[k]))

    def solve(rhs):
        return np.linalg.solve(gram, rhs[..., None])[..., 0]

    def times_jt(mat, vec):  # mat^T vec per sample, mat (N, 2, n), vec (N, 2)
        return np.einsum("kij,ki->kj", mat, vec)

    def times_j(mat, vec):  # mat vec per sample, mat (N, 2, n), vec (N, n)
        return np.einsum("kij,kj->ki", mat, vec)

    w = solve(ref.velocity)
    y_dot = times_jt(jac, w)
    jac_dot = jacobian_derivative(lengths, path, y_dot)
    w_dot = solve(ref.acceleration - times_j(jac_dot, times_jt(jac, w)) - times_j(jac, times_jt(jac_dot, w)))
    y_ddot = times_jt(jac_dot, w) + times_jt(jac, w_dot)
    jac_ddot = _jacobian_second_derivative(lengths, path, y_dot, y_ddot)
    extra = times_jt(jac_ddot, w) + 2.0 * times_jt(jac_dot, w_dot)
    w_ddot = solve(ref.jerk - times_j(jac_ddot, y_dot) - 2.0 * times_j(jac_dot, y_ddot) - times_j(jac, extra))
    y_dddot = times_jt(jac, w_ddot) + extra
    residual = np.linalg.norm(sums[:, 0, :] - ref.position, axis=-1)
    return IKSolution(times, path, y_dot, y_ddot, y_dddot, residual)
