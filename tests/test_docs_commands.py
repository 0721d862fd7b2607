"""The commands the README and docs/*.md show are commands the code runs.

Which lines are commands: every line of a fenced code block in README.md or docs/*.md that starts with
``flexarm ``, a path ending in ``/flexarm `` (``.venv/bin/flexarm ...``) or ``python3 tasks.py ``. A trailing
``# comment`` is dropped and a trailing backslash joins the next line. Usage synopses, with ``[optional]``
parts and placeholders such as ``DIR``, are not commands: they go in blocks fenced as ```` ```synopsis ````,
which are skipped. A command line in any other block must not contain ``[``: that is a synopsis in the wrong
block, and it fails here.

For every command:
(a) ``harness.cli.build_parser().parse_args(argv)`` accepts it (``python3 tasks.py X``: X is one of
    ``tasks.COMMANDS``);
(b) the cheap ones (``CHEAP``: interface, modes, trajectory, and ``--help`` / ``--version``) run through
    ``harness.cli.main(argv)`` with their output files moved into tmp_path, and exit 0;
(c) every other one (build, demo, simulate, batch, regress, bench, ssp, readme, tasks.py) is a key of
    ``RUN_BY``: the test that runs what the command runs (``tests/file.py::test_name``, checked to exist), or
    ``NotRun(reason)`` for what no test runs. A new command in the docs without an entry fails, and so does an
    entry no document shows any more.
"""

from __future__ import annotations

import importlib.util
import re
import shlex
from pathlib import Path
from typing import NamedTuple

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SYNOPSIS = "synopsis"
FENCE = re.compile(r"^(\s*)(```+|~~~+)\s*([\w+-]*)")
PROGRAM = re.compile(r"^(?:\S*/)?flexarm$")
COMMAND = re.compile(r"^(?:python3 tasks\.py|(?:\S*/)?flexarm)(?:\s|$)")


class NotRun(NamedTuple):
    """A documented command no test runs, and why."""
    reason: str


BENCHMARK = NotRun("a benchmark (minutes, figures of a quiet machine): run by hand or by python3 tasks.py bench")

