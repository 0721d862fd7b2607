"""The arm against an independent large-deformation code: Exudyn's ANCF cable model of it
(harness/exudyn_arm.py), first validated itself (beam frequencies, energy), then as the reference for
torque-driven motions from rest at q = (0.3, 0.6, 0.9) rad, no motors, no damping, n_e = 8.

Motions: tau(t) = a (1, 0.4, 0.1) sin(pi t) N.m for 4 s, a chosen for peak link-1 tip deflections of 5 %
and 14 % of its length (``MOTIONS``; 3 % is in ``harness/compare_exudyn.py``). The torque is continuous in
both codes, so the comparison measures the physics, not the input hold: Exudyn at h = 0.2 ms (its own time
error, measured against 0.1 ms: 3.7e-5 rad / 2.3e-5 m at 5 %, 7.9e-5 rad / 1.1e-4 m at 14 %), flexarm at
0.25 ms with the torque sampled at mid-step.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("exudyn")

from flexarm import model as fm  # noqa: E402
from flexarm.beam import euler_bernoulli_frequencies  # noqa: E402
from flexarm.integrator import advance, initial_state  # noqa: E402
from flexarm.params import ArmParameters  # noqa: E402
from harness import exudyn_arm  # noqa: E402  (after the skip: needs exudyn)

ARM = ArmParameters(n_elements=8, damping_ratio=0.0)
Q0 = np.array([0.3, 0.6, 0.9])
MOTIONS = {"5%": 3500.0, "14%": 8800.0}  # torque amplitude a (N.m)
DURATION = 4.0
EXUDYN_STEP = 2e-4
FLEXARM_STEP = 2.5e-4


def torque(a):
    return lambda t: a * np.array([1.0, 0.4, 0.1]) * math.sin(math.pi * t)


def test_exudyn_link_frequencies_match_euler_bernoulli():
    """Each link of the Exudyn model, clamped at its root, n_e = 8: its three lowest frequencies are the
    Euler-Bernoulli clamped-free ones within the ANCF mesh's discretisation error (measured 2e-6, 8e-5,
    6e-4; bound 2x)."""
    for link in range(3):
        exudyn = exudyn_arm.cantilever_frequencies(ARM, link, 8, 3)
        beam = euler_bernoulli_frequencies(ARM.lengths[link], ARM.areas[link], ARM.youngs_modulus[link],
                                           ARM.density[link], ARM.second_moments[link], 3)
        np.testing.assert_array_less(np.abs(exudyn / beam - 1), [4e-6, 1.6e-4, 1.2e-3])


def test_exudyn_arm_conserves_energy_once_the_torque_stops():
    """The Exudyn arm (n_e = 4) driven for 1 s by one half-wave of the torque (zero at both ends, so the stop
    excites no axial ringing for the axial damping to take), then free for 0.5 s (rho_inf = 1, no numerical
    dissipation): its energy, computed from the nodes independently of Exudyn, stays constant to < 1e-5
    (measured 8e-7 at n_e = 8) while the torque has put several hundred J in."""
    params = ARM.replace(n_elements=4)
    drive = torque(3500.0)
    run = exudyn_arm.simulate(params, Q0, lambda t: drive(t) * (t < 1.0), 1.5, 2.5e-4, 4, rho_inf=1.0, held=False,
                              record_all_nodes=True)
    energy = run["energy"][run["times"] >= 1.01]
    drift = np.abs(energy - energy[0]).max() / energy[0]
    print(f"energy after the torque {energy[0]:.5g} J, relative drift {drift:.2e}")
    assert energy[0] > 50.0
    assert drift < 1e-5


def flexarm_run(params, modes, a):
    """Joint angles and tip on the 1 ms grid of flexarm's model under the continuous torque."""
    model = fm.build_model(params, modes=modes)
    state = initial_state(model, Q0)
    per = int(round(1e-3 / FLEXARM_STEP))
    q, tip, peak = [state.q[:3].copy()], [fm.tip_position(model, state.q)], 0.0
    drive = torque(a)
    for k in range(int(round(DURATION / FLEXARM_STEP))):
        state = advance(model, state, drive((k + 0.5) * FLEXARM_STEP), FLEXARM_STEP)
        peak = max(peak, abs(fm.tip_deflections(model, state.q)[0]) / params.lengths[0])
        if (k + 1) % per == 0:
            q.append(state.q[:3].copy())
            tip.append(fm.tip_position(model, state.q))
    return np.array(q), np.array(tip), peak


@pytest.fixture(scope="module")
def exudyn_reference():
    runs = {}
    for name, a in MOTIONS.items():
        run = exudyn_arm.simulate(ARM, Q0, torque(a), DURATION, EXUDYN_STEP, 8, held=False)
        every = int(round(1e-3 / EXUDYN_STEP))
        runs[name] = (run["q"][::every], run["tip"][::every])
    return runs


@pytest.mark.parametrize("motion, joint_bound, tip_bound, peak_range",
                         [("5%", 5e-4, 1e-3, (0.045, 0.055)), ("14%", None, 1e-2, (0.13, 0.16))])
def test_quadratic_geometry_matches_exudyn(exudyn_reference, motion, joint_bound, tip_bound, peak_range):
    """The quadratic geometry (n_e = 8, 8 Craig-Bampton coordinates per link) follows Exudyn over 4 s: at 5 %
    peak deflection joints <= 0.5 mrad and tip <= 1 mm (measured 0.41 mrad, 0.24 mm), at 14 % tip <= 10 mm
    (measured 4.6 mm): the issue's targets. The paper's linear geometry is far off on the same motions
    (measured 23 mrad / 36 mm at 5 %; at 14 % it softens past 19 % deflection, 2.7 m): at least 10x worse."""
    q_ref, tip_ref = exudyn_reference[motion]
    a = MOTIONS[motion]
    errors = {}
    for geometry in ("quadratic", "linear"):
        q, tip, peak = flexarm_run(ARM.replace(geometry=geometry), 8, a)
        errors[geometry] = (np.abs(q - q_ref).max(), np.linalg.norm(tip - tip_ref, axis=1).max(), peak)
    print(f"{motion}: quadratic joints {errors['quadratic'][0]:.2e} rad, tip {errors['quadratic'][1]:.2e} m "
          f"(peak {100 * errors['quadratic'][2]:.2f} %); linear joints {errors['linear'][0]:.2e} rad, tip "
          f"{errors['linear'][1]:.2e} m")
    joint, tip, peak = errors["quadratic"]
    assert peak_range[0] < peak < peak_range[1]
    assert tip <= tip_bound
    if joint_bound is not None:
        assert joint <= joint_bound
    assert errors["linear"][1] >= 10 * tip
