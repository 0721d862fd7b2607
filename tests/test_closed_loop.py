"""Stage 2 on the paper scenario (Sec. 4.2-4.3, Figs. 7-10): the FEM plant, with the unmodelled payload, under
the sampled Eq. 8 controller (1 ms zero-order hold), with 8 s of held final reference after the trajectory."""

import json
from pathlib import Path

import numpy as np
import pytest

from flexarm.metrics import tracking_metrics
from flexarm.params import PAPER_ARM
from flexarm.simulate import run_variant
from harness.demo import PAPER_ROWS

pytestmark = pytest.mark.slow

EXTRA_REST = 8.0  # s after the trajectory window: long enough to tell settling from drift
RESULTS = json.loads((Path(__file__).resolve().parent / "data" / "results.json").read_text())
# Committed figures (tests/data/results.json, the README's stage-2 table) against this run: the rigid rows do not
# depend on stage 1 and reproduce to round-off; the others move with stage 1's own reproducibility (its q_rd
# differs by <= 7.4e-9 rad between numpy 2.2 / 2.4 and the cached builds, its exact tip by <= 7.5e-10 m,
# measured), i.e. <= 2.4e-3 of the 0 kg robust tip error (0.315 um); asserted with 5x that (1.2 %).
MATCH_REL_MEASURED = 2.4e-3


@pytest.fixture(scope="module")
def runs(paper_trajectory):
    cases = [("robust", 0.0), ("rigid", 0.0), ("robust", 5.0), ("feedforward", 5.0), ("rigid", 5.0)]
    results = {}
    for variant, payload in cases:
        result = run_variant(variant, payload, paper_trajectory, plant_params=PAPER_ARM, extra_rest=EXTRA_REST)
        results[variant, payload] = result
        m = tracking_metrics(result)
        print(f"{variant:11s} M_p = {payload} kg: tip max {m['tip_error_max_m']:.3e} m, rms {m['tip_error_rms_m']:.3e} m;"
              f" joint max {np.round(m['joint_error_max_rad'], 7)} rad")
    return results


PAPER_ROW = PAPER_ROWS[0]  # the README's row of the paper's scenario


def test_runs_match_the_committed_results(runs):
    """The README's rows of the paper's scenario are what the code computes now (EXTRA_REST is the demo's default
    rest)."""
    assert RESULTS["rest_s"] == EXTRA_REST
    committed = {(r["variant"], r["payload_kg"]): r for r in RESULTS["stage2"] if r["variant"] == PAPER_ROW}
    assert len(committed) == 2
    for (_, payload), result in [(key, r) for key, r in runs.items() if key[0] == "robust"]:
        key = (PAPER_ROW, payload)
        m, c = tracking_metrics(result), committed[key]
        for name in ("tip_error_max_m", "tip_error_rms_m"):
            assert m[name] == pytest.approx(c[name], rel=5 * MATCH_REL_MEASURED), (key, name)
        # joint errors of 1e-8 rad (0 kg) sit at the scale of stage 1's own q_rd reproducibility (7.4e-9 rad)
        np.testing.assert_allclose(m["joint_error_max_rad"], c["joint_error_max_rad"], rtol=5 * MATCH_REL_MEASURED,
                                   atol=1e-8, err_msg=str(key))


def test_robust_keeps_the_exact_tip_within_1um_without_payload(runs):
    """(a) Stable-inversion feedforward + robust PD, M_p = 0: exact FEM tip error over the whole run (motion
    and 8 s of rest) measured 0.315 um max; asserted <= 1 um (3x; the paper's figure-level claim is mm)."""
    assert tracking_metrics(runs["robust", 0.0])["tip_error_max_m"] <= 1e-6


def test_robust_with_payload_stays_bounded_after_the_motion(runs):
    """(b) M_p = 5 kg: the errors of the robust loop do not grow over the rest after the motion (the last
    third of the rest window is no larger than the first)."""
    result = runs["robust", 5.0]
    for quantity in ("joint", "tip"):
        growth = result.error_growth(quantity=quantity)
        print(f"robust, 5 kg, {quantity} error over the rest window: first {growth['first']:.3e}, "
              f"last {growth['last']:.3e}")
        assert growth["ratio"] <= 1.0


def test_feedforward_alone_drifts_with_payload_while_robust_does_not(runs):
    """(c) M_p = 5 kg: Eq. 7 alone (no feedback) lets the joint error keep growing after the motion (rigid-body
    modes are uncontrolled); with the robust feedback it does not."""
    drift = runs["feedforward", 5.0].error_growth(quantity="joint")
    held = runs["robust", 5.0].error_growth(quantity="joint")
    print(f"joint error growth over the rest window: feedforward {drift['ratio']:.2f}, robust {held['ratio']:.2f}")
    assert drift["ratio"] > 2.0
    assert held["ratio"] <= 1.0


def test_robust_beats_the_rigid_inverse_by_3e5_on_the_tip(runs):
    """(d) M_p = 0: the stable-inversion design's tip error is measured 9.5e5x below the rigid inverse's (same
    gains; 300 mm vs 0.315 um), asserted >= 3e5x; with the payload measured 7.2x better, asserted >= 3x."""
    robust = tracking_metrics(runs["robust", 0.0])["tip_error_max_m"]
    rigid = tracking_metrics(runs["rigid", 0.0])["tip_error_max_m"]
    print(f"tip error max: robust {robust:.3e} m, rigid inverse {rigid:.3e} m, ratio {rigid / robust:.3g}")
    assert rigid >= 3e5 * robust
    robust5 = tracking_metrics(runs["robust", 5.0])["tip_error_max_m"]
    rigid5 = tracking_metrics(runs["rigid", 5.0])["tip_error_max_m"]
    print(f"5 kg: ratio {rigid5 / robust5:.3g}")
    assert rigid5 >= 3 * robust5
