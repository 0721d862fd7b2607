"""FlexArmLoop.ssp: structure, fmpy.ssp and libcosim runs, agreement with the master's Jacobi coupling."""

import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description

from flexarm_fmu.interface import connections, names
from harness.master import Component, simulate_system
from harness.ssp import NS, read_experiment, run_ssp_fmpy, run_ssp_libcosim, write_ssp

pytestmark = pytest.mark.fmu

STOP = 1.0
PAYLOAD = 2.5
Q = [f"plant.{name}" for name in names("plant", "q", 3)]


@pytest.fixture(scope="module")
def ssp(fmu_pair, tmp_path_factory):
    plant, controller, _ = fmu_pair
    return write_ssp(plant, controller, tmp_path_factory.mktemp("ssp"), parameters={"payload_mass": PAYLOAD},
                     step=1e-3, stop_time=STOP)


@pytest.fixture(scope="module")
def jacobi(fmu_pair):
    plant, controller, _ = fmu_pair
    run = simulate_system([Component("plant", plant, {"payload_mass": PAYLOAD}), Component("controller", controller)],
                          connections(3), step=1e-3, stop_time=STOP, coupling="jacobi")
    assert run.completed, run.message
    return run.result


def test_ssp_structure(ssp, fmu_pair):
    with zipfile.ZipFile(ssp) as z:
        names = set(z.namelist())
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    assert {"SystemStructure.ssd", "resources/FlexArmPlant.fmu", "resources/RobustController.fmu"} <= names
    components = root.findall("ssd:System/ssd:Elements/ssd:Component", NS)
    assert [c.get("name") for c in components] == ["plant", "controller"]
    found = [(c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"))
             for c in root.findall("ssd:System/ssd:Connections/ssd:Connection", NS)]
    assert found == connections(3)
    connectors = {(c.get("name"), k.get("name"), k.get("kind")) for c in components
                  for k in c.findall("ssd:Connectors/ssd:Connector", NS)}
    expected = {(s, o, "output") for s, o, _, _ in connections(3)} | {(t, i, "input") for _, _, t, i in connections(3)}
    assert connectors == expected
    info = read_experiment(ssp)
    start = float(read_model_description(fmu_pair[0]).defaultExperiment.startTime)
    assert info == {"start_time": start, "stop_time": STOP, "step": 1e-3,
                    "parameters": {"plant": {"payload_mass": PAYLOAD}}}
    from fmpy.ssp.ssd import read_ssd  # schema-validates the SSD
    ssd = read_ssd(ssp, validate=True)
    assert ssd.system.elements[0].parameterBindings  # parsed, but simulate_ssp never applies it


def test_ssp_unknown_parameter_rejected(fmu_pair, tmp_path):
    with pytest.raises(ValueError, match="no parameter"):
        write_ssp(fmu_pair[0], fmu_pair[1], tmp_path, parameters={"no_such_parameter": 1.0})


def test_ssp_libcosim_matches_master_jacobi(ssp, jacobi):
    r = run_ssp_libcosim(ssp)
    assert len(r) == len(jacobi) and r["time"][-1] == pytest.approx(STOP)
    assert r["plant.payload_mass"][-1] == PAYLOAD  # libcosim applied the inline binding
    diff = max(np.abs(r[k] - jacobi[k]).max() for k in Q)
    print(f"libcosim vs master jacobi: max |dq| = {diff:.3g} rad over {len(r)} points")
    assert diff < 1e-9


@pytest.mark.xfail(strict=True, reason="fmpy 0.3.32 simulate_ssp starts every connector at 0.0, so the "
                   "controller's first torque is computed from q = 0 instead of the plant's q0: the plant is "
                   "kicked in the first step (q1 moves 2.4e-4 rad at t0 + 2 ms where the master's Jacobi run "
                   "rests) and ends 2e-3 rad off; libcosim propagates the initial values and agrees")
def test_ssp_fmpy_matches_master_jacobi(ssp, jacobi):
    r = run_ssp_fmpy(ssp)  # bindings applied by run_ssp_fmpy itself, rows re-stamped to t + h
    assert len(r) == len(jacobi) - 1 and r["time"][-1] == pytest.approx(STOP)
    diff = max(np.abs(r[k] - jacobi[k][1:]).max() for k in Q)
    print(f"fmpy.ssp vs master jacobi: max |dq| = {diff:.3g} rad over {len(r)} points")
    # fmpy starts every connector at 0.0: the plant's first step sees tau = 0, not the controller's initial
    # output, so a controller with nonzero initial torque differs by one step's worth of torque.
    assert diff < 1e-4


def test_fmpy_ssp_ignores_inline_bindings(ssp):
    with_bindings = run_ssp_fmpy(ssp)
    raw = run_ssp_fmpy(ssp, apply_bindings=False)  # what fmpy.ssp.simulate_ssp does on its own
    assert max(np.abs(with_bindings[k] - raw[k]).max() for k in Q) > 1e-6
