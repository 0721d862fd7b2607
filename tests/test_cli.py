"""The command line: machine-readable output and one-line errors with a non-zero exit.

The fmu-engine tests run the session build (``built_fmus``, the paper's scenario) through ``--fmus DIR``."""

import json
import os

import numpy as np
import pytest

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
    assert len(err) == 1 and "--elements: -1 is not an integer >= 1" in err[0]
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


def _fmus(built_fmus) -> str:
    return str(built_fmus["plant"]["path"].parent)


def test_fmu_engine_writes_fmpy_results_and_metrics(built_fmus, tmp_path, capsys):
    """`flexarm simulate` (engine fmu, the default) runs both FMUs through the fmpy master and writes the
    results in fmpy's CSV convention plus the metrics JSON; the in-process loop gives the same tip errors."""
    from fmpy.util import read_csv

    assert main(["simulate", "--fmus", _fmus(built_fmus), "--payload", "5", "--out", str(tmp_path), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    for key in ("tip_error_max_m", "tip_error_rms_m", "joint_error_max_rad", "payload_kg", "wall_s", "rtf"):
        assert key in metrics
    result = read_csv(str(tmp_path / "result_robust_gauss-seidel_5kg.csv"))
    assert result["time"][-1] == 12.5 and "plant.tip_x" in result.dtype.names
    assert json.loads((tmp_path / "metrics_robust_gauss-seidel_5kg.json").read_text())["completed"] is True
    assert metrics["built"] == ("3-link arm, n_e = 2, plant geometry linear, stage 1 inverted on the linear model")
    assert 0.04 < metrics["tip_error_max_m"] < 0.06  # the unmodelled payload's deflection (in process: 50.9 mm)


def test_fmu_engine_takes_start_values_from_a_scenario_file_and_the_command_line(built_fmus, tmp_path, capsys):
    scenario = tmp_path / "scenario.json"
    scenario.write_text(json.dumps({"plant": {"payload_mass": 2.0}, "controller": {"feedback": True}}))
    assert main(["simulate", "--fmus", _fmus(built_fmus), "--scenario", str(scenario), "--set",
                 "controller.feedback=false", "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["completed"] and metrics["payload_kg"] == 2.0
    assert metrics["start_values"] == {"plant": {"payload_mass": 2.0}, "controller": {"feedback": "false"}}
    assert metrics["tip_error_max_m"] > 1e-2  # feedforward alone with an unmodelled 2 kg payload


def test_fmu_engine_start_value_errors_are_one_line(built_fmus, tmp_path, capsys):
    fmus = ["--fmus", _fmus(built_fmus)]
    assert main(["simulate", *fmus, "--set", "plant.no_such_parameter=1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "has no parameter or input 'no_such_parameter'" in err
    assert main(["simulate", *fmus, "--set", "controller.feedback=maybe"]) == 2
    assert "controller.feedback = 'maybe' is not a valid Boolean value" in capsys.readouterr().err
    assert main(["simulate", *fmus, "--set", "plant.payload_mass=-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "payload_mass = -1.0 kg rejected" in err
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["simulate", *fmus, "--scenario", str(bad)]) == 2
    assert "scenario file" in capsys.readouterr().err


def test_options_of_the_other_engine_are_refused_in_one_line(capsys):
    """`simulate --duration 8` runs the built T = 12 s FMUs; it must not report their result as T = 8 s."""
    assert main(["simulate", "--duration", "8", "--elements", "4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not read --elements, --duration, only --engine inprocess" in err[0], err
    assert main(["simulate", "--engine", "inprocess", "--set", "plant.damping_ratio=0.02", "--step", "2e-3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not read --step, --set, only --engine fmu" in err[0], err
    assert main(["simulate", "--fmus", "somewhere", "--engine", "inprocess"]) == 2
    assert "does not read --fmus" in capsys.readouterr().err


def test_interface_prints_the_table_for_n_links(capsys):
    from flexarm_fmu.interface import markdown_table

    assert main(["interface", "--links", "3"]) == 0
    assert capsys.readouterr().out == markdown_table(3) + "\n"
    assert main(["interface", "--links", "4", "--json"]) == 0
    described = json.loads(capsys.readouterr().out)
    assert [v["name"] for v in described["plant"] if v["causality"] == "input"] == [f"tau[{i}]" for i in range(1, 5)]
    assert main(["interface", "--links", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--links: 0 is not an integer >= 1" in err


def test_build_refuses_a_bad_trajectory_file_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a trajectory")
    assert main(["build", "--trajectory", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bad.npz" in err and "not a valid .npz" in err
    assert main(["build", "--trajectory", str(bad), "--duration", "10"]) == 2
    assert "--duration" in capsys.readouterr().err


# ------------------------------------------------------------------------------ the command line as users meet it
def test_the_command_line_starts_without_importing_the_library():
    """`flexarm --help` builds every command's parser without numpy, numba, fmpy or the library (importing them
    all is what took 11.5 s)."""
    import subprocess
    import sys

    code = ("import sys; from harness.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('numpy', 'numba', 'scipy', 'fmpy', 'flexarm') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_version(capsys):
    from importlib.metadata import version

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"flexarm-fmu {version('flexarm-fmu')}"


def test_the_help_states_the_library_defaults():
    """The parsers state defaults without importing the library; they must be the library's."""
    from flexarm.reference import DEFAULT_DURATION, CircleTrajectory
    from flexarm.simulate import VARIANTS
    from harness.cli import fmus, options, runs
    from harness.fmu_build import PLANT_GEOMETRY

    circle = CircleTrajectory()
    assert options.DEFAULT_DURATION_S == DEFAULT_DURATION
    assert (options.DEFAULT_CENTRE_M, options.DEFAULT_DIAMETER_M) == (circle.centre, circle.diameter)
    assert fmus.DEFAULT_PLANT_GEOMETRY == PLANT_GEOMETRY and runs.VARIANTS == VARIANTS
    from harness.batch import IN_PROCESS_VARIANTS, VARIANT_PARAMETERS

    assert runs.BATCH_VARIANTS == (*VARIANT_PARAMETERS, *IN_PROCESS_VARIANTS)


def test_simulate_runs_the_fmus_it_is_given_and_names_files_by_variant(built_fmus, tmp_path, monkeypatch, capsys):
    """Nothing is rebuilt or overwritten: the FMUs in --fmus run as they are (no dist/ appears in the working
    directory), and two variants into one --out keep both results."""
    folder = built_fmus["plant"]["path"].parent
    monkeypatch.chdir(tmp_path)
    before = {p: p.stat().st_mtime_ns for p in folder.rglob("*.fmu")}
    for variant in ("robust", "feedforward"):
        assert main(["simulate", "--fmus", str(folder), "--variant", variant, "--out", "runs"]) == 0
    printed = capsys.readouterr()
    assert {p: p.stat().st_mtime_ns for p in folder.rglob("*.fmu")} == before
    assert not (tmp_path / "dist").exists()
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [
        "metrics_feedforward_gauss-seidel_0kg.json", "metrics_robust_gauss-seidel_0kg.json",
        "result_feedforward_gauss-seidel_0kg.csv", "result_robust_gauss-seidel_0kg.csv"]
    assert "plant geometry linear, stage 1 inverted on the linear model" in printed.out
    assert "um" in printed.out and "co-simulation:" not in printed.err  # no progress bar off a terminal


def test_a_fmus_folder_without_fmus_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "--fmus", "elsewhere"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no FlexArmPlant.fmu or RobustController.fmu in elsewhere" in err
    assert not (tmp_path / "dist").exists()


@pytest.mark.parametrize("argv, message", [
    (["simulate", "--step", "0"], "--step: 0 is not a finite number > 0"),
    (["simulate", "--set", "plant.payload_mas=2"], "did you mean plant.payload_mass?"),
    (["simulate", "--set", "plant.tip_x=2"], "no parameter or input 'tip_x'"),
    (["simulate", "--out", "/proc/flexarm"], "cannot write into /proc/flexarm"),
    (["batch", "--payload", "1", "--out", "sweep.xlsx"], "unknown extension '.xlsx'; one of .csv, .parquet"),
    (["build", "--arm", "payload_mas=2"], "did you mean payload_mass?"),
    (["build", "--arm", "geometry=linear"], "--plant-geometry and --inversion-geometry"),
    (["build", "--set", "payload_mass=2"], "unrecognized arguments: --set"),
    (["regress", "--plant", "plant.fmu"], "--plant and --controller go together"),
    (["regress", "--scenario", "payload9"], "no such scenario (one of payload0_gauss-seidel"),
    (["bench", "--fmu"], "the following arguments are required: MODE"),
    (["simulate", "--variant", "tip-robust"], "--variant tip-robust runs in process only (--engine inprocess)"),
    (["batch", "--samples", "2", "--variants", "tip-robust"], "variant tip-robust runs in process only"),
    (["batch", "--samples", "2", "--per-link"], "--per-link runs with --engine inprocess only"),
    (["batch", "--corners", "--spread", "1.5"], "--spread: 1.5 is not a number in [0, 1)"),
])
def test_arguments_are_checked_before_anything_is_built_or_run(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err, err
    assert list(tmp_path.iterdir()) == []  # no dist/, no FMU build, no output


def test_a_file_that_is_no_fmu_is_refused_in_one_line(tmp_path, capsys):
    text = tmp_path / "text.npz"
    text.write_text("not an FMU")
    assert main(["regress", "--plant", str(text), "--controller", str(text)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "text.npz: not an FMU built by flexarm build" in err


def test_build_options_have_one_meaning():
    """--arm payload_mass is the arm's payload (plant and controller), --payload the plant's alone (unknown to
    the controller); stage 1 inverts the plant's geometry unless told otherwise."""
    from harness.cli import build_parser
    from harness.cli.fmus import build_arguments

    def built(*argv):
        kw = build_arguments(build_parser().parse_args(["build", *argv]))
        return kw["nominal"], kw["plant_arm"]

    nominal, plant = built("--arm", "payload_mass=2")
    assert nominal.payload_mass == plant.payload_mass == 2.0
    nominal, plant = built("--arm", "payload_mass=2", "--payload", "1")
    assert (nominal.payload_mass, plant.payload_mass) == (2.0, 1.0)
    nominal, plant = built()
    assert nominal.geometry == plant.geometry == "quadratic" and nominal.payload_mass == plant.payload_mass == 0.0
    nominal, plant = built("--inversion-geometry", "linear")
    assert (nominal.geometry, plant.geometry) == ("linear", "quadratic")
    nominal, plant = built("--plant-geometry", "linear", "--arm", "lengths=4.5,4.0")
    assert nominal.geometry == plant.geometry == "linear" and nominal.n_links == plant.n_links == 2


def test_stage_messages_go_to_stderr_unless_quiet(capsys):
    import logging

    from harness.cli import output

    for quiet in (False, True):
        output.configure(quiet)
        logging.getLogger("harness.fmu_build").info("stage message")
        logging.getLogger("flexarm.inversion").info("library message")
        assert capsys.readouterr().err == ("" if quiet else "stage message\nlibrary message\n")
    output.configure(False)


def test_the_progress_bar_shows_on_a_terminal_only_without_quiet(built_fmus, tmp_path):
    """The co-simulation's bar goes to standard error when that is a terminal (a pseudo-terminal here)."""
    import subprocess
    import sys
    import threading

    folder = str(built_fmus["plant"]["path"].parent)
    for quiet in ([], ["--quiet"]):
        leader, follower = os.openpty()
        chunks = []
        reader = threading.Thread(target=lambda: chunks.extend(iter(lambda: _read(leader), b"")))
        reader.start()
        code = subprocess.run([sys.executable, "-m", "harness.cli", *quiet, "simulate", "--fmus", folder, "--json"],
                              stdout=subprocess.DEVNULL, stderr=follower, cwd=tmp_path).returncode
        os.close(follower)
        reader.join()
        os.close(leader)
        assert code == 0
        assert (b"s simulated" in b"".join(chunks)) is not bool(quiet)


def _read(fd) -> bytes:
    try:
        return os.read(fd, 4096)
    except OSError:  # the terminal's other end closed
        return b""


def test_tables_are_written_with_lf_line_ends(tmp_path):
    from harness.batch import write_table

    path = write_table([{"case": 0, "tip_error_max_m": 1e-3}, {"case": 1, "tip_error_max_m": 2e-3}],
                       tmp_path / "t.csv")
    assert open(path, "rb").read().count(b"\r") == 0


# ------------------------------------------------------------------------- the default build inverts its plant
def _committed_row(variant: str, payload: float) -> dict:
    from pathlib import Path

    results = json.loads((Path(__file__).parent / "data" / "results.json").read_text())
    (row,) = [r for r in results["stage2"] if r["variant"] == variant and r["payload_kg"] == payload]
    return row


def test_simulate_after_the_default_build_reproduces_the_readme(default_fmus, capsys):
    """`flexarm simulate` on the default FMUs gives the README's first table (the committed results.json the
    tables are generated from): stage 1 on the plant's quadratic model, tracking at the model-match level."""
    folder = str(default_fmus["plant"]["path"].parent)
    assert main(["simulate", "--fmus", folder, "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    committed = _committed_row("robust, FMUs (fmpy master)", 0.0)
    assert metrics["built"].endswith("plant geometry quadratic, stage 1 inverted on the quadratic model")
    for key in ("tip_error_max_m", "tip_error_rms_m"):
        assert metrics[key] == pytest.approx(committed[key], rel=1e-6)
    assert metrics["tip_error_max_m"] < 1e-6  # model match (0.319 um); the linear inversion's 1.84 mm is gone


def test_a_known_payload_through_the_default_fmus_tracks_at_model_match(default_fmus, capsys):
    """Payload known to the controller (its family's feedforward at 5 kg) on the quadratic plant: measured
    0.405 um in process, <= 1 um required."""
    folder = str(default_fmus["plant"]["path"].parent)
    assert main(["simulate", "--fmus", folder, "--set", "plant.payload_mass=5", "--set", "controller.payload_mass=5",
                 "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    print(f"\nknown 5 kg, default FMUs: tip error max {metrics['tip_error_max_m']:.4g} m")
    assert metrics["tip_error_max_m"] < 1e-6


def test_regress_refuses_fmus_its_references_were_not_made_for(default_fmus, capsys):
    """The references are the paper's scenario (stage 1 on the linear model): the default build is refused with
    what to build instead, not failed signal by signal."""
    folder = str(default_fmus["plant"]["path"].parent)
    assert main(["regress", "--fmus", folder]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "inverted the quadratic model" in err and "--plant-geometry linear" in err


def test_each_task_installs_what_it_runs():
    """`tasks.py demo` installs the project alone (not the test tools: libcosim, Exudyn, Ecos, pytest)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("tasks", Path(__file__).resolve().parents[1] / "tasks.py")
    tasks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tasks)
    assert set(tasks.INSTALLS) == set(tasks.COMMANDS)
    assert tasks.INSTALLS["demo"] == tasks.INSTALLS["bench"] == "."
    assert tasks.INSTALLS["test"] == ".[dev]"
