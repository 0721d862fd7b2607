"""Portable FMUs (``flexarm build --portable``) where they were not built: the building interpreter, its venv,
the checkout and the system Python hidden (a mount namespace with tmpfs over those folders, /dev/null over the
python executables), in a host with no Python (the C hosts), in a Python host of another version with a
numpy of another major version, and in the building Python, bit-identical to the lean FMUs (whose kernels numba
compiles for this machine's CPU; the portable FMUs' are compiled ahead of time for the x86-64 baseline)."""
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest
from filelock import FileLock

import fmuhelp as H
from harness.fmu_build.aot import AOT_FILE
from harness.fmu_build.portable import PRUNED_PACKAGES, PYTHON_HOME

pytestmark = pytest.mark.fmu

N_STEPS = 1000  # 1 s of closed loop at 1 ms from -0.5 s
OTHER_PYTHON = Path.home() / ".pyenv" / "versions" / "3.12.1" / "bin" / "python3.12"
# the other host's packages: fmpy 0.3.32 needs numpy 2, so the numpy-1 host takes the newest fmpy that runs on it
OTHER_HOST_PACKAGES = ("fmpy==0.3.22", "numpy==1.26.4")
HOST_SCRIPT = Path(__file__).parent / "fmu_host" / "fmpy_host.py"


def hidden_paths() -> list[Path]:
    """What a machine without this build has not: the building interpreter, the venv, the checkout and the
    system Python's libraries."""
    candidates = [Path(sys.base_prefix), Path(sys.prefix), H.ROOT, *Path("/usr/lib").glob("python3*"),
                  *Path("/usr/local/lib").glob("python3*")]
    found = {p.resolve() for p in candidates if p.is_dir()}
    return sorted(p for p in found if not any(q in p.parents for q in found))  # a hidden folder hides its own


def run_hidden(command: list[str], hide: list[Path], env: dict | None = None, timeout: float = 300):
    """``command`` in a mount namespace where every folder of ``hide`` is an empty tmpfs and the system's
    python executables are /dev/null (root and unshare needed; the test is skipped without them)."""
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        pytest.skip("hiding the build environment needs root and unshare (a mount namespace)")
    probe = subprocess.run(["unshare", "-m", "true"], capture_output=True, text=True)
    if probe.returncode:
        pytest.skip(f"unshare -m does not work here: {probe.stderr.strip()}")
    mounts = [f"mount -t tmpfs none '{p}'" for p in hide]
    mounts += [f"mount --bind /dev/null '{p}'" for p in sorted(Path("/usr/bin").glob("python3*")) if p.is_file()]
    script = " && ".join(mounts + ['exec "$@"'])
    return subprocess.run(["unshare", "-m", "sh", "-c", script, "hidden", *command], capture_output=True,
                          text=True, timeout=timeout, env=env)


@pytest.fixture(scope="module")
def lean_loop(built_fmus):
    """The fmpy Gauss-Seidel loop of the lean FMUs (the session build) over N_STEPS (``fmuhelp.closed_loop``)."""
    return H.closed_loop(built_fmus["plant"]["path"], built_fmus["controller"]["path"], N_STEPS)


@pytest.fixture(scope="module")
def lean_final(lean_loop):
    """Final q[1..3], tip of ``lean_loop``."""
    return np.array(list(lean_loop["q"][-1, :3]) + list(lean_loop["tip"][-1]))


def _final(stdout: str) -> np.ndarray:
    return np.array([float(v) for v in stdout.split("FINAL")[1].split()[:5]])


