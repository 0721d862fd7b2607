"""Real inputs and outputs the libpython shims serve from the slave's own arrays (shim/fast_exchange.h), and the
proxies of portable FMUs from their mirror of them (shim/proxy_process.h): what they serve is what the slave would
have answered, at every point of the call sequence, for FMI 2.0 and FMI 3.0, lean and portable, and the pooled
instances of harness.master give the runs of fresh ones."""
import numpy as np
import pytest

import fmuhelp as H
from flexarm.model import build_model, plant_modes
from flexarm.params import ArmParameters
from flexarm.plant import ArmPlant
from flexarm_fmu.glue import FastExchange
from flexarm_fmu.runtime import read_build_config
from harness.closed_loop import fmu_loop, loop_trace
from harness.master import InstancePool

pytestmark = pytest.mark.fmu

ERROR = 3
T0 = -0.5


class _Fmi3:
    """An FMU3Slave with the FMI 2.0 names these tests use."""

    def __init__(self, fmu, name):
        from fmpy import read_model_description
        from fmpy.fmi3 import FMU3Slave

        d = H.extract(fmu)
        md = read_model_description(d)
        self.s = FMU3Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                           instanceName=name)
        self.s.instantiate(loggingOn=True, logMessage=H.fmi_log().fmi3_callback(name))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}

    def init(self, t0):
        self.s.enterInitializationMode(startTime=t0)
        self.s.exitInitializationMode()

    def get(self, vrs):
        return self.s.getFloat64(vrs)

    def set(self, vrs, values):
        self.s.setFloat64(vrs, values)

    def step(self, t, h):
        self.s.doStep(t, h)

    def free(self):
        self.s.terminate()
        self.s.freeInstance()


class _Fmi2:
    def __init__(self, fmu, name):
        self.s, self.vr, _ = H.slave(fmu, name)

    def init(self, t0):
        H.init(self.s, t0)

    def get(self, vrs):
        return self.s.getReal(vrs)

    def set(self, vrs, values):
        self.s.setReal(vrs, values)

    def step(self, t, h):
        self.s.doStep(t, h)

    def free(self):
        self.s.terminate()
        self.s.freeInstance()


def _open(fmi, fmus, role, name):
    return (_Fmi2 if fmi == 2 else _Fmi3)(fmus[role]["path"], name)


# the session's FMUs by (FMI version, kind)
FIXTURES = {(2, "lean"): "built_fmus", (3, "lean"): "fmi3_fmus", (2, "portable"): "portable_fmus",
            (3, "portable"): "portable_fmi3_fmus"}
# a portable case may be the first to need the portable build
PORTABLE = pytest.mark.timeout(H.PORTABLE_BUILD_TIMEOUT)
FLAVOURS = pytest.mark.parametrize("fmi,kind", [pytest.param(fmi, kind, marks=[PORTABLE] if kind == "portable" else [])
                                                for fmi, kind in FIXTURES])


@FLAVOURS
def test_controller_output_follows_every_input_write(request, fmi, kind):
    """tau is direct feedthrough: after each write of q the next read is tau of that q (a shim or proxy that
    served the outputs computed before the write would return the old tau), and reading again returns the same."""
    C = _open(fmi, request.getfixturevalue(FIXTURES[fmi, kind]), "controller", f"fx-ctrl-{fmi}-{kind}")
    C.init(T0)
    q, tau = [C.vr[n] for n in H.Q], [C.vr[n] for n in H.TAU]
    start = C.get(q)  # the input start values: q0
    taus = []
    for offset in (0.0, 0.01, 0.0, -0.02):
        C.set(q, [v + offset for v in start])
        first = C.get(tau)
        assert C.get(tau) == first
        taus.append(first)
    C.free()
    assert taus[0] == taus[2]  # the same inputs give the same torque, bit for bit
    assert len({tuple(t) for t in taus}) == 3
    # Kp = 152 per rad of joint error: 0.01 rad moves each torque by the order of 152 * M_rr * 0.01
    assert min(abs(a - b) for a, b in zip(taus[0], taus[1])) > 1e-3


