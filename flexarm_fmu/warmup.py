"""Compile the numba kernels of a staged FMU into its vendored ``__pycache__`` (run by the build).

    python -m flexarm_fmu.warmup RESOURCES_DIR ENTRY_MODULE [--modules FILE] [--signatures FILE] [--ahead-of-time]

loads the staged FMU the way pythonfmu does (``RESOURCES_DIR`` on ``sys.path``, its entry module imported by name),
instantiates its slave (with the default parameters, then with each of ``VARIANTS``) and runs what a co-simulation
runs: set up, initialise, a few steps with inputs set before outputs are read (Gauss-Seidel), then one with outputs
read first (Jacobi: the controller then predicts the joint state, ``flexarm.prediction``, whose integrator kernels
would otherwise be compiled at a Jacobi master's first step, ~30 s). Every kernel the FMU calls is then compiled and
cached next to the vendored sources, from where the build ships it (numba's cache is keyed by the module's unique
name and the sources' mtime, which the build fixes and the FMU pins again at start-up).
``--modules``: where to write the files of every module the run imported (JSON: what a portable FMU's bundled Python
must carry, ``harness.fmu_build.portable``); ``--signatures``: where to pickle the signatures of the library's
kernels that the run called from Python (``flexarm.compiled.signatures``: what its ahead-of-time module exports,
``harness.fmu_build.aot``); ``--ahead-of-time``: the library holds that module, and numba and llvmlite are made
unimportable, so that a kernel missing from it, or any other import of numba, fails the run.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import pickle
import sys
import time

from . import interface
from .runtime import read_build_config


# parameter values that take code paths the defaults do not, run after the defaults (their kernels compiled too),
# with the builds they apply to: the controller's online payload estimation (flexarm.payload: the regression and
# the family's rows at the estimate), given a payload family to schedule on
VARIANTS = {"controller": (({"payload_estimation": True}, lambda config: bool(config.get("payload_family"))),)}


def warm(resources: str, entry_module: str) -> float:
    """Run the slave of the FMU staged in ``resources`` for a few steps, with the default parameters and each
    of its role's ``VARIANTS``; returns the seconds it took."""
    start = time.perf_counter()
    sys.path.insert(0, resources)
    config = read_build_config(resources)
    module = importlib.import_module(entry_module)
    for parameters, applies in (({}, None), *VARIANTS.get(config["role"], ())):
        if applies is None or applies(config):
            _run(module.Slave(instance_name="warmup", resources=resources), config, parameters)
    return time.perf_counter() - start


def _run(slave, config: dict, parameters: dict) -> None:
    vrs = {variable.name: vr for vr, variable in slave.vars.items()}
    inputs = [v for v in interface.variables(config["role"], slave.n_links)
              if v.signal.causality == "input"]
    outputs = [vrs[v.name] for v in interface.variables(config["role"], slave.n_links)
               if v.signal.causality == "output" and v.signal.type == "Real"]
    h = config["step_size"]
    for name, value in parameters.items():
        (slave.set_boolean if isinstance(value, bool) else slave.set_real)([vrs[name]], [value])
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
            raise RuntimeError(f"warm-up step {k} of {config['slave_class']} {parameters} failed: "
                               f"{[message.msg for message in slave.log_queue]}")
    if not all(abs(v) < float("inf") for v in values):
        raise RuntimeError(f"warm-up of {config['slave_class']} {parameters} gave non-finite outputs {values}")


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


class _Unimportable:
    """A meta-path finder that refuses the top-level packages ``names`` and their submodules."""

    def __init__(self, names):
        self.names = set(names)

    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in self.names:
            raise ImportError(f"{name} is not available to a slave whose kernels were compiled ahead of time")
        return None


def _write_atomically(path: str, data: bytes) -> None:
    """Builds in parallel may write the same file."""
    with open(f"{path}.{os.getpid()}.tmp", "wb") as f:
        f.write(data)
    os.replace(f"{path}.{os.getpid()}.tmp", path)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m flexarm_fmu.warmup", description=__doc__.split("\n")[0])
    parser.add_argument("resources")
    parser.add_argument("entry")
    parser.add_argument("--modules")
    parser.add_argument("--signatures")
    parser.add_argument("--ahead-of-time", action="store_true")
    args = parser.parse_args()
    if args.ahead_of_time:
        sys.meta_path.insert(0, _Unimportable(("numba", "llvmlite")))
    if args.signatures:  # through the staged library: this package imports flexarm only as its slaves do
        library = read_build_config(args.resources)["packages"]["library"]
        sys.path.insert(0, args.resources)
        compiled = importlib.import_module(f"{library}.compiled")
        called = compiled.record_python_calls()
    print(f"warm {args.entry}: {warm(args.resources, args.entry):.2f} s")
    if args.modules:
        _write_atomically(args.modules, json.dumps(imported_files()).encode())
    if args.signatures:
        _write_atomically(args.signatures, pickle.dumps(compiled.signatures(called, library)))
