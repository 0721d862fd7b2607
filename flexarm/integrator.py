"""Time integration of the plant: generalized-alpha (Chung & Hulbert 1993, in the multibody form of
Arnold & Bruls 2007) with a modified-Newton corrector.

Why this method: the FEM spectrum is stiff (the highest arm mode is ~123 Hz at n_e = 2 and > 2 kHz at
n_e = 8) while the motion of interest is a few Hz. Generalized-alpha is implicit, unconditionally stable,
second-order accurate, and damps the unresolved high modes in a controlled way (spectral radius rho_inf at
infinite frequency), so the step is set by accuracy on the slow motion, not by the highest elastic mode.

Scheme, for  M(q) a + F(q, v) = B tau  with F = V + g + D v + K q and tau held over the step:
    q_{n+1} = q_n + h v_n + h^2 ((1/2 - beta) a^_n + beta a^_{n+1})
    v_{n+1} = v_n + h ((1 - gamma) a^_n + gamma a^_{n+1})
    (1 - alpha_m) a^_{n+1} + alpha_m a^_n = (1 - alpha_f) a_{n+1} + alpha_f a_n
    M(q_{n+1}) a_{n+1} + F(q_{n+1}, v_{n+1}) = B tau
with alpha_m = (2 rho - 1)/(rho + 1), alpha_f = rho/(rho + 1), gamma = 1/2 + alpha_f - alpha_m,
beta = (gamma + 1/2)^2 / 4. The unknown a_{n+1} is found by Newton iterations with the iteration matrix
M + gamma' D + beta' K (gamma' = h gamma (1-alpha_f)/(1-alpha_m), beta' = h^2 beta (1-alpha_f)/(1-alpha_m));
the configuration dependence of M and V is left out of that matrix (modified Newton), which costs a
contraction of order h |dV/dv| / |M| per iteration, ~1e-3 at h = 1 ms.

A new torque at the start of a step makes the acceleration jump; the state is restarted consistently by
shifting a_n and a^_n by the jump M(q_n)^-1 B (tau_new - tau_old), so the torque really is held over
[t_n, t_n + h] (no alpha_f-weighted blend with the previous torque). a depends on the torque only through that
term, so the shift is exact; M^-1 B is part of the state, computed from the M of the last Newton iterate of
the previous step (within newton_tol of q_n), which saves an evaluation of M, V, g per step.

Cost per step (``flexarm bench``): about two evaluations of M, V, g per internal step. Two things keep it
there: the Newton loop stops as soon as the error left is below the tolerance, estimated from the contraction
rate (r / (1 - r) times the last correction), which saves the evaluation that only confirmed it; and the
state carries the error control's refinement (how often it halved the step), so a stretch of motion that needs
0.5 ms steps takes two of them per 1 ms call instead of first trying and rejecting the full step every call.

Accuracy settings (``IntegratorSettings``): ``max_step`` (largest internal step, default 1 ms; a
communication step h is split into ceil(h / max_step) equal steps), ``error_tol`` (local error per step,
estimated as (beta - 1/6) h^2 |a_{n+1} - a_n| after Zienkiewicz & Xie; a step above error_tol * max(1, |q|)
is halved and retried, default 1e-6 m or rad: it resolves the fast transients a torque step excites on fine
meshes -- at n_e = 16 a 50 N.m step is then within 3.4e-6 rad of a 10 us reference after 0.1 s, where fixed
1 ms steps were off by 1.2e-3 rad; 1e-8 gives 2e-7 rad -- at the price of many short steps while the
stiff modes ring; error_tol = 1 switches it off), ``rho_inf`` (default 0.9: the 123 Hz mode loses ~0.7 % of
its amplitude per period at 1 ms, modes of a few Hz are practically undamped) and ``newton_tol`` (the corrector stops
when the position error left, the last correction or its contraction-rate extrapolation, is below newton_tol *
max(1, |q|), default 1e-12). A step that needed refinement is doubled again after a step whose estimate is
below error_tol / 10, the next call starting where the last one ended.
"""

from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass

import numpy as np