# Command (as normalised by _key) -> the test that runs what it runs.
RUN_BY = {
    # README
    "python3 tasks.py demo": "tests/test_closed_loop.py::test_runs_match_the_committed_results",
    "python3 tasks.py test": NotRun("the test suite itself"),
    "python3 tasks.py bench": BENCHMARK,
    "python3 tasks.py mutants": NotRun("the mutation check: about 45 min on 2 cores"),
    "flexarm build --out dist": "tests/test_fmu_build.py::test_build_command_writes_the_fmus_and_the_ssp",
    "flexarm build --portable --out dist/portable":
        "tests/test_portable.py::test_portable_fmus_carry_what_they_run_and_nothing_of_the_build_machine",
    "flexarm simulate": "tests/test_cli.py::test_fmu_engine_writes_fmpy_results_and_metrics",
    "flexarm simulate --payload 5": "tests/test_cli.py::test_fmu_engine_writes_fmpy_results_and_metrics",
    "flexarm simulate --variant adaptive --payload 5": "tests/test_payload.py::test_adaptive_through_the_fmus_at_5kg",
    "flexarm build --arm lengths=4.5,4.0 --centre 6 2 --out dist/two-link":
        "tests/test_fmu_links.py::test_closed_loop_through_the_master_matches_the_in_process_loop",
    "flexarm simulate --fmus dist/two-link --payload 2 --out dist/two-link/runs":
        "tests/test_fmu_links.py::test_closed_loop_through_the_master_matches_the_in_process_loop",
    "flexarm simulate --coupling jacobi --payload 5 --plot dist/plots":
        "tests/test_delay_compensation.py::test_fmpy_master_jacobi_meets_the_tip_target",
    "flexarm simulate --engine inprocess --variant rigid --payload 5":
        "tests/test_closed_loop.py::test_robust_beats_the_rigid_inverse_by_3e5_on_the_tip",
    "flexarm batch --payload 0 2.5 5 --workers 2 --out dist/sweep.csv":
        "tests/test_harness_batch.py::test_cli_batch_on_an_existing_scheduler",
    "flexarm build --plant-geometry linear --out dist/paper":
        "tests/test_fmu_build.py::test_build_command_writes_the_fmus_and_the_ssp",
    "flexarm regress --fmus dist/paper":
        "tests/test_harness_regress.py::test_committed_references_pass_over_the_whole_window",
    "flexarm bench fmu": BENCHMARK,
    "flexarm build --out dist/paths --line 9 3 6 4 6 --move 7 1.5 9.5 2.5 4 --path docs/paths/detour.csv 10":
        "tests/test_fmu_trajectories.py::test_a_selected_trajectory_is_tracked_through_the_fmus",
    "flexarm simulate --fmus dist/paths --set controller.trajectory_index=2":
        "tests/test_fmu_trajectories.py::test_a_selected_trajectory_is_tracked_through_the_fmus",
    # docs/stage2.md, tip-robust variant
    "flexarm simulate --engine inprocess --variant tip-robust --payload 5 --plot dist/plots":
        "tests/test_tip_robust.py::test_payload_is_estimated_and_joint_only_runs_without_the_sensors",
    "flexarm batch --engine inprocess --corners --spread 0.1 --variants robust adaptive tip-robust "
    "--out dist/corners.csv": NotRun("the box corners of the three variants: 48 runs, about 5 min on 2 cores; "
                                     "tests/test_tip_robust.py runs the tip-robust corner E x 0.9, rho x 1.1"),
    "flexarm batch --engine inprocess --samples 200 --spread 0.1 --per-link --variants robust adaptive tip-robust "
    "--out dist/mc.csv": NotRun("the Monte Carlo: 600 runs, about 35 min on 2 cores"),
    # docs/benchmarks.md
    "flexarm bench plant": BENCHMARK,
    "flexarm bench accuracy": BENCHMARK,
    "flexarm bench stage1": BENCHMARK,
    "flexarm bench batch --runs 16": BENCHMARK,
    "flexarm bench portable": BENCHMARK,
    "flexarm bench leak": "tests/test_fmu_leak.py::test_no_growth_per_instance",
    "flexarm bench build": BENCHMARK,
    # docs/stage1.md
    "flexarm bench envelope --cases 100 --seed 3 --workers 2":
        "tests/test_stage1_envelope.py::test_stage1_converges_off_the_defaults",
    "flexarm bench reduction": "tests/test_stage1_envelope.py::test_fine_mesh_inverse_matches_the_paper_mesh",
    "flexarm bench envelope --paths --cases 40 --seed 3": "tests/test_paths.py::test_stage1_converges_along_paths",
    # docs/stage2.md
    "flexarm simulate --engine inprocess --variant robust --payload 5 --plot dist/plots":
        "tests/test_cli.py::test_trajectory_and_simulate_json_keys",
    "flexarm simulate --engine inprocess --variant rigid --rest 0 --json":
        "tests/test_closed_loop.py::test_robust_beats_the_rigid_inverse_by_3e5_on_the_tip",
    "flexarm build --payloads 0:5:6 --out dist/family": "tests/test_payload.py::test_interpolation_error_between_grid_points",
    "flexarm simulate --payload 3.75 --set controller.payload_mass=3.75":
        "tests/test_payload.py::test_known_payload_through_the_fmus",
    "flexarm simulate --variant adaptive --payload 5 --plot dist/plots":
        "tests/test_payload.py::test_adaptive_through_the_fmus_at_5kg",
    "flexarm batch --samples 200 --seed 13 --engine inprocess": "tests/test_payload.py::test_batch_variants_side_by_side",
    # docs/fmus.md
    "flexarm build --arm payload_mass=2.5 --arm youngs_modulus=1.9e11 --diameter 1.5 --direction cw":
        "tests/test_fmu_build.py::test_plant_parameters_change_the_built_fmus_physics",
    "flexarm build --trajectory dist/trajectory.npz --elements 4 --out dist/mesh4":
        "tests/test_fmu_links.py::test_model_descriptions_follow_the_table",
    "flexarm build --inversion-geometry linear --out dist/linear-inversion":
        "tests/test_inversion_on_plant_model.py::test_the_papers_linear_inversion_misses_the_quadratic_plant_by_millimetres",
    "flexarm simulate --fmus dist/linear-inversion":
        "tests/test_inversion_on_plant_model.py::test_the_papers_linear_inversion_misses_the_quadratic_plant_by_millimetres",
    "flexarm ssp --fmus dist --out dist/FlexArmLoop.ssp": "tests/test_harness_ssp.py::test_ssp_structure",
    "flexarm simulate --fmus dist --coupling jacobi --payload 5 --out dist/runs":
        "tests/test_delay_compensation.py::test_fmpy_master_jacobi_meets_the_tip_target",
    "flexarm simulate --fmus dist --fmi 3 --json": "tests/test_fmi3.py::test_fmi3_loop_matches_the_fmi2_loop",
    "flexarm batch --fmus dist --payload 0 1 2 3 4 5 --workers 2 --out dist/sweep.csv":
        "tests/test_harness_batch.py::test_cli_batch_on_an_existing_scheduler",
    "flexarm regress --fmus dist/paper --set plant.damping_ratio=0.011 --scenario payload0_gauss-seidel --stop-time 3":
        "tests/test_harness_regress.py::test_regress_command_reports_a_perturbation",
}

# Commands that run here: cheap (seconds) and writing only where told.
CHEAP = {"interface", "modes", "trajectory"}
GLOBAL_EXITS = {"--help", "-h", "--version"}  # argparse prints and exits 0
OUTPUT_OPTIONS = {"--out", "--plot", "--plots"}


