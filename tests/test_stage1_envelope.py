"""Stage 1 off the paper's defaults: each axis of the envelope and its corners (payload, material, geometry,
duration, circle, mesh, number of links), and the physical refusals (out of reach, too fast, impasse).

Acceptance per case (``flexarm.envelope.check_trajectory``, the same as for the paper's default): Eq. 5 elastic
residual <= 1e-6 of the inertial terms, exact FEM tip (nodal model) within 1e-6 m of the circle along the grid,
elastic coordinates below 1e-6 at both window ends, open-loop replay of tau_ff on the inversion model within
1 mm, and the rigid inverse at least 10x worse where it misses by more than 1 mm. Measured on this code: residual
<= 6e-8, tip <= 1e-8 m, replay <= 7e-6 m over 100 random cases (``flexarm bench --stage1-envelope``).
"""

import re

import numpy as np
import pytest

from flexarm.envelope import check_trajectory, table1_arm
from flexarm.ik import WorkspaceError
from flexarm.inversion import ImpasseError, InversionSettings, MotionTooFastError, build_trajectory
from flexarm.model import build_model, tip_deflections
from flexarm.params import PAPER_ARM
from flexarm.reference import CircleTrajectory

E, RHO = 206.0e9, 8253.0
L, A = np.array(PAPER_ARM.lengths), np.array(PAPER_ARM.areas)


def circle(centre=(8.0, 3.0), diameter=2.0, direction=1, revolutions=1.0, duration=12.0):
    return CircleTrajectory(centre=centre, diameter=diameter, start=(centre[0] + diameter / 2, centre[1]),
                            direction=direction, revolutions=revolutions, duration=duration)


CASES = {
    # payload between the grid points where the paper's slope weight loses hyperbolicity (0.5-1 kg)
    "payload 0.75 kg": (PAPER_ARM.replace(payload_mass=0.75), circle()),
    "payload 5 kg, E x0.9, rho x1.1": (PAPER_ARM.replace(payload_mass=5.0, youngs_modulus=0.9 * E,
                                                         density=1.1 * RHO), circle()),
    "E x1.1, rho x0.9, L x1.1, A x0.9": (PAPER_ARM.replace(youngs_modulus=1.1 * E, density=0.9 * RHO,
                                                           lengths=tuple(1.1 * L), areas=tuple(0.9 * A)), circle()),
    "L x0.9, A x1.1, payload 2.5 kg": (PAPER_ARM.replace(lengths=tuple(0.9 * L), areas=tuple(1.1 * A),
                                                         payload_mass=2.5), circle(centre=(7.0, 2.5))),
    "T = 60 s": (PAPER_ARM, circle(duration=60.0)),
    "T = 16 s": (PAPER_ARM, circle(duration=16.0)),
    "centre (9, 4), 3 m, clockwise, 2 revolutions, 24 s": (PAPER_ARM, circle((9.0, 4.0), 3.0, -1, 2.0, 24.0)),
    "centre (7, 2), 1 m, T = 9 s, payload 1 kg": (PAPER_ARM.replace(payload_mass=1.0),
                                                  circle((7.0, 2.0), 1.0, duration=9.0)),
    "n_e = 1": (PAPER_ARM.replace(n_elements=1), circle()),
    "n_e = 8, payload 3 kg": (PAPER_ARM.replace(n_elements=8, payload_mass=3.0), circle()),
    "2 links": (table1_arm(2), circle((5.0, 2.0))),
    "4 links, n_e = 3, payload 4 kg": (table1_arm(4).replace(n_elements=3, payload_mass=4.0),
                                       circle((10.0, 3.0), duration=20.0)),
}


@pytest.mark.slow  # a stage-1 solve each: 14-29 s
@pytest.mark.parametrize("name", list(CASES))
def test_stage1_converges_off_the_defaults(name):
    arm, path = CASES[name]
    trajectory = build_trajectory(arm, path)
    figures = check_trajectory(arm, path, trajectory)
    print(f"{name}: {trajectory.metadata['inversion']['output']} output, {figures['inversion']} model "
          f"(modes {figures['modes']}), slope weight {figures['gamma_slope_weight']}; residual "
          f"{figures['residual']:.2g}, tip {figures['tip_error_m']:.2g} m, replay {figures['replay_error_m']:.2g} m, "
          f"rigid {figures['rigid_error_m']:.2g} m, ends {figures['window_end_elastic']:.2g}")
    assert figures["failed"] == [], f"{name}: acceptance failed for {figures['failed']}: {figures}"
    assert trajectory.q_f.shape[1] == arm.n_links * 2 * arm.n_elements  # stored on the nodal mesh


def test_fine_mesh_inverse_matches_the_paper_mesh():
    """On n_e = 4 the inversion runs on the Craig-Bampton model (2 fixed-interface modes): its tip deflections
    agree with the nodal n_e = 2 inverse within 1 % (both resolve the quasi-static bending shape; measured
    0.02 %), and the file's q_f is nodal on the n_e = 4 mesh."""
    coarse, fine = build_trajectory(PAPER_ARM), build_trajectory(PAPER_ARM.replace(n_elements=4))
    assert fine.metadata["inversion"]["model"] == "craig-bampton"
    assert fine.metadata["inversion"]["fixed_interface_modes"] == 2

    def tips(trajectory, n_elements):
        model = build_model(PAPER_ARM.replace(n_elements=n_elements))
        return np.abs(tip_deflections(model, np.concatenate([trajectory.q_rd, trajectory.q_f], 1))).max(0)

    np.testing.assert_allclose(tips(fine, 4), tips(coarse, 2), rtol=0.01)


def test_too_fast_is_refused_with_the_shortest_valid_duration_which_then_converges():
    """T = 6 s bends link 1 beyond 5 % of its length: the error names the link, the deflection, the limit and
    the computed shortest valid T; that T converges, with link 1 just inside the limit."""
    with pytest.raises(MotionTooFastError) as refused:
        build_trajectory(PAPER_ARM, circle(duration=6.0))
    message = str(refused.value)
    print(message)
    assert re.search(r"link 1 would deflect 5\.\d+ % of its length.*valid to 5 %", message)
    shortest = float(re.search(r"shortest valid T is ([0-9.]+) s", message).group(1))
    assert 6.0 < shortest < 7.0
    trajectory = build_trajectory(PAPER_ARM, circle(duration=shortest))
    ratio = max(trajectory.metadata["inversion"]["max_deflection_ratio"])
    assert 0.045 < ratio <= 0.05, f"deflection at the shortest valid T: {ratio:.4f} of link 1's length"


def test_circle_out_of_reach_is_refused_with_its_numbers():
    with pytest.raises(WorkspaceError, match=r"out of reach: its point .* is 12\.\d+ m from the base and the arm "
                                             r"reaches 12 m"):
        build_trajectory(PAPER_ARM, circle(centre=(11.0, 3.0), diameter=2.0))


def test_impasse_is_reported_only_when_no_admissible_output_is_left():
    """Restricted to the tip-chord output (slope weight 1) on the nodal mesh, Eq. 6 has zeros beyond what a
    1 ms grid resolves: refused as impasse with the reason per candidate. With the automatic choice the same
    arm and motion converge."""
    restricted = InversionSettings(modes=2, gamma_slope_weights=(1.0,))
    with pytest.raises(ImpasseError, match="every admissible output.*modified output on the nodal model, slope "
                                           "weight 1"):
        build_trajectory(PAPER_ARM, circle(duration=7.0), settings=restricted)
    assert build_trajectory(PAPER_ARM, circle(duration=7.0)).metadata["inversion"]["output"] in ("modified",
                                                                                                "exact-tip")
