"""The decorators of the compiled kernels, ``compiled_kernel``, and of their passes, ``compiled_pass``, and what an
ahead-of-time build of them needs.

Where the package has no ahead-of-time module (``AOT_MODULE`` beside this file), ``compiled_kernel`` is
``numba.njit(cache=True)``. It takes no options on purpose: ``parallel`` pycc cannot compile, and ``fastmath``
would let LLVM contract and reorder floating-point operations differently for different CPUs, so that the
ahead-of-time kernels, compiled for the x86-64 baseline, would no longer equal numba's for the host. A portable FMU
(``harness.fmu_build.portable``) carries neither numba nor llvmlite: its copy of the package holds the extension
module the build compiled from the kernels with ``numba.pycc`` (``harness.fmu_build.aot``), and ``compiled_kernel``
returns the module's function of the kernel's name (``export_name``) instead, numba never imported. A kernel the
module lacks (no code the build's warm-up ran called it from Python) raises an ImportError naming it when called.
The module's functions take the argument types the warm-up passed, one signature per kernel, and check little of
them (the dtype's size of an array, not its layout): the FMU's slave passes the same types whatever its inputs.

A pass (``compiled_pass``) is a part of a kernel written as its own function and called only from kernels:
``numba.njit(inline="always", cache=True)``. Numba inlines its IR into every kernel that calls it, so the
kernel compiles to one function, as if the pass were written out; a call of a separately compiled function
would pass each array as its fields and check a status on return. A pass takes its arrays and scalars as
explicit arguments, at most 30: CPython compiles a call with more as a call with ``*args``
(CALL_FUNCTION_EX), which numba does not inline. The ahead-of-time module exports no pass: pycc compiles
each into the kernels that call it; with the module present, ``compiled_pass`` returns a function that
raises a TypeError naming the pass when called from Python.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect

AOT_MODULE = "aot_kernels"

# find_spec, not a try of the import: a module that is there but fails to load must say why, not fall back on a
# numba that a portable FMU does not have
_aot = (importlib.import_module(f"{__package__}.{AOT_MODULE}")
        if importlib.util.find_spec(f"{__package__}.{AOT_MODULE}") else None)


def export_name(function) -> str:
    """The name of ``function``'s compiled version in the ahead-of-time module: its module (relative to the
    package, which is renamed when vendored) and qualified name."""
    module = function.__module__.split(".", 1)[1]
    return f"{module.replace('.', '__')}__{function.__qualname__}"


def _refusing(function, error: type, message: str):
    """A stand-in for ``function`` that raises ``error(message)`` when called; ``{name}`` in the message is the
    function's full name."""
    text = message.format(name=f"{function.__module__}.{function.__qualname__}")

    def refused(*args, **kwargs):
        raise error(text)

    refused.__name__, refused.__qualname__ = function.__name__, function.__qualname__
    return refused


def _not_compiled(function):
    return _refusing(function, ImportError, f"the kernel {{name}} is not in {__package__}.{AOT_MODULE}: this FMU's "
                     "build compiled only the kernels its warm-up called, and without numba none can be compiled now")


def _inlined_only(function):
    return _refusing(function, TypeError, "{name} is a pass of compiled kernels: the ahead-of-time module compiled "
                     "it into the kernels that call it and exports no function of its own")


if _aot is None:
    import numba

    def compiled_kernel(function):
        """``function`` compiled by numba on first call, cached on disk."""
        return numba.njit(cache=True)(function)

    def compiled_pass(function):
        """``function`` inlined by numba into the kernels that call it (module docstring)."""
        return numba.njit(inline="always", cache=True)(function)
else:
    def compiled_pass(function):
        """A pass the ahead-of-time kernels carry compiled in; not callable from Python."""
        return _inlined_only(function)

    def compiled_kernel(function):
        """``function``'s ahead-of-time compiled version."""
        compiled = getattr(_aot, export_name(function), None)
        if compiled is None:
            return _not_compiled(function)
        if not function.__code__.co_flags & inspect.CO_VARARGS:
            return compiled
        # numba compiles ``*args`` as one tuple argument, and so the module exports it: pack them
        fixed = function.__code__.co_argcount

        def packed(*args):
            return compiled(*args[:fixed], args[fixed:])

        packed.__name__, packed.__qualname__ = function.__name__, function.__qualname__
        packed.__doc__ = function.__doc__
        return packed


def record_python_calls() -> set:
    """From now on in this process, every kernel called from Python is added to the set returned (a call from
    another kernel is compiled into the caller and needs no export): what an ahead-of-time module must
    export. For the build's warm-up only: every such call then goes through a Python function."""
    from numba.core.dispatcher import Dispatcher

    called = set()
    call = Dispatcher.__call__

    def recording(self, *args, **kwargs):
        called.add(self)
        return call(self, *args, **kwargs)

    Dispatcher.__call__ = recording
    return called


def signatures(kernels, package: str) -> dict:
    """{export name: (module relative to ``package``, qualified name, [numba signature, ...])} of the compiled
    kernels among ``kernels`` (numba dispatchers) that belong to ``package``, sorted by name."""
    found = {}
    for kernel in kernels:
        function = kernel.py_func
        if function.__module__.startswith(package + ".") and kernel.nopython_signatures:
            found[export_name(function)] = (function.__module__.split(".", 1)[1], function.__qualname__,
                                            list(kernel.nopython_signatures))
    return dict(sorted(found.items()))
