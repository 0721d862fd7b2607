"""The stage-1 envelope: stable inversion checked on random arms and motions across every axis a user varies.

Axes: tip payload 0-5 kg; Young's modulus and density
0.9-1.1 x Table 1; each link length and area +-10 %; 2, 3 or 4 links of the Table 1 kind; mesh n_e = 1..8
(16); the circle's centre moved by up to 1 m in x and y, diameter 1-3 m, either direction, 1 or 2
revolutions; duration from just below the quasi-static estimate of the shortest valid one up to 60 s. With
``paths``, the motion is instead a line, a move or a 4-waypoint path (``flexarm.paths``) between random points
at 35-95 % of the arm's reach, the waypoints a random walk that turns by up to 90 deg at each. Each
case is judged by the acceptance of the trajectory file (``check_trajectory``); a refusal counts as correct
only when it names a physical limit and its numbers hold (``check_refusal``).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, replace

import numpy as np

from .ik import DEFAULT_DAMPING, WorkspaceError, inverse_kinematics
from .inversion import (WINDOW_END_TOLERANCE, ImpasseError, InversionError, InversionSettings, MotionTooFastError,
                        build_trajectory, open_loop_replay, quasi_static_deflection, stage1_figures)
from .model import build_model
from .params import PAPER_ARM, ArmParameters
from .paths import SegmentPath, WaypointPath, summary
from .reference import CircleTrajectory

# Table 1 links and the paper motors, extended by one link of the same kind for the 4-link arm.
LINK_LENGTHS = (4.5, 4.0, 3.5, 3.0)  # m
LINK_AREAS = (0.0028, 0.0020, 0.0008, 0.0005)  # m^2
MOTOR_INERTIAS = (2000.0, 400.0, 40.0, 10.0)  # kg m^2
# Circle centres well inside each arm's workspace (the paper's for 3 links).
CIRCLE_CENTRES = {2: (5.0, 2.0), 3: (8.0, 3.0), 4: (10.0, 3.0)}
MESHES = (1, 2, 2, 3, 4, 6, 8)
LONGEST_DURATION = 60.0  # s

# Acceptance of a stage-1 trajectory (as for the paper's default).
RESIDUAL_LIMIT = 1e-6  # Eq. 5 elastic rows / their inertial terms
TIP_LIMIT = 1e-6  # m, exact FEM tip vs the reference along the grid
REPLAY_LIMIT = 1e-3  # m, open-loop replay of tau_ff on its own nominal model
RIGID_FACTOR = 10.0  # the rigid inverse must miss by this factor more where the flexibility matters ...
RIGID_MATTERS = 1e-3  # m ... i.e. where the rigid inverse misses by more than this


def table1_arm(n_links: int = 3) -> ArmParameters:
    """The paper's arm (Table 1, the paper motors) with n links of the same kind (2 to 4)."""
    if not 1 <= n_links <= len(LINK_LENGTHS):
        raise ValueError(f"n_links = {n_links!r}: Table 1 links are defined for 1 to {len(LINK_LENGTHS)} links")
    return PAPER_ARM.replace(lengths=LINK_LENGTHS[:n_links], areas=LINK_AREAS[:n_links],
                             motor_inertia=MOTOR_INERTIAS[:n_links])


@dataclass(frozen=True)
class EnvelopeCase:
    index: int
    arm: ArmParameters
    path: object  # the tip path: a CircleTrajectory or a path of flexarm.paths

    def describe(self) -> dict:
        a, c = self.arm, self.path
        motion = ({"centre_m": list(c.centre), "diameter_m": c.diameter, "direction": c.direction,
                   "revolutions": c.revolutions} if isinstance(c, CircleTrajectory) else {"path": summary(c)})
        return {"index": self.index, "n_links": a.n_links, "n_elements": a.n_elements,
                "payload_kg": a.payload_mass, "E_factor": a.youngs_modulus[0] / 206.0e9,
                "rho_factor": a.density[0] / 8253.0, "lengths_m": list(a.lengths), "areas_m2": list(a.areas),
                **motion, "duration_s": c.duration}


def _quasi_static_shortest(arm: ArmParameters, path, reference_duration: float = 20.0):
    """Quasi-static estimate of the shortest valid duration (deflection ~ 1/T^2), for sampling T."""
    trial = replace(path, duration=reference_duration)
    times = np.linspace(0.0, reference_duration, 401)
    ik = inverse_kinematics(arm.lengths, trial, times, damping=DEFAULT_DAMPING)
    model = build_model(arm.replace(n_elements=1))
    qf = quasi_static_deflection(model, ik.y, ik.y_dot, ik.y_ddot)
    ratio = np.abs(qf @ model.tip_deflection_map.T).max(axis=0) / model.lengths
    return reference_duration * math.sqrt(ratio.max() / 0.05)


