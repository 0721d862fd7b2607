"""Non-fmpy hosts: a C master (no Python in the host, empty environment) and libcosim (Jacobi)."""
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import fmuhelp as H

pytestmark = pytest.mark.fmu

N_HOST = 1000  # 1 s of closed loop at 1 ms
BAD_INPUT = ("null-instance", "null-array", "nvalues", "unknown-state", "freed-state", "float32", "dostep-null")


@pytest.fixture(scope="module")
def fmpy_final(built_fmus):
    """Final q and tip of the fmpy Gauss-Seidel loop (FMI 2.0 FMUs) over the C hosts' N_HOST steps from -0.5 s."""
    r = H.closed_loop(built_fmus["plant"]["path"], built_fmus["controller"]["path"], N_HOST)
    return np.array(list(r["q"][-1, :3]) + list(r["tip"][-1]))


def _run_c_host(exe, plant, ctrl, *extra):
    """The C host in an empty environment (no Python, no LD_PRELOAD): (completed process, wall s, FINAL values)."""
    t = time.perf_counter()
    run = subprocess.run(["env", "-i", "PATH=/usr/bin:/bin", str(exe), str(plant), str(ctrl), str(N_HOST), "0.001",
                          "-0.5", *extra], capture_output=True, text=True, timeout=120)
    wall = time.perf_counter() - t
    assert run.returncode == 0, run.stdout + run.stderr
    assert f"OK {N_HOST} steps" in run.stdout
    return run, wall, np.array([float(v) for v in run.stdout.split("FINAL")[1].split()[:5]])


def test_c_host_closed_loop(built_fmus, fmpy_final, tmp_path):
    exe = H.compile_c_host(tmp_path / "host")
    plant = H.copy_unzipped(built_fmus["plant"]["path"], tmp_path / "plant")
    ctrl = H.copy_unzipped(built_fmus["controller"]["path"], tmp_path / "ctrl")
    run, wall, final = _run_c_host(exe, plant, ctrl)
    print(f"\nC host (env -i): {N_HOST} steps in {wall:.2f} s (process incl. start-up); final {final}")
    assert np.abs(final - fmpy_final).max() < 1e-12, (final, fmpy_final)


def test_c_host_fmi3_closed_loop_and_bad_input(fmi3_fmus, fmpy_final, tmp_path):
    """The FMI 3.0 FMUs in the C host tests/fmu_host/host3.c: their binaries/x86_64-linux/<id>.so is the libpython
    shim (flexarm_fmu/shim/fmu_shim3.c), so a host without Python loads them; the Gauss-Seidel loop equals the
    fmpy FMI 2.0 loop (measured: bit-identical; bound 1e-12 as for FMI 2.0) and the process exits 0 (the shim
    orders pythonfmu3's teardown; 20 of 20 runs by hand). Then bad input through the C API to the plant. With
    pythonfmu3's own binary (libpython preloaded, checked by hand) a NULL instance, a NULL array, an unknown
    and a freed FMU state and NULL fmi3DoStep outputs each segfault the host, fmi3GetFloat32 (not implemented)
    aborts it (C++ exception through the C API), and nValues = 8 for 6 value references returns fmi3OK with
    two values that do not exist. Through the shim each returns fmi3Error (3), logged with the function named
    (but for the NULL instance: no logger to reach), and the next step succeeds."""
    exe = H.compile_c_host(tmp_path / "host3", fmi=3)
    plant = H.copy_unzipped(fmi3_fmus["plant"]["path"], tmp_path / "plant3")
    ctrl = H.copy_unzipped(fmi3_fmus["controller"]["path"], tmp_path / "ctrl3")
    run, wall, final = _run_c_host(exe, plant, ctrl, "--bad")
    print(f"\nFMI 3.0 C host (env -i): {N_HOST} steps + bad input in {wall:.2f} s (process incl. start-up)")
    assert np.abs(final - fmpy_final).max() < 1e-12, (final, fmpy_final)
    statuses = dict(line.split()[1:] for line in run.stdout.splitlines() if line.startswith("BAD "))
    assert statuses == {case: "status=3" for case in BAD_INPUT}, run.stdout
    assert "AFTER status=0" in run.stdout, run.stdout
    for function in ("fmi3GetFloat64", "fmi3SetFMUState", "fmi3GetFloat32", "fmi3DoStep"):
        assert any(line.startswith("  [log plant status=3 logStatusError] " + function)
                   for line in run.stdout.splitlines()), (function, run.stdout)


