"""flexarm.compiled: numba's njit(cache=True) where there is no ahead-of-time module, that module's functions
(numba never imported) where there is one, as in a portable FMU's copy of the library; the passes (compiled_pass)
inlined into the kernels that call them."""
import importlib
import importlib.util
import shutil
import sys

import numpy as np
import pytest
from numba.core.caching import FunctionCache
from numba.core.registry import CPUDispatcher

import flexarm.compiled
from flexarm import kernels

KERNELS = '''from .compiled import compiled_kernel, compiled_pass


@compiled_kernel
def add(a, b):
    return a + b


@compiled_pass
def twice(a):
    return 2.0 * a


@compiled_kernel
def add_twice(a, b):
    return a + twice(b)


@compiled_kernel
def first(a, *rest):
    return a


@compiled_kernel
def never_called(a):
    return a
'''
# what pycc exports for them: the module and qualified name, *args as one tuple
AOT_KERNELS = '''def kernels__add(a, b):
    return ("aot", a + b)


def kernels__first(a, rest):
    return ("aot", a, rest)


def kernels__add_twice(a, b):
    return ("aot", a + 2.0 * b)
'''


def test_without_an_ahead_of_time_module_a_kernel_is_numbas_cached_njit():
    assert isinstance(kernels.all_terms, CPUDispatcher)
    assert kernels.all_terms.targetoptions["nopython"] is True
    assert isinstance(kernels.all_terms._cache, FunctionCache)
    assert flexarm.compiled.export_name(kernels.all_terms.py_func) == "kernels__all_terms"


@pytest.fixture
def aot_package(tmp_path, monkeypatch):
    """A package with flexarm/compiled.py, a kernels module and a (Python) aot_kernels module, numba
    unimportable."""
    package = tmp_path / "flexarm_aot_test"
    package.mkdir()
    (package / "__init__.py").write_text("")
    shutil.copyfile(flexarm.compiled.__file__, package / "compiled.py")
    (package / "kernels.py").write_text(KERNELS)
    (package / f"{flexarm.compiled.AOT_MODULE}.py").write_text(AOT_KERNELS)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(sys.modules, "numba", None)  # import numba raises ImportError
    yield package.name
    for name in [n for n in sys.modules if n.split(".")[0] == package.name]:
        del sys.modules[name]


def test_with_an_ahead_of_time_module_a_kernel_is_its_function_and_numba_is_not_imported(aot_package):
    module = importlib.import_module(f"{aot_package}.kernels")
    assert module.add(1, 2) == ("aot", 3)
    assert module.first(1, 2, 3) == ("aot", 1, (2, 3))
    assert module.first.__name__ == "first"
    assert sys.modules["numba"] is None


def test_a_pass_is_inlined_into_the_kernels_that_call_it():
    """numba inlines a pass's IR into its callers: after M, V, G are computed, the passes of compute_all_terms
    have no compiled version of their own."""
    from flexarm.model import build_model
    from flexarm.params import ArmParameters

    model = build_model(ArmParameters(geometry="quadratic"))
    kernels.all_terms(np.zeros(model.n_dof), np.zeros(model.n_dof), *model.kernel)
    for name in ("_link_body", "_foreshortening_terms", "_scatter_link", "_foreshortening_scatter", "_bending_forces",
                 "_next_frame", "_forms"):
        kernel = getattr(kernels, name)
        assert isinstance(kernel, CPUDispatcher) and kernel.targetoptions["inline"] == "always", name
        assert kernel.nopython_signatures == [], name


def test_with_an_ahead_of_time_module_a_pass_is_not_callable_from_python(aot_package):
    module = importlib.import_module(f"{aot_package}.kernels")
    assert module.add_twice(1.0, 2.0) == ("aot", 5.0)
    with pytest.raises(TypeError, match=rf"{aot_package}\.kernels\.twice is a pass of compiled kernels"):
        module.twice(1.0)


def test_a_kernel_the_ahead_of_time_module_lacks_raises_an_import_error_naming_it(aot_package):
    module = importlib.import_module(f"{aot_package}.kernels")
    with pytest.raises(ImportError, match=rf"kernel {aot_package}\.kernels\.never_called is not in "
                                          rf"{aot_package}\.{flexarm.compiled.AOT_MODULE}"):
        module.never_called(1)



def _staged_library(tmp_path, name):
    staging = tmp_path / "staging"
    package = staging / name
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("")
    shutil.copyfile(flexarm.compiled.__file__, package / "compiled.py")
    (package / "kernels.py").write_text(KERNELS)
    return staging, package


def test_the_ahead_of_time_module_carries_a_kernels_passes_compiled_in(tmp_path):
    """pycc compiles the pass a kernel calls into the kernel's export: the module's add_twice computes a + 2 b
    and the module exports nothing of the pass."""
    import pickle

    from numba.core import types

    from harness.fmu_build import aot

    staging, package = _staged_library(tmp_path, "flexarm_aot_pass")
    signatures = tmp_path / "signatures.pickle"
    signatures.write_bytes(pickle.dumps({"kernels__add_twice": ("kernels", "add_twice", [
        types.float64(types.float64, types.float64)])}))
    module_file = aot.kernels_module(staging, {"library": package.name}, signatures, tmp_path / "cache")
    spec = importlib.util.spec_from_file_location(flexarm.compiled.AOT_MODULE, module_file)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.kernels__add_twice(1.0, 2.0) == 5.0
    assert [name for name in dir(module) if name.startswith("kernels__")] == ["kernels__add_twice"]


def test_the_build_refuses_a_kernel_compiled_for_two_signatures(tmp_path):
    """An export has one signature and the ahead-of-time module no dispatch on argument types: a kernel the
    warm-up called with two (here: int and float arguments) stops the build, named."""
    import pickle

    from numba.core import types

    from harness.fmu_build import aot

    staging, package = _staged_library(tmp_path, "flexarm_two_signatures")
    signatures = tmp_path / "signatures.pickle"
    signatures.write_bytes(pickle.dumps({"kernels__add": ("kernels", "add", [
        types.int64(types.int64, types.int64), types.float64(types.float64, types.float64)])}))
    with pytest.raises(RuntimeError, match="kernels.add was compiled for 2 signatures"):
        aot.kernels_module(staging, {"library": package.name}, signatures, tmp_path / "cache")
    assert not (tmp_path / "cache" / "aot").exists()


def test_compute_all_terms_compiles_without_reference_counting():
    """Its passes inlined, the kernel keeps no incref or decref (``flexarm.kernels`` docstring): a pass that
    can raise, or that last uses an array inside a branch, brings them back, one pair per array argument of
    each pass and link."""
    import re

    import numba

    from flexarm.model import build_model
    from flexarm.params import ArmParameters

    model = build_model(ArmParameters(geometry="quadratic"))
    work = kernels.new_workspace(model.n_dof, model.n_links)
    fresh = numba.njit(kernels.compute_all_terms.py_func)  # compiled here, not loaded from the cache
    fresh(np.zeros(model.n_dof), np.zeros(model.n_dof), *model.kernel, *work)
    (llvm,) = fresh.inspect_llvm().values()
    kernel = r"[^@]*@\"?_ZN7flexarm7kernels17compute_all_terms"  # its own function, not the CPython wrapper
    (body,) = [f for f in re.split(r"\ndefine ", llvm) if re.match(kernel, f)]
    assert body.count("NRT_incref") == 0 and body.count("NRT_decref") == 0
