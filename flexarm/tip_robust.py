"""The tip-robust stage 2: the stable-inversion feedforward (Eq. 7) plus a tip-space state feedback on an
observer of the elastic state and of the arm's parameters, for payload and material the controller does not
know.

The paper's law (Eq. 8) feeds back the joints only: link deflection the model did not predict is neither seen
nor corrected (with the arm's lowest mode at 0.49 Hz, a 10 % error of Young's modulus leaves 34 mm at the
tip). Here the deviation from the stage-1 reference, x = [q - q_ref, q' - q_ref'] (joints and elastic
coordinates; q_ref = [q_rd, q_f] of the trajectory file), is estimated and fed back:

    tau = tau_ff(q_r, q_r', t) - K(t) [x_hat; z],      z_(k+1) = z_k + h J_tip(t) x_hat_q   (tip-error integral)

``tau_ff`` is the feedforward compensator of Eq. 7 at the measured joints (Eq. 8 with its feedback off,
``flexarm.control_law``). K(t) is the discrete LQR gain of the arm linearised about the reference,
M(q_ref) x'' + D x' + K_ff x = B dtau (Eq. 5 without the velocity products), with the torque held over the
step, for the cost sum(w_tip |J_tip x_q|^2 + w_joint |x_r|^2 + w_rate |x'|^2 + w_integral |z|^2 + r |dtau|^2):
the tip error, not the joint error, is what it regulates.

Observer: a Kalman filter on [x; theta], theta the arm's deviation from the nominal model in seven numbers (the
specific compliance rho_i / E_i and the mass scale of each link, both relative, and the payload in kg). A
deviation theta acts on the linearised arm as the generalized force -F(t) theta, F(t) the change of the
equations-of-motion residual of the reference motion per unit of theta (finite differences of Eq. 4 along
q_ref, q_ref', q_ref''), so theta is a state of the filter with a random-walk drift; its prior spread covers
the uncertainty box. The filter is time-varying (its covariance is propagated every step: the directions F(t)
change along the motion). Measured: the joint angles and rates (always), and, where connected, each link's
root strain and the tip acceleration in the tip frame (``flexarm.sensors``; the filter assumes their noise
levels). Without the strain and acceleration signals it runs on the joints alone (``joint_only``): the elastic
state is then observed only through the joints' reaction to it.

Robustness. The Riccati solution P(t) of the nominal design makes V = [x; z]^T P [x; z] a Lyapunov function of
the sampled loop with the state known (``TipRobustDesign.closed_loop_radius`` < 1 at every knot); the
parameter error enters the loop as the additive term -F(t) (theta - theta_hat), bounded on the box, which the
decrease of V dominates outside a ball, the same argument as Eqs. 20-27 make for Eq. 8 with Delta. The
estimation error of the filter is the term the argument has to absorb: docs/stage2.md ("Tip-robust variant")
gives the measured margins, over the box and under the one-step delay of a Jacobi master.

Gains are designed at knots along the trajectory (``knot_spacing``) and interpolated linearly in time. A
master that exchanges outputs after each step (Jacobi) delivers the measurement one step late:
``measurement_delay = 1`` corrects the estimate at the measurement's time and predicts it one step forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from .control_law import ControllerSettings, control_terms
from .controller import ControllerOutputs
from .dynamics import dynamics_terms, mass_matrix
from .interpolation import interpolator
from .kinematics import tip_position
from .model import Model, build_model
from .sensors import SensorSettings, strain_map, tip_acceleration, tip_tangent_angle

__all__ = ["TipRobustSettings", "TipRobustDesign", "tip_robust_design", "TipRobustController",
           "parameter_names"]

# Noise the filter assumes for the joint encoders (the plant's are exact): a 20-bit absolute encoder
# (6e-6 rad resolution) and a rate from it differentiated at 1 kHz.
ENCODER_NOISE = 6.0e-6  # rad
RATE_NOISE = 1.0e-3  # rad/s
# The least sensor noise the filter assumes (a tenth of the defaults): a filter told that a sensor is exact would
# follow it with an unbounded gain.
MIN_STRAIN_NOISE = 1.0e-7
MIN_ACCELERATION_NOISE = 5.0e-4  # m/s^2
# The finite-difference steps of the parameter directions F(t): relative for the links, kg for the payload.
_PARAMETER_STEP = (0.1, 0.1, 1.0)


def parameter_names(n: int) -> tuple[str, ...]:
    """Names of the estimated parameters theta for an n-link arm, in filter order."""
    return (tuple(f"specific_compliance_{i + 1}" for i in range(n)) + tuple(f"mass_scale_{i + 1}" for i in range(n))
            + ("payload_mass",))


@dataclass(frozen=True)
class TipRobustSettings:
    """Weights of the LQR cost, the observer's noise and prior levels (module docstring). SI units."""

    tip_weight: float = 1.0e8  # 1/m^2
    joint_weight: float = 1.0e4  # 1/rad^2
    rate_weight: float = 1.0e3  # per (rad/s)^2 or (m/s)^2
    integral_weight: float = 1.0e9  # 1/(m s)^2
    torque_weight: float = 1.0e-3  # 1/(N m)^2
    force_noise: float = 30.0  # N or N.m per sqrt(Hz): the generalized-force error left beyond theta
    compliance_std: float = 0.25  # prior spread of each link's relative rho/E
    mass_std: float = 0.12  # prior spread of each link's relative mass
    payload_std: float = 5.0  # kg, prior spread of the payload (prior mean 0)
    parameter_drift: float = 1.0e-3  # 1/s: the random walk of theta, relative to its prior spread
    knot_spacing: float = 0.25  # s
    measurement_delay: int = 0  # steps: 1 under a Jacobi master

    def __post_init__(self):
        for name in ("tip_weight", "joint_weight", "rate_weight", "integral_weight", "force_noise",
                     "parameter_drift"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} = {value!r} must be a finite number >= 0")
        for name in ("torque_weight", "knot_spacing", "compliance_std", "mass_std", "payload_std"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} = {value!r} must be a positive finite number")
        if self.measurement_delay not in (0, 1):
            raise ValueError(f"measurement_delay = {self.measurement_delay!r} must be 0 or 1 (steps)")

    def parameter_std(self, n: int) -> np.ndarray:
        return np.array([self.compliance_std] * n + [self.mass_std] * n + [self.payload_std])


