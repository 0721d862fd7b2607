"""Helpers for the FMU tests: builds with the checkout's shared cache, fmpy slaves with long-lived logger
callbacks, the Gauss-Seidel closed loop by raw FMI calls (imported as ``fmuhelp``: tests/support is on pytest's
``pythonpath``, pyproject.toml).

fmpy 0.3.32 keeps one process-wide pointer to the last Python logger thunk; simulate_fmu(logger=f) leaves
it dangling and the next FMU message segfaults. So every instance here uses the module-level CALLBACKS.
"""
from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import numpy as np

from flexarm.params import PAPER_ARM
from flexarm.paths import SegmentPath
from flexarm.reference import CircleTrajectory
from flexarm_fmu import interface
from harness.fmu_build import build_fmus
from harness.fmu_build.shim import FMI_HEADERS
from harness.fmu_build.trajectories import stage1_trajectory
from harness.master import fmi_log  # the one process-wide logger: fmpy keeps only the last

ROOT = Path(__file__).resolve().parents[2]
CACHE = ROOT / "dist" / "cache"  # trajectories and compiled kernels, shared by every build of the checkout
# s: the limit of a test whose setup may build the portable FMUs (the bundle from nothing in a fresh clone:
# measured 80 s warm, over 300 s cold with the other worker and other jobs busy on the 2 cores)
PORTABLE_BUILD_TIMEOUT = 1200
NOMINAL = PAPER_ARM.replace(payload_mass=0.0)

LOG = fmi_log().messages  # (instance, status, category, message)
CALLBACKS = fmi_log().callbacks
_EXTRACTED: dict[str, str] = {}
EXTRACT_DIR = None  # where extract unzips (conftest: under pytest's base temp, which pytest rotates)


def extract(fmu) -> str:
    """The FMU unzipped, once per process."""
    import tempfile

    from fmpy import extract as _extract
    key = str(fmu)
    if key not in _EXTRACTED:
        _EXTRACTED[key] = _extract(key, unzipdir=tempfile.mkdtemp(prefix="fmu_", dir=EXTRACT_DIR))
    return _EXTRACTED[key]


def slave(fmu, name, unzipdir=None):
    """(FMU2Slave instantiated with logging on, {name: vr}, model description)."""
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave
    d = unzipdir or extract(fmu)
    md = read_model_description(d)
    s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=name)
    s.instantiate(loggingOn=True, callbacks=CALLBACKS)
    return s, {v.name: v.valueReference for v in md.modelVariables}, md


def init(s, t0, t_end=None):
    s.setupExperiment(startTime=t0, stopTime=t_end)
    s.enterInitializationMode()
    s.exitInitializationMode()


def call_status(fn, *args):
    """Status of an fmpy call (0 ok ... 4 fatal) and its result."""
    from fmpy.fmi1 import FMICallException
    try:
        return 0, fn(*args)
    except FMICallException as e:
        return int(e.status), None


def messages(since=0):
    return LOG[since:]


Q = interface.names("plant", "q", PAPER_ARM.n_links)
DQ = interface.names("plant", "dq", PAPER_ARM.n_links)
TAU = interface.names("plant", "tau", PAPER_ARM.n_links)
MEASURED = Q + DQ + ["measurement_time"]  # what the plant hands the controller


def closed_loop(plant_fmu, ctrl_fmu, n_steps, h=1e-3, t0=-0.5, jacobi=False, plant_dir=None, ctrl_dir=None):
    """Gauss-Seidel (or Jacobi) loop; returns dict of arrays sampled at t0 + k h (k = 0..n_steps) and wall s."""
    P, pv, _ = slave(plant_fmu, "plant", plant_dir)
    C, cv, _ = slave(ctrl_fmu, "controller", ctrl_dir)
    init(P, t0, t0 + n_steps * h)
    init(C, t0, t0 + n_steps * h)
    p_out = [pv[n] for n in MEASURED]
    c_in = [cv[n] for n in MEASURED]
    c_tau = [cv[n] for n in TAU]
    p_tau = [pv[n] for n in TAU]
    p_tip = [pv["tip_x"], pv["tip_y"]]
    c_ref = [cv["tip_ref_x"], cv["tip_ref_y"]]
    tips, qs, taus, refs = [], [], [], []
    wall = time.perf_counter()
    for k in range(n_steps + 1):
        y = P.getReal(p_out)
        if jacobi:
            tau = C.getReal(c_tau)
            C.setReal(c_in, y)
        else:
            C.setReal(c_in, y)
            tau = C.getReal(c_tau)
        tips.append(P.getReal(p_tip))
        qs.append(y)
        taus.append(tau)
        refs.append(C.getReal(c_ref))
        if k == n_steps:
            break
        P.setReal(p_tau, tau)
        t = t0 + k * h
        P.doStep(t, h)
        C.doStep(t, h)
    wall = time.perf_counter() - wall
    for s in (P, C):
        s.terminate()
        s.freeInstance()
    return dict(times=t0 + h * np.arange(n_steps + 1), tip=np.array(tips), q=np.array(qs), tau=np.array(taus),
                tip_ref=np.array(refs), wall=wall)


def build(out_dir, payload: float = 0.0, duration: float | None = None, **kw):
    """``harness.fmu_build.build_fmus`` of the paper scenario (plant payload and circle duration as given), timed."""
    t = time.perf_counter()
    circle = CircleTrajectory() if duration is None else CircleTrajectory(duration=duration)
    res = build_fmus(out_dir, NOMINAL, circle, plant_arm=NOMINAL.replace(payload_mass=payload), cache_dir=CACHE, **kw)
    res["wall"] = time.perf_counter() - t
    return res


# The further tip paths of the multi-trajectory controller (conftest's multi_trajectory_controller). The move starts
# away from the circle, so the plant's q0 differs; the line takes 3 s, not 2: in 2 s it needs the exact-tip output
# on the constraint-mode model (docs/stage1.md), whose mismatch with the nodal plant is 0.54 mm through the FMUs,
# in 3 s it is inverted on the nodal model.
MORE_PATHS = (SegmentPath("move", (8.0, 2.0), (9.2, 3.0), 2.0), SegmentPath("line", (9.0, 3.0), (8.0, 3.5), 3.0))


def paper_trajectory_file() -> Path:
    """The stage-1 trajectory file the default controller FMU bakes in (from the shared cache)."""
    return stage1_trajectory(NOMINAL, CircleTrajectory(), CACHE)


def copy_unzipped(fmu, dest: Path) -> Path:
    """A private extracted copy of an FMU (to modify its resources)."""
    src = Path(extract(fmu))
    shutil.copytree(src, dest)
    return dest


HOST_SOURCES = {2: ROOT / "tests" / "fmu_host" / "host.c", 3: ROOT / "tests" / "fmu_host" / "host3.c"}


def compile_c_host(dest: Path, fmi: int = 2) -> Path:
    """The plain C host for FMI version ``fmi`` (tests/fmu_host/host.c, host3.c) compiled to ``dest`` (the test
    is skipped without gcc)."""
    import pytest

    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip(f"gcc not found: cannot compile the C host {HOST_SOURCES[fmi]}")
    subprocess.run([gcc, "-O2", "-Wall", "-o", str(dest), str(HOST_SOURCES[fmi]), "-ldl", f"-I{FMI_HEADERS}"],
                   check=True)
    return dest