@FLAVOURS
def test_served_plant_outputs_are_those_of_the_current_state(request, fmi, kind):
    """After each doStep the outputs read (served from the block or its mirror) equal the in-process plant's
    stepped with the same torques, exactly; writes of tau between the steps do not change them."""
    fmus = request.getfixturevalue(FIXTURES[fmi, kind])
    P = _open(fmi, fmus, "plant", f"fx-plant-{fmi}-{kind}")
    P.init(T0)
    outputs = [P.vr[n] for n in H.Q + H.DQ + ["tip_x", "tip_y", "measurement_time"]]
    tau = [P.vr[n] for n in H.TAU]
    arm = ArmParameters.from_dict(read_build_config(f"{H.extract(fmus['plant']['path'])}/resources")["arm"])
    plant = ArmPlant(build_model(arm, modes=plant_modes(arm)), np.array(P.get([P.vr[n] for n in H.Q])), time=T0)
    rng = np.random.default_rng(3)
    t = T0
    for _ in range(5):
        torque = rng.uniform(-200, 200, 3)
        P.set(tau, torque.tolist())
        before = P.get(outputs)
        P.set(tau, (2 * torque).tolist())  # overwritten: the step holds the last value set
        assert P.get(outputs) == before
        P.set(tau, torque.tolist())
        P.step(t, 1e-3)
        plant.step(torque, 1e-3)
        t += 1e-3
        o = plant.outputs
        assert P.get(outputs) == [*o.q, *o.dq, *o.tip, plant.state.time]
    P.free()


@pytest.mark.parametrize("kind", ["lean", pytest.param("portable", marks=PORTABLE)])
def test_served_calls_keep_the_call_sequence(request, kind):
    """What the block (or the portable proxy's mirror) serves follows the state machine: no output before
    initialisation, no input after fmi2Terminate (both refused by the slave, with its message), and fmi2Reset
    starts a new slave whose outputs are those of a fresh instance."""
    P, vr, _ = H.slave(request.getfixturevalue(FIXTURES[2, kind])["plant"]["path"], f"fx-sequence-{kind}")
    q, tau = [vr[n] for n in H.Q], [vr[n] for n in H.TAU]
    assert H.call_status(P.getReal, q)[0] == ERROR  # instantiated: outputs not yet defined
    H.init(P, T0)
    rest = P.getReal(q)
    P.setReal(tau, [50.0, -20.0, 5.0])
    P.doStep(T0, 1e-3)
    moved = P.getReal(q)
    assert moved != rest
    P.terminate()
    mark = len(H.LOG)
    assert H.call_status(P.setReal, tau, [1.0, 1.0, 1.0])[0] == ERROR
    assert any("terminated mode is not allowed" in m for _, _, _, m in H.messages(mark))
    assert P.getReal(q) == moved  # outputs stay readable after fmi2Terminate
    P.reset()
    H.init(P, T0)
    assert P.getReal(q) == rest
    P.freeInstance()


def test_the_block_is_announced_to_the_shim_only(built_fmus):
    """The announcement goes to the shim, never to the host's logger (its category and its text)."""
    mark = len(H.LOG)
    for role in ("plant", "controller"):
        S, vr, _ = H.slave(built_fmus[role]["path"], f"fx-announce-{role}")
        H.init(S, T0)
        S.getReal([vr["q_ref[1]" if role == "controller" else "q[1]"]])
        S.terminate()
        S.freeInstance()
    logged = H.messages(mark)
    assert logged  # the slaves' start-up lines do arrive
    assert not [m for m in logged if m[2] == FastExchange.CATEGORY]


