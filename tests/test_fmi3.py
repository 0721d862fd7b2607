"""The FMI 3.0 versions of both FMUs (pythonfmu3, harness.fmu_build.fmi3_fmus): validation, interface, the loop against
the FMI 2.0 loop, FMU state, bad input."""
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest

import fmuhelp as H
from harness.closed_loop import fmu_loop

pytestmark = pytest.mark.fmu

STOP = -0.5 + 1.5  # first 1.5 s of the window
MESSAGES = []


def _slave(fmu, name):
    from fmpy import read_model_description
    from fmpy.fmi3 import FMU3Slave
    d = H.extract(fmu)
    md = read_model_description(d)
    s = FMU3Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    s.instantiate(loggingOn=True, logMessage=_log)
    return s, {v.name: v.valueReference for v in md.modelVariables}


def _log(env, status, category, message):
    MESSAGES.append((int(status), message.decode(errors="replace")))


def test_fmi3_fmus_validate_and_declare_units_dependencies_and_time(fmi3_fmus):
    from fmpy.validation import validate_fmu
    for role in ("plant", "controller"):
        path = fmi3_fmus[role]["path"]
        assert validate_fmu(str(path)) == []
        with zipfile.ZipFile(path) as z:
            root = ET.fromstring(z.read("modelDescription.xml"))
            platforms = {n.split("/")[1] for n in z.namelist() if n.startswith("binaries/") and n.count("/") > 1}
        assert root.get("fmiVersion") == "3.0" and platforms == {"x86_64-linux"}
        variables = {sv.get("name"): sv for sv in root.find("ModelVariables")}
        assert variables["time"].get("causality") == "independent"
        assert variables["q[1]"].tag == "Float64" and variables["q[1]"].get("unit") == "rad"  # scalars, as FMI 2.0
        assert {u.get("name") for u in root.find("UnitDefinitions")} >= {"rad", "rad/s", "N.m"}
    root = ET.fromstring(zipfile.ZipFile(fmi3_fmus["controller"]["path"]).read("modelDescription.xml"))
    vr = {sv.get("name"): sv.get("valueReference") for sv in root.find("ModelVariables")}
    deps = {o.get("valueReference"): o.get("dependencies") for o in root.find("ModelStructure").iter("Output")}
    assert sorted(deps[vr["tau[1]"]].split()) == sorted(vr[n] for n in H.MEASURED)
    assert deps[vr["tip_ref_x"]] == ""


@pytest.mark.parametrize("coupling", ["gauss-seidel", "jacobi"])
def test_fmi3_loop_matches_the_fmi2_loop(fmi3_fmus, built_fmus, coupling):
    """The fmpy master runs the FMI 3.0 pair (FMU3Slave): the same slaves, so the same numbers (measured
    0.0 m difference on every signal; the issue's bound is 1e-12 m)."""
    three = fmu_loop(fmi3_fmus["plant"]["path"], fmi3_fmus["controller"]["path"], stop_time=STOP, coupling=coupling)
    two = fmu_loop(built_fmus["plant"]["path"], built_fmus["controller"]["path"], stop_time=STOP, coupling=coupling)
    assert three.completed and len(three.result) == len(two.result) == 1501
    assert any(instance == "controller" and "trajectory" in m for instance, _, _, m in three.log)  # FMI 3.0 log
    diff = max(np.abs(three.result[k] - two.result[k]).max() for k in two.result.dtype.names)
    assert diff < 1e-12