class TipRobustDesign(NamedTuple):
    """Per knot k (time ``times[k]``): the discrete model x+ = A x + B dtau + G theta, its tip Jacobian and
    process noise, the LQR gain on [x; z], and the measurements m = C x + D dtau + C_theta theta (D and
    C_theta nonzero on the two acceleration rows, which follow the joint angles, rates and strains)."""

    times: np.ndarray  # (k,)
    step: float
    A: np.ndarray  # (k, 2N, 2N)
    B: np.ndarray  # (k, 2N, n)
    G: np.ndarray  # (k, 2N, p)
    process: np.ndarray  # (k, 2N, 2N)
    tip_jacobian: np.ndarray  # (k, 2, N)
    gain: np.ndarray  # (k, n, 2N + 2)
    C: np.ndarray  # (k, 3n + 2, 2N)
    D: np.ndarray  # (k, 3n + 2, n)
    C_theta: np.ndarray  # (k, 3n + 2, p)
    measurement_variance: np.ndarray  # (3n + 2,)
    parameter_variance: np.ndarray  # (p,) the prior of theta
    drift_variance: np.ndarray  # (p,) per second
    closed_loop_radius: float  # largest spectral radius of the nominal sampled loop over the knots


def _tip_jacobian(model: Model, q, eps: float = 1e-7) -> np.ndarray:
    base = tip_position(model, q)
    shifted = tip_position(model, q + eps * np.eye(model.n_dof))
    return (shifted - base).T / eps


