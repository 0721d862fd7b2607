"""Payload-aware control: stage 1 at several tip payloads, the Eq. 8 law scheduled on a known or estimated payload.

Family. ``PayloadFamily`` holds stage-1 solutions (``flexarm.inversion``) of one arm and motion at payloads
m_0 < ... < m_{P-1}. The feedforward at a payload m is interpolated linearly between the two members that
bracket it, every field of the trajectory (q_rd and its derivatives, q_f and its derivatives, tau_ff) with the
same weight, and held outside [m_0, m_{P-1}]. Linear, because a convex combination of two solutions of the
inverse dynamics is a solution up to second order in their difference (here 1e-4 rad and 1 N.m between
neighbours 2.5 kg apart), whatever inversion output each member was solved for; a member is reproduced
exactly.

Known payload. ``PayloadController(..., payload_mass=m)`` is Eq. 8 (``flexarm.controller.ArmController``) on
the nominal model carrying m, along the family's trajectory at m. At a member's payload it is that member's
robust controller, to the last bit.

Online estimation (``estimation=True``). The law is evaluated at the current estimate m^ (trajectory rows
and model both at m^: the model's M, V, g are affine in the payload, a point mass; in the linear geometry so
are the kernel's arrays, which are blended between two payloads, and in the quadratic geometry, whose
foreshortened mass points are not, Eq. 8, linear in M, V, g, is evaluated at 0 and 1 kg and its torques
blended). The estimate comes from the joint rows of the equations of motion, which hold
at every instant whatever the controller does:

    tau - (M q'' + V + g)_r [no payload]  =  m (M q'' + V + g)_r [1 kg payload alone],   i.e.  y = phi m,

with the joint state measured (q_r, q_r'; q_r'' from the rates over the step in which tau was held) and the
unmeasured elastic state q_f, q_f', q_f'' taken from the family at m^ (as Eq. 8 does). Both sides are low-pass
filtered alike (first order, ``filter_time``; F below: the elastic modes, 0.4-3 Hz with 5 kg, and the
difference quotient make y noisy), and the estimate is their recursive least-squares fit with a prior m_0 (the
stated ``payload_mass``) of weight w_0 (``prior_weight``):

    m^_k = Proj_[m_0, m_{P-1}] ( (w_0 m_0 + sum_j h F[phi]_j^T F[y]_j) / (w_0 + sum_j h |F[phi]_j|^2) ),

summed only over the communication steps (h) with |F[phi]| >= ``excitation``: the estimate is frozen while the
motion does not excite it (at rest phi = 0 for the horizontal arm).

Why the joint equations and not the Eq. 8 feedback effort: the feedback answers a feedforward deficit through
the arm's elastic modes, not quasi-statically, so a fit of the effort onto d tau_ff / dm overshoots a 5 kg
payload to 7.5 kg; this estimate peaks at 5.05 kg and is 4.98 kg at t = 3 s.

Stability argument. Write y_j = phi_j m + r_j, r the error of the elastic estimate (the plant's q_f is not the
family's at m^, and rings). The estimation error is
m^_k - m = (w_0 (m_0 - m) + sum_j h F[phi]_j^T F[r]_j) / (w_0 + sum_j h |F[phi]_j|^2): a weighted mean of
the prior error and of the residual's projections, never an integrator, so it cannot diverge: it is bounded
by the projection onto the family's range (a convex set that contains m), it moves less and less as the
excitation accumulates (step j weighs h |F[phi]_j|^2 against the running sum), and it converges to
m + <F[phi] F[r]> / <|F[phi]|^2>, the true payload when the residual averages out against the regressor. The
loop it schedules is Eq. 8 with a bounded feedforward that varies more and more slowly, whose robustness
argument (flexarm.robust) covers the remaining feedforward error. With a plant that differs from the model
in other ways (E, rho) r does not average out: m^ settles on the payload that explains the mismatch best in
this least-squares sense. Measured (tests/test_payload.py, README): from m_0 = 0 with 5 kg on the plant the
estimate is 4.98 kg at t = 3 s and within 4 % of 5 kg after.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from .compiled import compiled_kernel
from .control_law import ControllerSettings, _gain_vectors, eq8_rows
from .controller import ArmController
from .interpolation import TrajectoryInterpolator, grid_row
from .model import all_terms, build_model
from .params import ArmParameters
from .trajectory import ARRAY_FIELDS, Trajectory, check_family

__all__ = ["PayloadFamily", "EstimatorSettings", "PayloadControllerOutputs", "PayloadController",
           "interpolation_error", "state_record", "state_from_record"]


# the fields that differ between members (the time grid and the tip reference are common to all)
PAYLOAD_DEPENDENT_FIELDS = tuple(name for name in ARRAY_FIELDS if name not in ("times", "tip_desired"))


class PayloadFamily:
    """Stage-1 trajectories of one arm and motion at several payloads, interpolated linearly in the payload."""

    def __init__(self, members: Sequence[Trajectory]):
        self.members = tuple(check_family(members))
        self.payloads = np.array([tr.arm.payload_mass for tr in self.members], float)
        self.interpolators = tuple(TrajectoryInterpolator(tr) for tr in self.members)
        first = self.interpolators[0]
        self.t_start, self.step = first.t_start, first.step
        self.n_joints, self.n_elastic = first.n_joints, first.n_elastic
        self.packed = np.ascontiguousarray(np.stack([ref.packed for ref in self.interpolators]))

    @property
    def arm(self) -> ArmParameters:
        """The arm without payload (every member's but for payload_mass)."""
        return self.members[0].arm.replace(payload_mass=0.0)

    @property
    def payload_range(self) -> tuple[float, float]:
        return float(self.payloads[0]), float(self.payloads[-1])

    def bracket(self, m: float) -> tuple[int, float]:
        """(j, u): the payload m is (1 - u) m_j + u m_{j+1}, 0 <= u < 1; held outside the family's range."""
        return payload_bracket(self.payloads, float(m))

    def trajectory_at(self, m: float) -> Trajectory:
        """The interpolated stage-1 trajectory at payload m (a member itself at a member's payload)."""
        j, u = self.bracket(m)
        if u == 0.0:
            return self.members[j]
        a, b = self.members[j], self.members[j + 1]
        fields = {name: (1.0 - u) * getattr(a, name) + u * getattr(b, name) for name in PAYLOAD_DEPENDENT_FIELDS}
        arm = a.arm.replace(payload_mass=float(m))
        metadata = {**a.metadata, "arm": arm.to_dict(), "arm_hash": arm.parameter_hash(),
                    "payload_family": {"payloads_kg": self.payloads.tolist(), "interpolated_kg": float(m)}}
        return Trajectory(times=a.times, tip_desired=a.tip_desired, metadata=metadata, **fields)


def payload_bracket(payloads, m):
    """(j, u) of PayloadFamily.bracket (one search per controller evaluation: plain Python is enough)."""
    last = len(payloads) - 1
    if last == 0 or m <= payloads[0]:
        return 0, 0.0
    if m >= payloads[last]:
        return last, 0.0
    j = int(np.searchsorted(payloads, m, side="right")) - 1
    return j, float((m - payloads[j]) / (payloads[j + 1] - payloads[j]))


@compiled_kernel
def family_row(packed, j, u, t_start, step, t, out):
    """out = the family's packed row at time t and payload (1 - u) m_j + u m_{j+1} (``grid_row`` of the two
    members, blended)."""
    grid_row(packed[j], t_start, step, t, out)
    if u != 0.0:
        upper = np.empty(out.shape[0])
        grid_row(packed[j + 1], t_start, step, t, upper)
        for i in range(out.shape[0]):
            out[i] = (1.0 - u) * out[i] + u * upper[i]


@dataclass(frozen=True)
class EstimatorSettings:
    """The payload estimator (module docstring): ``filter_time`` (s) of the first-order low-pass on the feedback
    and the regressor; ``prior_weight`` w_0 ((N.m/kg)^2 s) of the stated payload; ``excitation`` (N.m/kg): the
    least |F[d tau_ff / dm]| at which a step counts (below: the estimate is frozen)."""

    filter_time: float = 1.5
    prior_weight: float = 0.01
    excitation: float = 0.2

    def __post_init__(self):
        for name in ("filter_time", "prior_weight", "excitation"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"EstimatorSettings.{name} = {value!r} must be a finite number >= 0")


class PayloadControllerOutputs(NamedTuple):
    """The scheduled controller's outputs at one instant."""

    tau: np.ndarray  # joint torques of Eq. 8 (N.m)
    q_ref: np.ndarray  # desired joint angles q_rd at the payload used (rad)
    tip_ref: np.ndarray  # end-effector reference (x, y) (m)
    payload_estimate: np.ndarray  # (1,) the payload the feedforward is scheduled on (kg)


class PayloadController:
    """Eq. 8 with the feedforward of ``family`` scheduled on the payload: ``payload_mass`` (kg) the arm is
    said to carry, and with ``estimation`` the online estimate started from it (module docstring).

    ``outputs(t, q, dq)`` is called at the communication points; with estimation, the first call at a later
    time first advances the estimate over the elapsed time with the evidence of the previous call (its state
    and the torque it held, against the joint rates now), so repeated calls at one instant (a master
    iterating) give the same estimate."""

    def __init__(self, family: PayloadFamily, settings: ControllerSettings = ControllerSettings(),
                 lead: float | None = None, payload_mass: float = 0.0, estimation: bool = False,
                 estimator: EstimatorSettings = EstimatorSettings()):
        lo, hi = family.payload_range
        if not (isinstance(payload_mass, (int, float)) and not isinstance(payload_mass, bool)
                and lo <= payload_mass <= hi):
            raise ValueError(f"payload_mass = {payload_mass!r} kg must lie in the payload family's range "
                             f"[{lo:g}, {hi:g}] kg")
        self.family, self.settings, self.estimator = family, settings, estimator
        self.lead = settings.lead() if lead is None else float(lead)
        self.estimation = bool(estimation)
        self.estimate = float(payload_mass)
        nominal = family.arm
        self._known = ArmController(build_model(nominal.replace(payload_mass=float(payload_mass))),
                                    family.trajectory_at(payload_mass), settings, lead=self.lead)
        if self.estimation:
            self._kernel_base = build_model(nominal).kernel
            self._kernel_slope = _kernel_slope(nominal, self._kernel_base)
            self._kernel_unit = (build_model(nominal.replace(payload_mass=1.0)).kernel if self._kernel_slope is None
                                 else self._blended_kernel(1.0))
            self._kp, self._kv = _gain_vectors(settings.Kp, settings.Kv, family.n_joints)
            self.set_state(self.initial_state())

    def references(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(q_ref, tip_ref) at time t (s) and the current payload estimate."""
        if not self.estimation:
            return self._known.references(t)
        row = np.empty(self.family.packed.shape[2])
        family_row(self.family.packed, *self.family.bracket(self.estimate), self.family.t_start,
                   self.family.step, float(t), row)
        return row[:self.family.n_joints], row[-2:]

    def outputs(self, t: float, q, dq) -> PayloadControllerOutputs:
        estimate = np.array([self.estimate])
        if not self.estimation:
            tau, q_ref, tip_ref = self._known.outputs(t, q, dq)
            return PayloadControllerOutputs(tau, q_ref, tip_ref, estimate)
        t, q, dq = float(t), np.array(q, float), np.array(dq, float)
        if self._last is not None and t > self._last[0]:
            self._advance(t - self._last[0], dq)
            estimate = np.array([self.estimate])
        tau, now, ahead = self._law(t, q, dq)
        self._last = (t, q, dq, tau, ahead)
        n = self.family.n_joints
        return PayloadControllerOutputs(tau, now[:n], now[-2:], estimate)

    def output_vector(self, t: float, q: np.ndarray, dq: np.ndarray, out: np.ndarray) -> np.ndarray:
        """The fields of ``outputs`` end to end (tau, q_ref, tip_ref, payload_estimate: 2 n + 3 values) written into
        ``out`` and returned; without estimation one compiled call (``ArmController.output_vector``)."""
        if not self.estimation:
            self._known.output_vector(t, q, dq, out[:-1])
        else:
            n = self.family.n_joints
            tau, q_ref, tip_ref, _ = self.outputs(t, q, dq)
            out[:n], out[n:2 * n], out[2 * n:2 * n + 2] = tau, q_ref, tip_ref
        out[-1] = self.estimate
        return out

    def _advance(self, h: float, dq) -> None:
        """One recursive least-squares step: the joint rows of the dynamics over the last interval h, where
        the torque tau was held and the joint rates went from the last evaluation's to ``dq``."""
        _, q_r, dq_r, tau, ahead = self._last
        n, m = self.family.n_joints, self.family.n_elastic
        y, phi = payload_regression(q_r, dq_r, (dq - dq_r) / h, tau, ahead[3 * n:3 * n + 3 * m], self._kernel_base,
                                    self._kernel_unit)
        e = self.estimator
        blend = min(h / e.filter_time, 1.0) if e.filter_time > 0 else 1.0
        self._y_f += blend * (y - self._y_f)
        self._phi_f += blend * (phi - self._phi_f)
        phi_phi = float(self._phi_f @ self._phi_f)
        if phi_phi < e.excitation ** 2:
            return
        self._sum_py += h * float(self._phi_f @ self._y_f)
        self._sum_pp += h * phi_phi
        lo, hi = self.family.payload_range
        estimate = (e.prior_weight * self._prior + self._sum_py) / (e.prior_weight + self._sum_pp)
        self.estimate = min(max(estimate, lo), hi)

    def _law(self, t, q, dq):
        f, m = self.family, self.estimate
        j, u = f.bracket(m)
        width = f.packed.shape[2]
        now = np.empty(width)
        family_row(f.packed, j, u, f.t_start, f.step, t, now)
        ahead = now
        if self.lead != 0.0:
            ahead = np.empty(width)
            family_row(f.packed, j, u, f.t_start, f.step, t + self.lead, ahead)
        st = self.settings

        def eq8(kernel):
            return eq8_rows(now, ahead, self.lead, q, dq, self._kp, self._kv, st.feedforward, st.feedback,
                            st.predict_state, st.feedforward_state == "reference", *kernel)[0]

        if self._kernel_slope is None:  # Eq. 8 is linear in M, V, g, which are affine in the payload
            at_zero = eq8(self._kernel_base)
            return at_zero + m * (eq8(self._kernel_unit) - at_zero), now, ahead
        return eq8(self._blended_kernel(m)), now, ahead

    def _blended_kernel(self, m: float) -> tuple:
        """The kernel arrays at payload m, where they are affine in it (``_kernel_slope``)."""
        return tuple(base + m * slope if slope is not None else base
                     for base, slope in zip(self._kernel_base, self._kernel_slope))

    # The estimator is the controller's only state: a copy of it, and back (FMU get/set state).
    def initial_state(self) -> dict:
        n = self.family.n_joints
        return {"estimate": self.estimate, "prior": self.estimate, "sum_py": 0.0, "sum_pp": 0.0,
                "y_f": np.zeros(n), "phi_f": np.zeros(n), "last": None}

    def get_state(self) -> dict:
        if not self.estimation:
            return {"estimate": self.estimate}
        last = None if self._last is None else tuple(np.copy(v) if isinstance(v, np.ndarray) else v
                                                     for v in self._last)
        return {"estimate": self.estimate, "prior": self._prior, "sum_py": self._sum_py, "sum_pp": self._sum_pp,
                "y_f": self._y_f.copy(), "phi_f": self._phi_f.copy(), "last": last}

    def set_state(self, state: dict) -> None:
        self.estimate = float(state["estimate"])
        if self.estimation:
            self._prior, self._sum_py, self._sum_pp = state["prior"], state["sum_py"], state["sum_pp"]
            self._y_f, self._phi_f = np.array(state["y_f"], float), np.array(state["phi_f"], float)
            last = state["last"]
            self._last = None if last is None else tuple(np.copy(v) if isinstance(v, np.ndarray) else v
                                                         for v in last)


_STATE_SCALARS = ("estimate", "prior", "sum_py", "sum_pp")
_LAST_EVIDENCE = ("q", "dq", "tau", "ahead")  # the arrays of the last evaluation, after its time (``_last``)
STATE_RECORD_NAMES = (*_STATE_SCALARS, "y_f", "phi_f", "last_t", *(f"last_{k}" for k in _LAST_EVIDENCE))


def state_record(state: dict | None) -> dict:
    """A ``PayloadController.get_state`` (None: no controller yet) as {name in STATE_RECORD_NAMES: float64 array,
    None where absent}: plain arrays, the form an FMU state stores."""
    record = dict.fromkeys(STATE_RECORD_NAMES)
    if state is None:
        return record
    for key in _STATE_SCALARS:
        if key in state:
            record[key] = np.array([float(state[key])])
    for key in ("y_f", "phi_f"):
        if key in state:
            record[key] = np.asarray(state[key], float)
    if state.get("last") is not None:
        t, *arrays = state["last"]
        record["last_t"] = np.array([float(t)])
        record.update({f"last_{k}": np.asarray(a, float) for k, a in zip(_LAST_EVIDENCE, arrays)})
    return record


def state_from_record(record: dict, n_joints: int, estimation: bool) -> dict | None:
    """``state_record``'s inverse for a record from outside (an FMU state handed back by a host): the state for
    ``PayloadController.set_state`` of a controller of ``n_joints`` joints with or without ``estimation``, None
    if the record holds none. Every value is checked: ValueError naming the first that does not fit."""
    def number(key):
        v = record.get(key)
        if v is None:
            return None
        if not (isinstance(v, np.ndarray) and v.dtype.kind == "f" and v.shape == (1,) and np.isfinite(v).all()):
            raise ValueError(f"payload estimator state: {key} = {v!r} is not one finite number")
        return float(v[0])

    def vector(key, size=None):
        v = record.get(key)
        if v is None:
            return None
        if not (isinstance(v, np.ndarray) and v.dtype.kind == "f" and v.ndim == 1 and (size is None or v.size == size)):
            raise ValueError(f"payload estimator state: {key} is not {size or 'a vector of'} numbers")
        return v.copy()

    scalars = {key: number(key) for key in _STATE_SCALARS}
    if scalars["estimate"] is None:
        return None
    state = {"estimate": scalars["estimate"]}
    if scalars["prior"] is None:  # saved without estimation
        if estimation:
            raise ValueError("payload estimator state: saved without estimation, the controller estimates")
        return state
    if None in scalars.values():
        raise ValueError("payload estimator state: incomplete")
    state.update(scalars, y_f=vector("y_f", n_joints), phi_f=vector("phi_f", n_joints))
    if state["y_f"] is None or state["phi_f"] is None:
        raise ValueError("payload estimator state: the filtered signals are missing")
    t = number("last_t")
    last = [vector("last_q", n_joints), vector("last_dq", n_joints), vector("last_tau", n_joints),
            vector("last_ahead")]
    if t is not None and any(a is None for a in last):
        raise ValueError("payload estimator state: the last evidence is incomplete")
    state["last"] = None if t is None else (t, *last)
    return state


def payload_regression(q_r, dq_r, ddq_r, tau, elastic, kernel_base, kernel_unit):
    """(y, phi) with y ~ phi m for the true payload m (module docstring): the joint rows of the dynamics at
    the measured joint state and acceleration, the elastic state from the family at the estimate
    (``elastic`` = q_f, q_f', q_f'' packed). The compiled ``all_terms`` twice: numba cannot unpack two
    kernels in one compiled call."""
    n, m = q_r.shape[0], elastic.shape[0] // 3
    q, qd, qdd = (np.concatenate([joint, elastic[i * m:(i + 1) * m]]) for i, joint in enumerate((q_r, dq_r, ddq_r)))
    M0, V0, G0 = all_terms(q, qd, *kernel_base)
    M1, V1, G1 = all_terms(q, qd, *kernel_unit)
    bare = (M0 @ qdd + V0 + G0)[:n]
    return tau - bare, (M1 @ qdd + V1 + G1)[:n] - bare  # M, V, g are affine in the payload: 1 kg's share


def interpolation_error(family: PayloadFamily, exact: Trajectory) -> dict:
    """How far the family's trajectory at ``exact``'s payload is from ``exact`` (the stage-1 solution there):
    the largest difference of each field, and of the FEM tip of the configuration (q_rd, q_f) (m)."""
    from .model import tip_position

    m = exact.arm.payload_mass
    interpolated = family.trajectory_at(m)
    model = build_model(exact.arm)
    out = {name: float(np.abs(getattr(interpolated, name) - getattr(exact, name)).max())
           for name in PAYLOAD_DEPENDENT_FIELDS}
    tips = [tip_position(model, np.hstack([tr.q_rd, tr.q_f])) for tr in (interpolated, exact)]
    out["tip_m"] = float(np.linalg.norm(tips[0] - tips[1], axis=1).max())
    out["payload_kg"] = float(m)
    return out


def _kernel_slope(nominal: ArmParameters, base) -> tuple | None:
    """d(kernel array)/d(payload) per kernel entry (None where constant): exact where the arrays are affine in
    the payload, a point mass whose terms are linear in its mass; checked at a second payload. None where they
    are not (the quadratic geometry's foreshortened mass points)."""
    one = build_model(nominal.replace(payload_mass=1.0)).kernel
    three = build_model(nominal.replace(payload_mass=3.0)).kernel
    slopes = []
    for name, a, b, c in zip(base._fields, base, one, three):
        if not isinstance(a, np.ndarray) or a.dtype.kind != "f":
            slopes.append(None)
            continue
        slope = b - a
        if not np.allclose(a + 3.0 * slope, c, rtol=1e-12, atol=1e-12 * max(1.0, float(np.abs(c).max(initial=0)))):
            return None
        slopes.append(slope if np.any(slope != 0.0) else None)
    return tuple(slopes)
