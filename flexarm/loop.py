"""The one closed-loop stepping routine: a plant and a controller component coupled at fixed communication points.

``step_closed_loop`` is the in-process counterpart of the FMU co-simulation (``harness.master``): the same
components (``flexarm.plant.ArmPlant``, ``flexarm.controller.ArmController``) the FMUs wrap, exchanged in
the same two orders a co-simulation master uses:

* ``gauss-seidel``: the controller at t_k reads the plant's outputs at t_k (plant before controller, no delay);
* ``jacobi``: every output is read before any input is set (libcosim, the fmpy master's Jacobi order), so the
  controller at t_k reads the plant's outputs of t_{k-1} (those of t_0 at k = 0): one step of delay.

The torque the controller computes at t_k is held over [t_k, t_k + h] (zero-order hold).
"""

from __future__ import annotations

__all__ = ["COUPLINGS", "PlantStepError", "check_coupling", "step_closed_loop"]

COUPLINGS = ("gauss-seidel", "jacobi")


class PlantStepError(RuntimeError):
    """``plant.step`` failed stepping from communication point k (time t) with the torque tau; the plant's
    exception is the ``__cause__``."""

    def __init__(self, k: int, t: float, tau):
        super().__init__(f"plant step {k} from t = {t:.6g} s failed")
        self.k, self.t, self.tau = k, t, tau


def check_coupling(coupling: str) -> str:
    if coupling not in COUPLINGS:
        raise ValueError(f"coupling = {coupling!r} must be one of {', '.join(COUPLINGS)}")
    return coupling


def step_closed_loop(plant, controller, t0: float, step: float, n_steps: int, coupling: str = "gauss-seidel",
                     observe=None) -> None:
    """Run the loop over t_k = t0 + k step, k = 0 .. n_steps.

    ``plant``: ``.measurement`` (with ``.q``, ``.dq``) and ``.step(tau, h)``; ``controller``:
    ``.outputs(t, q, dq)`` (with ``.tau``), or, if it ``uses_sensors``, ``.outputs(t, q, dq, plant.readings)``
    (the strain and tip-acceleration sample, delayed like the joints under Jacobi). At each t_k, after the exchange, ``observe(k, t_k, plant, command)`` is called with the
    controller's outputs ``command``; it may raise to end the run. Errors of ``plant.step`` propagate."""
    check_coupling(coupling)
    sensing = getattr(controller, "uses_sensors", False)  # a controller that takes the strain and tip signals

    def sample():
        """What the controller is given of the plant's current state."""
        return (plant.measurement, plant.readings) if sensing else (plant.measurement,)

    measured = sample()
    for k in range(n_steps + 1):
        t = t0 + step * k
        command = controller.outputs(t, measured[0].q, measured[0].dq, *measured[1:])
        if observe is not None:
            observe(k, t, plant, command)
        if k == n_steps:
            return
        previous = sample()
        try:
            plant.step(command.tau, step)
        except Exception as exc:
            raise PlantStepError(k, t, command.tau) from exc
        measured = previous if coupling == "jacobi" else sample()
