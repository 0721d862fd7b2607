"""The command line: machine-readable output and one-line errors with a non-zero exit.

The fmu-engine tests take the session build (``built_fmus``) only to order it first: their own build of the
default FMUs into dist/ then finds the stage-1 trajectories and compiled kernels in the shared cache, instead of
compiling them at the same time as the session build does on another worker."""

import json

import numpy as np

from flexarm.beam import euler_bernoulli_frequencies
from harness.cli import main
from flexarm.model import build_model
from flexarm.params import ArmParameters


def test_modes_json_matches_the_model(capsys):
    assert main(["modes", "--elements", "3", "--joints", "0.1", "0.2", "0.3", "--payload", "5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    params = ArmParameters(n_elements=3, payload_mass=5.0)
    model = build_model(params)
    assert len(out["arm_hz"]) == model.n_elastic and len(out["links_hz"]) == 3
    # independently of the FEM: Euler-Bernoulli's clamped-free frequencies; n_e = 3 is measured +0.010 %,
    # +0.33 %, +1.25 % above them on modes 1-3 (FEM stiffening), asserted within 2x that and above
    for i, hz in enumerate(out["links_hz"]):
        exact = euler_bernoulli_frequencies(params.lengths[i], params.areas[i], params.youngs_modulus[i],
                                            params.density[i], params.second_moments[i], 3)
        excess = np.array(hz[:3]) / exact - 1.0
        assert np.all(excess > 0) and np.all(excess < [2e-4, 6.6e-3, 2.5e-2]), excess
    # the locked arm's lowest mode lies below every link's clamped one (the links' roots are not clamped)
    assert 0 < out["arm_hz"][0] < min(hz[0] for hz in out["links_hz"])
    assert out["arm_hz"] == sorted(out["arm_hz"])


def test_bad_input_prints_one_line_and_exits_non_zero(capsys):
    assert main(["modes", "--elements", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "n_elements = -1" in err[0]
    assert main(["modes", "--joints", "0.1", "0.2"]) == 2
    assert "--joints needs 3 angles" in capsys.readouterr().err


def test_trajectory_and_simulate_json_keys(tmp_path, capsys):
    """The stage-1 and stage-2 commands report the documented keys, and write the file and plots asked for."""
    out = tmp_path / "traj.npz"
    assert main(["trajectory", "--out", str(out), "--plot", str(tmp_path / "p"), "--json"]) == 0
    stage1 = json.loads(capsys.readouterr().out)
    for key in ("max_qdd", "ilc_iterations", "residual", "replay_tip_error_max_m", "rigid_tip_error_max_m",
                "duration_s"):
        assert key in stage1
    assert out.exists() and len(list((tmp_path / "p").glob("fig*.png"))) == 4
    assert stage1["replay_tip_error_max_m"] < 1e-3 < stage1["rigid_tip_error_max_m"]
    assert main(["simulate", "--engine", "inprocess", "--payload", "5", "--rest", "0.5", "--json"]) == 0
    stage2 = json.loads(capsys.readouterr().out)
    assert stage2["variant"] == "robust" and stage2["payload_kg"] == 5.0
    assert len(stage2["joint_error_max_rad"]) == 3 and stage2["tip_error_rms_m"] <= stage2["tip_error_max_m"]


def test_fmu_engine_writes_fmpy_results_and_metrics(built_fmus, tmp_path, capsys):
    """`flexarm simulate` (engine fmu, the default) runs both FMUs through the fmpy master and writes the
    results in fmpy's CSV convention plus the metrics JSON; the in-process loop gives the same tip errors."""
    from fmpy.util import read_csv

    assert main(["simulate", "--payload", "5", "--out", str(tmp_path), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    for key in ("tip_error_max_m", "tip_error_rms_m", "joint_error_max_rad", "payload_kg", "wall_s", "rtf"):
        assert key in metrics
    result = read_csv(str(tmp_path / "result_gauss-seidel_5kg.csv"))
    assert result["time"][-1] == 12.5 and "plant.tip_x" in result.dtype.names
    assert json.loads((tmp_path / "metrics_gauss-seidel_5kg.json").read_text())["completed"] is True
    assert 0.04 < metrics["tip_error_max_m"] < 0.06  # the unmodelled payload's deflection (in process: 50.9 mm)


def test_fmu_engine_takes_start_values_from_a_scenario_file_and_the_command_line(built_fmus, tmp_path, capsys):
    scenario = tmp_path / "scenario.json"
    scenario.write_text(json.dumps({"plant": {"payload_mass": 2.0}, "controller": {"feedback": True}}))
    assert main(["simulate", "--scenario", str(scenario), "--set", "controller.feedback=false", "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["completed"] and metrics["payload_kg"] == 2.0
    assert metrics["start_values"] == {"plant": {"payload_mass": 2.0}, "controller": {"feedback": "false"}}
    assert metrics["tip_error_max_m"] > 1e-2  # feedforward alone with an unmodelled 2 kg payload


def test_fmu_engine_start_value_errors_are_one_line(built_fmus, tmp_path, capsys):
    assert main(["simulate", "--set", "plant.no_such_parameter=1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "plant has no variable 'no_such_parameter'" in err
    assert main(["simulate", "--set", "controller.feedback=maybe"]) == 2
    assert "controller.feedback = 'maybe' is not a valid Boolean value" in capsys.readouterr().err
    assert main(["simulate", "--set", "plant.payload_mass=-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "payload_mass = -1.0 kg rejected" in err
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["simulate", "--scenario", str(bad)]) == 2
    assert "scenario file" in capsys.readouterr().err


def test_options_of_the_other_engine_are_refused_in_one_line(capsys):
    """`simulate --duration 8` runs the built T = 12 s FMUs; it must not report their result as T = 8 s."""
    assert main(["simulate", "--duration", "8", "--elements", "4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not read --elements, --duration, only --engine inprocess" in err[0], err
    assert main(["simulate", "--engine", "inprocess", "--set", "plant.damping_ratio=0.02", "--step", "2e-3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not read --step, --set, only --engine fmu" in err[0], err


def test_interface_prints_the_table_for_n_links(capsys):
    from flexarm_fmu.interface import markdown_table

    assert main(["interface", "--links", "3"]) == 0
    assert capsys.readouterr().out == markdown_table(3) + "\n"
    assert main(["interface", "--links", "4", "--json"]) == 0
    described = json.loads(capsys.readouterr().out)
    assert [v["name"] for v in described["plant"] if v["causality"] == "input"] == [f"tau[{i}]" for i in range(1, 5)]
    assert main(["interface", "--links", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "n_links = 0" in err


def test_build_refuses_a_bad_trajectory_file_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a trajectory")
    assert main(["build", "--trajectory", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bad.npz" in err and "not a valid .npz" in err
    assert main(["build", "--trajectory", str(bad), "--duration", "10"]) == 2
    assert "--duration" in capsys.readouterr().err
