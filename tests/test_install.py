"""The wheel holds everything the commands need: built from the checkout, installed into a fresh virtual
environment outside it, it builds both FMUs and the SSP (``flexarm build``) and runs the closed loop through
them (the installed ``harness.closed_loop``, the first 1.5 s of the window).

Cost kept down: the dependencies come from pip's cache and the local wheels pip is configured with
(installed without byte-compiling them), the fresh environment is made without its own pip (this
environment's pip installs into it), and the build cache (stage-1 trajectory, compiled kernels) starts as a
copy of the checkout's: the vendored sources are the same, so are their names.
"""

import json
import os
import shutil
import subprocess
import sys
import time
import venv
import zipfile

import pytest
from fmpy.validation import validate_fmu

import fmuhelp as H

pytestmark = [pytest.mark.fmu, pytest.mark.slow]


def _not_sources(directory, names):
    """What a checkout holds besides its sources (for shutil.copytree)."""
    top = {".git", ".venv", "dist", "build", ".pytest_cache"} if os.path.samefile(directory, H.ROOT) else set()
    return [n for n in names if n in top or n == "__pycache__" or n.endswith(".egg-info")]


def _run(cmd, cwd, timeout=600):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    run = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert run.returncode == 0, f"{cmd}: {run.stdout[-3000:]}{run.stderr[-3000:]}"
    return run.stdout


def test_wheel_installed_outside_the_checkout_builds_and_runs_both_fmus(tmp_path):
    if H.ROOT in tmp_path.parents:
        pytest.skip("the temporary directory is inside the checkout")
    start = time.perf_counter()
    # from a copy of the sources: setuptools leaves build/ behind, whose stale files a later wheel would take
    source = shutil.copytree(H.ROOT, tmp_path / "source", ignore=_not_sources)
    _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--wheel-dir", tmp_path / "wheels", source],
         cwd=tmp_path)
    (wheel,) = (tmp_path / "wheels").glob("flexarm_fmu-*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
    assert {"flexarm_fmu/shim/fmu_shim.c", "flexarm_fmu/shim/fmi/fmi2Functions.h", "flexarm_fmu/shim/fmu_shim3.c",
            "flexarm_fmu/shim/shim_python.h", "flexarm_fmu/shim/fmi/fmi3Functions.h", "flexarm_fmu/fmi2_entry.py",
            "harness/reference/payload0_gauss-seidel.csv"} <= names
    venv.EnvBuilder(with_pip=False).create(tmp_path / "venv")
    python, bin_dir = tmp_path / "venv" / "bin" / "python", tmp_path / "venv" / "bin"
    _run([sys.executable, "-m", "pip", "--python", python, "install", "--quiet", "--no-compile", wheel], cwd=tmp_path)
    installed = time.perf_counter() - start
    work = tmp_path / "work"
    work.mkdir()
    where = json.loads(_run([python, "-c", "import json, flexarm, flexarm_fmu, harness; print(json.dumps("
                                           "[m.__file__ for m in (flexarm, flexarm_fmu, harness)]))"], cwd=work))
    assert all(path.startswith(str(tmp_path / "venv")) for path in where), where

    # The default cache of flexarm build --out dist, without the temporaries of builds running in other workers.
    shutil.copytree(H.CACHE, work / "dist" / "cache", ignore=shutil.ignore_patterns("*.tmp", "*.*.npz"))
    printed = _run([bin_dir / "flexarm", "build", "--out", "dist"], cwd=work)
    for name in ("FlexArmPlant.fmu", "RobustController.fmu", "FlexArmLoop.ssp"):
        assert (work / "dist" / name).is_file(), printed
    for name in ("FlexArmPlant.fmu", "RobustController.fmu"):
        assert validate_fmu(str(work / "dist" / name)) == [], name
    metrics = json.loads(_run([python, "-c", "import json; from harness.closed_loop import fmu_loop, loop_report; "
                                             "run = fmu_loop('dist/FlexArmPlant.fmu', 'dist/RobustController.fmu', "
                                             "stop_time=1.0); print(json.dumps(loop_report(run, 0.0)))"], cwd=work))
    total = time.perf_counter() - start
    print(f"\nwheel + fresh environment {installed:.1f} s; with flexarm build and 1.5 s of loop {total:.1f} s")
    assert metrics["completed"]
    assert metrics["tip_error_max_m"] < 1e-6  # the default build through its FMUs: model match (0.32 um over the window)
