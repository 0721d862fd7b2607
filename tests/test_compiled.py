"""flexarm.compiled: numba's njit(cache=True) where there is no ahead-of-time module, that module's functions
(numba never imported) where there is one, as in a portable FMU's copy of the library."""
import importlib
import shutil
import sys

import pytest
from numba.core.caching import FunctionCache
from numba.core.registry import CPUDispatcher

import flexarm.compiled
from flexarm import kernels

KERNELS = '''from .compiled import compiled_kernel


@compiled_kernel
def add(a, b):
    return a + b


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


def test_a_kernel_the_ahead_of_time_module_lacks_raises_an_import_error_naming_it(aot_package):
    module = importlib.import_module(f"{aot_package}.kernels")
    with pytest.raises(ImportError, match=rf"kernel {aot_package}\.kernels\.never_called is not in "
                                          rf"{aot_package}\.{flexarm.compiled.AOT_MODULE}"):
        module.never_called(1)



def test_the_build_refuses_a_kernel_compiled_for_two_signatures(tmp_path):
    """An export has one signature and the ahead-of-time module no dispatch on argument types: a kernel the
    warm-up called with two (here: int and float arguments) stops the build, named."""
    import pickle

    from numba.core import types

    from harness.fmu_build import aot

    staging = tmp_path / "staging"
    package = staging / "flexarm_two_signatures"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("")
    shutil.copyfile(flexarm.compiled.__file__, package / "compiled.py")
    (package / "kernels.py").write_text(KERNELS)
    signatures = tmp_path / "signatures.pickle"
    signatures.write_bytes(pickle.dumps({"kernels__add": ("kernels", "add", [
        types.int64(types.int64, types.int64), types.float64(types.float64, types.float64)])}))
    with pytest.raises(RuntimeError, match="kernels.add was compiled for 2 signatures"):
        aot.kernels_module(staging, {"library": package.name}, signatures, tmp_path / "cache")
    assert not (tmp_path / "cache" / "aot").exists()
