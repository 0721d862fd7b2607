"""FMU build: validation, standalone runs, model description content, GUID and reproducibility."""
import hashlib
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np

import fmuhelp as H


def _md(fmu):
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml")), set(z.namelist())


def _entries(path):
    with zipfile.ZipFile(path) as z:
        return {i.filename: (i.date_time, i.external_attr, z.read(i.filename)) for i in z.infolist()}


def _sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test_fmpy_validates_both_fmus(built_fmus):  # the build time is a benchmark: flexarm bench --build
    from fmpy.validation import validate_fmu
    for role in ("plant", "controller"):
        problems = validate_fmu(str(built_fmus[role]["path"]))
        assert problems == [], problems


def test_model_description_content(built_fmus):
    from flexarm.params import PAPER_ARM
    root, names = _md(built_fmus["plant"]["path"])
    svs = {sv.get("name"): (i + 1, sv) for i, sv in enumerate(root.find("ModelVariables"))}
    for name, (_, sv) in svs.items():
        real = sv.find("Real")
        if real is not None:
            assert real.get("unit"), f"{name} has no unit"
    units = {u.get("name") for u in root.find("UnitDefinitions")}
    assert {"N.m", "rad", "rad/s", "m", "kg", "Pa", "kg/m3", "m2", "kg.m2"} <= units
    assert svs["tau[1]"][1].find("Real").get("unit") == "N.m"
    assert float(svs["payload_mass"][1].find("Real").get("start")) == PAPER_ARM.payload_mass
    assert float(svs["motor_inertia[1]"][1].find("Real").get("start")) == PAPER_ARM.motor_inertia[0]
    assert float(svs["length[2]"][1].find("Real").get("start")) == PAPER_ARM.lengths[1]
    assert int(svs["n_elements"][1].find("Integer").get("start")) == PAPER_ARM.n_elements
    outs = root.find("ModelStructure/Outputs")
    assert all(u.get("dependencies") == "" for u in outs)  # no feedthrough in the plant
    de = root.find("DefaultExperiment")
    assert float(de.get("startTime")) == -0.5 and abs(float(de.get("stopTime")) - 12.5) < 1e-9
    assert float(de.get("stepSize")) == 0.001
    cs = root.find("CoSimulation")
    assert cs.get("canGetAndSetFMUstate") == "true" and cs.get("canSerializeFMUstate") == "true"
    assert "resources/requirements.txt" in names and "documentation/index.html" in names
    assert any(n.endswith(".nbi") for n in names), "numba cache not shipped"
    pkg = built_fmus["plant"]["package"]
    assert pkg.startswith("flexarm_plant_") and f"resources/{pkg}/model.py" in names

    root, names = _md(built_fmus["controller"]["path"])
    svs = {sv.get("name"): (i + 1, sv) for i, sv in enumerate(root.find("ModelVariables"))}
    deps = {int(u.get("index")): u.get("dependencies") for u in root.find("ModelStructure/Outputs")}
    qdq = sorted(svs[n][0] for n in H.MEASURED)
    for n in H.TAU:
        assert sorted(map(int, deps[svs[n][0]].split())) == qdq
    for n in ("q_ref[1]", "tip_ref_x", "tip_ref_y"):
        assert deps[svs[n][0]] == ""
    assert "resources/trajectory.npz" in names
    assert float(svs["Kp"][1].find("Real").get("start")) == 152.0
    assert float(svs["Kv"][1].find("Real").get("start")) == 76.0


def test_binaries_only_for_the_tested_platform(built_fmus):
    """pythonfmu also writes binaries/win64 (no libpython shim, run by no test): only linux64 ships, and the
    documentation says so and what a user elsewhere does."""
    for role in ("plant", "controller"):
        with zipfile.ZipFile(built_fmus[role]["path"]) as z:
            platforms = {n.split("/")[1] for n in z.namelist() if n.startswith("binaries/") and n.count("/") > 1}
            doc = z.read("documentation/index.html").decode()
        assert platforms == {"linux64"}, (role, platforms)
        assert "Platforms: Linux x86-64 only" in doc and "WSL 2" in doc


def test_plant_alone_with_zero_tau(built_fmus):
    from fmpy import simulate_fmu
    fmu = built_fmus["plant"]["path"]
    s, vr, md = H.slave(fmu, "plant-alone")
    table = np.array([(-0.5, 0.0, 0.0, 0.0), (-0.3, 0.0, 0.0, 0.0)],
                     dtype=[("time", float), ("tau[1]", float), ("tau[2]", float), ("tau[3]", float)])
    r = simulate_fmu(H.extract(fmu), model_description=md, fmu_instance=s, start_time=-0.5, stop_time=-0.3,
                     output_interval=1e-3, input=table, output=["q[1]", "tip_x", "tip_y", "w_tip[1]"])
    s.freeInstance()
    assert abs(r["time"][-1] + 0.3) < 1e-9 and len(r) == 201
    assert np.all(np.isfinite(r["tip_x"]))
    # at rest with zero torque and no gravity the arm stays put (to the elastic transient of q_f = 0)
    assert np.ptp(r["q[1]"]) < 1e-6


