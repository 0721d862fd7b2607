"""Regression against the committed reference CSVs: the session's FMUs pass unperturbed over the whole window,
and fail with a readable report when an FMU is perturbed on purpose (``--set``) by far less than matters."""

import json
from pathlib import Path

import pytest
from fmpy.util import read_csv, write_csv

from flexarm.params import PAPER_ARM
from harness import cli
from harness.master import LoopResult
from harness.regress import (REFERENCE_DIR, SCENARIOS, TUBES_FILE, check_scenario, format_report, load_tubes,
                             run_regression)
from harness.settings import parse_setting, settings_from

# The perturbation runs stop at PERTURBATION_STOP s (2.5 s of motion from t0 = -0.5 s): every perturbation
# below leaves its tube by >= 10x well before then (see test_perturbed_fmus_fail), and the five runs cost
# ~1/4 of the whole window each.
PERTURBATION_STOP = 2.0


def scenario(name):
    return [s for s in SCENARIOS if s["name"] == name]


@pytest.fixture(scope="module")
def unperturbed(regression_loop):
    """The regression's check of the session's runs of its scenarios (run_regression runs them itself in the
    perturbation tests below)."""
    entries = [check_scenario(s["name"], regression_loop(s["name"]), REFERENCE_DIR) for s in SCENARIOS]
    report = {"passed": all(e["passed"] for e in entries), "scenarios": entries, "settings": {}}
    return {**report, "text": format_report(report)}


def test_committed_references_pass_over_the_whole_window(unperturbed):
    print(unperturbed["text"])
    assert unperturbed["passed"], unperturbed["text"]
    assert [e["scenario"] for e in unperturbed["scenarios"]] == [s["name"] for s in SCENARIOS]
    for entry in unperturbed["scenarios"]:  # the whole DefaultExperiment window of the paper FMUs
        assert entry["stop_time"] == pytest.approx(12.5) and entry["last_time"] == pytest.approx(12.5)


def test_tubes_are_per_scenario_and_per_signal():
    """Every reference column has its own tube, from the measured reproducibility (tubes.json), and the tube of
    the 0 kg Gauss-Seidel tip is far below the smallest regression that matters: motor_inertia[2] +1 % moves it
    by ~18 um, so a tube of 1e-4 m (the old one-size tube) would hide it."""
    tubes = load_tubes(REFERENCE_DIR)
    data = json.loads((REFERENCE_DIR / TUBES_FILE).read_text())
    assert data["environments"], "the tubes file says which environments the reruns came from"
    for s in SCENARIOS:
        columns = read_csv(str(REFERENCE_DIR / f"{s['name']}.csv")).dtype.names[1:]
        assert set(tubes[s["name"]]) == set(columns)
        for column, entry in data["scenarios"][s["name"]].items():
            assert entry["tube"] >= entry["measured"], (s["name"], column)
    gauss_seidel_tip = max(tubes["payload0_gauss-seidel"][c] for c in ("plant.tip_x", "plant.tip_y"))
    assert gauss_seidel_tip < 1e-6  # 18x below the motor_inertia[2] +1 % effect at least
    # tau, q and tip are sized separately, not by one number
    assert len({round(v, 20) for v in tubes["payload5_jacobi"].values()}) > 5


PERTURBATIONS = [  # (id, scenario, settings text); the effects were measured through the FMUs (issue 16)
    ("damping+10%", "payload0_gauss-seidel", [f"plant.damping_ratio={PAPER_ARM.damping_ratio * 1.1!r}"]),
    ("motor_inertia[2]+1%", "payload0_gauss-seidel", [f"plant.motor_inertia[2]={PAPER_ARM.motor_inertia[1] * 1.01!r}"]),
    ("youngs_modulus+1%", "payload0_gauss-seidel", [f"plant.youngs_modulus={PAPER_ARM.youngs_modulus[0] * 1.01!r}"]),
    ("payload 0.1 kg", "payload0_gauss-seidel", ["plant.payload_mass=0.1"]),
    ("Kv-5%", "payload5_gauss-seidel", ["controller.Kv=72.2"]),
]


@pytest.mark.parametrize("name, scenario_name, texts", PERTURBATIONS, ids=[p[0] for p in PERTURBATIONS])
def test_perturbed_fmus_fail(fmu_pair, name, scenario_name, texts):
    plant, controller, _ = fmu_pair
    report = run_regression(plant, controller, scenarios=scenario(scenario_name), stop_time=PERTURBATION_STOP,
                            settings=settings_from(texts))
    print(report["text"])
    assert not report["passed"], report["text"]
    entry = report["scenarios"][0]
    assert entry["reached_stop"], "a perturbation this small must not stop the run"
    failures = {f["signal"]: f for f in entry["failures"]}
    assert {"plant.tip_x", "plant.tip_y"} & set(failures), sorted(failures)
    # readable: what was perturbed, which scenario failed, which signal, when and by how much
    assert f"FMUs perturbed on purpose: {texts[0]}" in report["text"]
    assert f"FAIL {scenario_name}" in report["text"]
    assert "samples outside the tube" in report["text"] and "|diff| =" in report["text"]
    # the perturbation is well outside the tube, not at its edge
    worst = max(failures.values(), key=lambda f: f["max_diff"] / f["tolerance"])
    assert worst["max_diff"] > 10 * worst["tolerance"], worst


