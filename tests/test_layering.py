"""Dependencies point one way: flexarm (physics and control) <- flexarm_fmu (what the FMUs carry) <- harness
(build, master, SSP, batch, regression, benchmarks, command line). Read from the import statements and from
the calls that import by name (``importlib.import_module``, ``__import__`` with a literal name); the packages
load no code by file path, which no layer check could follow and an installed wheel would not have."""

import ast
import sys
from pathlib import Path

import pytest

import flexarm
import flexarm_fmu
import harness

PACKAGES = {name: Path(module.__file__).parent for name, module in
            (("flexarm", flexarm), ("flexarm_fmu", flexarm_fmu), ("harness", harness))}
# third-party packages each layer may use (the standard library is always allowed)
ALLOWED = {
    "flexarm": {"numpy", "scipy", "numba", "matplotlib"},
    "flexarm_fmu": {"numpy", "pythonfmu", "pythonfmu3", "flexarm"},
    # numba: the build compiles the portable FMUs' kernels ahead of time with numba.pycc; numba and llvmlite: the
    # master's step loop is compiled (harness.stepping)
    "harness": {"numpy", "numba", "llvmlite", "fmpy", "pythonfmu", "dask", "distributed", "tqdm", "matplotlib",
                "pyarrow", "libcosimpy", "ecospy", "exudyn", "fmu_manipulation_toolbox", "pythonfmu3", "flexarm",
                "flexarm_fmu"},
}
# calls that run a file's code without naming a module
LOADS_BY_PATH = {"spec_from_file_location", "SourceFileLoader", "run_path", "exec_module"}


def _called_name(call: ast.Call) -> str:
    """``f`` of ``f(...)`` or ``a.b.f(...)``."""
    function = call.func
    return function.attr if isinstance(function, ast.Attribute) else getattr(function, "id", "")


def _imports(path: Path, top_level_only=False):
    """(line, top-level package) of every absolute import in the file, ``importlib.import_module("name")`` and
    ``__import__("name")`` included (function bodies too, unless ``top_level_only``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    nodes = tree.body if top_level_only else ast.walk(tree)
    for node in nodes:
        if isinstance(node, ast.Import):
            yield from ((node.lineno, alias.name.split(".")[0]) for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            yield node.lineno, node.module.split(".")[0]
        elif isinstance(node, ast.Call) and _called_name(node) in ("import_module", "__import__") and node.args \
                and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str) \
                and not node.args[0].value.startswith("."):
            yield node.lineno, node.args[0].value.split(".")[0]


@pytest.mark.parametrize("package", sorted(PACKAGES))
def test_each_layer_imports_only_what_is_below_it(package):
    stdlib = set(sys.stdlib_module_names) | {"__future__"}
    bad = [f"{path.relative_to(PACKAGES[package].parent)}:{line}: {name}"
           for path in sorted(PACKAGES[package].rglob("*.py"))
           for line, name in _imports(path)
           if name not in stdlib and name not in ALLOWED[package] and name != package]
    assert bad == []


def test_the_layer_check_sees_imports_by_name(tmp_path):
    path = tmp_path / "by_name.py"
    path.write_text("import importlib\nimportlib.import_module('tests.fmuhelp')\n__import__('scipy.signal')\n"
                    "importlib.import_module(f'{name}.runtime')\n")
    assert list(_imports(path)) == [(1, "importlib"), (2, "tests"), (3, "scipy")]


def test_the_packages_load_no_code_by_file_path():
    """importlib.util.spec_from_file_location and the like: invisible to the layer check, and a path into the
    checkout (tests/, say) is not in an installed wheel."""
    loads = [f"{path.relative_to(PACKAGES[package].parent)}:{node.lineno}: {_called_name(node)}"
             for package in sorted(PACKAGES) for path in sorted(PACKAGES[package].rglob("*.py"))
             for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
             if isinstance(node, ast.Call) and _called_name(node) in LOADS_BY_PATH]
    assert loads == []


def test_the_slaves_import_flexarm_at_module_level_only():
    """flexarm_fmu.runtime lets ``flexarm`` name an FMU's own vendored copy only while a slave module is
    imported: a flexarm import inside a function would run later and get whatever the host has."""
    for path in sorted(PACKAGES["flexarm_fmu"].glob("*.py")):
        everywhere = [line for line, name in _imports(path) if name == "flexarm"]
        top = [line for line, name in _imports(path, top_level_only=True) if name == "flexarm"]
        assert everywhere == top, f"{path.name}: flexarm imported inside a function at lines " \
                                  f"{sorted(set(everywhere) - set(top))}"


def test_the_tests_do_not_edit_sys_path():
    tests = Path(__file__).parent
    offenders = [f"{p.name}:{i}" for p in sorted(tests.rglob("*.py")) if p.name != Path(__file__).name
                 for i, line in enumerate(p.read_text().splitlines(), 1) if "sys.path" in line]
    assert offenders == []


@pytest.mark.parametrize("slave_module", ["controller_slave", "plant_slave"])
def test_the_fmus_do_not_carry_stage_1(slave_module):
    """An FMU imports every module it vendors at start-up. Stage 1 (flexarm.inversion, flexarm.ik) imports
    scipy.signal / scipy.optimize and through them scipy's uarray extension, whose objects crash an embedded
    interpreter's Py_FinalizeEx (heap corruption at exit of the C host, tests/test_fmu_host.py, in about half
    the runs of a controller FMU that carried them); the FMUs need only the solved trajectories."""
    from harness.fmu_build.sources import package_dirs, vendored_modules

    vendored = vendored_modules(slave_module, package_dirs())["flexarm"]
    assert not {"inversion", "ik"} & set(vendored), vendored
