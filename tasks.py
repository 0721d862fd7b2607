"""The project's entry points on a fresh machine with only Python 3.11+ (standard library only).

    python3 tasks.py demo    # main job: builds both FMUs, runs the paper scenario, writes dist/
    python3 tasks.py test    # the test suite (what .ci/run calls)
    python3 tasks.py bench   # every benchmark command
    python3 tasks.py mutants # mutation check: curated bugs, one at a time on a copy, against the fast tests

Each creates ``.venv/`` the first time and installs what it runs into it (the demo and the benchmarks: the
project; the tests and the mutation check: the project with its test tools), again when pyproject.toml changes,
then runs the command inside it.
"""

from __future__ import annotations

import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if sys.platform == "win32" else "bin")

COMMANDS = {
    "demo": [["flexarm", "demo", "--out", "dist"]],
    "test": [["python", "-m", "pytest", "-q", "-n", "auto", "--dist", "worksteal", "--durations=25"]],
    "bench": [["flexarm", "bench", "plant"], ["flexarm", "bench", "stage1"], ["flexarm", "bench", "fmu"],
              ["flexarm", "bench", "batch", "--runs", "16"]],
    "mutants": [["python", "tests/support/mutants.py", "--jobs", "2", "--json", "dist/mutants.json"]],
}
# what each command installs (pip requirement of the project)
INSTALLS = {"demo": ".", "test": ".[dev]", "bench": ".", "mutants": ".[dev]"}


def ensure_environment(requirement: str) -> None:
    """``.venv`` with the project installed as ``requirement`` (editable), unless already done since the last
    change of pyproject.toml."""
    marker = VENV / f".installed{requirement.removeprefix('.').replace('[', '-').rstrip(']')}"
    if marker.exists() and marker.stat().st_mtime >= (ROOT / "pyproject.toml").stat().st_mtime:
        return
    if sys.version_info < (3, 11):
        sys.exit(f"tasks.py: Python 3.11+ is needed, this is {sys.version.split()[0]}")
    if not (BIN / "python").exists():
        venv.EnvBuilder(with_pip=True).create(VENV)
    python = str(BIN / "python")
    print(f"tasks.py: installing {requirement} into {VENV.name}/ (the first time takes a few minutes)", flush=True)
    subprocess.run([python, "-m", "pip", "install", "--quiet", "--upgrade", "pip"], check=True, cwd=ROOT)
    subprocess.run([python, "-m", "pip", "install", "--quiet", "-e", requirement], check=True, cwd=ROOT)
    marker.touch()


def main(argv: list[str]) -> int:
    if len(argv) != 1 or argv[0] not in COMMANDS:
        print(f"usage: python3 tasks.py {{{'|'.join(COMMANDS)}}}", file=sys.stderr)
        return 2
    ensure_environment(INSTALLS[argv[0]])
    for command in COMMANDS[argv[0]]:
        code = subprocess.run([str(BIN / command[0]), *command[1:]], cwd=ROOT).returncode
        if code:
            return code
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
