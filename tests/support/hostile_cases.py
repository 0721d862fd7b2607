"""Hostile-input cases against the two FMUs through fmpy's raw FMI calls, run by tests/test_fmu_hostile.py in
a subprocess (a crash there is a failed case, not a dead test run):

    PYTHONPATH=tests/support python tests/support/hostile_cases.py PLANT_DIR CONTROLLER_DIR CASE [CASE ...]

prints ``START name`` before and ``PASS name`` or ``FAIL name: reason`` after each case. Each case makes its
own instances and checks the status of every call, the log line it leaves, and that the instance still works
(or is unchanged) afterwards. Cases are ``<role>:<check>``: CASES lists them.
"""
from __future__ import annotations

import ctypes
import math
import os
import struct
import sys
import traceback
import zlib

import fmuhelp as H  # tests/support is on PYTHONPATH (test_fmu_hostile.py)

from flexarm_fmu import interface, state_format

OK, ERROR = 0, 3
DIRS = {}


def new(role, name="x", init=True):
    s, vr, md = H.slave(None, f"{role}-{name}", unzipdir=DIRS[role])
    if init:
        H.init(s, -0.5)
    return s, vr


def expect(fn, *args, status=ERROR, needles=()):
    """Call fn, check its status and that the log lines of the call contain every needle; returns the result."""
    mark = len(H.LOG)
    got, result = H.call_status(fn, *args)
    text = "\n".join(m for _, _, _, m in H.messages(mark))
    assert got == status, f"{getattr(fn, '__name__', fn)}{args!r}: status {got}, expected {status}; log: {text}"
    for needle in needles:
        assert needle in text, f"{needle!r} not in the log of {getattr(fn, '__name__', fn)}: {text!r}"
    return result


def outputs(role, s, vr):
    return s.getReal([vr[v.name] for v in interface.variables(role, 3)
                      if v.signal.causality == "output" and v.signal.type == "Real"])


def still_steps(role, s, vr, t, n=3):
    """The instance does n steps from time t and its outputs stay finite (it is alive and usable)."""
    for k in range(n):
        expect(s.doStep, t + k * 1e-3, 1e-3, status=OK)
    assert all(math.isfinite(v) for v in outputs(role, s, vr))


def drive(role, s, vr, t0, n):
    """n steps from t0 with inputs that change each step; the outputs after each."""
    inputs = [vr[v.name] for v in interface.variables(role, 3) if v.signal.causality == "input"]
    out = []
    for k in range(n):
        s.setReal(inputs, [0.01 * (k + 1) * (i + 1) for i in range(len(inputs))])
        s.doStep(t0 + k * 1e-3, 1e-3)
        out.append(outputs(role, s, vr))
    return out


def saved_bytes(role, steps=2):
    s, vr = new(role, "saver")
    drive(role, s, vr, -0.5, steps)
    return s.serializeFMUstate(s.getFMUstate())


def reheader(data, **change):
    """``data`` with header fields replaced (and the CRC recomputed over a replaced payload)."""
    magic, version, role, guid, length, crc = state_format.HEADER.unpack_from(data)
    payload = change.get("payload", data[state_format.HEADER.size:])
    fields = dict(magic=magic, version=version, role=role, guid=guid, length=len(payload), crc=zlib.crc32(payload))
    fields.update({k: v for k, v in change.items() if k != "payload"})
    return state_format.HEADER.pack(*fields.values()) + payload


def hostile_state(role, data, name, value):
    """A well-formed state (right header, right checksum) whose record ``name`` is replaced by ``value``."""
    state = state_format.decode(data, role)
    state.values[name] = value
    return state_format.encode(state)


# ------------------------------------------------------------------------------------------------ state bytes
def _bad_bytes(role, data, needles):
    s, vr = new(role)
    drive(role, s, vr, -0.5, 2)
    before = outputs(role, s, vr)
    expect(s.deSerializeFMUstate, data, needles=needles)
    assert outputs(role, s, vr) == before, "a refused deserialisation changed the outputs"
    still_steps(role, s, vr, -0.5 + 2e-3)
    s.freeInstance()


def case_garbage(role):
    _bad_bytes(role, os.urandom(300), ["fmi2DeSerializeFMUstate", "not a flexarm FMU state"])