def _perturbed_arms(params, n: int):
    """The nominal arm with each parameter of theta moved by its finite-difference step."""
    rel, _, kg = _PARAMETER_STEP
    arms = []
    for i in range(n):  # specific compliance rho/E: E divided
        arms.append(params.replace(youngs_modulus=tuple(v / (1 + rel) if k == i else v
                                                         for k, v in enumerate(params.youngs_modulus))))
    for i in range(n):  # mass at constant rho/E: both scaled
        scale = lambda values: tuple(v * (1 + rel) if k == i else v for k, v in enumerate(values))  # noqa: E731
        arms.append(params.replace(youngs_modulus=scale(params.youngs_modulus), density=scale(params.density)))
    arms.append(params.replace(payload_mass=params.payload_mass + kg))
    steps = np.array([rel] * (2 * n) + [kg])
    return arms, steps


def _residual(model: Model, q, qd, qdd) -> np.ndarray:
    """M q'' + V + g + D q' + K q of Eq. 4 at a batch of states."""
    M, V, G = dynamics_terms(model, q, qd)
    return np.einsum("kij,kj->ki", M, qdd) + V + G + qd @ model.damping.T + q @ model.stiffness.T


def tip_robust_design(model: Model, trajectory, settings: TipRobustSettings = TipRobustSettings(),
                      sensors: SensorSettings = SensorSettings(), step: float = 1e-3) -> TipRobustDesign:
    """The gains and the filter model of ``TipRobustController`` along ``trajectory`` on the nominal
    ``model`` (module docstring)."""
    ref = interpolator(trajectory)
    n, N = model.n_links, model.n_dof
    span = float(ref.trajectory.t_end) - ref.t_start
    times = ref.t_start + np.linspace(0.0, span, max(2, int(math.ceil(span / settings.knot_spacing)) + 1))
    samples = [ref(float(t)) for t in times]
    q = np.array([np.concatenate([s.q_rd, s.q_f]) for s in samples])
    qd = np.array([np.concatenate([s.q_rd_dot, s.q_f_dot]) for s in samples])
    qdd = np.array([np.concatenate([s.q_rd_ddot, s.q_f_ddot]) for s in samples])
    arms, steps = _perturbed_arms(model.params, n)
    base = _residual(model, q, qd, qdd)
    forces = np.stack([(_residual(build_model(arm, modes=model.modes), q, qd, qdd) - base) / d
                       for arm, d in zip(arms, steps)], axis=-1)  # (k, N, p)
    strains = strain_map(model, sensors.gauge_position)
    variance = np.concatenate([np.full(n, ENCODER_NOISE), np.full(n, RATE_NOISE),
                               np.full(n, max(sensors.strain_noise, MIN_STRAIN_NOISE)),
                               np.full(2, max(sensors.acceleration_noise, MIN_ACCELERATION_NOISE))]) ** 2
    std = settings.parameter_std(n)
    out = {}  # per TipRobustDesign field: its value at each knot
    radius = 0.0
    for k in range(times.size):
        inv_m = np.linalg.inv(mass_matrix(model, q[k]))
        a_c = np.zeros((2 * N, 2 * N))
        a_c[:N, N:] = np.eye(N)
        a_c[N:, :N] = -inv_m @ model.stiffness
        a_c[N:, N:] = -inv_m @ model.damping
        force_input = np.zeros((2 * N, N))
        force_input[N:] = inv_m
        zoh = expm(np.block([[a_c, force_input], [np.zeros((N, 3 * N))]]) * step)
        a_d, f_d = zoh[:2 * N, :2 * N], zoh[:2 * N, 2 * N:]
        b_d = f_d[:, :n]
        jac = _tip_jacobian(model, q[k])
        # LQR on [x; z], z the tip-error integral
        a_aug = np.zeros((2 * N + 2, 2 * N + 2))
        a_aug[:2 * N, :2 * N] = a_d
        a_aug[2 * N:, :N] = step * jac
        a_aug[2 * N:, 2 * N:] = np.eye(2)
        b_aug = np.vstack([b_d, np.zeros((2, n))])
        cost = np.zeros((2 * N + 2, 2 * N + 2))
        cost[:N, :N] = settings.tip_weight * jac.T @ jac
        cost[:n, :n] += settings.joint_weight * np.eye(n)
        cost[N:2 * N, N:2 * N] += settings.rate_weight * np.eye(N)
        cost[2 * N:, 2 * N:] = settings.integral_weight * np.eye(2)
        r_u = settings.torque_weight * np.eye(n)
        p = solve_discrete_are(a_aug, b_aug, cost, r_u)
        gain = np.linalg.solve(r_u + b_aug.T @ p @ b_aug, b_aug.T @ p @ a_aug)
        radius = max(radius, float(np.abs(np.linalg.eigvals(a_aug - b_aug @ gain)).max()))
        # measurements: q_r, q_r', strains, tip acceleration (world, linearised: J_tip q'')
        c_m = np.zeros((3 * n + 2, 2 * N))
        d_m = np.zeros((3 * n + 2, n))
        c_theta = np.zeros((3 * n + 2, forces.shape[2]))
        c_m[:n, :n] = np.eye(n)
        c_m[n:2 * n, N:N + n] = np.eye(n)
        c_m[2 * n:3 * n, n:N] = strains
        c_m[3 * n:] = jac @ a_c[N:]
        d_m[3 * n:] = jac @ inv_m[:, :n]
        c_theta[3 * n:] = -jac @ inv_m @ forces[k]
        process = np.zeros((2 * N, 2 * N))
        process[N:, N:] = settings.force_noise ** 2 * step * (inv_m @ inv_m.T)
        process += 1e-14 * np.eye(2 * N)
        for key, value in (("A", a_d), ("B", b_d), ("G", -f_d @ forces[k]), ("process", process),
                           ("tip_jacobian", jac), ("gain", gain), ("C", c_m), ("D", d_m), ("C_theta", c_theta)):
            out.setdefault(key, []).append(value)
    stack = {key: np.array(value) for key, value in out.items()}
    return TipRobustDesign(times=times, step=float(step), **stack, measurement_variance=variance,
                           parameter_variance=std ** 2, drift_variance=(settings.parameter_drift * std) ** 2,
                           closed_loop_radius=radius)