def test_portable_fmus_carry_what_they_run_and_nothing_of_the_build_machine(portable_fmus):
    """The bundle: libpython, the standard library and the imported packages; no numba or llvmlite (the kernels
    are the vendored library's ahead-of-time module, numba's caches are left out), no tests, headers, stubs,
    unused scipy subpackages or the standard library's database, TLS and terminal modules and their libraries;
    no path of the building machine (the lean FMU's site_dirs.txt is gone)."""
    for role in ("plant", "controller"):
        with zipfile.ZipFile(portable_fmus[role]["path"]) as z:
            names = z.namelist()
            size = os.path.getsize(portable_fmus[role]["path"])
        print(f"\n{role}: {size / 1e6:.1f} MB zipped, {len(names)} files")
        site = f"{PYTHON_HOME}/lib/python{sys.version_info[0]}.{sys.version_info[1]}/site-packages"
        assert f"{PYTHON_HOME}/lib/{sysconfig.get_config_var('INSTSONAME')}" in names
        for package in ("numpy", "scipy"):
            assert f"{site}/{package}/__init__.py" in names, package
        assert not [n for n in names if re.search(r"numba|llvmlite|\.nb[ic]$", n) and "/_examples/numba/" not in n]
        library = portable_fmus[role]["package"]
        assert f"resources/{library}/{AOT_FILE}" in names
        assert not [n for n in names if "/tests/" in n or n.endswith((".h", ".pyi", ".pxd", ".c"))]
        left_out = r"/(_sqlite3|_ssl|readline|_curses)\.|/lib(sqlite3|ssl|readline)\.so"
        assert not [n for n in names if re.search(left_out, n)]
        for package in PRUNED_PACKAGES:
            subpackages = {n.split("/")[len(site.split("/")) + 1] for n in names if n.startswith(f"{site}/{package}/")
                           and n.count("/") > len(site.split("/")) + 1}
            assert "linalg" in subpackages and "sparse" not in subpackages and "signal" not in subpackages, subpackages
        assert "resources/site_dirs.txt" not in names
        assert "resources/requirements.txt" in names
        with zipfile.ZipFile(portable_fmus[role]["path"]) as z:
            config = z.read("resources/build.json").decode()
        assert sys.prefix not in config and str(H.ROOT) not in config


def test_portable_kernels_are_compiled_for_the_x86_64_baseline(portable_fmus, tmp_path):
    """The ahead-of-time module has no VEX-encoded instruction (AVX, AVX2, FMA: every mnemonic starting with v
    but verr/verw), so the FMU runs on any x86-64 CPU."""
    objdump = shutil.which("objdump")
    if objdump is None:
        pytest.skip("no objdump")
    with zipfile.ZipFile(portable_fmus["plant"]["path"]) as z:
        module = tmp_path / AOT_FILE
        module.write_bytes(z.read(f"resources/{portable_fmus['plant']['package']}/{AOT_FILE}"))
    code = subprocess.run([objdump, "-d", "--no-show-raw-insn", str(module)], capture_output=True, text=True,
                          check=True).stdout
    mnemonics = re.findall(r"^\s+[0-9a-f]+:\s+(\S+)", code, re.MULTILINE)
    assert len(mnemonics) > 1000 and any(m.startswith("mulsd") for m in mnemonics), len(mnemonics)
    assert not [m for m in mnemonics if m.startswith("v") and m not in ("verr", "verw")]


def test_portable_pair_in_the_building_python_equals_the_lean_pair_at_every_step(portable_fmus, lean_loop):
    """fmpy in this process on the portable pair: joint states, torques and tip at every step are the lean pair's
    bit for bit (kernels compiled ahead of time for the x86-64 baseline against numba's for this CPU)."""
    r = H.closed_loop(portable_fmus["plant"]["path"], portable_fmus["controller"]["path"], N_STEPS)
    for key in ("q", "tau", "tip"):
        assert np.array_equal(r[key], lean_loop[key]), (key, np.abs(r[key] - lean_loop[key]).max())


def test_c_host_runs_the_portable_pair_with_the_build_environment_hidden(portable_fmus, lean_final, tmp_path):
    """No Python in the host, none on the (visible) machine: the loop equals the lean FMUs' fmpy loop bit for bit."""
    exe = H.compile_c_host(tmp_path / "host")
    plant = H.copy_unzipped(portable_fmus["plant"]["path"], tmp_path / "plant")
    ctrl = H.copy_unzipped(portable_fmus["controller"]["path"], tmp_path / "ctrl")
    run = run_hidden(["env", "-i", "PATH=/usr/bin:/bin", str(exe), str(plant), str(ctrl), str(N_STEPS), "0.001",
                      "-0.5"], hidden_paths())
    assert run.returncode == 0, run.stdout + run.stderr
    assert f"OK {N_STEPS} steps" in run.stdout
    assert np.array_equal(_final(run.stdout), lean_final), (_final(run.stdout), lean_final)


