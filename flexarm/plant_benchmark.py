"""Performance benchmarks of the plant model and integrator (not tests).

``benchmark()`` measures, per mesh n_e:

* ``eval_us`` -- median microseconds per ``dynamics_terms`` call (M, V and g together) at a random state;
* ``step_us`` -- median microseconds per ``advance`` call (one communication step h = 1 ms, default
  settings) along a trajectory driven by a smooth torque (so every call sees a new torque);
* ``dof`` -- number of generalized coordinates;
* ``plant_step_us``, ``plant_dof``, ``plant_modes`` -- the same step on the plant's model: the quadratic
  geometry in the reduced coordinates ``flexarm.model.plant_modes`` chooses (nodal where that is the mesh);

and, for the paper arm (n_e = 2), ``open_loop_rtf``: the real-time factor (simulated time / wall time) of a
10 s ``simulate_open_loop`` run at h = 1 ms. Every figure is the median over ``repeats`` timed runs taken after
a warm-up (numba compilation and first-call costs excluded); times come from ``time.perf_counter``.

``accuracy_benchmark()`` measures the tip error of the nodal model and of the plant's model,
both with the default integrator at h = 1 ms, against the converged nodal model of the same mesh and geometry
(max_step 0.1 ms, error_tol 1e-9): after 0.5 s of a 50 N.m torque step on every joint from rest, and over 4 s
of ``smooth_torque`` (default damping).

``flexarm bench`` (``harness.cli``) runs them and prints the table (``--json``: the raw dictionary,
``--accuracy``: the accuracy table).
"""

from __future__ import annotations

import math
import platform
import statistics
import time

import numpy as np

from .integrator import IntegratorSettings, advance, initial_state, simulate_open_loop
from .model import build_model, dynamics_terms, plant_modes, tip_position
from .params import ArmParameters

STEP = 1e-3  # s, communication step of step_us and open_loop_rtf
OPEN_LOOP_DURATION = 10.0  # s of simulated time for open_loop_rtf
_TARGET_REPEAT_SECONDS = 0.02  # wall time aimed at per timed repeat of the micro-benchmarks
_Q_R = np.array([0.3, 0.6, 0.9])


def smooth_torque(t: float) -> np.ndarray:
    """A smooth joint-torque profile (N.m) of a few hundred N.m at 0.5 Hz, zero at t = 0."""
    s = math.sin(math.pi * t)
    return np.array([150.0, -80.0, 25.0]) * s


def _calls_per_repeat(seconds_per_call: float) -> int:
    return max(1, min(100_000, int(_TARGET_REPEAT_SECONDS / max(seconds_per_call, 1e-9))))


def _time_dynamics_terms(model, repeats: int, rng) -> float:
    q = np.concatenate([rng.uniform(-np.pi, np.pi, model.n_links), rng.normal(0.0, 0.02, model.n_elastic)])
    qd = np.concatenate([rng.normal(0.0, 0.5, model.n_links), rng.normal(0.0, 0.05, model.n_elastic)])
    for _ in range(3):  # warm-up: compilation / cache load, first-call allocation
        dynamics_terms(model, q, qd)
    start = time.perf_counter()
    dynamics_terms(model, q, qd)
    calls = _calls_per_repeat(time.perf_counter() - start)
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            dynamics_terms(model, q, qd)
        samples.append((time.perf_counter() - start) / calls)
    return 1e6 * statistics.median(samples)


def _time_advance(model, repeats: int, settings: IntegratorSettings) -> float:
    state = initial_state(model, _Q_R)
    # Warm-up (compilation) and a short lead-in so the timed steps see a moving, deforming arm.
    for k in range(20):
        state = advance(model, state, smooth_torque(state.time), STEP, settings)
    start = time.perf_counter()
    state = advance(model, state, smooth_torque(state.time), STEP, settings)
    calls = _calls_per_repeat(time.perf_counter() - start)
    samples = []
    for _ in range(repeats):
        taus = [smooth_torque(state.time + k * STEP) for k in range(calls)]
        start = time.perf_counter()
        for tau in taus:
            state = advance(model, state, tau, STEP, settings)
        samples.append((time.perf_counter() - start) / calls)
    return 1e6 * statistics.median(samples)


def _open_loop_rtf(repeats: int, settings: IntegratorSettings) -> float:
    model = build_model(ArmParameters(n_elements=2))
    state = initial_state(model, _Q_R)
    simulate_open_loop(model, state, smooth_torque, 0.05, STEP, settings)  # warm-up
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        simulate_open_loop(model, state, smooth_torque, OPEN_LOOP_DURATION, STEP, settings)
        samples.append(OPEN_LOOP_DURATION / (time.perf_counter() - start))
    return statistics.median(samples)