def case_empty(role):
    _bad_bytes(role, b"", ["fmi2DeSerializeFMUstate", "empty"])


def case_truncated(role):
    data = saved_bytes(role)
    _bad_bytes(role, data[:40], ["truncated"])
    _bad_bytes(role, data[:-5], ["truncated", f"{len(data) - 5 - state_format.HEADER.size} follow"])


def case_wrong_version(role):
    _bad_bytes(role, reheader(saved_bytes(role), version=7), ["format version 7"])


def case_wrong_guid(role):
    _bad_bytes(role, reheader(saved_bytes(role), guid=b"{00000000-dead-beef-0000-000000000000}"),
               ["GUID {00000000-dead-beef"])


def case_other_fmu(role):
    other = "controller" if role == "plant" else "plant"
    _bad_bytes(role, saved_bytes(other), [f"saved by a '{other}' FMU"])


def case_corrupted(role):
    data = bytearray(saved_bytes(role))
    data[-9] ^= 0xFF
    _bad_bytes(role, bytes(data), ["checksum"])


def case_pickle_executes_nothing(role):
    """The issue's exploit: a pickle that creates a folder, as the whole state and as a well-formed payload."""
    marker = os.path.join(os.environ.get("TMPDIR", "/tmp"), f"flexarm_hostile_{os.getpid()}")
    exploit = b"cos\nmkdir\n(V" + marker.encode() + b"\ntR."
    _bad_bytes(role, exploit, ["not a flexarm FMU state"])
    _bad_bytes(role, reheader(saved_bytes(role), payload=exploit), ["malformed payload"])
    assert not os.path.exists(marker), "the pickle ran"


def case_hostile_content(role):
    """Right header and checksum, values no setter would accept: SetFMUstate refuses them, nothing changes."""
    data = saved_bytes(role)
    name = "parameter/n_elements" if role == "plant" else "parameter/Kp"
    import numpy as np
    cases = [(name, np.array([10 ** 6] if role == "plant" else [-1.0])), ("mode", "flying"),
             ("inputs", np.zeros(1)), (f"{role}/t0", np.array([math.nan]))]
    for key, value in cases:
        s, vr = new(role, "hostile")
        drive(role, s, vr, -0.5, 2)
        before = outputs(role, s, vr)
        state = expect(s.deSerializeFMUstate, hostile_state(role, data, key, value), status=OK)
        expect(s.setFMUstate, state, needles=["fmi2SetFMUstate", key.split("/")[-1]])
        assert outputs(role, s, vr) == before, f"{key}: a refused state changed the outputs"
        still_steps(role, s, vr, -0.5 + 2e-3)
        s.freeFMUstate(state)
        s.freeInstance()


def case_round_trip(role):
    """get -> serialise -> deserialise -> set in a fresh instance continues bit for bit."""
    a, va = new(role, "a")
    drive(role, a, va, -0.5, 5)
    data = a.serializeFMUstate(a.getFMUstate())
    ref = drive(role, a, va, -0.5 + 5e-3, 5)
    b, vb = new(role, "b")
    b.setFMUstate(b.deSerializeFMUstate(data))
    assert drive(role, b, vb, -0.5 + 5e-3, 5) == ref
    a.freeInstance()
    b.freeInstance()


def case_state_handles(role):
    """NULL, freed and foreign handles are refused; a second free of the same handle is a no-op (FMI 2.0)."""
    from fmpy.fmi2 import fmi2FMUstate
    s, vr = new(role)
    other, _ = new(role, "other")
    expect(s.setFMUstate, fmi2FMUstate(), needles=["fmi2SetFMUstate", "NULL"])
    state = s.getFMUstate()
    stale = fmi2FMUstate(state.value)
    expect(s.freeFMUstate, state, status=OK)
    assert not state, "fmi2FreeFMUstate did not set the handle to NULL"
    expect(s.freeFMUstate, state, status=OK)  # the same handle again: now NULL, ignored
    for fn in (s.setFMUstate, s.serializeFMUstate):
        expect(fn, stale, needles=["not created by this instance or was freed"])
    expect(s.freeFMUstate, stale, needles=["fmi2FreeFMUstate", "was freed"])
    foreign = other.getFMUstate()
    expect(s.setFMUstate, foreign, needles=["not created by this instance"])
    size = ctypes.c_size_t()
    kept = s.getFMUstate()
    s.fmi2SerializedFMUstateSize(s.component, kept, ctypes.byref(size))
    buffer = (ctypes.c_char * 8)()
    expect(s.fmi2SerializeFMUstate, s.component, kept, buffer, 8, needles=[f"needs {size.value}"])
    still_steps(role, s, vr, -0.5)
    other.freeInstance()
    s.freeInstance()  # frees `kept` too


