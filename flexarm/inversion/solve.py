"""Stage 1 end to end: the grid, the first admissible output that converges, the refusals, the file.

Validity: the linear floating-frame model is trusted up to tip deflections of ``max_deflection_ratio`` (5 %)
of each link's length (Sec. 2.2: small deformation). A motion that needs more is refused with the shortest
duration that stays within it (``shortest_valid_duration``), computed, not guessed.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..ik import DEFAULT_DAMPING, WorkspaceError, inverse_kinematics
from ..params import PAPER_ARM, ArmParameters
from ..paths import path_metadata, summary, where
from ..payload import PayloadFamily
from ..reference import CircleTrajectory
from ..trajectory import Trajectory, make_metadata
from .exact_tip import stable_inversion
from .outputs import _label, _screening_path, inversion_model, output_candidates, screen_output
from .settings import (QUASI_STATIC_REFUSAL, WINDOW_END_TOLERANCE, ImpasseError, InversionError, InversionSettings,
                       MotionTooFastError)

def _grid(path, settings: InversionSettings, pre: float, post: float) -> np.ndarray:
    return np.arange(-pre, path.duration + post + 0.5 * settings.step, settings.step)


def _solve(params: ArmParameters, path, damping: float, settings: InversionSettings):
    """The stage-1 solution for the first admissible candidate that converges, and the screens of the
    candidates tried up to it."""
    pre, post = settings.pre_window, settings.post_window
    for _attempt in range(3):  # lengthen the rest windows if the tails have not died out
        times = _grid(path, settings, pre, post)
        try:
            ik = inverse_kinematics(params.lengths, path, times, damping=damping)
        except WorkspaceError as exc:
            if exc.time is None or not where(path, exc.time):
                raise
            raise WorkspaceError(f"{exc}{where(path, exc.time)}", exc.time) from None
        if params.n_elements == 0:
            return stable_inversion(inversion_model(params), path, ik, settings), []
        window = replace(settings, pre_window=pre, post_window=post)
        screening, desired = _screening_path(ik, path)
        # Candidates in order of preference, screened one at a time: the first admissible one that converges.
        screens, result, failures, impasses = [], None, 0, 0
        for modes, weight, output in output_candidates(params, window):
            screen = screen_output(inversion_model(params, modes, weight, output), screening, desired,
                                   settings.step, window)
            screens.append(screen)
            quasi_static = screen.quasi_static_ratio
            if np.any(quasi_static > QUASI_STATIC_REFUSAL * settings.max_deflection_ratio):
                link = int(np.argmax(quasi_static))
                raise MotionTooFastError("quasi-static deflection beyond the limit", link + 1,
                                         float(quasi_static[link]), path.duration)
            if screen.reason is not None:
                continue
            try:
                result = stable_inversion(screen.inversion, path, ik, window, screen.decay_rate)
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
                                     path.duration)
        ends = (np.abs(result.qf[0]).max(initial=0.0), np.abs(result.qf[-1]).max(initial=0.0))
        if max(ends) <= WINDOW_END_TOLERANCE:
            return result, screens
        rate = max(result.decay_rate, settings.min_decay_rate)
        pre += math.log(max(ends[0], WINDOW_END_TOLERANCE) / (1e-2 * WINDOW_END_TOLERANCE)) / rate
        post += math.log(max(ends[1], WINDOW_END_TOLERANCE) / (1e-2 * WINDOW_END_TOLERANCE)) / rate
    raise InversionError(f"elastic coordinates are still {max(ends):.3g} at a window end (limit "
                         f"{WINDOW_END_TOLERANCE:g}) with rest windows of {pre:.3g} / {post:.3g} s")



def shortest_valid_duration(params: ArmParameters, path, damping: float | None = None,
                            settings: InversionSettings = InversionSettings(), max_steps: int = 8,
                            known_ratio: float | None = None):
    """Shortest duration T (s) of ``path`` whose stable inversion keeps every link's tip deflection within
    ``settings.max_deflection_ratio`` of its length, and the deflection ratio there.

    Deflection from inertial loads scales like 1/T^2 along a fixed path (every joint acceleration and squared
    rate does); the dynamic part of the response makes it only approximately so. Fixed point
    T <- T sqrt(ratio(T) / (0.99 limit)) on the solved deflection, stopped within 3 % below the limit.
    ``known_ratio``: the deflection ratio already found at ``path.duration`` (a refusal's), not solved again."""
    damping = DEFAULT_DAMPING if damping is None else damping
    limit = settings.max_deflection_ratio
    duration, ratio, best = path.duration, known_ratio, None
    for _ in range(max_steps):
        if ratio is None:
            try:
                result, _ = _solve(params, replace(path, duration=duration), damping, settings)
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


def build_trajectory(params: ArmParameters = PAPER_ARM, path=None, damping: float | None = None,
                     settings: InversionSettings = InversionSettings()) -> Trajectory:
    """Stage 1 end to end: the trajectory file's content for the nominal arm ``params`` along the tip ``path``
    (default the paper's circle of Sec. 4.1; any path of ``flexarm.paths``).

    Raises ``flexarm.ik.WorkspaceError`` if the path is out of reach, ``MotionTooFastError`` (with the
    shortest valid duration) if it deforms a link beyond the model's validity, ``ImpasseError`` if no
    admissible output exists."""
    path = CircleTrajectory() if path is None else path
    damping = DEFAULT_DAMPING if damping is None else damping
    try:
        result, screens = _solve(params, path, damping, settings)
    except MotionTooFastError as exc:
        shortest, _ = shortest_valid_duration(params, path, damping, settings, known_ratio=exc.ratio)
        if shortest <= path.duration:
            raise InversionError(f"stage 1 failed at T = {path.duration:g} s with link {exc.link} deflecting "
                                 f"{exc.ratio * 100:.3g} % of its length, although T = {shortest:.4g} s stays within "
                                 f"{settings.max_deflection_ratio * 100:g} %") from None
        raise MotionTooFastError(
            f"the motion is too fast for this arm: at T = {path.duration:g} s ({summary(path)}) link "
            f"{exc.link} would deflect {exc.ratio * 100:.3g} % of its length; the small-deformation model "
            f"(Sec. 2.2) is valid to {settings.max_deflection_ratio * 100:g} %; the shortest valid T is "
            f"{math.ceil(shortest * 100) / 100:.2f} s", exc.link, exc.ratio, path.duration, shortest) from None
    inversion = result.inversion
    qf, qf_dot, qf_ddot = (inversion.to_nodal(a) for a in (result.qf, result.qf_dot, result.qf_ddot))
    ends = max(float(np.abs(qf[0]).max(initial=0.0)), float(np.abs(qf[-1]).max(initial=0.0)))
    times = result.times
    metadata = make_metadata(
        params, duration_s=path.duration,
        **path_metadata(path), dls_damping_m=damping,
        ilc={"settings": {"tol": settings.ilc.tol, "residual_tol": settings.ilc.residual_tol,
                          "max_trials": settings.ilc.max_trials},
             "trials": int(sum(result.ilc_trials)), "residual": result.residual,
             "trials_per_tip_correction": result.ilc_trials, "history": result.ilc_history},
        window_s={"pre": float(-times[0]), "post": float(times[-1] - path.duration)},
        step_s=settings.step, tip_error_m=result.tip_error, window_end_elastic=ends,
        inversion={**inversion.describe(), "decay_rate_1_s": result.decay_rate,
                   "max_deflection_ratio": result.deflection_ratio.tolist(),
                   "candidates": [s.describe() for s in screens]})
    return Trajectory(times, result.qr, result.qr_dot, result.qr_ddot, qf, qf_dot, qf_ddot, result.y, result.tau,
                      result.tip_desired, metadata)


def solve_payload_family(arm: ArmParameters, payloads, path=None, settings: InversionSettings | None = None,
                         base: Trajectory | None = None):
    """Stage 1 (``build_trajectory``) for ``arm`` carrying each of ``payloads`` (kg), as a
    ``flexarm.payload.PayloadFamily``; ``base``: an already solved member (its payload is not solved again).
    Here, not in ``flexarm.payload``: the controller FMU vendors that module, and must not import stage 1 (it
    would import scipy.signal and scipy.fft, whose uarray extension crashes an embedded interpreter's
    Py_FinalizeEx)."""
    members = [] if base is None else [base]
    done = {tr.arm.payload_mass for tr in members}
    settings = settings or InversionSettings()
    members += [build_trajectory(arm.replace(payload_mass=float(m)), path, settings=settings)
                for m in sorted(set(map(float, payloads)) - done)]
    return PayloadFamily(members)
