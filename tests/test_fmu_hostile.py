"""Hostile input against both FMUs (tests/support/hostile_cases.py): bad state bytes, bad value references, types and
arguments, calls out of the FMI 2.0 sequence, parameters beyond their bounds. Every case runs in a subprocess,
so a crash is a failed case and not a dead test run; the cases share two subprocesses (one after a crash,
which resumes behind the crashed case) to keep the cost at a few interpreter and FMU start-ups."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

import fmuhelp as H
import hostile_cases

from flexarm import params
from flexarm_fmu import interface

WORKER = Path(hostile_cases.__file__)
_RESULTS: dict[str, dict[str, str]] = {"lean": {}, "portable": {}}  # by kind of FMU: {case: "" or why it failed}


def _run_all(dirs, results):
    todo = list(hostile_cases.CASES)
    while todo:
        proc = subprocess.run([sys.executable, str(WORKER), *dirs, *todo], capture_output=True, text=True,
                              timeout=600, env={**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join(
                                  [str(WORKER.parent), os.environ.get("PYTHONPATH", "")])})
        started = None
        for line in proc.stdout.splitlines():
            word, _, rest = line.partition(" ")
            if word == "START":
                started = rest
            elif word in ("PASS", "FAIL"):
                name, _, reason = rest.partition(": ")
                results[name] = "" if word == "PASS" else reason or "failed"
                started = None
        if started is not None:  # the worker died inside this case
            results[started] = f"the process died (exit {proc.returncode}): {proc.stderr[-2000:]}"
        done = [c for c in todo if c in results]
        if not done:
            pytest.fail(f"hostile worker ran nothing (exit {proc.returncode}): {proc.stderr[-2000:]}")
        todo = [c for c in todo if c not in results]


def _results_of(kind, fmus):
    """Every case's outcome for the FMU pair ``fmus``, run once per module and ``kind``."""
    if not _RESULTS[kind]:
        _run_all([H.extract(fmus["plant"]["path"]), H.extract(fmus["controller"]["path"])], _RESULTS[kind])
    return _RESULTS[kind]


@pytest.fixture(scope="module")
def results(built_fmus):
    return _results_of("lean", built_fmus)


@pytest.fixture(scope="module")
def portable_results(portable_fmus):
    """The same cases through the portable FMUs' proxies (the slaves in their own processes)."""
    return _results_of("portable", portable_fmus)


@pytest.mark.parametrize("case", hostile_cases.CASES)
def test_hostile(results, case):
    assert results[case] == "", results[case]


@pytest.mark.parametrize("case", hostile_cases.CASES)
def test_hostile_portable(portable_results, case):
    assert portable_results[case] == "", portable_results[case]


def test_bounds_agree_with_the_library():
    assert interface.MAX_ELEMENTS == params.MAX_ELEMENTS
    assert interface.GEOMETRIES == params.GEOMETRIES