def case_restore_includes_parameters(role):
    """A restored state brings its parameters: they read back and they drive the dynamics."""
    name, value = ("payload_mass", 5.0) if role == "plant" else ("Kp", 10.0)
    a, va = new(role, "a")
    b, vb = new(role, "b", init=False)
    b.setupExperiment(startTime=-0.5)
    b.setReal([vb[name]], [value])
    b.enterInitializationMode()
    b.exitInitializationMode()
    drive(role, a, va, -0.5, 3)
    b.setFMUstate(b.deSerializeFMUstate(a.serializeFMUstate(a.getFMUstate())))
    assert b.getReal([vb[name]]) == a.getReal([va[name]]) != [value]
    assert drive(role, b, vb, -0.5 + 3e-3, 4) == drive(role, a, va, -0.5 + 3e-3, 4)
    a.freeInstance()
    b.freeInstance()


# ------------------------------------------------------------------------------------------------ statuses
def case_unknown_value_reference(role):
    s, vr = new(role)
    for fn, args in ((s.getReal, ([99999],)), (s.setReal, ([99999], [1.0])), (s.getInteger, ([4242],)),
                     (s.setInteger, ([4242], [1])), (s.getBoolean, ([777],)), (s.setBoolean, ([777], [True])),
                     (s.getString, ([555],)), (s.setString, ([555], ["x"]))):
        expect(fn, *args, needles=[f"unknown value reference {args[0][0]}"])
    still_steps(role, s, vr, -0.5)
    s.freeInstance()


def case_wrong_type(role):
    s, vr = new(role)
    real = "payload_mass" if role == "plant" else "Kp"
    expect(s.setInteger, [vr[real]], [3], needles=["fmi2SetInteger", real, "is a Real, not an Integer"])
    expect(s.getBoolean, [vr[real]], needles=["fmi2GetBoolean", "not a Boolean"])
    expect(s.setString, [vr[real]], ["3"], needles=["fmi2SetString", "not a String"])
    expect(s.getReal, [vr["flexarm_version"]], needles=["fmi2GetReal", "flexarm_version", "not a Real"])
    still_steps(role, s, vr, -0.5)
    s.freeInstance()


def case_set_output(role):
    s, vr = new(role)
    out = "q[1]" if role == "plant" else "tau[1]"
    expect(s.setReal, [vr[out]], [1.0], needles=[f"{out} is an output"])
    still_steps(role, s, vr, -0.5)
    s.freeInstance()


def case_null_arguments(role):
    """NULL arrays with n > 0, a NULL component, NULL status pointers: fmi2Error, no crash."""
    s, vr = new(role)
    for fn in (s.fmi2GetReal, s.fmi2SetReal, s.fmi2GetInteger, s.fmi2SetBoolean, s.fmi2GetString):
        expect(fn, s.component, None, 3, None, needles=["NULL value reference or value array for 3"])
    assert H.call_status(s.fmi2DoStep, None, -0.5, 1e-3, 1)[0] == ERROR  # NULL component: nobody to log to
    expect(s.fmi2GetRealStatus, s.component, 2, None, needles=["NULL"])
    expect(s.fmi2DeSerializeFMUstate, s.component, None, 10, ctypes.byref(ctypes.c_void_p()), needles=["NULL"])
    still_steps(role, s, vr, -0.5)
    s.freeInstance()