def _max_rms(error):
    return float(error.max()), float(np.sqrt(np.mean(error**2)))


def test_libcosim_runs_the_paper_scenario_like_the_in_process_loop(libcosim_pair, regression_loop):
    """libcosim (C++ master, fixed-step Jacobi) runs the paper scenario (Mp = 0 and 5 kg, the whole window,
    1 ms). It reads tau after the step, before q, dq are set: measurement_time tells the controller they are one
    step old, and it predicts the joint state. libcosim's clock starts at 0,
    the trajectory at the experiment's start. Issue 14's targets: at 0 kg the tip
    within 10 um of its reference (1.295 mm without the prediction), at 5 kg no worse than the uncompensated
    Jacobi loop (51.19 mm). Its tip-error figures agree with flexarm.simulate's in-process loop to round-off
    when both couple the same way (Jacobi with the same compensation), and the exact tip agrees with the
    project's fmpy master in Jacobi order to round-off (Mp = 0)."""
    pytest.importorskip("libcosimpy")
    from flexarm.control_law import ControllerSettings
    from flexarm.params import PAPER_ARM
    from flexarm.simulate import simulate_closed_loop
    from flexarm.trajectory import load_trajectory

    nominal = H.NOMINAL
    traj = load_trajectory(H.paper_trajectory_file(), expected_arm=nominal)
    n = len(traj.times) - 1
    t = time.perf_counter()
    with ThreadPoolExecutor(max_workers=1) as pool:  # libcosim's subprocess runs while the references compute
        pending = pool.submit(lambda: {payload: libcosim_pair(payload) for payload in (0.0, 5.0)})
        references = {payload: {name: simulate_closed_loop(PAPER_ARM, nominal, traj, ControllerSettings(),
                                                           payload=payload, coupling=coupling,
                                                           compensate_delay=compensate)
                                for name, coupling, compensate in (("compensated", "jacobi", True),
                                                                   ("jacobi", "jacobi", False),
                                                                   ("gauss-seidel", "gauss-seidel", False))}
                      for payload in (0.0, 5.0)}
        cosim = pending.result()
    wall = time.perf_counter() - t
    lines = [f"libcosim: 2 runs of {n} steps and the in-process references in {wall:.1f} s"]
    for payload, run in cosim.items():
        assert run["ok"]
        tip = np.stack([run["tip_x"], run["tip_y"]], axis=1)
        m = len(tip)  # its samples k h from libcosim's 0, k = 0 .. n
        assert m == n + 1
        loops = references[payload]
        cosim_max, cosim_rms = _max_rms(np.linalg.norm(tip - loops["compensated"].tip_desired[:m], axis=1))
        figures = {name: _max_rms(loop.tip_error[:m]) for name, loop in loops.items()}
        lines.append(f"Mp = {payload:g} kg: tip error max / rms: libcosim {cosim_max:.4g} / {cosim_rms:.4g} m, "
                     + ", ".join(f"in-process {name} {mx:.4g} / {rms:.4g} m" for name, (mx, rms) in figures.items())
                     + f"; |tip libcosim - in-process compensated| max "
                       f"{np.abs(tip - loops['compensated'].tip[:m]).max():.3g} m")
        comp_max, comp_rms = figures["compensated"]
        # same law, same coupling and compensation, both plants start undeformed: the figures agree to round-off
        # (measured: max 2.9e-15 m apart at 0 kg, 9e-9 of it; tips 4e-14 m apart); bound 10x the round-off
        assert abs(cosim_max - comp_max) <= max(1e-9 * comp_max, 3e-14)
        assert abs(cosim_rms - comp_rms) <= max(1e-9 * comp_rms, 3e-14)
        assert cosim_max <= figures["jacobi"][0]  # no worse than without the prediction (5 kg: 51.19 mm)
        if payload == 0.0:
            assert cosim_max < 10e-6  # issue 14's target; measured 0.315 um (Gauss-Seidel: 0.315 um)
            master = regression_loop("payload0_jacobi")
            assert master.completed
            master_tip = np.stack([master.result["plant.tip_x"], master.result["plant.tip_y"]], axis=1)[:m]
            diff = np.abs(tip - master_tip).max()
            lines.append(f"|tip libcosim - fmpy master Jacobi| max {diff:.3g} m")
            assert diff < 1e-12  # measured 3.2e-14 m
    print("\n" + "\n".join(lines))
