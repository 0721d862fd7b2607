"""Stage 2: the feedforward compensator (paper Eq. 7) and the robust control law (Eq. 8).

Control law (Eq. 8), e_r = q_rd - q_r (Eq. 9):

    tau = M_rr(q) (q_rd'' + Kp e_r + Kv e_r') + M_rf(q) q_f'' + V_r(q, q')   [+ g_r(q), zero for the
                                                                              horizontal arm]

evaluated on the NOMINAL model (the model the trajectory was designed with, no payload) at

    q  = [q_r measured,  q_f from the trajectory file],
    q' = [q_r' measured, q_f' from the file].

The elastic state is not measured on the real arm (only the joint encoders are); the bounded stable-inversion
solution q_f(t) of Eq. 6 is the best available estimate of it, so the file's q_f, q_f' stand in for the
plant's elastic coordinates in M(q) and V(q, q'). q_rd, q_rd', q_rd'' and q_f'' come from the file at the
current time.

Terms. ``feedforward`` names the reference-driven terms that are there without any tracking error:
q_rd'' (inside M_rr(...)), M_rf q_f'' and V_r (+ g_r). With zero error and both switches on the law equals
tau_ff of Eq. 7 exactly (at lead 0; with a lead, tau_ff(t + lead)). ``feedforward=False`` leaves M_rr (Kp e_r + Kv e_r') (a configuration-scaled PD);
``feedback=False`` leaves the feedforward compensator of Eq. 7 evaluated at the measured joints.

Sampled data. The controller runs at communication points t_k and its output is held (zero-order hold)
over [t_k, t_k + h]. A held signal lags its continuous counterpart by h/2 on average, so the law can be
evaluated for the middle of the hold interval: with ``lead`` (``ControllerSettings.feedforward_lead``; the
simulation uses h/2 when it is None) the file's terms (q_rd'', q_f, q_f', q_f'') are read at t_k + lead and
(``predict_state``) the measured joint state used in M(q), V(q, q') is carried forward along the reference,
q_r -> q_rd(t_k + lead) - e_r(t_k), q_r' -> q_rd'(t_k + lead) - e_r'(t_k) -- exact at zero error, where the
law is then tau_ff(t_k + lead). The tracking error itself always uses q_rd(t_k), q_rd'(t_k): it compares
against the measurement taken at t_k. Measured on the rigid arm (rigid plant, rigid baseline, 1 ms): the
sampling error is O(h) without the lead or with the reference terms alone led, O(h^2) with the state carried
along too (``tests/test_simulate.py``).

The trajectory is read through ``flexarm.interpolation.TrajectoryInterpolator``; the measured uncertainty
bounds of the robust design are in ``flexarm.uncertainty``.
"""

from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .compiled import compiled_kernel
from .interpolation import grid_row, interpolator
from .model import Model, all_terms
from .robust import UncertaintyBounds, robust_gains

__all__ = ["ControllerSettings", "ControlTerms", "control_law", "control_terms"]


# ---------------------------------------------------------------------------------------------- settings

def _check_gain(name: str, value):
    if isinstance(value, bool):
        raise ValueError(f"{name} = {value!r} must be a number or a vector of numbers, not a bool")
    try:
        arr = np.asarray(value, dtype=float) if not isinstance(value, str) else None
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.ndim > 1 or arr.size == 0:
        raise ValueError(f"{name} = {value!r} must be a scalar or a 1-D vector (one gain per joint)")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} = {value!r} must be finite")
    if np.any(arr < 0.0):
        raise ValueError(f"{name} = {value!r} must be >= 0")
    return float(arr) if arr.ndim == 0 else tuple(float(v) for v in arr)