def benchmark(repeats: int = 7, elements=(2, 4, 8, 16)) -> dict:
    """Time model evaluation and integration; returns a JSON-serialisable dict (keys described in the module
    docstring; per-mesh entries are keyed by n_e as a string)."""
    if repeats < 1:
        raise ValueError(f"repeats = {repeats!r} must be >= 1")
    settings = IntegratorSettings()
    rng = np.random.default_rng(0)
    result = {"eval_us": {}, "step_us": {}, "dof": {}, "plant_step_us": {}, "plant_dof": {}, "plant_modes": {},
              "open_loop_rtf": None,
              "config": {"repeats": int(repeats), "h": STEP, "open_loop_duration": OPEN_LOOP_DURATION,
                         "open_loop_n_elements": 2, "max_step": settings.max_step, "rho_inf": settings.rho_inf,
                         "python": platform.python_version(), "numpy": np.__version__,
                         "machine": platform.machine()}}
    for ne in elements:
        model = build_model(ArmParameters(n_elements=int(ne)))
        key = str(int(ne))
        result["dof"][key] = model.n_dof
        result["eval_us"][key] = _time_dynamics_terms(model, repeats, rng)
        result["step_us"][key] = _time_advance(model, repeats, settings)
        plant_params = ArmParameters(n_elements=int(ne), geometry="quadratic")
        plant = build_model(plant_params, modes=plant_modes(plant_params))
        result["plant_dof"][key] = plant.n_dof
        result["plant_modes"][key] = plant.modes
        result["plant_step_us"][key] = _time_advance(plant, repeats, settings)
    result["open_loop_rtf"] = _open_loop_rtf(repeats, settings)
    return result


def _tip_history(model, torque, duration, settings):
    state = initial_state(model, _Q_R)
    tips = []
    for k in range(int(round(duration / STEP))):
        state = advance(model, state, torque(k * STEP), STEP, settings)
        tips.append(tip_position(model, state.q))
    return np.array(tips)


def accuracy_benchmark(elements=(2, 4, 8)) -> dict:
    """Tip errors (m, max over the run) of the nodal model ("nodal", linear geometry: today's plant) and of the
    plant's model ("plant": quadratic geometry, ``plant_modes``) against their converged nodal references, per
    mesh; see the module docstring."""
    converged = IntegratorSettings(max_step=1e-4, error_tol=1e-9)
    cases = {"torque_step_0.5s": (lambda t: np.full(3, 50.0), 0.5), "smooth_torque_4s": (smooth_torque, 4.0)}
    out = {}
    for ne in elements:
        row = {}
        for label, geometry in (("nodal", "linear"), ("plant", "quadratic")):
            params = ArmParameters(n_elements=int(ne), geometry=geometry)
            modes = plant_modes(params) if label == "plant" else None
            reference, model = build_model(params), build_model(params, modes=modes)
            for case, (torque, duration) in cases.items():
                exact = _tip_history(reference, torque, duration, converged)
                tips = _tip_history(model, torque, duration, IntegratorSettings())
                row[f"{label}_{case}_m"] = float(np.linalg.norm(tips - exact, axis=1).max())
            row[f"{label}_modes"] = modes
        out[str(int(ne))] = row
    return out


def stage1_benchmark(repeats: int = 3, elements=(1, 2, 4, 8)) -> dict:
    """Median wall time (s) of the default stage-1 computation (``build_trajectory``) per mesh (beyond n_e = 2
    on the Craig-Bampton inversion model, see ``flexarm.inversion``), or the reason a mesh is refused."""
    from .inversion import InversionError, build_trajectory
    from .params import PAPER_ARM

    out = {}
    for ne in elements:
        params = PAPER_ARM.replace(n_elements=int(ne))
        times = []
        try:
            for _ in range(repeats):
                start = time.perf_counter()
                build_trajectory(params)
                times.append(time.perf_counter() - start)
            out[str(int(ne))] = {"median_s": statistics.median(times), "runs_s": times}
        except InversionError as exc:
            out[str(int(ne))] = {"refused": str(exc)}
    return out


def format_benchmark(result: dict) -> str:
    """A readable table of a ``benchmark()`` result."""
    keys = sorted(result["dof"], key=int)
    lines = [f"{'n_e':>4} {'dof':>5} {'dynamics_terms [us]':>20} {'advance h=1ms [us]':>19} {'step RTF':>9}"
             f"   {'plant dof':>9} {'modes':>5} {'plant advance [us]':>19}"]
    for key in keys:
        step = result["step_us"][key]
        rtf = 1e6 * STEP / step if step > 0 else float("inf")
        lines.append(f"{key:>4} {result['dof'][key]:>5} {result['eval_us'][key]:>20.2f} {step:>19.1f} {rtf:>9.1f}"
                     f"   {result['plant_dof'][key]:>9} {str(result['plant_modes'][key]):>5} "
                     f"{result['plant_step_us'][key]:>19.1f}")
    config = result.get("config", {})
    lines.append(f"open-loop {config.get('open_loop_duration', OPEN_LOOP_DURATION):g} s at n_e = "
                 f"{config.get('open_loop_n_elements', 2)}, h = {1e3 * config.get('h', STEP):g} ms: real-time "
                 f"factor {result['open_loop_rtf']:.1f}")
    if config:
        lines.append(f"(median of {config.get('repeats')} repeats; Python {config.get('python')}, numpy "
                     f"{config.get('numpy')}, {config.get('machine')})")
    return "\n".join(lines)