def case_model_exchange_refused(role):
    """Instantiated as a Model Exchange FMU (which it is not), and without resources: NULL and a log line."""
    from pathlib import Path

    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(DIRS[role])
    s = FMU2Slave(guid=md.guid, unzipDirectory=DIRS[role], modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="me")
    resources = (Path(DIRS[role]) / "resources").as_uri().encode()
    for fmu_type, location, needle in ((0, resources, "co-simulation only"), (1, None, "must not be NULL")):
        mark = len(H.LOG)
        component = s.fmi2Instantiate(b"me", fmu_type, md.guid.encode(), location, ctypes.byref(H.CALLBACKS), 0, 1)
        assert not component, f"fmuType {fmu_type}, resources {location}: instantiated"
        assert any(needle in msg for *_, msg in H.messages(mark)), H.messages(mark)


def case_resources_not_of_this_fmu(role):
    """A resource location that is not this FMU's resources folder (missing, on another host, relative, not a
    file URI) gives NULL and a line naming it, never a crash; every form RFC 8089 has for the folder itself,
    and its plain path, instantiates."""
    from pathlib import Path
    from urllib.parse import quote

    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(DIRS[role])
    s = FMU2Slave(guid=md.guid, unzipDirectory=DIRS[role], modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="res")
    folder = (Path(DIRS[role]) / "resources").resolve().as_posix()
    for location in ("file:///nonexistent/resources", f"file://otherhost{folder}", "file://relative/resources",
                     "http://example.org/resources", "", f"file://{folder}/../../nonexistent"):
        mark = len(H.LOG)
        component = s.fmi2Instantiate(b"res", 1, md.guid.encode(), location.encode(), ctypes.byref(H.CALLBACKS), 0, 1)
        assert not component, f"instantiated from {location!r}"
        assert any("fmuResourceLocation" in msg and location in msg for *_, msg in H.messages(mark)), H.messages(mark)
    for location in (Path(folder).as_uri(), f"file://localhost{quote(folder)}", f"file:{quote(folder)}", folder):
        component = s.fmi2Instantiate(b"res", 1, md.guid.encode(), location.encode(), ctypes.byref(H.CALLBACKS), 0, 1)
        assert component, f"refused {location!r}"
        s.fmi2FreeInstance(component)


def case_errors_without_logging(role):
    """With logging off the host still gets fmi2Error (and the error line)."""
    s, vr = new(role, init=False)
    s.setDebugLogging(False, [])
    expect(s.getReal, [vr["q[1]"]], needles=["not allowed"])
    H.init(s, -0.5)
    expect(s.getReal, [12345], needles=["12345"])
    still_steps(role, s, vr, -0.5)
    s.freeInstance()


# ------------------------------------------------------------------------------------------------ call sequence
def case_before_initialisation(role):
    s, vr = new(role, init=False)
    out = "q[1]" if role == "plant" else "tau[1]"
    expect(s.getReal, [vr[out]], needles=["fmi2GetReal in instantiated mode is not allowed"])
    expect(s.doStep, -0.5, 1e-3, needles=["fmi2DoStep in instantiated mode"])
    expect(s.exitInitializationMode, needles=["fmi2ExitInitializationMode in instantiated mode"])
    expect(s.terminate, needles=["fmi2Terminate in instantiated mode"])
    s.setupExperiment(startTime=-0.5)
    s.enterInitializationMode()
    expect(s.enterInitializationMode, needles=["fmi2EnterInitializationMode in initialisation mode"])
    expect(s.setupExperiment, None, -0.5, needles=["fmi2SetupExperiment in initialisation mode"])
    assert all(math.isfinite(v) for v in outputs(role, s, vr))  # allowed in initialisation mode
    expect(s.doStep, -0.5, 1e-3, needles=["fmi2DoStep in initialisation mode"])
    s.exitInitializationMode()
    expect(s.exitInitializationMode, needles=["fmi2ExitInitializationMode in step mode"])
    still_steps(role, s, vr, -0.5)
    s.freeInstance()


def case_fixed_parameter_in_step_mode(role):
    name, value = ("payload_mass", 5.0) if role == "plant" else ("time_offset", 1.0)
    s, vr = new(role)
    ref, vref = new(role, "ref")
    drive(role, s, vr, -0.5, 2)
    drive(role, ref, vref, -0.5, 2)
    expect(s.setReal, [vr[name]], [value],
           needles=[f"fmi2SetReal on fixed parameter {name} in step mode is not allowed"])
    assert s.getReal([vr[name]]) == ref.getReal([vref[name]])
    assert drive(role, s, vr, -0.5 + 2e-3, 3) == drive(role, ref, vref, -0.5 + 2e-3, 3)
    s.freeInstance()
    ref.freeInstance()