from .compiled import compiled_kernel
from .model import Model, compute_all_terms, input_matrix, mass_matrix, new_workspace

MAX_HALVINGS = 20  # the error control's smallest step: max_step / 2^20


class IntegratorError(RuntimeError):
    """The step could not be taken (Newton did not converge, or the state became non-finite)."""


@dataclass(frozen=True)
class IntegratorSettings:
    max_step: float = 1e-3  # s
    rho_inf: float = 0.9
    error_tol: float = 1e-6  # m or rad: local error per step above which the step is halved
    newton_tol: float = 1e-12
    max_iterations: int = 25

    def __post_init__(self):
        if not (math.isfinite(self.max_step) and self.max_step > 0):
            raise ValueError(f"max_step = {self.max_step!r} s must be a positive finite number")
        if not 0.0 <= self.rho_inf <= 1.0:
            raise ValueError(f"rho_inf = {self.rho_inf!r} must be in [0, 1]")
        if not (math.isfinite(self.error_tol) and self.error_tol > 0):
            raise ValueError(f"error_tol = {self.error_tol!r} must be positive")
        if not (math.isfinite(self.newton_tol) and self.newton_tol > 0):
            raise ValueError(f"newton_tol = {self.newton_tol!r} must be positive")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations = {self.max_iterations!r} must be >= 1")

    @functools.cached_property  # the frozen settings never change: computed once, not on every advance call
    def coefficients(self) -> np.ndarray:
        """(alpha_m, alpha_f, beta, gamma) of generalized-alpha for rho_inf."""
        rho = self.rho_inf
        alpha_m = (2 * rho - 1) / (rho + 1)
        alpha_f = rho / (rho + 1)
        gamma = 0.5 + alpha_f - alpha_m
        beta = 0.25 * (gamma + 0.5) ** 2
        return np.array([alpha_m, alpha_f, beta, gamma])


@dataclass
class PlantState:
    """Full integrator state: time, q, q', the true acceleration a and the generalized-alpha variable a^, the
    torque a was computed with, how many times the error control had halved the internal step at the end of
    the last advance (the next one starts there, so a stretch that needs refined steps does not retry the full
    step every call; 0: unrefined) and M(q)^-1 B (the acceleration per unit torque, which restarts a after a
    torque jump without another evaluation of M, V, g). Plain arrays, so it copies and serialises exactly."""

    time: float
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    qdd_alpha: np.ndarray
    tau: np.ndarray
    refinement: np.ndarray  # (1,): halvings of the nominal internal step, an integer in [0, 20]
    inertia_input: np.ndarray  # (n_dof, n_links): M(q)^-1 B

    def copy(self) -> "PlantState":
        return PlantState(self.time, self.q.copy(), self.qd.copy(), self.qdd.copy(), self.qdd_alpha.copy(),
                          self.tau.copy(), self.refinement.copy(), self.inertia_input.copy())

    def to_vector(self) -> np.ndarray:
        return np.concatenate([[self.time], self.q, self.qd, self.qdd, self.qdd_alpha, self.tau, self.refinement,
                               self.inertia_input.ravel()])

    @classmethod
    def from_vector(cls, vector: np.ndarray, n_dof: int, n_links: int) -> "PlantState":
        vector = np.asarray(vector, float)
        expected = 2 + 4 * n_dof + n_links + n_dof * n_links
        if vector.shape != (expected,):
            raise ValueError(f"plant state vector has shape {vector.shape}, expected ({expected},)")
        parts = np.split(vector[1:], np.cumsum([n_dof, n_dof, n_dof, n_dof, n_links, 1]))
        if not (0.0 <= parts[5][0] <= MAX_HALVINGS and parts[5][0] == int(parts[5][0])):
            raise ValueError(f"plant state: step refinement {parts[5][0]!r} is not an integer in [0, {MAX_HALVINGS}]")
        return cls(float(vector[0]), *(p.copy() for p in parts[:6]), parts[6].reshape(n_dof, n_links).copy())