def _random_path(rng, arm: ArmParameters):
    """A line, a move or a 4-waypoint path between random points at 35-95 % of the arm's reach (module
    docstring), of duration ``LONGEST_DURATION``."""
    reach = float(sum(arm.lengths))

    def point():
        radius, angle = rng.uniform(0.35, 0.95) * reach, rng.uniform(-0.3, 1.2)
        return radius * math.cos(angle), radius * math.sin(angle)

    kind = str(rng.choice(["line", "move", "waypoints"]))
    if kind != "waypoints":
        return SegmentPath(kind, point(), point(), LONGEST_DURATION)
    points, heading = [point()], rng.uniform(0.0, 2.0 * math.pi)
    for _ in range(3):  # turns of at most 90 deg: within what the waypoint spline rounds
        heading += rng.uniform(-0.5 * math.pi, 0.5 * math.pi)
        step = rng.uniform(0.1, 0.25) * reach
        points.append((points[-1][0] + step * math.cos(heading), points[-1][1] + step * math.sin(heading)))
    return WaypointPath(tuple(points), LONGEST_DURATION)


def random_cases(count: int, seed: int, paths: bool = False) -> list[EnvelopeCase]:
    """``count`` random cases across all axes (reproducible from ``seed``); ``paths``: lines, moves and waypoint
    paths instead of circles."""
    rng = np.random.default_rng(seed)
    cases = []
    while len(cases) < count:
        n = int(rng.choice([2, 3, 3, 4]))
        base = table1_arm(n)
        arm = base.replace(lengths=tuple(np.array(base.lengths) * rng.uniform(0.9, 1.1, n)),
                           areas=tuple(np.array(base.areas) * rng.uniform(0.9, 1.1, n)),
                           youngs_modulus=206.0e9 * rng.uniform(0.9, 1.1), density=8253.0 * rng.uniform(0.9, 1.1),
                           payload_mass=rng.uniform(0.0, 5.0), n_elements=int(rng.choice(MESHES)))
        if paths:
            motion = _random_path(rng, arm)
        else:
            centre = np.array(CIRCLE_CENTRES[n]) + rng.uniform(-1.0, 1.0, 2)
            diameter = rng.uniform(1.0, 3.0)
            motion = CircleTrajectory(centre=tuple(centre), diameter=diameter,
                                      start=(centre[0] + diameter / 2, centre[1]), direction=int(rng.choice([1, -1])),
                                      revolutions=float(rng.choice([1, 2])), duration=LONGEST_DURATION)
        try:
            shortest = _quasi_static_shortest(arm, motion)
        except WorkspaceError:
            shortest = 5.0  # out of reach: any duration, the refusal is what is checked
        low = min(0.9 * shortest, LONGEST_DURATION)
        duration = float(np.exp(rng.uniform(math.log(low), math.log(LONGEST_DURATION))))
        cases.append(EnvelopeCase(len(cases), arm, replace(motion, duration=duration)))
    return cases


def check_trajectory(arm: ArmParameters, path, trajectory) -> dict:
    """The acceptance figures of a stage-1 trajectory (of ``arm`` along the tip ``path``: the circle or a path of
    ``flexarm.paths``) and whether each holds."""
    computed = stage1_figures(trajectory, path)
    figures = {"residual": computed.residual, "tip_error_m": computed.tip_error_m,
               "window_end_elastic": computed.window_end_elastic, "replay_error_m": computed.replay_error_m,
               "rigid_error_m": computed.rigid_error_m, "max_deflection_ratio": computed.max_deflection_ratio,
               "inversion": trajectory.metadata["inversion"]["model"],
               "modes": trajectory.metadata["inversion"]["fixed_interface_modes"],
               "gamma_slope_weight": trajectory.metadata["inversion"]["gamma_slope_weight"]}
    failed = [name for name, ok in (
        ("residual", figures["residual"] <= RESIDUAL_LIMIT), ("tip", figures["tip_error_m"] <= TIP_LIMIT),
        ("window ends", figures["window_end_elastic"] <= WINDOW_END_TOLERANCE),
        ("replay", figures["replay_error_m"] <= REPLAY_LIMIT),
        ("rigid baseline", figures["rigid_error_m"] <= RIGID_MATTERS
         or figures["rigid_error_m"] >= RIGID_FACTOR * figures["replay_error_m"])) if not ok]
    return {**figures, "failed": failed}