def test_c_host_runs_the_portable_loop_fmu_with_the_build_environment_hidden(portable_fmus, lean_final, tmp_path):
    """FlexArmLoop.fmu of portable FMUs (the container's C runtime loads their proxies): the same loop."""
    exe = H.compile_c_host(tmp_path / "host")
    loop = H.copy_unzipped(portable_fmus["loop"], tmp_path / "loop")
    run = run_hidden(["env", "-i", "PATH=/usr/bin:/bin", str(exe), "--loop", str(loop), str(N_STEPS), "0.001",
                      "-0.5"], hidden_paths())
    assert run.returncode == 0, run.stdout + run.stderr
    assert np.array_equal(_final(run.stdout), lean_final), (_final(run.stdout), lean_final)


@pytest.fixture(scope="module")
def other_python(tmp_path_factory):
    """A venv of Python 3.12 with fmpy and numpy 1 (the build's numpy is 2), kept in the user's cache."""
    if not OTHER_PYTHON.is_file():
        pytest.skip(f"{OTHER_PYTHON} is not installed (pyenv 3.12.1)")
    venv = Path.home() / ".cache" / "flexarm-fmu" / ("host-py312-" + "-".join(OTHER_HOST_PACKAGES).replace("==", ""))
    python = venv / "bin" / "python"
    venv.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(f"{venv}.lock"):  # the test workers share it
        if not (venv / ".installed").is_file():
            shutil.rmtree(venv, ignore_errors=True)
            subprocess.run([str(OTHER_PYTHON), "-m", "venv", str(venv)], check=True)
            install = subprocess.run([str(python), "-m", "pip", "install", "--quiet", *OTHER_HOST_PACKAGES],
                                     capture_output=True, text=True)
            if install.returncode:
                shutil.rmtree(venv)
                pytest.skip(f"cannot install {OTHER_HOST_PACKAGES} for Python 3.12: {install.stderr.strip()[-300:]}")
            (venv / ".installed").touch()
    return python


def test_python_312_host_with_numpy_1_runs_the_portable_pair_hidden(portable_fmus, lean_final, other_python, tmp_path):
    """fmpy on Python 3.12 with numpy 1.26 imported: the FMUs' Python 3.11 and numpy 2 run beside it, in their
    own processes; the build's interpreter, venv and checkout are hidden. The loop equals the lean one exactly."""
    plant = H.copy_unzipped(portable_fmus["plant"]["path"], tmp_path / "plant")
    ctrl = H.copy_unzipped(portable_fmus["controller"]["path"], tmp_path / "ctrl")
    host_script = tmp_path / HOST_SCRIPT.name
    shutil.copyfile(HOST_SCRIPT, host_script)
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    run = run_hidden([str(other_python), str(host_script), str(plant), str(ctrl), str(N_STEPS), "0.001", "-0.5"],
                     hidden_paths(), env=env)
    assert run.returncode == 0, run.stdout + run.stderr
    report = json.loads(run.stdout.strip().splitlines()[-1])
    assert report["python"].startswith("3.12") and report["numpy"].startswith("1."), report
    assert np.array_equal(np.array(report["final"]), lean_final), (report, lean_final)


def _children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def test_a_dead_runtime_gives_an_error_with_its_cause_and_the_host_goes_on(portable_fmus):
    """The runtime process killed under a running instance: the next call returns fmi2Error with a log line
    naming the signal, later calls too, and freeing the instance returns; the host process is unharmed."""
    before = set(_children(os.getpid()))
    P, pv, _ = H.slave(portable_fmus["plant"]["path"], "plant")
    H.init(P, -0.5, 1.0)
    P.doStep(-0.5, 1e-3)
    runtimes = set(_children(os.getpid())) - before
    assert len(runtimes) == 1, runtimes
    os.kill(runtimes.pop(), signal.SIGKILL)
    H.LOG.clear()
    for _ in range(2):
        with pytest.raises(Exception, match="fmi2DoStep failed with status 3"):
            P.doStep(-0.499, 1e-3)
    messages = [m for *_, m in H.LOG]
    assert any("runtime process" in m and "killed by signal 9" in m for m in messages), messages
    assert any("ended earlier" in m for m in messages), messages
    P.freeInstance()


