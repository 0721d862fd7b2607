"""Setting a physical parameter on the plant FMU's slave changes its physics, to what the library's plant gives
for the changed ArmParameters (independent of the slave's plumbing): a parameter that is ignored or routed to
the wrong field fails here. The slave runs as a plain module (``flexarm_fmu.plant_slave``) with a build.json written
here, so no FMU build is needed; tests/test_fmu_build.py checks the same through a built FMU."""

import json

import numpy as np
import pytest

import flexarm
import flexarm_fmu.plant_slave
from flexarm.model import build_model
from flexarm.params import PAPER_ARM
from flexarm.plant import ArmPlant

Q0 = (1.0516849528691645, -0.7877599413163217, -0.8550927284751049)  # the paper trajectory's first joint angles
T0, STEP, N_STEPS = -0.5, 1e-3, 120
TAU = np.array([400.0, -150.0, 30.0])  # N.m: bends every link within 0.12 s


def _resources(path, arm) -> str:
    config = {"start_time": T0, "stop_time": 12.5, "step_size": STEP, "q0": list(Q0), "duration_s": 12.0,
              "flexarm_version": flexarm.__version__, "arm": arm.to_dict(), "role": "plant",
              "slave_class": "FlexArmPlant", "slave_module": "plant_slave"}
    (path / "build.json").write_text(json.dumps(config))
    return str(path)


@pytest.fixture(scope="module")
def resources(tmp_path_factory):
    return _resources(tmp_path_factory.mktemp("plant_resources"), PAPER_ARM)


def run_slave(resources, values: dict) -> np.ndarray:
    """(q, tip, w_tip) after N_STEPS of TAU from rest, with the start values ``values`` set on the slave."""
    slave = flexarm_fmu.plant_slave.FlexArmPlant(instance_name="parameters", resources=resources)
    vrs = {v.name: vr for vr, v in slave.vars.items()}
    slave.setup_experiment(T0, None, None)
    for name, value in values.items():
        slave.set_real([vrs[name]], [value])
    slave.enter_initialization_mode()
    assert slave.exit_initialization_mode() is True
    slave.set_real([vrs[f"tau[{i + 1}]"] for i in range(3)], list(TAU))
    t = T0
    for _ in range(N_STEPS):
        assert slave.do_step(t, STEP) is True
        t += STEP
    names = [f"q[{i}]" for i in (1, 2, 3)] + ["tip_x", "tip_y"] + [f"w_tip[{i}]" for i in (1, 2, 3)]
    return np.array(slave.get_real([vrs[n] for n in names]))


def run_library(arm, q0=Q0, modes=None) -> np.ndarray:
    model = build_model(arm, modes=modes)
    plant = ArmPlant(model, np.array(q0, float), time=T0)
    for _ in range(N_STEPS):
        plant.step(TAU, STEP)
    out = plant.outputs
    return np.concatenate([out.q, out.tip, out.w_tip])


def _per_link(field, i, factor):
    values = list(getattr(PAPER_ARM, field))
    values[i] *= factor
    return tuple(values)


CHANGES = [  # (FMU start values, the same change as ArmParameters fields)
    ({"youngs_modulus": PAPER_ARM.youngs_modulus[0] * 1.01}, {"youngs_modulus": (PAPER_ARM.youngs_modulus[0] * 1.01,) * 3}),
    ({"density": PAPER_ARM.density[0] * 1.01}, {"density": (PAPER_ARM.density[0] * 1.01,) * 3}),
    ({"damping_ratio": PAPER_ARM.damping_ratio * 1.1}, {"damping_ratio": PAPER_ARM.damping_ratio * 1.1}),
    ({"payload_mass": 0.1}, {"payload_mass": 0.1}),
] + [({f"{name}[{i + 1}]": getattr(PAPER_ARM, field)[i] * 1.01}, {field: _per_link(field, i, 1.01)})
     for name, field in (("length", "lengths"), ("area", "areas"), ("motor_inertia", "motor_inertia"))
     for i in range(3)]


@pytest.fixture(scope="module")
def nominal(resources):
    return run_slave(resources, {})


def test_nominal_slave_is_the_library_plant(nominal):
    # same code path, same numbers: round-off only (measured 0)
    np.testing.assert_allclose(nominal, run_library(PAPER_ARM), rtol=0, atol=1e-12)


@pytest.mark.parametrize("values, fields", CHANGES, ids=[next(iter(c[0])) for c in CHANGES])
def test_parameter_changes_the_physics(resources, nominal, values, fields):
    perturbed = run_slave(resources, values)
    arm = PAPER_ARM.replace(**fields, second_moments=None)  # the slave derives I from the solid circular section
    expected = run_library(arm)
    # the slave is the library plant of the changed arm (round-off: measured 0) ...
    np.testing.assert_allclose(perturbed, expected, rtol=0, atol=1e-12)
    # ... and that differs from the nominal arm by far more than round-off: the change reached the physics
    # (measured after 0.12 s, largest change of q (rad), tip or w_tip (m): 1.8e-5 (area[1] +1 %) to 0.039
    # (length[1] +1 %); 1e-6 is 18x below the smallest, 1e6x above round-off)
    effect = np.max(np.abs(perturbed - nominal))
    assert effect > 1e-6, f"{values}: effect {effect:.3g}"


FINE_ARM = PAPER_ARM.replace(n_elements=8, geometry="quadratic")


@pytest.fixture(scope="module")
def fine_mesh_resources(tmp_path_factory):
    return _resources(tmp_path_factory.mktemp("fine_plant_resources"), FINE_ARM)


@pytest.mark.parametrize("cutoff, modes", [(None, 6), (160.0, 7), (100.0, 5), (1e6, None)])
def test_modal_cutoff_selects_the_plant_coordinates(fine_mesh_resources, cutoff, modes):
    """modal_cutoff (Hz) sets how many Craig-Bampton coordinates per link the plant keeps (flexarm.model.plant_modes:
    the tip's two and every fixed-interface mode below it on any link). At n_e = 8 the links' fixed-interface modes
    are 13.1/14.0/11.6, 36/39/32, 71/76/63, 118/126/104, 177/190/157 Hz: the default 150 Hz keeps 6, 160 Hz 7
    (link 3's fifth mode, 157 Hz), 100 Hz 5 and 1 MHz the nodal mesh. The slave is then the library plant of that
    model (round-off: measured 0), and the choice reaches the physics: after 0.12 s 1.4e-8 (7), 2.3e-7 (5) and
    4.5e-8 (nodal) from 6 coordinates, measured; bound 1e-9, 14x below the smallest (README: 7 coordinates are
    closer to an independent large-deformation code than 6)."""
    values = {} if cutoff is None else {"modal_cutoff": cutoff}
    slave = run_slave(fine_mesh_resources, values)
    np.testing.assert_allclose(slave, run_library(FINE_ARM, modes=modes), rtol=0, atol=1e-12)
    if cutoff is not None:
        effect = np.max(np.abs(slave - run_library(FINE_ARM, modes=6)))
        print(f"modal_cutoff = {cutoff} Hz ({modes or 'nodal'} coordinates per link): {effect:.3g} from 6")
        assert effect > 1e-9