def test_pooled_instances_give_the_runs_of_fresh_ones(built_fmus):
    """harness.master.InstancePool: the same loops bit for bit as freshly loaded FMUs, whatever ran before."""
    plant, controller = built_fmus["plant"]["path"], built_fmus["controller"]["path"]
    stop = T0 + 0.3
    fresh = {kg: loop_trace(fmu_loop(plant, controller, payload_kg=kg, stop_time=stop)) for kg in (0.0, 5.0)}
    pool = InstancePool()
    try:
        for kg in (5.0, 0.0, 5.0):
            run = fmu_loop(plant, controller, payload_kg=kg, stop_time=stop, pool=pool)
            assert run.completed, run.message
            pooled = loop_trace(run)
            for name in ("tip", "tau", "q_r", "qd_r"):
                assert np.array_equal(getattr(pooled, name), getattr(fresh[kg], name)), (kg, name)
    finally:
        pool.close()


@pytest.mark.parametrize("kind", ["lean", pytest.param("portable", marks=PORTABLE)])
def test_controller_steps_the_shim_accepts_are_checked_and_completed(request, kind):
    """Once the step's torque was read, the shim accepts the controller's doStep itself and the slave completes it
    at its next call: a step of a bad size is still refused with the slave's message naming the value, a step
    from a time the clock has left is refused, and an FMU state taken right after an accepted step holds it (the
    run continued from the state equals the run continued at first)."""
    C, vr, _ = H.slave(request.getfixturevalue(FIXTURES[2, kind])["controller"]["path"], f"fx-step-{kind}")
    H.init(C, T0)
    q, tau = [vr[n] for n in H.Q], [vr[n] for n in H.TAU]
    start = C.getReal(q)
    h = 1e-3
    for bad in (float("nan"), -h, 0.0, 11.0):
        C.getReal(tau)
        mark = len(H.LOG)
        assert H.call_status(C.doStep, T0, bad)[0] == ERROR, bad
        assert any(f"communicationStepSize = {bad!r} s" in m for _, _, _, m in H.messages(mark)), bad
    C.getReal(tau)
    C.doStep(T0, h)  # accepted
    mark = len(H.LOG)
    C.getReal(tau)
    assert H.call_status(C.doStep, T0, h)[0] == ERROR  # the clock is at T0 + h
    assert any("differs from the FMU's time" in m for _, _, _, m in H.messages(mark))
    C.getReal(tau)
    C.doStep(T0 + h, h)
    state = C.getFMUstate()  # right after an accepted step

    def run_on():
        taus = []
        for k in range(2, 5):
            C.setReal(q, [v + 0.01 * k for v in start])
            taus.append(C.getReal(tau))
            C.doStep(T0 + k * h, h)
        return taus

    first = run_on()
    C.setFMUstate(state)
    again = run_on()
    C.freeFMUstate(state)
    C.terminate()
    C.freeInstance()
    assert again == first
    assert len({tuple(t) for t in first}) == 3


@pytest.mark.parametrize("kind", ["lean", pytest.param("portable", marks=PORTABLE)])
def test_fmi3_controller_clock_follows_the_steps_the_shim_accepts(request, kind):
    """FMI 3.0: after a doStep the shim accepted, the independent variable ``time`` reads the new time, a step of
    a bad size is refused with the slave's message, and a step from the old time is refused."""
    C = _open(3, request.getfixturevalue(FIXTURES[3, kind]), "controller", f"fx-step3-{kind}")
    C.init(T0)
    tau, time_vr, h = [C.vr[n] for n in H.TAU], C.vr["time"], 1e-3
    for k in range(3):
        C.get(tau)
        C.step(T0 + k * h, h)
        assert C.get([time_vr]) == [T0 + (k + 1) * h]
    C.get(tau)
    mark = len(H.LOG)
    assert H.call_status(C.s.doStep, T0 + 3 * h, -h)[0] == ERROR
    assert any(f"communicationStepSize = {-h!r} s" in m for _, _, _, m in H.messages(mark))
    C.get(tau)
    assert H.call_status(C.s.doStep, T0, h)[0] == ERROR  # the clock is at T0 + 3 h
    assert any("differs from the FMU's time" in m for _, _, _, m in H.messages(mark))
    C.free()