def test_regress_command_reports_a_perturbation(fmu_pair, capsys):
    plant, controller, _ = fmu_pair
    code = cli.main(["regress", "--plant", plant, "--controller", controller, "--scenario", "payload0_gauss-seidel",
                     "--stop-time", "0.5", "--set", "plant.payload_mass=0.1"])
    out = capsys.readouterr().out
    assert code == 1, out
    assert "FMUs perturbed on purpose: plant.payload_mass=0.1" in out and "FAIL payload0_gauss-seidel" in out
    assert "FAILED: 0/1 scenarios" in out


@pytest.mark.parametrize("text", ["damping_ratio=0.1", "motor.Kv=1", "plant.Kv", "plant.Kv=", "plant.=3"])
def test_bad_setting_is_refused_in_one_line(text, capsys):
    with pytest.raises(ValueError, match="COMPONENT.NAME=VALUE"):
        parse_setting(text)
    assert cli.main(["regress", "--set", text]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("flexarm regress: error:")


def test_settings_parse():
    assert settings_from(["plant.motor_inertia[2]=404", "controller.Kv=72.2", "plant.damping_ratio=0.011"]) == {
        "plant": {"motor_inertia[2]": "404", "damping_ratio": "0.011"}, "controller": {"Kv": "72.2"}}


def test_regression_tip_shift_fails_with_plot(fmu_pair, tmp_path):
    """A 1 um tip shift late in the run (3x the 0 kg Gauss-Seidel tip tracking error, far below the old 1e-4 m
    tube) fails, on exactly the shifted signals, from the time of the shift."""
    plant, controller, _ = fmu_pair
    name = "payload0_gauss-seidel"
    shifted = tmp_path / "ref"
    shifted.mkdir()
    r = read_csv(str(REFERENCE_DIR / f"{name}.csv"))
    late = r["time"] >= 1.25
    r["plant.tip_x"][late] += 1e-6
    r["plant.tip_y"][late] -= 1e-6
    write_csv(str(shifted / f"{name}.csv"), r)
    (shifted / TUBES_FILE).write_text((REFERENCE_DIR / TUBES_FILE).read_text())
    report = run_regression(plant, controller, shifted, plot_dir=tmp_path / "plots", scenarios=scenario(name),
                            stop_time=PERTURBATION_STOP)
    print(report["text"])
    assert not report["passed"]
    failures = {f["signal"]: f for f in report["scenarios"][0]["failures"]}
    assert set(failures) == {"plant.tip_x", "plant.tip_y"}
    for f in failures.values():  # the shift, up to the run's own tracking of the reference
        assert f["first_time"] == pytest.approx(1.25) and f["max_diff"] == pytest.approx(1e-6, rel=1e-3)
    assert "plant.tip_x" in report["text"] and "t = 1.25" in report["text"]
    assert Path(report["scenarios"][0]["plot"]).is_file()


def test_regression_run_stopping_early_is_reported(fmu_pair):
    plant, controller, _ = fmu_pair
    # the plant rejects a negative payload: the run never starts
    report = run_regression(plant, controller, scenarios=scenario("payload0_gauss-seidel"),
                            settings={"plant": {"payload_mass": -1.0}})
    print(report["text"])
    entry = report["scenarios"][0]
    assert not report["passed"] and not entry["reached_stop"] and not entry["completed"]
    assert "did NOT reach its stop time" in report["text"]


def test_truncated_result_is_reported():
    r = read_csv(str(REFERENCE_DIR / "payload0_jacobi.csv"))
    truncated = LoopResult(r[r["time"] <= 1.0], completed=True, stop_time=1.0, message="completed", wall_s=0.1, log=[])
    entry = check_scenario("payload0_jacobi", truncated, REFERENCE_DIR)
    assert not entry["passed"] and not entry["reached_stop"] and entry["last_time"] == pytest.approx(1.0)
    assert entry["stop_time"] == pytest.approx(12.5)  # the reference's whole window
    assert entry["failures"] == []  # what exists matches; only the missing tail fails it


def test_missing_tube_is_an_error(tmp_path):
    r = read_csv(str(REFERENCE_DIR / "payload0_jacobi.csv"))
    write_csv(str(tmp_path / "payload0_jacobi.csv"), r)  # no tubes file beside it
    run = LoopResult(r, completed=True, stop_time=12.5, message="completed", wall_s=0.1, log=[])
    entry = check_scenario("payload0_jacobi", run, tmp_path)
    assert not entry["passed"] and "no tube for" in entry["error"]