def test_controller_alone(built_fmus):
    from fmpy import simulate_fmu
    fmu = built_fmus["controller"]["path"]
    s, vr, md = H.slave(fmu, "ctrl-alone")
    r = simulate_fmu(H.extract(fmu), model_description=md, fmu_instance=s, start_time=-0.5, stop_time=0.5,
                     output_interval=1e-3, output=["tau[1]", "tau[2]", "tau[3]", "tip_ref_x", "tip_ref_y"])
    s.freeInstance()
    assert abs(r["time"][-1] - 0.5) < 1e-9
    assert np.all(np.isfinite(r["tau[1]"]))
    assert abs(r["tip_ref_x"][0] - 9.0) < 1e-6 and abs(r["tip_ref_y"][0] - 3.0) < 1e-6


def test_guid_is_content_derived(built_fmus, tmp_path):
    """Another plant payload or circle duration, another GUID (the same build again: the build command's test)."""
    heavy = H.build(tmp_path / "payload", payload=5.0, which=("plant",))
    assert heavy["plant"]["guid"] != built_fmus["plant"]["guid"]
    root, _ = _md(heavy["plant"]["path"])
    assert root.get("guid") == heavy["plant"]["guid"]
    longer = H.build(tmp_path / "duration", duration=13.0, which=("plant", "controller"))
    for role in ("plant", "controller"):
        assert longer[role]["guid"] != built_fmus[role]["guid"]


def test_build_command_writes_the_fmus_and_the_ssp(built_fmus, tmp_path, capsys):
    from harness.cli import main
    # the session build's plant is the paper's (linear); `flexarm build` defaults to the quadratic geometry
    assert main(["build", "--out", str(tmp_path), "--cache", str(H.CACHE), "--plant-geometry", "linear"]) == 0
    printed = capsys.readouterr().out
    for name in ("FlexArmPlant.fmu", "RobustController.fmu", "FlexArmLoop.ssp", "FlexArmLoop.fmu",
                 "fmi3/FlexArmPlant.fmu", "fmi3/RobustController.fmu"):
        assert (tmp_path / name).is_file() and str(tmp_path / name) in printed
    with zipfile.ZipFile(tmp_path / "FlexArmLoop.ssp") as z:
        names = set(z.namelist())
        ssd = ET.fromstring(z.read("SystemStructure.ssd"))
    assert {"resources/FlexArmPlant.fmu", "resources/RobustController.fmu"} <= names
    components = {c.get("name") for c in ssd.iter() if c.tag.endswith("}Component")}
    assert components == {"plant", "controller"}
    # the same sources give the same FMUs as the session build: the same content GUID, and byte-identical
    # except the numba caches when they had to be recompiled (LLVM output is not byte-stable across
    # compilations; the caches are left out of the GUID for that reason)
    for role, name in (("plant", "FlexArmPlant.fmu"), ("controller", "RobustController.fmu")):
        assert _md(tmp_path / name)[0].get("guid") == built_fmus[role]["guid"]
        a, b = _entries(tmp_path / name), _entries(built_fmus[role]["path"])
        assert a.keys() == b.keys()
        assert [n for n in a if a[n] != b[n] and "/__pycache__/" not in n] == []


def test_the_slaves_are_plain_modules(built_fmus, tmp_path):
    """flexarm_fmu.plant_slave imports as it is (no build step): given a resources directory with a build.json,
    its slave runs in this process on this process's flexarm, and the FMU's copy ships the same text."""
    import flexarm
    import flexarm_fmu.plant_slave
    from flexarm_fmu import interface

    with zipfile.ZipFile(built_fmus["plant"]["path"]) as z:
        (tmp_path / "build.json").write_bytes(z.read("resources/build.json"))
        package = [n for n in z.namelist() if n.startswith("resources/flexarm_fmu_plant_") and n.endswith("/plant_slave.py")]
        assert z.read(package[0]) == Path(flexarm_fmu.plant_slave.__file__).read_bytes()
    slave = flexarm_fmu.plant_slave.FlexArmPlant(instance_name="plain", resources=str(tmp_path))
    vrs = {v.name: vr for vr, v in slave.vars.items()}
    assert list(vrs) == [v.name for v in interface.variables("plant", 3)]
    slave.setup_experiment(-0.5, None, None)
    slave.enter_initialization_mode()
    assert slave.exit_initialization_mode() is True
    slave.set_real([vrs["tau[1]"]], [100.0])
    assert slave.do_step(-0.5, 1e-3) is True
    assert slave.get_real([vrs["dq[1]"]])[0] > 0.0  # the torque turned joint 1
    assert slave.get_string([vrs["flexarm_version"]]) == [flexarm.__version__]