def case_tunable_parameter_in_step_mode(role):
    """Controller gains are tunable: set in step mode they change the next tau. The plant has none."""
    if role == "plant":
        assert not [s for s in interface.PLANT if s.variability == "tunable"]
        return
    s, vr = new(role)
    s.setReal([vr["q[1]"]], [0.3])
    before = s.getReal([vr["tau[1]"]])
    expect(s.setReal, [vr["Kp"]], [10.0], status=OK)
    assert s.getReal([vr["tau[1]"]]) != before
    s.freeInstance()


def case_do_step_time(role):
    s, vr = new(role)
    expect(s.doStep, 5.0, 1e-3, needles=["doStep: currentCommunicationPoint 5.0 s differs from the FMU's time -0.5 s"])
    expect(s.doStep, -0.5 + 1e-6, 1e-3, needles=["differs"])
    still_steps(role, s, vr, -0.5)
    s.freeInstance()


def case_terminated(role):
    s, vr = new(role)
    still_steps(role, s, vr, -0.5, n=1)
    s.terminate()
    expect(s.terminate, needles=["fmi2Terminate in terminated mode is not allowed"])
    expect(s.doStep, -0.499, 1e-3, needles=["fmi2DoStep in terminated mode"])
    expect(s.setReal, [vr["q[1]" if role == "controller" else "tau[1]"]], [0.0], needles=["terminated mode"])
    assert all(math.isfinite(v) for v in outputs(role, s, vr))  # reading results stays allowed
    s.reset()
    H.init(s, -0.5)
    still_steps(role, s, vr, -0.5)
    s.freeInstance()


def case_bad_step_arguments(role):
    s, vr = new(role)
    for h, needle in ((0.0, "must be a positive"), (-1e-3, "must be a positive"), (math.inf, "must be a positive"),
                      (1e6, "exceeds the limit of 10.0 s")):
        expect(s.doStep, -0.5, h, needles=["communicationStepSize", needle])
    expect(s.doStep, math.nan, 1e-3, needles=["not finite"])
    still_steps(role, s, vr, -0.5)
    s.freeInstance()


# ------------------------------------------------------------------------------------------------ bounds
def case_work_bounds(role):
    """Every parameter that scales the work is bounded at set time, the limit in the message."""
    if role == "controller":  # gains, flags and offsets: none changes the work of a call
        return
    s, vr = new(role, init=False)
    for bad in (1000, interface.MAX_ELEMENTS + 1, 0):
        expect(s.setInteger, [vr["n_elements"]], [bad],
               needles=[f"n_elements = {bad} rejected", f"[1, {interface.MAX_ELEMENTS}]"])
    expect(s.setInteger, [vr["n_elements"]], [interface.MAX_ELEMENTS], status=OK)
    expect(s.setString, [vr["geometry"]], ["cubic"], needles=["geometry = 'cubic' rejected", "'quadratic'"])
    expect(s.setString, [vr["geometry"]], ["linear"], status=OK)  # a refused value is remembered until then
    expect(s.setInteger, [vr["n_elements"]], [2], status=OK)
    H.init(s, -0.5)
    still_steps(role, s, vr, -0.5)
    s.freeInstance()


CASES = [f"{role}:{name[5:]}" for role in ("plant", "controller") for name in list(globals())
         if name.startswith("case_")]


def main(argv):
    DIRS["plant"], DIRS["controller"] = argv[1], argv[2]
    for case in argv[3:]:
        role, name = case.split(":")
        print(f"START {case}", flush=True)
        try:
            globals()[f"case_{name}"](role)
            print(f"PASS {case}", flush=True)
        except Exception as exc:
            reason = f"{type(exc).__name__}: {exc} | " + traceback.format_exc().splitlines()[-3].strip()
            print(f"FAIL {case}: {reason}".replace("\n", " "), flush=True)


if __name__ == "__main__":
    main(sys.argv)
