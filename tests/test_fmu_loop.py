"""FMU closed loop against flexarm.simulate, FMU state, and two flexarm versions in one process."""
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

import fmuhelp as H
import flexarm
import flexarm.model

pytestmark = pytest.mark.fmu

N_STEPS = 1500  # first 1.5 s of the window [-0.5, 12.5] s, 1 ms


def test_closed_loop_matches_in_process_simulation(built_fmus, reference_loop):
    r = H.closed_loop(built_fmus["plant"]["path"], built_fmus["controller"]["path"], N_STEPS)
    ref = reference_loop
    assert np.allclose(r["times"], ref.times, atol=1e-12)
    tip_diff = np.abs(r["tip"] - ref.tip).max()
    print(f"\nGauss-Seidel FMU loop vs simulate_closed_loop: max |tip diff| = {tip_diff:.3g} m; "
          f"wall {r['wall']:.2f} s = {r['wall'] / N_STEPS * 1e6:.0f} us/step, real-time factor "
          f"{N_STEPS * 1e-3 / r['wall']:.2f}")
    # the same code on both sides, both starting undeformed at rest: round-off (measured 1.8e-15 m)
    assert tip_diff < 1e-12
    assert np.abs(r["q"][:, :3] - ref.q[:, :3]).max() < 1e-12
    # controller's own reference output is the trajectory's
    assert np.abs(r["tip_ref"] - ref.tip_desired).max() < 1e-12
    # the loop really tracks (moving part of the circle starts at t = 0)
    tip_error = np.linalg.norm(r["tip"] - r["tip_ref"], axis=1)
    print(f"tip error max over the first 1.5 s: {tip_error.max():.3g} m")
    assert tip_error.max() < 3e-8  # measured 5.9e-9 m over these 1.5 s (0.315 um over the whole window)


def _drive(P, pv, C, cv, t0, n, h=1e-3):
    out = []
    for k in range(n):
        y = P.getReal([pv[x] for x in H.MEASURED])
        C.setReal([cv[x] for x in H.MEASURED], y)
        tau = C.getReal([cv[x] for x in H.TAU])
        P.setReal([pv[x] for x in H.TAU], tau)
        t = t0 + k * h
        P.doStep(t, h)
        C.doStep(t, h)
        out.append(P.getReal([pv[x] for x in H.Q + H.DQ + ["tip_x", "tip_y", "w_tip[1]", "y[1]"]]) + tau)
    return t0 + n * h, np.array(out)


def test_state_get_set_and_serialize(built_fmus):
    plant, ctrl = built_fmus["plant"]["path"], built_fmus["controller"]["path"]
    P, pv, _ = H.slave(plant, "p-state")
    C, cv, _ = H.slave(ctrl, "c-state")
    H.init(P, -0.5)
    H.init(C, -0.5)
    t1, _ = _drive(P, pv, C, cv, -0.5, 600)  # into the motion (t = 0.1 s)
    sp, sc = P.getFMUstate(), C.getFMUstate()
    t2, a = _drive(P, pv, C, cv, t1, 300)
    P.setFMUstate(sp)
    C.setFMUstate(sc)
    _, b = _drive(P, pv, C, cv, t1, 300)
    assert np.array_equal(a, b), np.abs(a - b).max()
    bp, bc = P.serializeFMUstate(sp), C.serializeFMUstate(sc)
    # fresh instances, initialised with defaults, then the deserialised state
    P2, pv2, _ = H.slave(plant, "p-fresh")
    C2, cv2, _ = H.slave(ctrl, "c-fresh")
    H.init(P2, -0.5)
    H.init(C2, -0.5)
    P2.setFMUstate(P2.deSerializeFMUstate(bp))
    C2.setFMUstate(C2.deSerializeFMUstate(bc))
    _, c = _drive(P2, pv2, C2, cv2, t1, 300)
    assert np.array_equal(a, c), np.abs(a - c).max()
    for s in (P, C, P2, C2):
        s.terminate()
        s.freeInstance()


def test_two_flexarm_versions_in_one_process(built_fmus, tmp_path):
    src = Path(H.ROOT) / "flexarm"
    modified = tmp_path / "flexarm"
    shutil.copytree(src, modified, ignore=shutil.ignore_patterns("__pycache__"))
    init = modified / "__init__.py"
    init.write_text(re.sub(r'^__version__ = .*$', '__version__ = "9.9.9"', init.read_text(), flags=re.M))
    other = H.build(tmp_path / "v999", library_dir=modified, which=("controller",))
    assert other["controller"]["package"] != built_fmus["controller"]["package"]
    P, pv, _ = H.slave(built_fmus["plant"]["path"], "plant-orig")
    C1, cv1, _ = H.slave(built_fmus["controller"]["path"], "ctrl-orig")
    C2, cv2, _ = H.slave(other["controller"]["path"], "ctrl-999")
    mark = len(H.LOG)
    for s in (P, C1, C2):
        H.init(s, -0.5)
    versions = [s.getString([v["flexarm_version"]])[0].decode() for s, v in ((P, pv), (C1, cv1), (C2, cv2))]
    assert versions == ["0.1.0", "0.1.0", "9.9.9"], versions
    # loading them left this process's own flexarm where it was
    assert sys.modules["flexarm"] is flexarm and sys.modules["flexarm.model"] is flexarm.model
    logs = {inst: msg for inst, _, _, msg in H.messages(mark) if "flexarm " in msg and " from " in msg}
    assert built_fmus["controller"]["package"] in logs["ctrl-orig"]
    assert other["controller"]["package"] in logs["ctrl-999"] and "9.9.9" in logs["ctrl-999"]
    # same law (only the version string differs): same tau for the same inputs
    y = P.getReal([pv[x] for x in H.Q + H.DQ])
    for s, v in ((C1, cv1), (C2, cv2)):
        s.setReal([v[x] for x in H.Q + H.DQ], y)
    assert C1.getReal([cv1[x] for x in H.TAU]) == C2.getReal([cv2[x] for x in H.TAU])
    for s in (P, C1, C2):
        s.terminate()
        s.freeInstance()
