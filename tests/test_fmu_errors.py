"""Bad inputs and parameters: the most specific FMI status, a log message naming variable and value, no crash."""
import json
import math

import numpy as np
import pytest

import fmuhelp as H

pytestmark = pytest.mark.fmu

OK, WARNING, DISCARD, ERROR = 0, 1, 2, 3


def _plant(built_fmus, name, initialise=True):
    P, pv, _ = H.slave(built_fmus["plant"]["path"], name)
    if initialise:
        H.init(P, -0.5)
    return P, pv


def _logged(mark, *needles):
    text = "\n".join(m for _, _, _, m in H.messages(mark))
    return all(n in text for n in needles), text


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_tau_fails_the_step(built_fmus, value):
    P, pv = _plant(built_fmus, f"tau-{value}")
    before = P.getReal([pv["q[1]"]])
    mark = len(H.LOG)
    P.setReal([pv["tau[2]"]], [value])
    status, _ = H.call_status(P.doStep, -0.5, 1e-3)
    assert status == ERROR
    ok, text = _logged(mark, "tau[2]", repr(value))
    assert ok, text
    assert P.getReal([pv["q[1]"]]) == before
    P.freeInstance()


@pytest.mark.parametrize("h", [-1e-3, 0.0, math.nan])
def test_bad_communication_step(built_fmus, h):
    for fmu in ("plant", "controller"):
        S, vr, _ = H.slave(built_fmus[fmu]["path"], f"{fmu}-h{h}")
        H.init(S, -0.5)
        mark = len(H.LOG)
        status, _ = H.call_status(S.doStep, -0.5, h)
        assert status == ERROR, (fmu, h, status)
        ok, text = _logged(mark, "communicationStepSize", repr(h))
        assert ok, text
        S.freeInstance()


@pytest.mark.parametrize("name,value,kind", [
    ("payload_mass", -1.0, "Real"), ("n_elements", 0, "Integer"), ("length[2]", 0.0, "Real"),
    ("area[1]", -0.001, "Real"), ("youngs_modulus", math.nan, "Real"), ("density", -1.0, "Real"),
    ("modal_cutoff", 0.0, "Real"), ("modal_cutoff", math.inf, "Real"),
])
def test_bad_plant_parameter(built_fmus, name, value, kind):
    P, pv = _plant(built_fmus, f"bad-{name}", initialise=False)
    P.setupExperiment(startTime=-0.5)
    mark = len(H.LOG)
    setter = P.setReal if kind == "Real" else P.setInteger
    status, _ = H.call_status(setter, [pv[name]], [value])
    assert status == ERROR
    ok, text = _logged(mark, f"{name} = {value!r}", "rejected")
    assert ok, text
    P.enterInitializationMode()
    assert H.call_status(P.exitInitializationMode)[0] == ERROR
    assert H.call_status(P.doStep, -0.5, 1e-3)[0] == ERROR
    P.freeInstance()


def test_absurd_torque_is_discarded_not_continued(built_fmus):
    P, pv = _plant(built_fmus, "absurd")
    before = P.getReal([pv[x] for x in H.Q + H.DQ])
    mark = len(H.LOG)
    P.setReal([pv["tau[1]"]], [1e15])
    status, _ = H.call_status(P.doStep, -0.5, 1e-3)
    assert status == DISCARD
    ok, text = _logged(mark, "discarded", "1e+15")
    assert ok, text
    assert P.getReal([pv[x] for x in H.Q + H.DQ]) == before  # the failed step left the state untouched
    P.freeInstance()


def test_bad_controller_gain(built_fmus):
    C, cv, _ = H.slave(built_fmus["controller"]["path"], "bad-gain")
    mark = len(H.LOG)
    assert H.call_status(C.setReal, [cv["Kp"]], [-5.0])[0] == ERROR
    ok, text = _logged(mark, "Kp = -5.0", "rejected")
    assert ok, text
    C.freeInstance()


