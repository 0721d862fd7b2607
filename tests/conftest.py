"""Shared, expensive fixtures: the paper's stage-1 trajectory and both FMUs, computed once per test session.

The suite runs on all cores (pytest-xdist, ``tasks.py test``); the FMU builds are made once per run, not once
per worker: the first worker to need them builds into a directory all workers share while the others wait on a
file lock, then load its result (the recipe of pytest-xdist's documentation)."""

import functools
import pickle

import pytest
from filelock import FileLock

import fmuhelp
from flexarm.control_law import ControllerSettings
from flexarm.inversion import build_trajectory
from flexarm.params import PAPER_ARM
from flexarm.simulate import simulate_closed_loop
from flexarm.trajectory import load_trajectory


@pytest.fixture(scope="session")
def paper_trajectory():
    """Stage 1 for the paper scenario (Table 1 arm with motors), default circle and duration (~5 s)."""
    return build_trajectory(PAPER_ARM)


def _once_per_run(tmp_path_factory, worker_id, name, make):
    """make(directory) once per test run, shared by the xdist workers (module docstring)."""
    if worker_id == "master":  # not distributed
        return make(tmp_path_factory.mktemp(name))
    shared = tmp_path_factory.getbasetemp().parent / name
    with FileLock(f"{shared}.lock"):
        result_file = shared.with_suffix(".pickle")
        if result_file.is_file():
            return pickle.loads(result_file.read_bytes())
        result = make(shared)
        result_file.write_bytes(pickle.dumps(result))
        return result


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory, worker_id):
    """Both FMUs built once per run (default settings) into a tmp dir."""
    return _once_per_run(tmp_path_factory, worker_id, "fmus", fmuhelp.build)


@pytest.fixture(scope="session")
def default_fmus(tmp_path_factory, worker_id):
    """The plant and controller of the default build (``flexarm build``: the quadratic geometry in the plant and
    in stage 1), built once per run."""
    from harness.fmu_build import build_fmus

    return _once_per_run(tmp_path_factory, worker_id, "default_fmus",
                         lambda directory: build_fmus(directory, cache_dir=fmuhelp.CACHE))


@pytest.fixture(scope="session")
def fmi3_fmus(built_fmus, tmp_path_factory, worker_id):
    """The FMI 3.0 versions of both FMUs, built once per run after the FMI 2.0 build, whose compiled kernels
    they reuse (same cache)."""
    return _once_per_run(tmp_path_factory, worker_id, "fmi3", lambda directory: fmuhelp.build(directory, fmi=3))


def _portable_build(directory):
    """The portable plant, controller (FMI 2.0) and loop FMU of the paper scenario."""
    from harness.fmu_build import PLATFORMS, STEP_SIZE
    from harness.fmu_build.loop_fmu import build_loop_fmu

    built = fmuhelp.build(directory, portable=True)
    built["loop"] = build_loop_fmu(directory, built["plant"]["path"], built["controller"]["path"], 3, STEP_SIZE,
                                   PLATFORMS)
    return built


@pytest.fixture(scope="session")
def portable_fmus(built_fmus, tmp_path_factory, worker_id):
    """The portable FMI 2.0 FMUs (``flexarm build --portable``), built once per run after the lean build (same
    cache: same kernels and trajectory)."""
    return _once_per_run(tmp_path_factory, worker_id, "portable", _portable_build)


@pytest.fixture(scope="session")
def portable_fmi3_fmus(portable_fmus, tmp_path_factory, worker_id):
    """The portable FMI 3.0 FMUs, built once per run after the FMI 2.0 ones (whose kernels and imports they use)."""
    return _once_per_run(tmp_path_factory, worker_id, "portable3",
                         lambda directory: fmuhelp.build(directory, fmi=3, portable=True))


@pytest.fixture(scope="session")
def multi_trajectory_controller(built_fmus, tmp_path_factory, worker_id):
    """The paper's controller with the two further paths ``fmuhelp.MORE_PATHS`` (trajectory_index 1 and 2; no
    payload family: they add 2 + 3 s of samples), built once per run (~10 s with the shared cache)."""
    return _once_per_run(tmp_path_factory, worker_id, "multi_trajectory",
                         lambda directory: fmuhelp.build(directory, which=("controller",),
                                                         more_paths=fmuhelp.MORE_PATHS, payloads=(0.0,)))