def check_refusal(case: EnvelopeCase, error: Exception) -> str | None:
    """Why a refusal is wrong (None: it names a physical limit whose numbers hold)."""
    if isinstance(error, MotionTooFastError):
        if error.ratio <= 0.05:
            return f"refused as too fast at a deflection of {error.ratio:.3g} <= 5 %"
        if error.shortest is None or error.shortest <= case.path.duration:
            return f"refused as too fast with no shorter valid duration than T = {case.path.duration:.4g} s"
        return None
    if isinstance(error, WorkspaceError):
        return None
    if isinstance(error, ImpasseError):
        return None  # counted separately: every admissible output was tried
    return f"not a physical limit: {type(error).__name__}: {error}"


def run_case(case: EnvelopeCase, settings: InversionSettings = InversionSettings()) -> dict:
    """Stage 1 on one case: CPU time of ``build_trajectory`` and the acceptance or the refusal."""
    row = case.describe()
    start, wall = time.process_time(), time.perf_counter()
    try:
        trajectory = build_trajectory(case.arm, case.path, settings=settings)
    except (InversionError, WorkspaceError, ValueError, RuntimeError) as exc:
        row.update(cpu_s=time.process_time() - start, wall_s=time.perf_counter() - wall, status="refused",
                   error=f"{type(exc).__name__}: {exc}", refusal_problem=check_refusal(case, exc),
                   impasse=isinstance(exc, ImpasseError))
        return row
    row.update(cpu_s=time.process_time() - start, wall_s=time.perf_counter() - wall)
    checks = check_trajectory(case.arm, case.path, trajectory)
    row.update(checks, status="converged" if not checks["failed"] else "failed acceptance")
    return row


def reduction_cost(meshes=(2, 4, 8, 16), modes=(None, 0)) -> list[dict]:
    """What the reduced inversion model costs: the paper's circle inverted on each mesh with the automatic
    model (None) and with the constraint-mode model (0), its tau_ff replayed open loop on the full nodal mesh
    of that n_e; max exact-tip error of the replay (m) and the stage-1 CPU time."""
    rows = []
    for n_elements in meshes:
        arm = PAPER_ARM.replace(n_elements=n_elements)
        nodal = build_model(arm)
        for k in modes:
            start = time.process_time()
            trajectory = build_trajectory(arm, settings=InversionSettings(modes=k))
            cpu = time.process_time() - start
            _, replay = open_loop_replay(nodal, trajectory)
            record = trajectory.metadata["inversion"]
            rows.append({"n_elements": n_elements, "model": record["model"],
                         "fixed_interface_modes": record["fixed_interface_modes"], "output": record["output"],
                         "replay_on_nodal_m": float(replay.max()), "stage1_cpu_s": cpu})
    return rows


def _run_indexed(args):
    count, seed, index, paths = args
    return run_case(random_cases(count, seed, paths)[index])


def envelope_benchmark(count: int = 100, seed: int = 0, workers: int = 1, progress=None, paths: bool = False) -> dict:
    """Run ``count`` random cases (one core each, ``workers`` in parallel; ``paths``: lines, moves and waypoint
    paths instead of circles) and summarise."""
    from concurrent.futures import ProcessPoolExecutor

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core per case, as measured
    jobs = [(count, seed, i, paths) for i in range(count)]
    rows = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for row in pool.map(_run_indexed, jobs):
            rows.append(row)
            if progress:
                progress(row)
    converged = [r for r in rows if r["status"] == "converged"]
    refused_ok = [r for r in rows if r["status"] == "refused" and r["refusal_problem"] is None]
    valid = len(rows) - len(refused_ok)
    cpu = np.array([r["cpu_s"] for r in converged]) if converged else np.zeros(1)
    refused_cpu = np.array([r["cpu_s"] for r in rows if r["status"] == "refused"] or [0.0])
    return {"cases": len(rows), "seed": seed, "converged": len(converged), "refused_physical": len(refused_ok),
            "impasse": sum(bool(r.get("impasse")) for r in refused_ok),
            "failed": [r for r in rows if r["status"] == "failed acceptance" or r.get("refusal_problem")],
            "convergence_rate": len(converged) / valid if valid else 1.0,
            "cpu_s_median": float(np.median(cpu)), "cpu_s_max": float(cpu.max()),
            "refused_cpu_s_median": float(np.median(refused_cpu)), "refused_cpu_s_max": float(refused_cpu.max()),
            "worst_replay_m": max((r["replay_error_m"] for r in converged), default=0.0),
            "worst_tip_m": max((r["tip_error_m"] for r in converged), default=0.0),
            "worst_residual": max((r["residual"] for r in converged), default=0.0), "rows": rows}


__all__ = ["table1_arm", "EnvelopeCase", "random_cases", "check_trajectory", "check_refusal", "run_case",
           "envelope_benchmark", "reduction_cost"]