@compiled_kernel
def new_step_workspace(n_dof, n_links):
    """The model workspace (``flexarm.model.new_workspace``) plus the integrator's own arrays: iteration
    matrix and its Cholesky factor, Jacobian, residual and the configuration and rate it was evaluated at,
    the same three for the finite-difference probes, the probe acceleration and the Newton correction."""
    vectors = [np.empty(n_dof) for _ in range(8)]
    return (new_workspace(n_dof, n_links), np.empty((n_dof, n_dof)), np.empty((n_dof, n_dof)),
            np.empty((n_dof, n_dof)), vectors[0], vectors[1], vectors[2], vectors[3], vectors[4], vectors[5],
            vectors[6], vectors[7])


@compiled_kernel
def _acceleration(q, qd, f, damping, stiffness, kernel, work):
    """q'' of Eq. 4 for the generalized force f (``kernel``: the tuple ``model.kernel``, ``work`` from
    ``flexarm.model.new_workspace``)."""
    M, V, G, jo, jt, scratch, active = work
    compute_all_terms(q, qd, *kernel, M, V, G, jo, jt, scratch, active)
    return np.linalg.solve(M, f - V - G - damping @ qd - stiffness @ q)


@compiled_kernel
def acceleration(q, qd, f, damping, stiffness, *kernel):
    """q'' of Eq. 4 for the generalized force f; arguments after stiffness: ``*model.kernel``."""
    return _acceleration(q, qd, f, damping, stiffness, kernel, new_workspace(q.shape[0], kernel[0].shape[0]))


@compiled_kernel
def _cholesky(a, low):
    """Lower Cholesky factor of a small SPD matrix into low (faster than a LAPACK call at these sizes);
    False if a is not positive definite."""
    n = a.shape[0]
    low[:, :] = 0.0
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= low[j, k] * low[j, k]
        if d <= 0.0:
            return False
        d = np.sqrt(d)
        low[j, j] = d
        for i in range(j + 1, n):
            acc = a[i, j]
            for k in range(j):
                acc -= low[i, k] * low[j, k]
            low[i, j] = acc / d
    return True


@compiled_kernel
def _cholesky_solve(low, b, x):
    """x = (low low^T)^-1 b."""
    n = b.shape[0]
    x[:] = b
    for i in range(n):
        acc = x[i]
        for k in range(i):
            acc -= low[i, k] * x[k]
        x[i] = acc / low[i, i]
    for i in range(n - 1, -1, -1):
        acc = x[i]
        for k in range(i + 1, n):
            acc -= low[k, i] * x[k]
        x[i] = acc / low[i, i]


