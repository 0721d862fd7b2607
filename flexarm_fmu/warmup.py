"""Compile the numba kernels of a staged FMU into its vendored ``__pycache__`` (run by the build).

    python -m flexarm_fmu.warmup RESOURCES_DIR ENTRY_MODULE [MODULES_JSON]

loads the staged FMU the way pythonfmu does (``RESOURCES_DIR`` on ``sys.path``, its entry module imported
by name), instantiates its slave and runs what a co-simulation
runs: set up, initialise, a few steps with inputs set before outputs are read (Gauss-Seidel), then one with
outputs read first (Jacobi: the controller then predicts the joint state, ``flexarm.prediction``, whose
integrator kernels would otherwise be compiled at a Jacobi master's first step, ~30 s). Every kernel the FMU
calls is then compiled and cached next to the vendored sources, from where the build ships it (numba's cache is keyed by
the module's unique name and the sources' mtime, which the build fixes and the FMU pins again at start-up).
``MODULES_JSON``: where to write the files of every module the run imported (what a portable FMU's bundled
Python must carry, ``harness.fmu_build.portable``).
"""

from __future__ import annotations

import importlib
import json
import os
import sys
import time

from . import interface
from .runtime import read_build_config


def warm(resources: str, entry_module: str) -> float:
    """Run the slave of the FMU staged in ``resources`` for a few steps; returns the seconds it took."""
    start = time.perf_counter()
    sys.path.insert(0, resources)
    config = read_build_config(resources)
    slave = importlib.import_module(entry_module).Slave(instance_name="warmup", resources=resources)
    vrs = {variable.name: vr for vr, variable in slave.vars.items()}
    inputs = [v for v in interface.variables(config["role"], slave.n_links)
              if v.signal.causality == "input"]
    outputs = [vrs[v.name] for v in interface.variables(config["role"], slave.n_links)
               if v.signal.causality == "output" and v.signal.type == "Real"]
    h = config["step_size"]
    slave.setup_experiment(config["start_time"], config["stop_time"], None)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    for k in range(4):
        jacobi = k == 3
        if jacobi:
            values = slave.get_real(outputs)
        slave.set_real([vrs[v.name] for v in inputs], [_input_value(v, k, config, jacobi) for v in inputs])
        if not jacobi:
            values = slave.get_real(outputs)
        if not slave.do_step(config["start_time"] + k * h, h):
            raise RuntimeError(f"warm-up step {k} of {config['slave_class']} failed: {slave.log_queue}")
    if not all(abs(v) < float("inf") for v in values):
        raise RuntimeError(f"warm-up of {config['slave_class']} gave non-finite outputs {values}")
    return time.perf_counter() - start


def _input_value(variable, k: int, config: dict, jacobi: bool) -> float:
    """A torque that changes every step (so the integrator's restart runs), or the measurement at rest, stamped
    with the time of step k (Gauss-Seidel) or of the step before (Jacobi), as a master that connects
    measurement_time hands it: the controller then predicts the joint state at the Jacobi step."""
    name = variable.signal.name
    if name == "tau":
        return (k + 1) * (1.0 if variable.index % 2 == 0 else -1.0)
    if name == "q":
        return config["q0"][variable.index]
    if name == "measurement_time":
        return config["start_time"] + (k - 1 if jacobi else k) * config["step_size"]
    return 0.0


def imported_files() -> list[str]:
    """The files of the modules imported so far (extension modules and sources; built-ins have none)."""
    return sorted({f for f in (getattr(m, "__file__", None) for m in list(sys.modules.values())) if f})


if __name__ == "__main__":
    if len(sys.argv) not in (3, 4):
        sys.exit(__doc__)
    print(f"warm {sys.argv[2]}: {warm(sys.argv[1], sys.argv[2]):.2f} s")
    if len(sys.argv) == 4:  # atomically: builds in parallel may write the same file
        with open(f"{sys.argv[3]}.{os.getpid()}.tmp", "w", encoding="utf-8") as f:
            json.dump(imported_files(), f)
        os.replace(f"{sys.argv[3]}.{os.getpid()}.tmp", sys.argv[3])