def test_fmi3_state_get_set_and_serialize(fmi3_fmus):
    P, pv = _slave(fmi3_fmus["plant"]["path"], "p3-state")
    C, cv = _slave(fmi3_fmus["controller"]["path"], "c3-state")
    for s in (P, C):
        s.enterInitializationMode(startTime=-0.5)
        s.exitInitializationMode()
    y_vrs, u_vrs = [pv[x] for x in H.MEASURED], [cv[x] for x in H.MEASURED]

    def drive(t0, n, h=1e-3):
        out = []
        for k in range(n):
            y = P.getFloat64(y_vrs)
            C.setFloat64(u_vrs, y)
            tau = C.getFloat64([cv[x] for x in H.TAU])
            P.setFloat64([pv[x] for x in H.TAU], tau)
            P.doStep(t0 + k * h, h)
            C.doStep(t0 + k * h, h)
            out.append(y + tau)
        return t0 + n * h, np.array(out)

    t1, _ = drive(-0.5, 600)
    sp, sc = P.getFMUState(), C.getFMUState()
    _, a = drive(t1, 200)
    P.setFMUState(sp)
    C.setFMUState(sc)
    _, b = drive(t1, 200)
    assert np.array_equal(a, b)
    P.setFMUState(P.deserializeFMUState(P.serializeFMUState(sp)))
    C.setFMUState(C.deserializeFMUState(C.serializeFMUState(sc)))
    _, c = drive(t1, 200)
    assert np.array_equal(a, c)
    for s in (P, C):
        s.terminate()
        s.freeInstance()


def test_fmi3_bad_input(fmi3_fmus):
    """A refused parameter is logged with its name and value and fmi3SetFloat64 returns fmi3Error (pythonfmu3
    0.3.4 gives setters no status of their own: the shim returns the worst status logged during the call),
    and the next doStep returns fmi3Error too (the rejected value is remembered until a valid one is set);
    a NaN torque makes the plant's doStep return fmi3Error naming it."""
    from fmpy.fmi1 import FMICallException
    C, cv = _slave(fmi3_fmus["controller"]["path"], "c3-bad")
    C.enterInitializationMode(startTime=-0.5)
    C.exitInitializationMode()
    mark = len(MESSAGES)
    with pytest.raises(FMICallException) as refused:
        C.setFloat64([cv["Kp"]], [-5.0])
    assert refused.value.status == 3
    assert any(status == 3 and "Kp = -5.0" in m and "rejected" in m for status, m in MESSAGES[mark:]), MESSAGES[mark:]
    with pytest.raises(FMICallException) as refused:
        C.doStep(-0.5, 1e-3)
    assert refused.value.status == 3
    P, pv = _slave(fmi3_fmus["plant"]["path"], "p3-bad")
    P.enterInitializationMode(startTime=-0.5)
    P.exitInitializationMode()
    mark = len(MESSAGES)
    P.setFloat64([pv["tau[2]"]], [float("nan")])
    with pytest.raises(FMICallException) as refused:
        P.doStep(-0.5, 1e-3)
    assert refused.value.status == 3
    assert any("tau[2]" in m and "nan" in m for _, m in MESSAGES[mark:]), MESSAGES[mark:]
    for s in (C, P):
        s.freeInstance()


def test_fmi3_resource_path_not_of_this_fmu_is_refused(fmi3_fmus):
    """A resourcePath that is not the FMU's resources folder gives NULL and a line naming it (pythonfmu3 would
    find no slave class and leave its interpreter broken); the folder itself, with or without the trailing
    slash FMI 3.0 asks for, instantiates."""
    from pathlib import Path

    from fmpy import read_model_description
    from fmpy.fmi3 import FMU3Slave, fmi3IntermediateUpdateCallback, fmi3LogMessageCallback
    d = H.extract(fmi3_fmus["plant"]["path"])
    md = read_model_description(d)
    s = FMU3Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="r3")
    log = fmi3LogMessageCallback(_log)
    folder = (Path(d) / "resources").resolve().as_posix()
    for path, accepted in (("/nonexistent/resources/", False), (f"{folder}/../nonexistent", False), ("", False),
                           (f"{folder}/", True), (folder, True)):
        mark = len(MESSAGES)
        instance = s.fmi3InstantiateCoSimulation(b"r3", md.instantiationToken.encode(), path.encode(), False, True,
                                                 False, False, None, 0, None, log, fmi3IntermediateUpdateCallback())
        assert bool(instance) == accepted, path
        if accepted:
            s.fmi3FreeInstance(instance)
        else:
            assert any(status == 3 and "resourcePath" in m and path in m for status, m in MESSAGES[mark:]), MESSAGES[mark:]
