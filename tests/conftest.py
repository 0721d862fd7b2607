"""Shared, expensive fixtures: the paper's stage-1 trajectory and both FMUs, computed once per test session."""

import pytest

import fmuhelp
from flexarm.control import ControllerSettings
from flexarm.inversion import build_trajectory
from flexarm.params import PAPER_ARM
from flexarm.simulate import simulate_closed_loop
from flexarm.trajectory import load_trajectory


@pytest.fixture(scope="session")
def paper_trajectory():
    """Stage 1 for the paper scenario (Table 1 arm with motors), default circle and duration (~5 s)."""
    return build_trajectory(PAPER_ARM)


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory):
    """Both FMUs built once per session (default settings) into a tmp dir."""
    return fmuhelp.build(tmp_path_factory.mktemp("fmus"))


@pytest.fixture(scope="session")
def fmi3_fmus(built_fmus, tmp_path_factory):
    """The FMI 3.0 versions of both FMUs, built once per session after the FMI 2.0 build, whose compiled kernels
    they reuse (same cache)."""
    return fmuhelp.build(tmp_path_factory.mktemp("fmi3"), fmi=3)


@pytest.fixture(scope="session")
def loop_fmus(built_fmus):
    """(plant FMU, controller FMU, "real"): the session build, never a stale dist/."""
    return str(built_fmus["plant"]["path"]), str(built_fmus["controller"]["path"]), "real"


@pytest.fixture(scope="session")
def reference_loop():
    """flexarm.simulate.simulate_closed_loop over the first 1.5 s of the window (robust settings, 1 ms)."""
    nominal = fmuhelp.NOMINAL
    trajectory = load_trajectory(fmuhelp.paper_trajectory_file(), expected_arm=nominal)
    return simulate_closed_loop(PAPER_ARM, nominal, trajectory, ControllerSettings(), step=1e-3,
                                t_end=trajectory.t_start + 1.5)
