"""Stage 1 on one inversion model and output: Eq. 6 solved, with the exact-tip outer loop, then Eq. 7.

Eq. 2 is an approximation, so after each solution of Eq. 6 the exact tip error e(t) is mapped back onto y with
the minimum-norm correction dy = J^#(y) e (the redundancy resolution of the IK is kept) and Eq. 6 is solved
again from the previous q_f with the same learning operator. The correction is band-limited before it is
differentiated and is held constant beyond the window ends, where the arm rests: its ghost samples equal the
edge samples (zero ghosts would put a jump of its edge value into y'' at the window ends, and Eq. 6 answers
that with an edge transient that grows with every correction).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, filtfilt

from ..ik import jacobian
from ..model import Model, dynamics_terms, elastic_forces, tip_position
from .learning import _deflection_ratio, _derivatives, solve_internal_dynamics
from .outputs import InversionModel, _ExactTip, _ModifiedJointAngles
from .settings import (ANDERSON_MEMORY, EARLY_REFUSAL, FIRST_TIP_ERROR, INNER_TOLERANCE_RATIO, InversionError,
                       InversionSettings, MotionTooFastError)

def equations_of_motion_residual(model: Model, q, qd, qdd, tau):
    """Eq. 5 residual M q'' + V + g + D q' + K q - B tau and the inertial part M q'', along samples."""
    M, V, G = dynamics_terms(model, q, qd)
    inertial = np.einsum("kij,kj->ki", M, qdd)
    residual = inertial + V + G + elastic_forces(model, q, qd)
    residual[:, : model.n_links] -= tau
    return residual, inertial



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


def stable_inversion(inversion: InversionModel, reference, ik, settings: InversionSettings = InversionSettings(),
                     decay_rate: float = math.nan) -> StableInversion:
    """Stage 1 on one inversion model and output: the IK solution ``ik`` (Eqs. 1-3, on the grid ik.times) ->
    bounded q_f (Eq. 6) -> q_rd, tau_ff (Eq. 7); for the modified joint angles with the exact-tip outer loop
    of the module docstring."""
    p, model = settings, inversion.model
    times = ik.times
    desired = reference.evaluate(times).position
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
            raise MotionTooFastError("deflection beyond the limit", link + 1, float(ratio[link]), reference.duration)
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