@pytest.fixture(scope="session")
def loop_fmu(built_fmus, tmp_path_factory):
    """FlexArmLoop.fmu of the session build (per worker: building it is a zip of the two, ~1 s)."""
    from harness.fmu_build import PLATFORMS, STEP_SIZE
    from harness.fmu_build.loop_fmu import build_loop_fmu

    return build_loop_fmu(tmp_path_factory.mktemp("loop"), built_fmus["plant"]["path"],
                          built_fmus["controller"]["path"], 3, STEP_SIZE, PLATFORMS)


@pytest.fixture(scope="session")
def fmu_pair(built_fmus):
    """(plant FMU, controller FMU, "real"): the session build, never a stale dist/."""
    return str(built_fmus["plant"]["path"]), str(built_fmus["controller"]["path"]), "real"


@pytest.fixture(scope="session")
def regression_loop(built_fmus, tmp_path_factory, worker_id):
    """regression_loop(name): the LoopResult of the scenario ``name`` of harness.regress.SCENARIOS (fmpy master,
    the session FMUs, the whole window, the scenario's start values), run once per test run: the regression,
    the masters' reference and the loop FMU's compare the same runs."""
    from harness.closed_loop import fmu_loop
    from harness.regress import PLANT_GEOMETRY, SCENARIOS

    scenarios = {s["name"]: s for s in SCENARIOS}

    def run(name):
        s = scenarios[name]
        return _once_per_run(tmp_path_factory, worker_id, f"loop-{name}", lambda _: fmu_loop(
            built_fmus["plant"]["path"], built_fmus["controller"]["path"], payload_kg=s["payload_kg"],
            coupling=s["coupling"], plant_start={"geometry": s.get("geometry", PLANT_GEOMETRY)},
            controller_start=s.get("controller", {})))

    return functools.cache(run)


@pytest.fixture(scope="session")
def libcosim_pair(built_fmus, tmp_path_factory, worker_id):
    """libcosim_pair(payload): harness.masters.run_libcosim_pair of the session's FMI 2.0 pair over the whole
    window, run once per test run (the masters' test and test_fmu_host.py's libcosim test read the same run)."""
    from harness import masters

    def run(payload):
        return _once_per_run(tmp_path_factory, worker_id, f"libcosim-{payload:g}kg".replace(".", "_"),
                             lambda _: masters.run_libcosim_pair(built_fmus["plant"]["path"],
                                                                 built_fmus["controller"]["path"], payload))

    return functools.cache(run)


@pytest.fixture(scope="session")
def reference_loop():
    """flexarm.simulate.simulate_closed_loop over the first 1.5 s of the window (robust settings, 1 ms)."""
    nominal = fmuhelp.NOMINAL
    trajectory = load_trajectory(fmuhelp.paper_trajectory_file(), expected_arm=nominal)
    return simulate_closed_loop(PAPER_ARM, nominal, trajectory, ControllerSettings(), step=1e-3,
                                t_end=trajectory.t_start + 1.5)


@pytest.fixture(scope="session", autouse=True)
def _unzip_into_pytest_temp(tmp_path_factory):
    """fmuhelp.extract unzips under pytest's base temp (kept for the last 3 runs, then removed)."""
    fmuhelp.EXTRACT_DIR = str(tmp_path_factory.mktemp("unzipped"))


SHARED_BUILDS = {"built_fmus", "fmi3_fmus", "portable_fmus", "portable_fmi3_fmus"}
PORTABLE_BUILDS = {"portable_fmus", "portable_fmi3_fmus"}


@pytest.hookimpl(tryfirst=True)  # the marks below must be on before -m deselects
def pytest_collection_modifyitems(items):
    """The tests that use the shared FMU builds first (otherwise in collection order): pytest-xdist's work
    stealing gives the first worker the front of the list, so the build starts at once while the other worker
    begins with the tests that need no FMU instead of waiting for it. Those tests are marked ``fmu`` (whatever
    their file says: the mutation check's subset, ``-m "not fmu and not slow"``, must not build FMUs); tests
    that may build the portable FMUs get ``PORTABLE_BUILD_TIMEOUT``."""
    items.sort(key=lambda item: not SHARED_BUILDS & set(getattr(item, "fixturenames", ())))
    for item in items:
        fixtures = set(getattr(item, "fixturenames", ()))
        if SHARED_BUILDS & fixtures:
            item.add_marker(pytest.mark.fmu)
        if PORTABLE_BUILDS & fixtures:
            item.add_marker(pytest.mark.timeout(fmuhelp.PORTABLE_BUILD_TIMEOUT))
