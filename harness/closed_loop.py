"""The closed loop through the two FMUs: connected, recorded and read back from the interface table.

``fmu_loop`` runs the plant and controller FMUs with the fmpy master (``harness.master.simulate_system``),
connected by name (``flexarm_fmu.interface.connections``) and recording every Real output of both;
``loop_trace`` reads the result as the ``flexarm.metrics.LoopTrace`` the in-process loop gives, so both are
scored and plotted by the same functions.
"""

from __future__ import annotations

import numpy as np
from flexarm.metrics import LoopTrace, tracking_metrics
from flexarm_fmu import interface

from .master import Component, LoopResult, model_description, simulate_system


def fmu_links(fmu) -> int:
    """The number of links of a plant or controller FMU of this project, from its model description."""
    description = model_description(str(fmu))
    roles = {c.model_identifier: role for role, c in interface.COMPONENTS.items()}
    role = roles.get(description.coSimulation.modelIdentifier)
    if role is None:
        raise ValueError(f"{fmu} is not a plant or controller FMU of flexarm-fmu "
                         f"(model identifier {description.coSimulation.modelIdentifier!r})")
    return interface.links_of(role, [v.name for v in description.modelVariables])


def fmu_loop(plant_fmu, controller_fmu, payload_kg: float = 0.0, step: float = 1e-3,
             coupling: str = "gauss-seidel", start_time=None, stop_time=None, plant_start=None,
             controller_start=None, progress=None, max_wall_s=None, pool=None) -> LoopResult:
    """The closed loop through the two FMUs over their DefaultExperiment window (or from ``start_time``, to
    ``stop_time``), the
    plant's ``payload_mass`` set to ``payload_kg``; further start values per component in ``plant_start``,
    ``controller_start`` ({variable name: value}); ``max_wall_s``, ``pool`` (loaded instances reused between
    runs): see ``harness.master.simulate_system``.

    A ``trajectory_index`` of the controller other than 0 selects one of its further baked trajectories: the
    plant then starts at that trajectory's q0 (unless ``plant_start`` sets it) and the run covers its window
    (unless ``start_time`` or ``stop_time`` is given). An index the controller does not carry is left to the FMU
    to refuse."""
    n = fmu_links(plant_fmu)
    try:  # a start value may still be text (--set NAME=VALUE): the master types it by the model description
        index = int((controller_start or {}).get("trajectory_index", 0))
    except (TypeError, ValueError):
        index = 0  # not an integer: left to the FMU to refuse
    if index > 0:
        from .fmu_build.info import build_config  # late: harness.fmu_build imports the FMU builder

        baked = build_config(controller_fmu).get("trajectories", [])
        if index < len(baked):
            plant_start = {**{f"q0[{i + 1}]": v for i, v in enumerate(baked[index]["q0"])}, **(plant_start or {})}
            if start_time is None and stop_time is None:
                start_time, stop_time = baked[index]["window_s"]
    if fmu_links(controller_fmu) != n:
        raise ValueError(f"{plant_fmu} is a {n}-link plant, {controller_fmu} a {fmu_links(controller_fmu)}-link "
                         "controller")
    components = [Component("plant", str(plant_fmu), {"payload_mass": payload_kg, **(plant_start or {})}),
                  Component("controller", str(controller_fmu), dict(controller_start or {}))]
    record = {role: [v.name for v in interface.variables(role, n)
                     if v.signal.causality == "output" and v.signal.type == "Real"] for role in interface.ROLES}
    return simulate_system(components, interface.connections(n), step=step, start_time=start_time, stop_time=stop_time,
                           coupling=coupling, record=record, progress=progress,
                           max_wall_s=max_wall_s, pool=pool)


def loop_trace(run: LoopResult) -> LoopTrace:
    """The rows of an ``fmu_loop`` result as a LoopTrace."""
    r = run.result
    n = interface.links_of("plant", [name[len("plant."):] for name in r.dtype.names if name.startswith("plant.")],
                           causality="output", type_="Real")

    def columns(role, signal):
        return np.stack([r[f"{role}.{name}"] for name in interface.names(role, signal, n)], axis=1)

    return LoopTrace(times=r["time"], q_r=columns("plant", "q"), qd_r=columns("plant", "dq"),
                     q_rd=columns("controller", "q_ref"),
                     tip=columns("plant", "tip"), tip_desired=columns("controller", "tip_ref"),
                     tau=columns("controller", "tau"), tip_deflection=columns("plant", "w_tip"), wall_s=run.wall_s)


def loop_report(run: LoopResult, payload_kg: float) -> dict:
    """``tracking_metrics`` of an ``fmu_loop`` run, with its payload and how the run ended."""
    return {**tracking_metrics(loop_trace(run)), "payload_kg": float(payload_kg), "completed": run.completed,
            "message": run.message}