def test_lean_fmu_names_the_missing_module_with_an_error_in_a_host_without_the_packages(built_fmus, tmp_path):
    """A lean FMU where the build's interpreter is there but its venv is not (numpy, numba, scipy missing): one
    fmi2Error line naming the module and what to install instead of pythonfmu's fatal traceback; the host exits
    normally."""
    exe = H.compile_c_host(tmp_path / "host")
    plant = H.copy_unzipped(built_fmus["plant"]["path"], tmp_path / "plant")
    ctrl = H.copy_unzipped(built_fmus["controller"]["path"], tmp_path / "ctrl")
    run = run_hidden(["env", "-i", "PATH=/usr/bin:/bin", str(exe), str(plant), str(ctrl), "10", "0.001", "-0.5"],
                     [Path(sys.prefix).resolve()])
    assert run.returncode == 1, run.stdout + run.stderr  # the host's own exit after fmi2Instantiate returned NULL
    logs = [line for line in run.stdout.splitlines() if line.startswith("  [log plant")]
    assert len(logs) == 1, run.stdout
    expected = (re.escape(f"  [log plant status=3 logStatusError] fmi2Instantiate: the host's Python "
                          f"{sys.version.split()[0]} has no module '") + "(numba|numpy|scipy)" +
                re.escape("', which this FMU needs: install the packages of resources/requirements.txt (built with "
                          f"Python {sys.version_info[0]}.{sys.version_info[1]}), or build the FMU with `flexarm build "
                          "--portable`, which carries its own Python"))
    assert re.fullmatch(expected, logs[0]), logs[0]


