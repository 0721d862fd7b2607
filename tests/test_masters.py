"""Every FMI master that installs here, at its default settings with nothing set but the plant's payload,
gives the closed loop of the fmpy master's Gauss-Seidel run of the same FMUs over the whole window.

The masters differ in start time (0 or the DefaultExperiment's -0.5 s), in when they hand the plant's outputs
to the controller (Gauss-Seidel, sequential container: the same instant; Jacobi order, libcosim, Ecos,
parallel container: one step old), in reading the outputs twice (Ecos, the parallel container) and in how
they apply parameters (Ecos: named parameter sets only). Samples are compared by index: sample k of every run
is k steps into the window, whatever the master's clock says.
"""
import subprocess

import numpy as np
import pytest

import fmuhelp as H
from harness import masters
from harness.fmu_build import STEP_SIZE
from harness.closed_loop import fmu_loop
from harness.ssp import write_ssp

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

# m, every master alike: the target. Measured (this build: the paper's linear plant): 0 to 5e-15 m for the
# masters that hand over outputs of the same instant; for those one step behind 1.25e-10 m at 0 kg and
# 5.39e-6 m at 5 kg, what the one-step prediction on the nominal model, which lacks the payload, misses.
TOLERANCE = 10e-6
PAYLOADS = (0.0, 5.0)


def _ecos():
    try:
        import ecospy  # noqa: F401
    except Exception as exc:  # OSError without Debian's libtbb12, ImportError without the package
        pytest.skip(f"Ecos (ecospy) cannot be imported here: {type(exc).__name__}: {exc}")


def _tip(run):
    return np.stack([run.result["plant.tip_x"], run.result["plant.tip_y"]], axis=1)


def _fmpy(coupling):
    def run(fmus, payload, **_):
        return _tip(fmu_loop(fmus["plant"]["path"], fmus["controller"]["path"], payload_kg=payload, coupling=coupling))
    return run


def _regression_run(coupling):
    """The FMI 2.0 pair's run in harness.regress's scenario of that payload and coupling (the session's)."""
    return lambda fmus, payload, regression_loop, **_: _tip(regression_loop(f"payload{payload:g}_{coupling}"))


def _runner(function, needs=None):
    def run(fmus, payload, **files):
        if needs:
            needs()
        out = function(fmus, payload, **files)
        assert out["ok"], out["log"]
        return np.stack([out["tip_x"], out["tip_y"]], axis=1)
    return run


def _c_host(fmi):
    def run(fmus, payload, tmp, **_):
        exe = H.compile_c_host(tmp / f"host{fmi}", fmi=fmi)
        n = round(13.0 / STEP_SIZE)
        run = subprocess.run(["env", "-i", "PATH=/usr/bin:/bin", str(exe), H.extract(fmus["plant"]["path"]),
                              H.extract(fmus["controller"]["path"]), str(n), repr(STEP_SIZE), "0.0", repr(payload)],
                             capture_output=True, text=True, timeout=600)
        assert run.returncode == 0 and f"OK {n} steps" in run.stdout, run.stdout[-2000:] + run.stderr[-2000:]
        final = [float(v) for v in run.stdout.split("FINAL")[1].split()[:5]]
        return np.array([final[3:5]])  # the tip after the last step, compared with the reference's last sample
    return run


def _pair(function):
    return lambda fmus, payload, **_: function(fmus["plant"]["path"], fmus["controller"]["path"], payload)


MASTERS = {  # name: (FMI version, run(fmus, payload, loop=, ssp=, tmp=, the session runs) -> tip samples)
    "fmpy Jacobi": (2, _regression_run("jacobi")),
    "libcosim, the pair": (2, _runner(lambda fmus, payload, libcosim_pair, **_: libcosim_pair(payload))),
    "libcosim, FlexArmLoop.ssp": (2, _runner(lambda fmus, payload, ssp, **_: masters.run_libcosim_ssp(ssp))),
    "container, sequential": (2, _runner(_pair(lambda p, c, m: masters.run_container(p, c, m, sequential=True)))),
    "container, parallel": (2, _runner(_pair(lambda p, c, m: masters.run_container(p, c, m, sequential=False)))),
    "Ecos, the pair": (2, _runner(_pair(masters.run_ecos_pair), _ecos)),
    "Ecos, FlexArmLoop.ssp": (2, _runner(lambda fmus, payload, ssp, **_: masters.run_ecos_ssp(ssp), _ecos)),
    "Ecos, FlexArmLoop.fmu": (2, _runner(lambda fmus, payload, loop, **_: masters.run_ecos_loop(loop, payload),
                                         _ecos)),
    "C host from 0": (2, _c_host(2)),
    "fmpy Gauss-Seidel, FMI 3.0": (3, _fmpy("gauss-seidel")),
    "fmpy Jacobi, FMI 3.0": (3, _fmpy("jacobi")),
    "container, sequential, FMI 3.0": (3, _runner(_pair(lambda p, c, m: masters.run_container(
        p, c, m, sequential=True, fmi=3)))),
    "container, parallel, FMI 3.0": (3, _runner(_pair(lambda p, c, m: masters.run_container(
        p, c, m, sequential=False, fmi=3)))),
    "Ecos, the pair, FMI 3.0": (3, _runner(_pair(masters.run_ecos_pair), _ecos)),
    "C host from 0, FMI 3.0": (3, _c_host(3)),
}


@pytest.fixture(scope="module")
def gauss_seidel(built_fmus, regression_loop):
    """The fmpy master's Gauss-Seidel run of the FMI 2.0 pair from the DefaultExperiment start, per payload."""
    return {payload: _regression_run("gauss-seidel")(built_fmus, payload, regression_loop) for payload in PAYLOADS}


# every master at 5 kg, where the masters one step behind differ most (and an .ssp must apply its payload); at
# 0 kg the FMI 2.0 pairs and the loop FMU (the FMI 3.0 slaves are the FMI 2.0 slaves behind an adapter, an .ssp
# is its pair under the same master, and the suite's time is bounded)
CASES = [(master, payload) for master, (fmi, _) in MASTERS.items() for payload in PAYLOADS
         if payload == 5.0 or (fmi == 2 and ".ssp" not in master)]


@pytest.mark.parametrize("master, payload", CASES)
def test_master_at_its_defaults_gives_the_gauss_seidel_loop(master, payload, built_fmus, fmi3_fmus, loop_fmu,
                                                            gauss_seidel, regression_loop, libcosim_pair, tmp_path):
    fmi, run = MASTERS[master]
    fmus = built_fmus if fmi == 2 else fmi3_fmus
    ssp = write_ssp(built_fmus["plant"]["path"], built_fmus["controller"]["path"], tmp_path / "FlexArmLoop.ssp",
                    parameters={"payload_mass": payload})
    tip = run(fmus, payload, loop=loop_fmu, ssp=ssp, tmp=tmp_path, regression_loop=regression_loop,
              libcosim_pair=libcosim_pair)
    reference = gauss_seidel[payload]
    if len(tip) == 1:  # the C hosts print the final tip only
        reference = reference[-1:]
    assert tip.shape == reference.shape, (tip.shape, reference.shape)
    difference = np.abs(tip - reference).max()
    print(f"\n{master}, {payload:g} kg: |tip - fmpy Gauss-Seidel| max {difference:.3g} m over {len(tip)} samples")
    assert difference < TOLERANCE