def _npz_with_metadata(src, dest, change):
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    md = json.loads(arrays.pop("metadata").tobytes().decode())
    change(md)
    np.savez(dest, metadata=np.frombuffer(json.dumps(md).encode(), np.uint8), **arrays)


def _other_arm(md):
    from flexarm.params import ArmParameters
    arm = ArmParameters.from_dict(md["arm"]).replace(payload_mass=1.0)
    md["arm"], md["arm_hash"] = arm.to_dict(), arm.parameter_hash()


@pytest.mark.parametrize("case,needle", [
    ("missing", "file not found"), ("corrupted", "not a valid .npz"),
    ("format", "format version 2"), ("arm", "computed for a different arm"),
])
def test_controller_trajectory_problems(built_fmus, tmp_path, case, needle):
    d = H.copy_unzipped(built_fmus["controller"]["path"], tmp_path / "ctrl")
    path = d / "resources" / "trajectory.npz"
    if case == "missing":
        path.unlink()
    elif case == "corrupted":
        path.write_bytes(b"PK\x03\x04 this is not a trajectory" * 10)
    elif case == "format":
        _npz_with_metadata(path, tmp_path / "t.npz", lambda md: md.update(format_version=2))
        (tmp_path / "t.npz").replace(path)
    else:
        _npz_with_metadata(path, tmp_path / "t.npz", _other_arm)
        (tmp_path / "t.npz").replace(path)
    C, cv, _ = H.slave(None, f"traj-{case}", unzipdir=str(d))
    C.setupExperiment(startTime=-0.5)
    mark = len(H.LOG)
    assert H.call_status(C.enterInitializationMode)[0] == ERROR
    ok, text = _logged(mark, needle, "trajectory.npz")
    assert ok, text
    status, tau = H.call_status(C.getReal, [cv["tau[1]"]])
    assert status == ERROR or (tau is not None and math.isnan(tau[0]))
    assert H.call_status(C.doStep, -0.5, 1e-3)[0] == ERROR
    C.freeInstance()


@pytest.mark.parametrize("fmi", [2, 3])
def test_a_master_that_goes_on_after_a_refused_step_is_told_once(built_fmus, fmi3_fmus, fmi):
    """Ecos ignores doStep's status and steps on: the refused step's reason is logged, the first doStep from a
    time the FMU has not reached says that its clock stays (Error), and every further one is refused with
    fmi2Error / fmi3Error without another line."""
    fmus = built_fmus if fmi == 2 else fmi3_fmus
    if fmi == 2:
        C, cv, _ = H.slave(fmus["controller"]["path"], "goes-on")
        H.init(C, -0.5)
        set_real, step = C.setReal, lambda t: C.doStep(t, 1e-3)
    else:
        from fmpy import read_model_description
        from fmpy.fmi3 import FMU3Slave
        d = H.extract(fmus["controller"]["path"])
        md = read_model_description(d)
        cv = {v.name: v.valueReference for v in md.modelVariables}
        C = FMU3Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="goes-on-3")
        C.instantiate(loggingOn=True, logMessage=H.fmi_log().fmi3_callback("goes-on-3"))
        C.enterInitializationMode(startTime=-0.5)
        C.exitInitializationMode()
        set_real, step = C.setFloat64, lambda t: C.doStep(t, 1e-3)
    mark = len(H.LOG)
    assert H.call_status(set_real, [cv["Kp"]], [-1.0])[0] == ERROR  # tunable: rejected, doStep now refused
    statuses = [H.call_status(step, -0.5 + k * 1e-3)[0] for k in range(5)]
    assert statuses == [ERROR] * 5
    text = [m for _, _, _, m in H.messages(mark)]
    stuck = [m for m in text if "does not advance" in m]
    assert len(stuck) == 1 and "was refused and the master went on" in stuck[0] and "-0.5 s" in stuck[0], text
    assert sum("doStep refused" in m for m in text) == 1, text
    C.terminate()
    C.freeInstance()
