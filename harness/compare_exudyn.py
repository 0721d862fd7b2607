"""The plant against Exudyn (an independent C++ flexible multibody code, a test dependency): side-by-side speed
and accuracy, and the large-deformation validation. Exudyn's model of the arm is ``harness.exudyn_arm``.

    python -m harness.compare_exudyn [--json]

Arm: Table 1 without motors, damping or payload, from rest at q = (0.3, 0.6, 0.9) rad; motions
tau(t) = a (1, 0.4, 0.1) sin(pi t) N.m over 4 s.

1. ``speed``: a = 3500 N.m (peak link-1 deflection 5 %), the torque held over each 1 ms step in both codes, one
   thread, n_e = 2, 4, 8, 16 elements per link: wall time of the 4000 steps (median of 3; Exudyn's solver call
   alone, flexarm's ``advance`` loop, both recording the motion) and the largest joint and tip errors on the 1 ms
   grid against Exudyn's converged solution of the same mesh (0.1 ms, extrapolated with 0.2 ms: Exudyn converges
   at first order in h with a held input). flexarm runs the plant's model: quadratic geometry in the coordinates of
   ``flexarm.model.plant_modes``, default integrator.
2. ``validation``: a = 2100, 3500, 8800 N.m (peak deflection 3, 5, 14 %), the torque continuous in both codes
   (flexarm at 0.25 ms with mid-step sampling, Exudyn at 0.1 ms), n_e = 8: joint and tip errors of the
   quadratic geometry with 8 Craig-Bampton coordinates per link, of the plant's default coordinates, and of
   the paper's linear geometry (each with its own peak deflection ratio).
"""

from __future__ import annotations

import json
import math
import statistics
import sys
import time

import numpy as np

from flexarm.integrator import advance, initial_state
from flexarm.model import build_model, plant_modes, tip_deflections, tip_position
from flexarm.params import ArmParameters
from harness import exudyn_arm

Q0 = np.array([0.3, 0.6, 0.9])
DURATION = 4.0
STEP = 1e-3
ARM = ArmParameters(damping_ratio=0.0, geometry="quadratic")


def torque(a):
    return lambda t: a * np.array([1.0, 0.4, 0.1]) * math.sin(math.pi * t)


def _held(tau):
    """tau sampled at the start of its 1 ms step, for a solver that asks at other instants."""
    return lambda t: tau(math.floor(t / STEP + 1e-9) * STEP)


def _flexarm(params, modes, tau, step, sample_offset):
    """(joint angles, tip) on the 1 ms grid, wall time of flexarm's advance loop (recording q included; the tip
    and the deflections are computed from the recorded q after the clock stops, as Exudyn's sensors record in
    C++ within its solver call) and the peak link-1 tip deflection / length."""
    model = build_model(params, modes=modes)
    state = initial_state(model, Q0)
    per = int(round(STEP / step))
    n = int(round(DURATION / step))
    q = np.empty((n // per + 1, model.n_dof))
    q[0] = state.q
    start = time.perf_counter()
    for k in range(n):
        state = advance(model, state, tau((k + sample_offset) * step), step)
        if (k + 1) % per == 0:
            q[(k + 1) // per] = state.q
    wall = time.perf_counter() - start
    peak = np.abs(tip_deflections(model, q)[..., 0]).max()
    return q[:, :3], tip_position(model, q), wall, peak / params.lengths[0]


def _errors(q, tip, q_ref, tip_ref):
    return float(np.abs(q - q_ref).max()), float(np.linalg.norm(tip - tip_ref, axis=1).max())


def speed_table(elements=(2, 4, 8, 16), repeats=3, a=3500.0) -> dict:
    tau = torque(a)
    out = {}
    for ne in elements:
        params = ARM.replace(n_elements=ne)
        fine = {h: exudyn_arm.simulate(params, Q0, _held(tau), DURATION, h, ne) for h in (2e-4, 1e-4)}
        grid = {h: (run["q"][:: int(round(STEP / h))], run["tip"][:: int(round(STEP / h))]) for h, run in fine.items()}
        q_ref = 2 * grid[1e-4][0] - grid[2e-4][0]
        tip_ref = 2 * grid[1e-4][1] - grid[2e-4][1]
        exudyn_runs = [exudyn_arm.simulate(params, Q0, _held(tau), DURATION, STEP, ne) for _ in range(repeats)]
        modes = plant_modes(params)
        flexarm_runs = [_flexarm(params, modes, tau, STEP, 0.0) for _ in range(repeats)]
        out[str(ne)] = {
            "exudyn_wall_s": statistics.median(run["wall_s"] for run in exudyn_runs),
            "flexarm_wall_s": statistics.median(run[2] for run in flexarm_runs),
            "exudyn_joint_err_rad, tip_err_m": _errors(exudyn_runs[0]["q"], exudyn_runs[0]["tip"], q_ref, tip_ref),
            "flexarm_joint_err_rad, tip_err_m": _errors(flexarm_runs[0][0], flexarm_runs[0][1], q_ref, tip_ref),
            "reference_uncertainty_rad, m": _errors(*grid[1e-4], q_ref, tip_ref),
            "flexarm_modes": modes,
        }
        print(f"n_e = {ne}: {out[str(ne)]}", file=sys.stderr, flush=True)
    return out


def validation_table(amplitudes=(2100.0, 3500.0, 8800.0)) -> dict:
    params = ARM.replace(n_elements=8)
    out = {}
    for a in amplitudes:
        tau = torque(a)
        run = exudyn_arm.simulate(params, Q0, tau, DURATION, 1e-4, 8, held=False)
        q_ref, tip_ref = run["q"][::10], run["tip"][::10]
        row = {}
        for label, geometry, modes in (("quadratic_k8", "quadratic", 8), ("plant", "quadratic", plant_modes(params)),
                                       ("linear_k8", "linear", 8)):
            q, tip, _, peak = _flexarm(params.replace(geometry=geometry), modes, tau, 2.5e-4, 0.5)
            row[label] = _errors(q, tip, q_ref, tip_ref) + (peak,)
        out[str(a)] = row
        print(f"a = {a}: {row}", file=sys.stderr, flush=True)
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    result = {"speed": speed_table(), "validation": validation_table()}
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