def test_plant_parameters_change_the_built_fmus_physics(built_fmus):
    """Through the built FMU (fmpy, the vendored library): setting youngs_modulus, density, length, area,
    motor_inertia or damping_ratio makes the plant the library's plant of the changed arm (round-off: measured
    0) and moves it by far more than round-off (>= 1.8e-5 after 0.12 s, measured; tests/test_plant_parameters.py
    checks every parameter on the slave module itself)."""
    from test_plant_parameters import CHANGES, N_STEPS, STEP, T0, TAU, run_library

    from flexarm.params import PAPER_ARM

    fmu = built_fmus["plant"]["path"]
    names = [f"q[{i}]" for i in (1, 2, 3)] + ["tip_x", "tip_y"] + [f"w_tip[{i}]" for i in (1, 2, 3)]

    def run(values):
        s, vr, _ = H.slave(fmu, "parameters")
        s.setupExperiment(startTime=T0)
        for name, value in values.items():
            s.setReal([vr[name]], [value])
        s.enterInitializationMode()
        s.exitInitializationMode()
        s.setReal([vr[f"tau[{i}]"] for i in (1, 2, 3)], list(TAU))
        for k in range(N_STEPS):
            s.doStep(T0 + k * STEP, STEP)
        out = np.array(s.getReal([vr[n] for n in names]))
        s.terminate()
        s.freeInstance()
        return out

    s, vr, _ = H.slave(fmu, "q0")
    s.setupExperiment(startTime=T0)
    s.enterInitializationMode()  # FMI 2.0 allows fmi2GetReal from initialisation mode on
    q0 = s.getReal([vr[f"q0[{i}]"] for i in (1, 2, 3)])  # the FMU's own start posture (its stage-1 file's)
    s.freeInstance()
    nominal = run({})
    np.testing.assert_allclose(nominal, run_library(PAPER_ARM, q0), rtol=0, atol=1e-12)
    chosen = {"youngs_modulus", "density", "damping_ratio", "length[1]", "area[3]", "motor_inertia[2]"}
    for values, fields in (c for c in CHANGES if next(iter(c[0])) in chosen):
        perturbed = run(values)
        np.testing.assert_allclose(perturbed, run_library(PAPER_ARM.replace(**fields, second_moments=None), q0),
                                   rtol=0, atol=1e-12, err_msg=str(values))
        assert np.max(np.abs(perturbed - nominal)) > 1e-6, values


def test_stage1_cache_is_keyed_on_the_code_that_computes_it(tmp_path, monkeypatch):
    """A cached trajectory computed by older library code is not reused: editing a module stage 1 runs (the
    integrator) changes the key, editing one it does not import (the plots) does not."""
    import shutil

    from flexarm.inversion import InversionSettings
    from flexarm.reference import CircleTrajectory
    from harness.fmu_build import trajectories
    from harness.fmu_build.sources import LIBRARY, package_dirs

    args = (H.NOMINAL, CircleTrajectory(), InversionSettings())
    installed = trajectories.stage1_cache_key(*args)
    copy = Path(shutil.copytree(package_dirs()[LIBRARY], tmp_path / LIBRARY))
    monkeypatch.setattr(trajectories, "package_dirs", lambda: {LIBRARY: copy})
    assert trajectories.stage1_cache_key(*args) == installed
    with open(copy / "plots.py", "a") as f:
        f.write("\n# edited\n")
    assert trajectories.stage1_cache_key(*args) == installed
    with open(copy / "integrator.py", "a") as f:
        f.write("\n# edited\n")
    assert trajectories.stage1_cache_key(*args) != installed


def test_the_controller_ships_the_kernels_a_jacobi_master_needs(built_fmus):
    """The build's warm-up hands the controller one-step-old measurements once (measurement_time a step behind),
    so the prediction's integrator kernels are compiled and shipped: a Jacobi master's first step then does not
    compile them (~30 s, which ran the first Jacobi runs of a fresh checkout past their wall-clock limits)."""
    with zipfile.ZipFile(built_fmus["controller"]["path"]) as z:
        cached = {name.rsplit("/", 1)[1].split(".")[0] for name in z.namelist()
                  if "/__pycache__/" in name and name.endswith(".nbi")}
    assert "integrator" in cached, sorted(cached)