def _commands() -> list[tuple[str, int, list[str]]]:
    """(document, line number, argv with the program) of every command line in the documents' fenced blocks."""
    found = []
    for path in DOCUMENTS:
        fence, info, pending, start = None, "", "", 0
        for number, line in enumerate(path.read_text().splitlines(), 1):
            match = FENCE.match(line)
            if fence is None:
                if match:
                    fence, info = match.group(2), match.group(3)
                continue
            if match and match.group(2).startswith(fence) and not match.group(3):
                fence = None
                continue
            if info == SYNOPSIS:
                continue
            text = (pending + " " + line.strip()) if pending else line.strip()
            start = start if pending else number
            if text.endswith("\\"):
                pending = text[:-1]
                continue
            pending = ""
            if COMMAND.match(text):
                found.append((f"{path.relative_to(ROOT)}:{start}", text, shlex.split(text, comments=True)))
    return found


COMMANDS = _commands()
FLEXARM = [(where, text, words[1:]) for where, text, words in COMMANDS if words[0] != "python3"]
TASKS = [(where, text, words[2:]) for where, text, words in COMMANDS if words[0] == "python3"]


def _key(words: list[str]) -> str:
    return " ".join(["flexarm", *words[1:]] if PROGRAM.match(words[0]) else words)


def _subcommand(argv: list[str]) -> str | None:
    return next((word for word in argv if not word.startswith("-")), None)


def _ids(items):
    return [f"{where} {text.split('#')[0].strip()}" for where, text, _ in items]


def test_the_documents_show_commands():
    keys = [_key(words) for _, _, words in COMMANDS]
    assert keys[:2] == ["python3 tasks.py demo", "python3 tasks.py test"], "the README starts with the two commands"
    assert any(_subcommand(argv) == "trajectory" and any(w.startswith("lengths=") for w in argv)
               for _, _, argv in FLEXARM), "a 2-link example"


@pytest.mark.parametrize("where, text, words", COMMANDS, ids=_ids(COMMANDS))
def test_a_command_line_is_not_a_synopsis(where, text, words):
    assert "[" not in text.split("#")[0], f"{where}: a usage synopsis belongs in a ```{SYNOPSIS} block"


@pytest.mark.parametrize("where, text, argv", FLEXARM, ids=_ids(FLEXARM))
def test_flexarm_command_parses(where, text, argv):
    from harness.cli import build_parser

    try:
        build_parser().parse_args(argv)
    except SystemExit as exc:
        assert exc.code == 0 and GLOBAL_EXITS & set(argv), f"{where}: flexarm {' '.join(argv)} does not parse"


@pytest.mark.parametrize("where, text, argv", TASKS, ids=_ids(TASKS))
def test_tasks_command_exists(where, text, argv):
    spec = importlib.util.spec_from_file_location("tasks", ROOT / "tasks.py")
    tasks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tasks)
    assert len(argv) == 1 and argv[0] in tasks.COMMANDS, f"{where}: python3 tasks.py {' '.join(argv)}"


def _cheap(argv: list[str]) -> bool:
    return _subcommand(argv) in CHEAP or bool(GLOBAL_EXITS & set(argv))


RUN_HERE = [item for item in FLEXARM if _cheap(item[2])]
MAPPED = [(where, text, words) for where, text, words in COMMANDS
          if words[0] == "python3" or not _cheap(words[1:])]


def _into(argv: list[str], tmp_path: Path) -> list[str]:
    """argv with the value of every output option moved into tmp_path (same file name)."""
    out = list(argv)
    for i, word in enumerate(out[:-1]):
        if word in OUTPUT_OPTIONS:
            out[i + 1] = str(tmp_path / Path(out[i + 1]).name)
    return out


@pytest.mark.parametrize("where, text, argv", RUN_HERE, ids=_ids(RUN_HERE))
def test_cheap_command_runs(where, text, argv, tmp_path, capsys):
    from harness.cli import main

    try:
        code = main(_into(argv, tmp_path))
    except SystemExit as exc:  # argparse: --help, --version, or an error
        assert GLOBAL_EXITS & set(argv), f"{where}: flexarm {' '.join(argv)} exited {exc.code}"
        code = exc.code
    assert code == 0, f"{where}: flexarm {' '.join(argv)} exited {code}: {capsys.readouterr().err}"
    assert capsys.readouterr().out.strip(), f"{where}: flexarm {' '.join(argv)} printed nothing"


@pytest.mark.parametrize("where, text, words", MAPPED, ids=_ids(MAPPED))
def test_expensive_command_names_the_test_that_runs_it(where, text, words):
    key = _key(words)
    assert key in RUN_BY, f"{where}: {key!r} is not in RUN_BY: name the test that runs it, or NotRun(why)"
    target = RUN_BY[key]
    if isinstance(target, NotRun):
        assert target.reason
        return
    file, name = target.split("::")
    assert (ROOT / file).is_file() and re.search(rf"^def {re.escape(name)}\(", (ROOT / file).read_text(), re.M), \
        f"RUN_BY[{key!r}] = {target!r}: no such test"


def test_every_mapping_is_still_documented():
    shown = {_key(words) for _, _, words in COMMANDS}
    assert not set(RUN_BY) - shown, f"RUN_BY entries no document shows: {sorted(set(RUN_BY) - shown)}"