@dataclass(frozen=True)
class ControllerSettings:
    """Gains and switches of the Eq. 8 law.

    Kp, Kv: diagonal gains (1/s^2, 1/s), a scalar (same for every joint) or one value per joint; the paper's
    Eq. 30 values 152 and 76 (a = 38) by default. feedforward / feedback: see the module docstring.
    feedforward_lead: time (s) by which the feedforward terms are read ahead of the sampling instant;
    None lets the simulation use h/2, 0 disables it. (The M_rr that scales the feedback is evaluated at the
    same led configuration: one evaluation of M, V per call; the difference is O(lead e).)
    predict_state: with a lead, also carry the measured joint state to t + lead along the reference,
    q_r -> q_rd(t + lead) - e_r(t), q_r' -> q_rd'(t + lead) - e_r'(t), for M(q) and V(q, q') (default True;
    False reads only the file's terms ahead). Without it the held M(q_k), V(q_k, q_k') still lag by h/2 and
    the sampling error stays first order in h.
    feedforward_state: "measured" (default, Eq. 8 as written: M and V at the measured joints) or
    "reference" (M and V at q_rd, q_rd' of the file: with feedback off the law is then exactly the file's
    tau_ff, a pure feedforward with no path from the measurement).
    """

    Kp: float | tuple[float, ...] = 152.0
    Kv: float | tuple[float, ...] = 76.0
    feedforward: bool = True
    feedback: bool = True
    feedforward_lead: float | None = None
    predict_state: bool = True
    feedforward_state: str = "measured"

    def __post_init__(self):
        object.__setattr__(self, "Kp", _check_gain("Kp", self.Kp))
        object.__setattr__(self, "Kv", _check_gain("Kv", self.Kv))
        for name in ("feedforward", "feedback", "predict_state"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} = {getattr(self, name)!r} must be True or False")
            object.__setattr__(self, name, bool(getattr(self, name)))
        if self.feedforward_state not in ("measured", "reference"):
            raise ValueError(f"feedforward_state = {self.feedforward_state!r} must be 'measured' or 'reference'")
        lead = self.feedforward_lead
        if lead is not None:
            if isinstance(lead, bool) or not isinstance(lead, numbers.Real) or not math.isfinite(lead) or lead < 0:
                raise ValueError(f"feedforward_lead = {lead!r} s must be None or a finite number >= 0")
            object.__setattr__(self, "feedforward_lead", float(lead))

    def gains(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(Kp, Kv) as n-vectors (the diagonals); ValueError if a vector gain has the wrong length."""
        out = []
        for name in ("Kp", "Kv"):
            value = np.asarray(getattr(self, name), float)
            if value.ndim == 0:
                value = np.full(n, float(value))
            elif value.shape != (n,):
                raise ValueError(f"{name} has {value.size} entries, expected one per joint ({n})")
            out.append(value)
        return out[0], out[1]

    def lead(self, step: float | None = None) -> float:
        """The lead actually used: feedforward_lead, or step/2 when it is None and step is known, else 0."""
        if self.feedforward_lead is not None:
            return self.feedforward_lead
        return 0.5 * step if step is not None else 0.0

    def replace(self, **changes) -> "ControllerSettings":
        fields = dict(Kp=self.Kp, Kv=self.Kv, feedforward=self.feedforward, feedback=self.feedback,
                      feedforward_lead=self.feedforward_lead, predict_state=self.predict_state,
                      feedforward_state=self.feedforward_state)
        fields.update(changes)
        return ControllerSettings(**fields)

    @classmethod
    def from_robust_design(cls, a: float, bounds: UncertaintyBounds | None = None, n: int = 3,
                           **kwargs) -> "ControllerSettings":
        """Kp = 4a, Kv = 2a from ``flexarm.robust.robust_gains`` (Eqs. 28-29; Eq. 27 checked if bounds)."""
        g = robust_gains(a, n=n, bounds=bounds)
        kp, kv = np.diag(g.Kp), np.diag(g.Kv)
        kp = float(kp[0]) if np.all(kp == kp[0]) else tuple(kp)
        kv = float(kv[0]) if np.all(kv == kv[0]) else tuple(kv)
        return cls(Kp=kp, Kv=kv, **kwargs)


# ------------------------------------------------------------------------------------------ control law

@compiled_kernel
def _eq8(q, qd, q_rd_ddot, q_f_ddot, pd, feedforward, feedback, *kernel):
    """Feedforward M_rr q_rd'' + M_rf q_f'' + V_r + g_r and feedback M_rr (Kp e + Kv e') in one compiled pass."""
    ndof = q.shape[0]
    n = q_rd_ddot.shape[0]
    M, V, G = all_terms(q, qd, *kernel)
    ff = np.zeros(n)
    fb = np.zeros(n)
    for i in range(n):
        for j in range(n):
            if feedforward:
                ff[i] += M[i, j] * q_rd_ddot[j]
            if feedback:
                fb[i] += M[i, j] * pd[j]
        if feedforward:
            for j in range(ndof - n):
                ff[i] += M[i, n + j] * q_f_ddot[j]
            ff[i] += V[i] + G[i]
    return ff, fb


class ControlTerms(NamedTuple):
    """The pieces of Eq. 8 at one instant (N.m): tau = feedforward + feedback."""

    tau: np.ndarray
    feedforward: np.ndarray  # M_rr q_rd'' + M_rf q_f'' + V_r + g_r  (zero if switched off)
    feedback: np.ndarray  # M_rr (Kp e_r + Kv e_r')  (zero if switched off)
    e_r: np.ndarray
    e_r_dot: np.ndarray
    reference: np.ndarray  # the trajectory at t, packed in TrajectorySample order (q_rd first, tip last)


@compiled_kernel
def _eq8_sampled(packed, t_start, step, t, lead, q_r, qd_r, kp, kv, feedforward, feedback, predict_state,
                 reference_state, *kernel):
    """Eq. 8 at time t from the packed trajectory (TrajectorySample order): the error at t, the file's terms
    and the configuration estimate at t + lead (see control_terms), in one compiled call."""
    now = np.empty(packed.shape[1])
    grid_row(packed, t_start, step, t, now)
    ahead = now
    if lead != 0.0:
        ahead = np.empty(packed.shape[1])
        grid_row(packed, t_start, step, t + lead, ahead)
    return eq8_rows(now, ahead, lead, q_r, qd_r, kp, kv, feedforward, feedback, predict_state, reference_state,
                    *kernel)


@compiled_kernel
def eq8_output_vector(packed, t_start, step, t, lead, q_r, qd_r, kp, kv, feedforward, feedback, predict_state,
                       reference_state, out, *kernel):
    """``_eq8_sampled``'s torque and the references at t written end to end into ``out``: [tau, q_rd, tip_desired]
    (``flexarm.controller.ArmController.output_vector``)."""
    tau, _, _, _, _, now = _eq8_sampled(packed, t_start, step, t, lead, q_r, qd_r, kp, kv, feedforward, feedback,
                                        predict_state, reference_state, *kernel)
    n = tau.shape[0]
    out[:n] = tau
    out[n:2 * n] = now[:n]
    out[2 * n:2 * n + 2] = now[now.shape[0] - 2:]


@compiled_kernel
def eq8_rows(now, ahead, lead, q_r, qd_r, kp, kv, feedforward, feedback, predict_state, reference_state, *kernel):
    """Eq. 8 from the trajectory rows at t (``now``) and t + lead (``ahead``, packed in TrajectorySample order):
    what ``_eq8_sampled`` does once it has read them; ``flexarm.payload`` gives it rows of a payload family."""
    n = q_r.shape[0]
    m = (now.shape[0] - 4 * n - 2) // 3
    e = now[:n] - q_r
    ed = now[n:2 * n] - qd_r
    q = np.empty(n + m)
    qd = np.empty(n + m)
    if reference_state:
        q[:n] = ahead[:n]
        qd[:n] = ahead[n:2 * n]
    elif lead == 0.0 or not predict_state:
        q[:n] = q_r
        qd[:n] = qd_r
    else:
        q[:n] = ahead[:n] - e
        qd[:n] = ahead[n:2 * n] - ed
    q[n:] = ahead[3 * n:3 * n + m]
    qd[n:] = ahead[3 * n + m:3 * n + 2 * m]
    ff, fb = _eq8(q, qd, ahead[2 * n:3 * n], ahead[3 * n + 2 * m:3 * n + 3 * m], kp * e + kv * ed, feedforward,
                  feedback, *kernel)
    return ff + fb, ff, fb, e, ed, now


@functools.lru_cache(maxsize=64)
def _gain_vectors(kp, kv, n: int) -> tuple[np.ndarray, np.ndarray]:
    """ControllerSettings.gains(n) for hashable (Kp, Kv), cached read-only: the loop asks every step."""
    out = ControllerSettings(Kp=kp, Kv=kv).gains(n)
    for value in out:
        value.flags.writeable = False
    return out


def control_terms(nominal_model: Model, trajectory, settings: ControllerSettings, t: float, q_r, qd_r,
                  lead: float | None = None) -> ControlTerms:
    """Eq. 8 split into its feedforward and feedback parts; see :func:`control_law`.

    Configuration estimate: measured joints, elastic coordinates from the stable inversion. With a lead the
    measured joint state is carried forward to t + lead along the reference, the error held:
    q_r(t + lead) ~ q_rd(t + lead) - e_r(t) (exact at zero error, so the law is then tau_ff(t + lead)).
    """
    ref = interpolator(trajectory)
    n, m = nominal_model.n_links, nominal_model.n_elastic
    if ref.n_joints != n or ref.n_elastic != m:
        raise ValueError(f"trajectory has {ref.n_joints} joints and {ref.n_elastic} elastic coordinates, the "
                         f"nominal model {n} and {m} (n_elements = {nominal_model.params.n_elements})")
    q_r = np.asarray(q_r, float)
    qd_r = np.asarray(qd_r, float)
    if q_r.shape != (n,) or qd_r.shape != (n,):
        raise ValueError(f"q_r and qd_r must have shape ({n},), got {q_r.shape} and {qd_r.shape}")
    lead = settings.lead() if lead is None else float(lead)
    if not (math.isfinite(t) and math.isfinite(lead)):
        raise ValueError(f"t = {t!r} s and lead = {lead!r} s must be finite")
    kp, kv = _gain_vectors(settings.Kp, settings.Kv, n)
    return ControlTerms(*_eq8_sampled(ref.packed, ref.t_start, ref.step, float(t), lead, q_r, qd_r, kp, kv,
                                      settings.feedforward, settings.feedback, settings.predict_state,
                                      settings.feedforward_state == "reference", *nominal_model.kernel))


def control_law(nominal_model: Model, trajectory, settings: ControllerSettings, t: float, q_r, qd_r,
                lead: float | None = None) -> np.ndarray:
    """Joint torques tau (N.m) of Eq. 8 at time t for the measured joint angles q_r and rates qd_r.

    tau = M_rr(q) (q_rd'' + Kp e_r + Kv e_r') + M_rf(q) q_f'' + V_r(q, q') (+ g_r(q)), e_r = q_rd - q_r,
    on ``nominal_model`` at q = [q_r measured, q_f(file)], q' = [q_r' measured, q_f'(file)]. The elastic
    state is not measured on the real arm; the stable-inversion q_f, q_f' of the file is its best estimate.

    ``trajectory``: a :class:`Trajectory` or a prebuilt :class:`TrajectoryInterpolator` (faster in loops).
    ``lead`` (s): the feedforward terms (q_rd'', q_f'', and the q_f, q_f' in M and V) are read at t + lead,
    the error terms at t; None means ``settings.lead()`` (feedforward_lead, or 0 if that is None).
    Feedforward terms: q_rd'' (in M_rr(...)), M_rf q_f'', V_r (+ g_r); feedback terms: M_rr (Kp e + Kv e').
    """
    return control_terms(nominal_model, trajectory, settings, t, q_r, qd_r, lead).tau
