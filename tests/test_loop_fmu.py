"""FlexArmLoop.fmu (plant and controller in one FMU container, Gauss-Seidel inside): validation, and the paper
scenario in fmpy, libcosim and the C host against the fmpy master's Gauss-Seidel run of the two FMUs."""
import json
import subprocess
import sys
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest

import fmuhelp as H
from harness.fmu_build import STEP_SIZE
from harness.closed_loop import fmu_loop

pytestmark = pytest.mark.fmu

TOLERANCE = 1e-9  # m, issue 14; measured 0.0 in every host (the same FMUs stepped in the same order)


@pytest.fixture(scope="module")
def gauss_seidel(regression_loop):
    """The fmpy master's Gauss-Seidel run of the two FMUs over the whole window: (time, tip, q)."""
    run = regression_loop("payload0_gauss-seidel")
    assert run.completed
    r = run.result
    return r["time"], np.stack([r["plant.tip_x"], r["plant.tip_y"]], axis=1), np.stack(
        [r[f"plant.q[{i}]"] for i in (1, 2, 3)], axis=1)


def test_loop_fmu_validates_and_declares_its_interface(loop_fmu):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(loop_fmu)) == []
    with zipfile.ZipFile(loop_fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
        platforms = {n.split("/")[n.split("/").index("binaries") + 1] for n in z.namelist()
                     if "binaries" in n.split("/")[:-2]}
    variables = {sv.get("name"): sv for sv in root.find("ModelVariables")}
    outputs = {n for n, sv in variables.items() if sv.get("causality") == "output"}
    assert outputs == {"tip_x", "tip_y", "tip_ref_x", "tip_ref_y", "q[1]", "q[2]", "q[3]", "w_tip[1]", "w_tip[2]",
                       "w_tip[3]"}
    parameters = {n for n, sv in variables.items() if sv.get("causality") == "parameter"}
    assert parameters == {"payload_mass", "Kp", "Kv", "time_offset"}
    assert variables["tip_x"].find("Real").get("unit") == "m" and variables["Kp"].find("Real").get("unit") == "1/s2"
    assert platforms == {"linux64"}


def test_loop_fmu_in_fmpy_matches_the_master(loop_fmu, gauss_seidel):
    from fmpy import simulate_fmu
    t, tip, q = gauss_seidel
    r = simulate_fmu(str(loop_fmu), output_interval=STEP_SIZE, output=["tip_x", "tip_y", "tip_ref_x", "tip_ref_y",
                                                                       "q[1]", "q[2]", "q[3]"])
    assert len(r) == len(t) and r["time"][-1] == pytest.approx(t[-1])
    diff = np.abs(np.stack([r["tip_x"], r["tip_y"]], axis=1) - tip).max()
    error = np.hypot(r["tip_x"] - r["tip_ref_x"], r["tip_y"] - r["tip_ref_y"]).max()
    print(f"\nFlexArmLoop.fmu in fmpy, whole window: |tip - master Gauss-Seidel| max {diff:.3g} m, tip error {error:.3g} m")
    assert diff < TOLERANCE
    assert np.abs(np.stack([r[f"q[{i}]"] for i in (1, 2, 3)], axis=1) - q).max() < TOLERANCE


def test_loop_fmu_parameters_reach_the_embedded_fmus(loop_fmu, built_fmus):
    """payload_mass = 5 kg and Kp = 100 on the loop FMU give the master's run with those values (1.5 s)."""
    from fmpy import simulate_fmu
    stop = -0.5 + 1.5
    r = simulate_fmu(str(loop_fmu), stop_time=stop, output_interval=STEP_SIZE, output=["tip_x", "tip_y"],
                     start_values={"payload_mass": 5.0, "Kp": 100.0})
    m = fmu_loop(built_fmus["plant"]["path"], built_fmus["controller"]["path"], payload_kg=5.0, stop_time=stop,
                 controller_start={"Kp": 100.0}).result
    assert np.abs(r["tip_x"] - m["plant.tip_x"]).max() < TOLERANCE
    assert np.abs(r["tip_y"] - m["plant.tip_y"]).max() < TOLERANCE


def test_loop_fmu_in_libcosim_matches_the_master(loop_fmu, gauss_seidel):
    pytest.importorskip("libcosimpy")
    t, tip, _ = gauss_seidel
    n = len(t) - 1
    code = f"""
import json
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimSlave import CosimLocalSlave
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimEnums import CosimVariableType
from libcosimpy.CosimLogging import log_output_level, CosimLogLevel
log_output_level(CosimLogLevel.ERROR)
ex = CosimExecution.from_step_size(step_size=1_000_000)
s = ex.add_local_slave(CosimLocalSlave(fmu_path={str(loop_fmu)!r}, instance_name="loop"))
vr = {{v.name.decode(): v.reference for v in ex.slave_variables(s)}}
ts = CosimObserver.create_time_series(buffer_size={n + 10})
ex.add_observer(ts)
for name in ("tip_x", "tip_y"):
    ts.start_time_series(s, vr[name], CosimVariableType.REAL)
out = {{"ok": bool(ex.simulate_until(target_time={n} * 1_000_000))}}
for name in ("tip_x", "tip_y"):
    out[name] = list(map(float, ts.time_series_real_samples(s, vr[name], 0, {n + 10})[2]))
print("RESULT" + json.dumps(out))
"""
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    out = json.loads(run.stdout.split("RESULT", 1)[1])
    assert out["ok"]
    cosim = np.stack([out["tip_x"], out["tip_y"]], axis=1)
    m = len(cosim)  # libcosim's time series drops the last sample
    assert m >= n - 1
    diff = np.abs(cosim - tip[:m]).max()
    print(f"\nFlexArmLoop.fmu in libcosim, whole window: |tip - master Gauss-Seidel| max {diff:.3g} m")
    assert diff < TOLERANCE


def test_loop_fmu_in_the_c_host_matches_the_master(loop_fmu, gauss_seidel, tmp_path):
    exe = H.compile_c_host(tmp_path / "host")
    loop_dir = H.copy_unzipped(loop_fmu, tmp_path / "loop")
    steps = 1000
    run = subprocess.run(["env", "-i", "PATH=/usr/bin:/bin", str(exe), "--loop", str(loop_dir), str(steps), "0.001",
                          "-0.5"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert f"OK {steps} steps" in run.stdout
    final = np.array([float(v) for v in run.stdout.split("FINAL")[1].split()[:5]])
    t, tip, q = gauss_seidel
    expected = np.concatenate([q[steps], tip[steps]])
    assert t[steps] == pytest.approx(-0.5 + steps * 1e-3)
    assert np.abs(final - expected).max() < TOLERANCE, (final, expected)