@compiled_kernel
def _step_residual(a_new, q, v, acc, acc_alpha, f, h, coef, damping, stiffness, kernel, work, residual, q_new, v_new):
    """Equations of motion at t_{n+1} as a function of the unknown acceleration a_{n+1}, into residual
    (q_new, v_new: the configuration and rate they were evaluated at). damping and stiffness are the model's:
    block diagonal over the links' elastic coordinates (``flexarm.model.build_model``)."""
    M, V, G, jo, jt, scratch, active = work
    alpha_m, alpha_f, beta, gamma = coef[0], coef[1], coef[2], coef[3]
    n = q.shape[0]
    n_links = kernel[0].shape[0]  # kernel[0]: lengths
    link_dof = (n - n_links) // n_links
    for k in range(n):  # written out: no temporaries in the innermost loop of the integrator
        aa = ((1.0 - alpha_f) * a_new[k] + alpha_f * acc[k] - alpha_m * acc_alpha[k]) / (1.0 - alpha_m)
        q_new[k] = q[k] + h * v[k] + h * h * ((0.5 - beta) * acc_alpha[k] + beta * aa)
        v_new[k] = v[k] + h * ((1.0 - gamma) * acc_alpha[k] + gamma * aa)
    compute_all_terms(q_new, v_new, *kernel, M, V, G, jo, jt, scratch, active)
    for k in range(n):
        r = V[k] + G[k] - f[k]
        for l in range(n):
            r += M[k, l] * a_new[l]
        if k >= n_links:  # D and K are block diagonal: each link's elastic coordinates only
            start = n_links + ((k - n_links) // link_dof) * link_dof
            for l in range(start, start + link_dof):
                r += damping[k, l] * v_new[l] + stiffness[k, l] * q_new[l]
        residual[k] = r


@compiled_kernel
def _newton_step(q, v, acc, acc_alpha, f, h, coef, tol, max_iter, damping, stiffness, kernel, ws, a_new):
    """Solve one step for a_{n+1} into a_new. Returns the status: 0 ok, 1 Newton stalled, 2 non-finite.

    Modified Newton first: the iteration matrix M + gamma' D + beta' K, factored once per step with M at the
    predictor. If that contracts poorly -- large accelerations of the stiff modes (a torque step on a fine
    mesh) make the configuration dependence of M(q) a as large as K -- switch to full Newton with a
    finite-difference Jacobian for the rest of the step.
    """
    work, iteration, low, jac, residual, q_new, v_new, probe_residual, probe_q, probe_v, probe, delta = ws
    M = work[0]
    alpha_m, alpha_f, beta, gamma = coef[0], coef[1], coef[2], coef[3]
    ndof = q.shape[0]
    scale = (1.0 - alpha_f) / (1.0 - alpha_m)
    bp = h * h * beta * scale
    a_new[:] = acc
    full_newton = False
    previous = np.inf
    for it in range(max_iter):
        _step_residual(a_new, q, v, acc, acc_alpha, f, h, coef, damping, stiffness, kernel, work, residual, q_new,
                       v_new)
        if it == 0:
            iteration[:, :] = M + h * gamma * scale * damping + bp * stiffness
            if not _cholesky(iteration, low):
                return 2
        if full_newton:
            for k in range(ndof):
                eps = 1e-7 * max(1.0, abs(a_new[k]))
                probe[:] = a_new
                probe[k] += eps
                _step_residual(probe, q, v, acc, acc_alpha, f, h, coef, damping, stiffness, kernel, work,
                               probe_residual, probe_q, probe_v)
                jac[:, k] = (probe_residual - residual) / eps
            delta[:] = np.linalg.solve(jac, residual)
        else:
            _cholesky_solve(low, residual, delta)
        a_new -= delta
        if not np.all(np.isfinite(a_new)):
            return 2
        # Converged when the position error left is negligible; an acceleration criterion would hit the
        # round-off floor of K q for the stiff high modes of fine meshes. The error left after a correction of
        # size s contracting at rate r = s / s_previous is about s r / (1 - r) (a geometric series), so a fast
        # contraction stops one evaluation before the correction itself is below tol.
        size = bp * np.max(np.abs(delta))
        bound = tol * max(1.0, np.max(np.abs(q_new)))
        rate = size / previous  # 0 at the first iteration (previous = inf): no rate known yet
        if size <= bound or (0.0 < rate < 0.5 and size * rate / (1.0 - rate) <= bound):
            return 0
        if rate > 0.25:
            full_newton = True
        previous = size
    return 1


@compiled_kernel
def _inertia_input(M, low, unit, column, out):
    """out = M^-1 B (B = [I; 0], the motors act on the relative joint angles); False if M is not positive
    definite."""
    if not _cholesky(M, low):
        return False
    for j in range(out.shape[1]):
        unit[:] = 0.0
        unit[j] = 1.0
        _cholesky_solve(low, unit, column)
        out[:, j] = column
    return True


@compiled_kernel
def _generalized_alpha(q, v, acc, acc_alpha, torque_jump, refinement, inertia_input, f, span, max_step, error_tol, coef,
                       tol, max_iter, damping, stiffness, *kernel):
    """Integrate over span in place with steps <= max_step, halving a step whose local error estimate
    (Zienkiewicz-Xie: (beta - 1/6) h^2 |a_{n+1} - a_n|) exceeds error_tol or whose Newton solve fails, and
    doubling it again (up to the equal split of span) after a step whose estimate is below error_tol / 10.
    ``torque_jump``: the change of torque at the start of span, which restarts a and a^ consistently (module
    docstring) by inertia_input @ torque_jump (inertia_input = M(q)^-1 B, exact: a depends on the torque only
    through M^-1 B tau). ``refinement`` (1,): the halvings of the nominal step to start with, those to start
    the next call with on return; inertia_input is updated to the final q.
    Returns 0 on success, 1 if Newton stalled, 2 if non-finite, 3 if the step fell below max_step / 2^20.
    One workspace serves every evaluation of the call.
    """
    ndof = q.shape[0]
    ws = new_step_workspace(ndof, kernel[0].shape[0])  # kernel[0]: lengths
    jump = inertia_input @ torque_jump
    acc += jump
    acc_alpha += jump
    alpha_m, alpha_f, beta, gamma = coef[0], coef[1], coef[2], coef[3]
    a_new = np.empty(ndof)
    n_max = np.ceil(span / max_step - 1e-9)
    h_nominal = span / max(n_max, 1.0)  # equal steps when no refinement is needed
    h = h_nominal / 2.0 ** refinement[0]
    t = 0.0
    while span - t > 1e-12 * span:
        remaining = span - t
        # Snap a remainder that is h_nominal up to round-off, so unrefined steps are all exactly equal.
        h_step = h_nominal if h == h_nominal and abs(remaining - h) <= 1e-9 * h else min(h, remaining)
        status = _newton_step(q, v, acc, acc_alpha, f, h_step, coef, tol, max_iter, damping, stiffness, kernel, ws,
                              a_new)
        error = abs(beta - 1.0 / 6.0) * h_step * h_step * np.max(np.abs(a_new - acc)) if status == 0 else np.inf
        if error > error_tol * max(1.0, np.max(np.abs(q))):
            if h_step < h_nominal / 2.0 ** MAX_HALVINGS:
                return status if status else 3
            h = 0.5 * h_step
            continue
        aa = ((1.0 - alpha_f) * a_new + alpha_f * acc - alpha_m * acc_alpha) / (1.0 - alpha_m)
        q += h_step * v + h_step * h_step * ((0.5 - beta) * acc_alpha + beta * aa)
        v += h_step * ((1.0 - gamma) * acc_alpha + gamma * aa)
        acc[:] = a_new
        acc_alpha[:] = aa
        t += h_step
        if error < 0.1 * error_tol:
            h = min(2.0 * h, h_nominal)
    halvings = 0
    while halvings < MAX_HALVINGS and h_nominal / 2.0 ** halvings > h * (1.0 + 1e-9):
        halvings += 1
    refinement[0] = halvings
    # M of the last Newton iterate, within newton_tol of the final q.
    work, low, probe, delta = ws[0], ws[2], ws[10], ws[11]
    if not _inertia_input(work[0], low, probe, delta, inertia_input):
        return 2
    return 0


@compiled_kernel
def _advance(q, v, acc, acc_alpha, held_tau, refinement, inertia_input, tau, span, max_step, error_tol, coef, tol,
             max_iter, damping, stiffness, *kernel):
    """advance's compiled part: refuse a non-finite tau (status -1), restart on a torque jump (held_tau is the
    torque acc was computed with; updated in place), then ``_generalized_alpha``. One call per step, so the
    Python side of a step is only the argument checks and the state copy."""
    n = tau.shape[0]
    for i in range(n):
        if not np.isfinite(tau[i]):
            return -1
    torque_jump = tau - held_tau
    held_tau[:] = tau
    f = np.zeros(q.shape[0])
    f[:n] = tau
    return _generalized_alpha(q, v, acc, acc_alpha, torque_jump, refinement, inertia_input, f, span, max_step, error_tol,
                              coef, tol, max_iter, damping, stiffness, *kernel)


def _generalized_force(model: Model, tau) -> np.ndarray:
    tau = np.asarray(tau, float)
    if tau.shape != (model.n_links,):
        raise ValueError(f"tau has shape {tau.shape}, expected ({model.n_links},)")
    if not math.isfinite(tau.sum()) and not np.isfinite(tau).all():  # the cheap scalar test first
        bad = int(np.flatnonzero(~np.isfinite(tau))[0])
        raise ValueError(f"tau[{bad + 1}] = {float(tau[bad])} N.m is not finite")
    f = np.zeros(model.n_dof)
    f[: model.n_links] = tau
    return f


def initial_state(model: Model, q0, qd0=None, tau=None, time: float = 0.0) -> PlantState:
    """A consistent integrator state at rest (or with rates qd0) under the torque tau (default zero)."""
    q0 = np.array(q0, float)
    if q0.shape == (model.n_links,):
        q0 = np.concatenate([q0, np.zeros(model.n_elastic)])
    if q0.shape != (model.n_dof,):
        raise ValueError(f"q0 has shape {q0.shape}, expected ({model.n_links},) or ({model.n_dof},)")
    qd0 = np.zeros(model.n_dof) if qd0 is None else np.array(qd0, float)
    if qd0.shape != (model.n_dof,):
        raise ValueError(f"qd0 has shape {qd0.shape}, expected ({model.n_dof},)")
    tau = np.zeros(model.n_links) if tau is None else np.array(tau, float)
    acc = acceleration(q0, qd0, _generalized_force(model, tau), model.damping, model.stiffness, *model.kernel)
    inertia_input = np.linalg.solve(mass_matrix(model, q0), input_matrix(model))
    return PlantState(float(time), q0, qd0, acc, acc.copy(), tau.copy(), np.zeros(1), inertia_input)


def advance(model: Model, state: PlantState, tau, h: float,
            settings: IntegratorSettings = IntegratorSettings()) -> PlantState:
    """Integrate from state.time to state.time + h with tau held constant; returns a new state.

    Raises ValueError for a bad tau or h and IntegratorError if a step cannot be taken; the input state is
    never modified, so a caller can retry or report.
    """
    if isinstance(h, bool) or not isinstance(h, numbers.Real) or not (math.isfinite(h) and h > 0):
        raise ValueError(f"step h = {h!r} s must be a positive finite number")
    h = float(h)
    tau = np.asarray(tau, float)
    if tau.shape != (model.n_links,):
        raise ValueError(f"tau has shape {tau.shape}, expected ({model.n_links},)")
    new = state.copy()
    try:  # a torque jump restarts a, a^ (module docstring)
        status = _advance(new.q, new.qd, new.qdd, new.qdd_alpha, new.tau, new.refinement, new.inertia_input, tau, h,
                          settings.max_step,
                          settings.error_tol, settings.coefficients, settings.newton_tol, settings.max_iterations,
                          model.damping, model.stiffness, *model.kernel)
    except np.linalg.LinAlgError:  # the full-Newton fallback met a singular Jacobian
        status = 2
    if status == -1:
        _generalized_force(model, tau)  # raises the ValueError naming the non-finite entry
    if status:
        reason = {1: "Newton corrector did not converge", 2: "state became non-finite",
                  3: "step size fell below max_step / 2^20"}[status]
        raise IntegratorError(f"integration step from t = {state.time:.6g} s over h = {h:.6g} s failed: {reason}"
                              f" (max |tau| = {np.max(np.abs(tau)):.6g} N.m)")
    new.time = state.time + h
    return new


def simulate_open_loop(model: Model, state: PlantState, tau_of_t, t_end: float, h: float,
                       settings: IntegratorSettings = IntegratorSettings()):
    """Run ``advance`` on a fixed grid with tau = tau_of_t(t_k) held over each step; returns (t, q, qd)."""
    n = int(round((t_end - state.time) / h))
    if n < 1 or abs(state.time + n * h - t_end) > 1e-9 * max(1.0, abs(t_end)):
        raise ValueError(f"t_end - t0 = {t_end - state.time!r} s is not a positive multiple of h = {h!r} s")
    times = state.time + h * np.arange(n + 1)
    qs = np.empty((n + 1, model.n_dof))
    qds = np.empty((n + 1, model.n_dof))
    qs[0], qds[0] = state.q, state.qd
    for k in range(n):
        state = advance(model, state, tau_of_t(times[k]), h, settings)
        qs[k + 1], qds[k + 1] = state.q, state.qd
    return times, qs, qds