class TipRobustController:
    """The tip-robust law on ``nominal_model`` along ``trajectory`` (module docstring) as a sampled-data
    component: ``outputs(t, q, dq, readings)`` at each communication point, ``readings`` the strains and the tip
    acceleration (``flexarm.sensors.SensorReadings``) or None (joint-only). ``parameters`` is the current
    estimate of theta (``parameter_names``)."""

    uses_sensors = True

    def __init__(self, nominal_model: Model, trajectory, design: TipRobustDesign,
                 settings: TipRobustSettings = TipRobustSettings(), sensors: SensorSettings = SensorSettings(),
                 lead: float | None = None):
        self.model = nominal_model
        self.reference = interpolator(trajectory)
        self.design = design
        self.settings = settings
        self.feedforward = ControllerSettings(feedback=False)
        self.lead = design.step / 2 if lead is None else float(lead)
        self.strains = strain_map(nominal_model, sensors.gauge_position)
        n, N, p = nominal_model.n_links, nominal_model.n_dof, design.G.shape[2]
        self.estimate = np.zeros(2 * N + p)  # [x_hat; theta_hat] at the time of the last measurement used
        self.covariance = np.zeros((2 * N + p, 2 * N + p))
        self.covariance[2 * N:, 2 * N:] = np.diag(design.parameter_variance)
        self.integral = np.zeros(2)
        self.previous = np.zeros(n)  # dtau applied since the last measurement
        self.before = np.zeros(n)  # dtau applied over the step before that (delayed measurement)
        self.started = False  # a measurement has been used
        self.joint_only = None  # decided by the first call
        self._knot = (None, 0, 0.0)  # (t, knot, weight) of the last interpolation

    @property
    def parameters(self) -> np.ndarray:
        return self.estimate[2 * self.model.n_dof:].copy()

    def references(self, t: float):
        row = self.reference.row(t)
        return row[:self.model.n_links], row[-2:]

    def _at(self, name: str, t: float) -> np.ndarray:
        """The design's ``name`` at time t, interpolated between the knots."""
        if self._knot[0] != t:
            times = self.design.times
            k = min(max(int(np.searchsorted(times, t)) - 1, 0), times.size - 2)
            w = min(max((t - times[k]) / (times[k + 1] - times[k]), 0.0), 1.0)
            self._knot = (t, k, w)
        _, k, w = self._knot
        values = getattr(self.design, name)
        return (1.0 - w) * values[k] + w * values[k + 1]

    def _measurement(self, t: float, q, dq, readings) -> np.ndarray:
        """The measured deviation from the reference at time t, joints first (module docstring)."""
        model, n = self.model, self.model.n_links
        s = self.reference(t)
        joints = np.concatenate([np.asarray(q, float) - s.q_rd, np.asarray(dq, float) - s.q_rd_dot])
        if readings is None:
            return joints
        q_estimated = np.concatenate([q, s.q_f + self.estimate[n:model.n_dof]])
        angle = float(tip_tangent_angle(model, q_estimated))
        c, si = math.cos(angle), math.sin(angle)
        local = np.asarray(readings.tip_acceleration, float)
        world = np.array([c * local[0] - si * local[1], si * local[0] + c * local[1]])
        reference_acceleration = tip_acceleration(model, np.concatenate([s.q_rd, s.q_f]),
                                                  np.concatenate([s.q_rd_dot, s.q_f_dot]),
                                                  np.concatenate([s.q_rd_ddot, s.q_f_ddot]))
        strain = np.asarray(readings.strain, float) - self.strains @ s.q_f
        return np.concatenate([joints, strain, world - reference_acceleration])

    def _augmented(self, t: float):
        N2 = 2 * self.model.n_dof
        p = self.design.G.shape[2]
        a = np.eye(N2 + p)
        a[:N2, :N2] = self._at("A", t)
        a[:N2, N2:] = self._at("G", t)
        return a, np.vstack([self._at("B", t), np.zeros((p, self.model.n_links))])

    def _predict(self, t: float, dtau: np.ndarray) -> None:
        """The estimate and its covariance from t to t + h with dtau held."""
        a, b = self._augmented(t)
        N2 = 2 * self.model.n_dof
        self.estimate = a @ self.estimate + b @ dtau
        noise = np.zeros_like(self.covariance)
        noise[:N2, :N2] = self._at("process", t)
        noise[N2:, N2:] = np.diag(self.design.drift_variance * self.design.step)
        self.covariance = a @ self.covariance @ a.T + noise

    def _correct(self, t: float, dtau: np.ndarray, m: np.ndarray) -> None:
        rows = m.size
        c = np.hstack([self._at("C", t)[:rows], self._at("C_theta", t)[:rows]])
        innovation = m - c @ self.estimate - self._at("D", t)[:rows] @ dtau
        pc = self.covariance @ c.T
        gain = np.linalg.solve(c @ pc + np.diag(self.design.measurement_variance[:rows]), pc.T).T
        self.estimate = self.estimate + gain @ innovation
        self.covariance = self.covariance - gain @ pc.T
        self.covariance = 0.5 * (self.covariance + self.covariance.T)

    def outputs(self, t: float, q, dq, readings=None) -> ControllerOutputs:
        h = self.design.step
        if self.joint_only is None:
            self.joint_only = readings is None
        delay = self.settings.measurement_delay
        t_measured = t - delay * h
        m = self._measurement(t_measured, q, dq, readings)
        applied = self.before if delay else self.previous  # held up to the measurement
        if self.started:
            self._predict(t_measured - h, applied)
        self._correct(t_measured, applied, m)
        self.started = True
        N = self.model.n_dof
        current = self.estimate[:2 * N]
        if delay:
            a, b = self._augmented(t_measured)
            current = (a @ self.estimate + b @ self.previous)[:2 * N]
        dtau = -self._at("gain", t) @ np.concatenate([current, self.integral])
        self.integral = self.integral + h * (self._at("tip_jacobian", t) @ current[:N])
        self.before, self.previous = self.previous, dtau
        terms = control_terms(self.model, self.reference, self.feedforward, t, q, dq, lead=self.lead)
        return ControllerOutputs(terms.tau + dtau, terms.reference[:self.model.n_links], terms.reference[-2:])