def test_lean_fmu_refuses_a_python_host_of_another_version_with_an_error(built_fmus, other_python, tmp_path):
    """The lean FMU's binary is compiled against the build's Python ABI: in a Python 3.12 host it refuses to
    instantiate with an fmi2Error saying so (and what to do) instead of running on the wrong structures."""
    plant = H.copy_unzipped(built_fmus["plant"]["path"], tmp_path / "plant")
    code = ("import sys\nfrom fmpy import read_model_description\nfrom fmpy.fmi2 import FMU2Slave\n"
            "md = read_model_description(sys.argv[1])\n"
            "s = FMU2Slave(guid=md.guid, unzipDirectory=sys.argv[1], modelIdentifier=md.coSimulation.modelIdentifier,"
            " instanceName='plant')\n"
            "try:\n    s.instantiate(loggingOn=True)\nexcept Exception as e:\n    print('REFUSED', e)\n")
    run = subprocess.run([str(other_python), "-c", code, str(plant)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "REFUSED" in run.stdout, run.stdout + run.stderr
    assert (f"this FMU was built for Python {sys.version_info[0]}.{sys.version_info[1]} and the host runs Python 3.12"
            in run.stdout + run.stderr), run.stdout + run.stderr


def test_c_host_runs_the_portable_fmi3_pair_hidden_and_refuses_bad_input(portable_fmi3_fmus, lean_final, tmp_path):
    """tests/fmu_host/host3.c (no Python) on the portable FMI 3.0 FMUs with the build environment hidden: the loop
    equals the lean FMI 2.0 loop bit for bit, and the bad inputs the in-process shim refuses are refused through
    the proxy alike (fmi3Error, logged with the function named), the next step succeeding."""
    exe = H.compile_c_host(tmp_path / "host3", fmi=3)
    plant = H.copy_unzipped(portable_fmi3_fmus["plant"]["path"], tmp_path / "plant3")
    ctrl = H.copy_unzipped(portable_fmi3_fmus["controller"]["path"], tmp_path / "ctrl3")
    run = run_hidden(["env", "-i", "PATH=/usr/bin:/bin", str(exe), str(plant), str(ctrl), str(N_STEPS), "0.001",
                      "-0.5", "--bad"], hidden_paths())
    assert run.returncode == 0, run.stdout + run.stderr
    assert np.array_equal(_final(run.stdout), lean_final), (_final(run.stdout), lean_final)
    statuses = dict(line.split()[1:] for line in run.stdout.splitlines() if line.startswith("BAD "))
    assert set(statuses.values()) == {"status=3"} and len(statuses) == 7, run.stdout
    assert "AFTER status=0" in run.stdout, run.stdout
    for function in ("fmi3GetFloat64", "fmi3SetFMUState", "fmi3GetFloat32", "fmi3DoStep"):
        assert any(line.startswith("  [log plant status=3 logStatusError] " + function)
                   for line in run.stdout.splitlines()), (function, run.stdout)


def test_python_312_host_runs_the_portable_fmi3_pair_hidden(portable_fmi3_fmus, lean_final, other_python, tmp_path):
    """fmpy 0.3.22 on Python 3.12 (numpy 1.26) runs the portable FMI 3.0 pair with the build environment hidden."""
    plant = H.copy_unzipped(portable_fmi3_fmus["plant"]["path"], tmp_path / "plant3")
    ctrl = H.copy_unzipped(portable_fmi3_fmus["controller"]["path"], tmp_path / "ctrl3")
    code = f"""
import json, sys
from fmpy import read_model_description
from fmpy.fmi3 import FMU3Slave
def load(d, name):
    md = read_model_description(d)
    s = FMU3Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    s.instantiate()
    s.enterInitializationMode(startTime=-0.5)
    s.exitInitializationMode()
    return s, {{v.name: v.valueReference for v in md.modelVariables}}
P, pv = load(sys.argv[1], "plant"); C, cv = load(sys.argv[2], "controller")
state = ["q[1]", "q[2]", "q[3]", "dq[1]", "dq[2]", "dq[3]"]; tau = ["tau[1]", "tau[2]", "tau[3]"]
for k in range({N_STEPS}):
    C.setFloat64([cv[n] for n in state], P.getFloat64([pv[n] for n in state]))
    P.setFloat64([pv[n] for n in tau], C.getFloat64([cv[n] for n in tau]))
    P.doStep(-0.5 + k * 1e-3, 1e-3); C.doStep(-0.5 + k * 1e-3, 1e-3)
print(json.dumps(P.getFloat64([pv[n] for n in state[:3] + ["tip_x", "tip_y"]])))
"""
    script = tmp_path / "host3.py"
    script.write_text(code)
    run = run_hidden([str(other_python), str(script), str(plant), str(ctrl)], hidden_paths(),
                     env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)})
    assert run.returncode == 0, run.stdout + run.stderr
    assert np.array_equal(np.array(json.loads(run.stdout.strip().splitlines()[-1])), lean_final)


def test_lean_fmi3_fmu_names_the_missing_module_instead_of_crashing_the_host(fmi3_fmus, tmp_path):
    """pythonfmu3 0.3.4 crashes the host (SIGSEGV) when the slave module fails to import; the FMI 3.0 shim
    imports it first: with the build's venv hidden the C host gets one fmi3Error naming the module, and exits
    normally after fmi3InstantiateCoSimulation returned NULL."""
    exe = H.compile_c_host(tmp_path / "host3", fmi=3)
    plant = H.copy_unzipped(fmi3_fmus["plant"]["path"], tmp_path / "plant3")
    ctrl = H.copy_unzipped(fmi3_fmus["controller"]["path"], tmp_path / "ctrl3")
    run = run_hidden(["env", "-i", "PATH=/usr/bin:/bin", str(exe), str(plant), str(ctrl), "10", "0.001", "-0.5"],
                     [Path(sys.prefix).resolve()])
    assert run.returncode == 1, run.stdout + run.stderr
    logs = [line for line in run.stdout.splitlines() if line.startswith("  [log plant")]
    assert len(logs) == 1 and re.fullmatch(
        re.escape("  [log plant status=3 logStatusError] fmi3InstantiateCoSimulation: the slave cannot be imported "
                  "in the host's Python (ModuleNotFoundError: No module named '") + "(numba|numpy|scipy)'" +
        re.escape("): install the packages of resources/requirements.txt (built with Python "
                  f"{sys.version_info[0]}.{sys.version_info[1]}), or build the FMU with `flexarm build --portable`, "
                  "which carries its own Python"), logs[0]), run.stdout
