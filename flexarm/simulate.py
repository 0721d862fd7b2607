"""In-process sampled-data closed loop: the Eq. 8 controller on the FEM plant, and the paper's variants.

Loop (communication step h = ``step``): at t_k the joint angles and rates are measured exactly from the
plant state, the control law is evaluated on the nominal model (the trajectory's model), and the plant is
advanced over [t_k, t_k + h] with that torque held. The components and the stepping are those of
``flexarm.plant``, ``flexarm.controller`` and ``flexarm.loop``, the same the FMUs wrap: this loop and the
co-simulation through the FMUs differ only by the FMI layer.

Variants (``run_variant``), all on the paper arm as the plant (n_e = 2 by default, optional tip payload):

* ``"rigid"``: rigid-inverse baseline (``flexarm.baseline``) with the Eq. 8 law on the n_e = 0 nominal
  model, Kp = 152, Kv = 76;
* ``"feedforward"``: stable-inversion trajectory, Eq. 7 compensator only (feedback off);
* ``"robust"``: stable-inversion trajectory with Eq. 8, Kp = 152, Kv = 76;
* ``"adaptive"``: the robust law with the feedforward scheduled on an online payload estimate started at 0 kg
  (``flexarm.payload``), along a payload family (default stage 1 at 0, 2.5 and 5 kg).
* ``"tip-robust"``: the feedforward of Eq. 7 with a tip-space state feedback on an observer of the elastic
  state and of the arm's parameters, fed by the plant's strain gauges and tip accelerometer with their noise
  (``flexarm.tip_robust``, ``flexarm.sensors``).

The stable-inversion trajectory is passed in (``trajectory_si``); it is produced by ``flexarm.inversion``.

Sampled-data stability on the FEM plant (measured, see tests/test_simulate.py). Eq. 8 scales the PD by M_rr,
so the joint-level derivative gain is M_rr Kv ~ 4e5 N.m.s/rad, while a joint of the flexible arm (no hub
inertia) has an instantaneous inertia ((M^-1)_rr)^-1 of only 0.1-1.4 kg m^2 at n_e = 2 (less on finer
meshes). Held over h = 1 ms that loop is unstable (linearised ZOH spectral radius ~300; it needs h <= ~5 us
at n_e = 2, ~1 us at n_e = 4), so "robust" and "rigid" diverge within a few steps on the n_e = 2 plant at
1 ms and ClosedLoopError is raised. V_r(q, q') at the measured rates is a weaker feedback path of the same
kind (the feedforward-only law with feedforward_state="measured" grows a ~100 Hz oscillation);
feedforward_state="reference" makes the feedforward a pure replay of tau_ff. On the rigid plant everything
is stable at 1 ms.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import asdict, dataclass, field

import numpy as np

from .baseline import rigid_inverse_trajectory
from .control_law import ControllerSettings
from .controller import ArmController
from .integrator import IntegratorSettings
from .interpolation import TrajectoryInterpolator
from .loop import PlantStepError, check_coupling, step_closed_loop
from .metrics import LoopTrace
from .model import build_model, dynamics_terms, tip_deflections, tip_position
from .params import PAPER_ARM, ArmParameters
from .plant import ArmPlant
from .prediction import DelayCompensatedController
from .reference import CircleTrajectory
from .sensors import NoisySensors, SensorSettings
from .trajectory import Trajectory

__all__ = ["SimulationResult", "ClosedLoopError", "simulate_closed_loop", "run_variant", "VARIANTS"]

VARIANTS = ("rigid", "feedforward", "robust", "adaptive", "tip-robust")
ADAPTIVE_PAYLOADS = (0.0, 2.5, 5.0)  # kg: the family the adaptive variant is given when none is passed


class ClosedLoopError(RuntimeError):
    """The closed loop diverged (joint error above the limit, or the plant step failed), or ran past its
    wall-clock limit."""


# Wall-clock limit of a run, so that a physics bug that makes the integrator crawl (e.g. an inconsistent mass
# matrix: step halving at every step) fails the run instead of hanging it. Measured at run time, after the first
# step (which may compile the kernels): WALL_LIMIT_S plus, per communication step, EVALUATIONS_PER_STEP times
# what one evaluation of M, V, g of the plant model takes on this machine now (a healthy step takes 2-4, see
# flexarm.integrator). A loaded or slow machine gets a proportionally longer limit.
WALL_LIMIT_S = 10.0
EVALUATIONS_PER_STEP = 500


def _evaluation_seconds(model, q, qd, repeats: int = 21) -> float:
    """Median wall time of one evaluation of M, V, g (``dynamics_terms``) at the state (q, qd)."""
    times = []
    for _ in range(repeats):
        start = _time.perf_counter()
        dynamics_terms(model, q, qd)
        times.append(_time.perf_counter() - start)
    return float(np.median(times))


def _motion_end(trajectory: Trajectory) -> float:
    """End of the commanded motion: the tip path's duration T from the metadata, else the last time the
    desired tip moves."""
    metadata = trajectory.metadata if isinstance(trajectory.metadata, dict) else {}
    duration = metadata.get("duration_s", metadata.get("duration"))
    if duration is not None:
        return float(duration)
    tip = np.asarray(trajectory.tip_desired, float)
    moving = np.flatnonzero(np.any(np.abs(tip - tip[-1]) > 1e-12, axis=1))
    return float(trajectory.times[moving[-1] + 1]) if moving.size else float(trajectory.times[0])


@dataclass
class SimulationResult(LoopTrace):
    """Recorded in-process closed-loop run: the :class:`flexarm.metrics.LoopTrace` (rows at the communication
    points t_0..t_N) plus the full plant coordinates and how the run was set up."""

    q: np.ndarray  # full plant coordinates (N+1, n_dof)
    qd: np.ndarray
    step: float
    lead: float
    motion_end: float
    payload_kg: float
    variant: str | None = None
    info: dict = field(default_factory=dict)
    payload_estimate: np.ndarray | None = None  # (N+1,) kg: what a payload-scheduled controller used, else None

    def window(self, t0: float, t1: float) -> np.ndarray:
        """Boolean mask of the samples with t0 <= t <= t1."""
        return (self.times >= t0 - 1e-12) & (self.times <= t1 + 1e-12)

    def error_growth(self, window: tuple[float, float] | None = None, fraction: float = 1.0 / 3.0,
                     quantity: str = "joint") -> dict:
        """Compare the error at the end of a window with its beginning.

        ``window`` (default: the post-motion rest window [motion_end, t_end]); ``first`` / ``last`` are the
        max error (max |e_r| over joints for ``quantity="joint"``, the tip error norm for ``"tip"``) over the
        first and the last ``fraction`` of the window, ``ratio = last / first`` (> 1: the error grows).
        """
        if not 0.0 < fraction <= 0.5:
            raise ValueError(f"fraction = {fraction!r} must be in (0, 0.5]")
        t0, t1 = window if window is not None else (self.motion_end, float(self.times[-1]))
        if not t1 > t0:
            raise ValueError(f"window ({t0!r}, {t1!r}) is empty")
        if quantity == "joint":
            err = np.abs(self.e_r).max(axis=1)
        elif quantity == "tip":
            err = self.tip_error
        else:
            raise ValueError(f"quantity = {quantity!r} must be 'joint' or 'tip'")
        span = t1 - t0
        first = float(err[self.window(t0, t0 + fraction * span)].max())
        last = float(err[self.window(t1 - fraction * span, t1)].max())
        return {"window": (float(t0), float(t1)), "first": first, "last": last,
                "ratio": last / first if first > 0 else float("inf")}


def simulate_closed_loop(plant_params: ArmParameters, nominal_params: ArmParameters | None,
                         trajectory: Trajectory, settings: ControllerSettings = ControllerSettings(),
                         step: float = 1e-3, payload: float | None = None,
                         integrator_settings: IntegratorSettings | None = None,
                         variant: str | None = None, t_end: float | None = None,
                         max_joint_error: float = 1.0, record_every: int = 1,
                         coupling: str = "gauss-seidel", compensate_delay: bool = False,
                         max_wall_s: float | None = None, controller=None,
                         plant_modes: int | None = None, sensors: SensorSettings | None = None) -> SimulationResult:
    """Sampled-data closed loop of the Eq. 8 law on the FEM plant over the trajectory window.

    plant_params: the plant (its own mesh; ``payload`` overrides its payload_mass if given).
    nominal_params: the controller's model; None -> ``trajectory.metadata["arm"]``. Its mesh must match
    the trajectory's q_f (the rigid baseline's nominal model has n_elements = 0).
    The plant starts at rest and undeformed at q_r = q_rd(t_start), as the plant FMU does.
    ``settings.feedforward_lead`` None -> step/2. ``t_end`` (default trajectory end) shortens the run.
    ClosedLoopError if a joint error exceeds ``max_joint_error`` (rad) or the plant step fails (the loop
    diverged; the message says when and with which torque). ``record_every`` keeps every k-th
    communication point (and the last) in the result, for very small steps; the divergence check still runs
    at every step.
    ``coupling``: "gauss-seidel" (default) measures at t_k and applies the torque over [t_k, t_k + h];
    "jacobi" is what a master that exchanges all outputs after each step does (libcosim, the fmpy master's
    Jacobi order): the controller at t_k sees the measurement of t_{k-1} (t_0 at k = 0), one step of delay.
    ``compensate_delay``: the controller predicts the current joint state from that one-step-old measurement
    (``flexarm.prediction.DelayCompensatedController``, what the controller FMU does under such a master);
    only meaningful with ``coupling="jacobi"``.
    ``max_wall_s``: ClosedLoopError once the run has taken longer (default: measured after the first step,
    see WALL_LIMIT_S).
    ``controller``: a prebuilt controller for the trajectory (``flexarm.payload.PayloadController``) instead of
    ``ArmController(nominal, trajectory, settings)``; its payload estimate is recorded.
    ``sensors``: the plant's strain gauges and tip accelerometer with their noise (``flexarm.sensors``), read by a
    controller that takes them (``flexarm.tip_robust``); None: the joint encoders only.
    ``plant_modes``: the plant in that many reduced coordinates per link (``flexarm.model.build_model``; the
    plant FMU's are ``flexarm.model.plant_modes``), default the nodal mesh; the result's q is then the reduced
    coordinates.
    """
    check_coupling(coupling)
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"step = {step!r} s must be a positive finite number")
    integrator_settings = integrator_settings or IntegratorSettings()
    if nominal_params is None:
        arm = trajectory.metadata.get("arm") if isinstance(trajectory.metadata, dict) else None
        if arm is None:
            raise ValueError("nominal_params is None and the trajectory metadata has no 'arm'")
        nominal_params = ArmParameters.from_dict(arm)
    if payload is not None:
        plant_params = plant_params.replace(payload_mass=float(payload))
    plant_model = build_model(plant_params, modes=plant_modes)
    nominal = build_model(nominal_params)
    ref = TrajectoryInterpolator(trajectory)
    if plant_model.n_links != nominal.n_links:
        raise ValueError(f"plant has {plant_model.n_links} links, the nominal model {nominal.n_links}")
    t0 = trajectory.t_start
    t_stop = trajectory.t_end if t_end is None else float(t_end)
    n_steps = int(round((t_stop - t0) / step))
    if n_steps < 1:
        raise ValueError(f"window [{t0}, {t_stop}] s is shorter than one step ({step} s)")
    if isinstance(record_every, bool) or int(record_every) != record_every or record_every < 1:
        raise ValueError(f"record_every = {record_every!r} must be an integer >= 1")
    lead = settings.lead(step)
    if controller is None:
        controller = ArmController(nominal, ref, settings, lead=lead)
    if compensate_delay:
        controller = DelayCompensatedController(controller, step)

    # Like the plant FMU and a real arm: at rest and undeformed at the first desired joint angles (stage 1
    # leaves |q_f(t_start)| < 1e-6, WINDOW_END_TOLERANCE), so both paths start from the same state.
    plant = ArmPlant(plant_model, ref(t0).q_rd, integrator_settings, time=t0,
                     sensors=None if sensors is None else NoisySensors(plant_model, sensors))

    kept = np.unique(np.append(np.arange(0, n_steps + 1, int(record_every)), n_steps))
    slot = [-1] * (n_steps + 1)  # row of each communication point in the result, -1 if not kept
    for i, k in enumerate(kept.tolist()):
        slot[k] = i
    n = plant_model.n_links
    qs, qds = np.empty((kept.size, plant_model.n_dof)), np.empty((kept.size, plant_model.n_dof))
    q_rd, tip_desired, taus = np.empty((kept.size, n)), np.empty((kept.size, 2)), np.empty((kept.size, n))
    estimates = np.full(kept.size, np.nan)

    def observe(k, t, plant, command):
        i = slot[k]
        if i >= 0:
            qs[i], qds[i], taus[i], q_rd[i], tip_desired[i] = (plant.state.q, plant.state.qd, command.tau,
                                                              command.q_ref, command.tip_ref)
            if hasattr(command, "payload_estimate"):
                estimates[i] = command.payload_estimate[0]
        error = float(np.abs(command.q_ref - plant.measurement.q).max())
        if not error <= max_joint_error:
            raise ClosedLoopError(f"closed loop diverged at t = {t:.6g} s (step {k}, h = {step:g} s): "
                                  f"joint error {error:.3g} rad > {max_joint_error:g} rad, "
                                  f"max |tau| = {np.max(np.abs(command.tau)):.3g} N.m")
        if k == 1 and max_wall_s is None:  # the first step has compiled what it needed
            limit["s"] = WALL_LIMIT_S + EVALUATIONS_PER_STEP * n_steps * _evaluation_seconds(
                plant_model, plant.state.q, plant.state.qd)
            limit["deadline"] = _time.perf_counter() + limit["s"]
        if _time.perf_counter() > limit["deadline"]:
            raise ClosedLoopError(f"closed loop ran past its wall-clock limit of {limit['s']:.3g} s at t = {t:.6g} s "
                                  f"(step {k} of {n_steps}): the plant integration is crawling")

    wall = _time.perf_counter()
    limit = {"s": max_wall_s, "deadline": math.inf if max_wall_s is None else wall + max_wall_s}
    try:
        step_closed_loop(plant, controller, t0, step, n_steps, coupling, observe)
    except PlantStepError as exc:
        cause = exc.__cause__
        raise ClosedLoopError(f"closed loop diverged at t = {exc.t:.6g} s (step {exc.k}, h = {step:g} s): "
                              f"plant step failed with max |tau| = {np.max(np.abs(exc.tau)):.3g} N.m "
                              f"({type(cause).__name__}: {cause})") from cause
    wall = _time.perf_counter() - wall

    return SimulationResult(
        times=t0 + step * kept, q_r=qs[:, :n].copy(), qd_r=qds[:, :n].copy(), q_rd=q_rd,
        tip=tip_position(plant_model, qs), tip_desired=tip_desired, tau=taus,
        tip_deflection=tip_deflections(plant_model, qs), wall_s=wall, q=qs, qd=qds, step=float(step), lead=float(lead), motion_end=_motion_end(trajectory),
        payload_kg=float(plant_params.payload_mass), variant=variant,
        info={"plant": plant_params.to_dict(), "nominal": nominal_params.to_dict(),
              "settings": asdict(settings), "coupling": coupling, "compensate_delay": bool(compensate_delay)},
        payload_estimate=None if np.isnan(estimates).all() else estimates,
    )


def _path_from_metadata(trajectory: Trajectory | None):
    """The tip path a trajectory's metadata records (flexarm.paths), None where it records none."""
    from .paths import path_from_metadata

    metadata = trajectory.metadata if trajectory is not None and isinstance(trajectory.metadata, dict) else {}
    if "duration_s" not in metadata or not ("circle" in metadata or "path" in metadata):
        return None
    try:
        return path_from_metadata(metadata)
    except (KeyError, TypeError, ValueError):
        return None


def run_variant(variant: str, payload_kg: float, trajectory_si: Trajectory | None = None, *,
                plant_params: ArmParameters | None = None, circle: CircleTrajectory | None = None,
                times=None, rest: float = 0.5, grid_step: float = 1e-3, step: float = 1e-3,
                settings: ControllerSettings | None = None,
                integrator_settings: IntegratorSettings | None = None, record_every: int = 1,
                extra_rest: float = 0.0, coupling: str = "gauss-seidel", family=None,
                t_end: float | None = None, sensor_settings: SensorSettings | None = None) -> SimulationResult:
    """Run one of the paper's scenarios on the FEM plant with a tip payload of ``payload_kg``.

    ``extra_rest`` (s) continues the run past the trajectory's end with the final reference held, to see
    whether the errors settle (bounded) or keep growing (drift); ``t_end`` (s) instead ends the run there.
    ``coupling``: see ``simulate_closed_loop``.

    plant_params: default ``PAPER_ARM`` (Table 1, n_e = 2, geared motors). ``trajectory_si``: the stable-inversion trajectory
    (required for "feedforward" and "robust"; its metadata["arm"] is the nominal model, else the plant
    parameters without payload). "rigid" builds the rigid-inverse baseline for ``circle`` (any tip path; default: from
    trajectory_si's metadata, else ``CircleTrajectory()``) on ``times`` (default: trajectory_si's grid, else
    [-rest, T + rest] at ``grid_step``). ``settings`` overrides the gains (the "feedforward" variant always
    has feedback off). "adaptive": ``family`` (a ``flexarm.payload.PayloadFamily`` containing trajectory_si's
    payload) or, if None, stage 1 solved at ``ADAPTIVE_PAYLOADS`` beside trajectory_si. "tip-robust": the plant's
    sensors with ``sensor_settings`` (default ``SensorSettings()``); under ``coupling="jacobi"`` the controller
    accounts for the one-step delay of the measurement.
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant = {variant!r} must be one of {VARIANTS}")
    plant_params = plant_params or PAPER_ARM
    settings = settings or ControllerSettings()
    if variant == "rigid":
        circle = circle or _path_from_metadata(trajectory_si) or CircleTrajectory()
        if times is None:
            if trajectory_si is not None:
                times = trajectory_si.times
            else:
                n = int(round((circle.duration + 2 * rest) / grid_step))
                times = -rest + grid_step * np.arange(n + 1)
        nominal = plant_params.replace(n_elements=0, payload_mass=0.0)
        trajectory = rigid_inverse_trajectory(nominal, circle, times)
    else:
        if trajectory_si is None:
            raise ValueError(f"variant {variant!r} needs the stable-inversion trajectory (trajectory_si)")
        trajectory = trajectory_si
        arm = trajectory.metadata.get("arm") if isinstance(trajectory.metadata, dict) else None
        nominal = (ArmParameters.from_dict(arm) if arm is not None else plant_params).replace(payload_mass=0.0)
        if variant == "feedforward":
            settings = settings.replace(feedback=False)
    controller, sensors = None, None
    if variant == "tip-robust":
        from .tip_robust import TipRobustController, TipRobustSettings, tip_robust_design

        tip_settings = TipRobustSettings(measurement_delay=1 if coupling == "jacobi" else 0)
        sensors = sensor_settings or SensorSettings()
        nominal_model = build_model(nominal)
        controller = TipRobustController(nominal_model, trajectory,
                                         tip_robust_design(nominal_model, trajectory, tip_settings, sensors, step),
                                         tip_settings, sensors, lead=settings.lead(step))
    if variant == "adaptive":
        from .inversion import solve_payload_family
        from .payload import PayloadController

        family = family or solve_payload_family(nominal, ADAPTIVE_PAYLOADS, _path_from_metadata(trajectory),
                                                base=trajectory)
        controller = PayloadController(family, settings, lead=settings.lead(step), payload_mass=0.0,
                                       estimation=True)
    return simulate_closed_loop(plant_params, nominal, trajectory, settings, step=step, payload=payload_kg,
                                integrator_settings=integrator_settings, variant=variant, record_every=record_every,
                                t_end=trajectory.t_end + extra_rest if t_end is None else t_end,
                                coupling=coupling, controller=controller, sensors=sensors)
