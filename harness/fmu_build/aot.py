"""The kernels of a portable FMU compiled ahead of time, so that its Python needs neither numba nor llvmlite.

``kernels_module`` compiles, with ``numba.pycc``, every kernel of the staged library that the lean warm-up
compiled, for exactly the signatures it was compiled for (``flexarm.compiled.signatures``), into the extension
module ``flexarm.compiled.AOT_MODULE``; the library's ``compiled_kernel`` then returns its functions
(``flexarm.compiled``). The kernels a kernel calls are compiled into the callers. The module is compiled for
the x86-64 baseline (``TARGET_CPU``), not for the building machine's CPU: a portable FMU is meant for other
machines. Without fastmath LLVM neither contracts a multiply and an add into one FMA nor reorders a sum, so
the results equal those of the kernels numba compiles for the host (the portable tests compare them bit for
bit). np.linalg and the matrix product in the kernels call LAPACK and BLAS through scipy's
``scipy.linalg.cython_lapack`` and ``cython_blas`` at run time, as numba's own kernels do: scipy.linalg stays in
the bundle.

The module depends on the library's sources (its name is their hash), the signatures, numba and the
interpreter; it is kept in ``<cache>/aot/``.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from importlib.metadata import version
from pathlib import Path

from flexarm.compiled import AOT_MODULE

from . import numba_cache

AOT_FORMAT = 1  # bump when what this module compiles changes: the cached modules are then compiled anew
TARGET_CPU = "x86-64"  # LLVM's name of the baseline instruction set (SSE2), which every x86-64 CPU has
EXTENSION_SUFFIX = sysconfig.get_config_var("EXT_SUFFIX")
AOT_FILE = f"{AOT_MODULE}{EXTENSION_SUFFIX}"  # in the vendored library


def compiled_kernels(name: str) -> bool:
    """Whether the FMU entry ``name`` is compiled kernels: numba's caches or the ahead-of-time module."""
    return "/__pycache__/" in name or name.endswith("/" + AOT_FILE)


def install(staging: Path, staged: dict, cache_dir: Path, warm: bool = True) -> list[str]:
    """Put the kernels' extension module (``kernels_module``, from the signatures the lean warm-up pickled,
    ``signatures_file``) into the staged library; returns the files of the modules the slave imports with it,
    which a warm-up with numba and llvmlite unimportable records (``warm``; the FMI 3.0 build of the same
    sources reuses what the FMI 2.0 build recorded)."""
    imports = Path(cache_dir) / "aot" / f"{staged['library']}.imported.json"
    if not warm and not imports.is_file():
        raise ValueError(f"a portable FMI 3.0 build needs the FMI 2.0 build of the same sources first ({imports} "
                         "is missing)")
    module = kernels_module(staging, staged, signatures_file(staged, cache_dir), cache_dir)
    shutil.copyfile(module, staging / staged["library"] / AOT_FILE)
    if warm:
        numba_cache.run_warmup(staging, staged, modules_file=imports, ahead_of_time=True)
    return json.loads(imports.read_text())


def signatures_file(staged: dict, cache_dir: Path) -> Path:
    """Where the lean warm-up of the staged library pickles its kernels' signatures."""
    return Path(cache_dir) / "aot" / f"{staged['library']}.signatures.pickle"


def kernels_module(staging: Path, staged: dict, signatures_file: Path, cache_dir: Path) -> Path:
    """The extension module of the staged library's kernels for the signatures pickled in ``signatures_file``
    (``python -m flexarm_fmu.warmup --signatures``), compiled once and kept in ``cache_dir/aot``."""
    # the key from the signatures' text: the pickle's bytes differ between runs for the same signatures
    exports = [(name, module, qualname, [str(s) for s in signatures]) for name, (module, qualname, signatures)
               in pickle.loads(Path(signatures_file).read_bytes()).items()]
    key = hashlib.sha256(repr((AOT_FORMAT, sys.version, version("numba"), staged["library"], exports))
                         .encode()).hexdigest()[:16]
    cached = Path(cache_dir) / "aot" / f"{staged['library']}-{key}{EXTENSION_SUFFIX}"
    if cached.is_file():
        return cached
    with tempfile.TemporaryDirectory(prefix="flexarm_aot_") as tmp:
        # numba's JIT compiles the callees that pycc links in: for the same CPU, and not from numba's cache,
        # which holds them compiled for this machine's
        env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
        env.update(NUMBA_CPU_NAME=TARGET_CPU, NUMBA_CPU_FEATURES="", NUMBA_CACHE_DIR=str(Path(tmp) / "numba"))
        run = subprocess.run([sys.executable, "-m", "harness.fmu_build.aot", str(staging), staged["library"],
                              str(Path(signatures_file).resolve()), tmp], env=env, cwd=str(staging),
                             capture_output=True, text=True)
        if run.returncode:
            raise RuntimeError(f"ahead-of-time compilation of {staged['library']}'s kernels failed:\n"
                               f"{run.stdout}{run.stderr}")
        cached.parent.mkdir(parents=True, exist_ok=True)
        partial = cached.with_name(f".{cached.name}.{os.getpid()}.tmp")
        shutil.copyfile(Path(tmp) / AOT_FILE, partial)
        os.replace(partial, cached)  # atomically: another build may be reading it
    return cached


def _compile(staging: str, library: str, signatures_file: str, out_dir: str) -> None:
    """Compile the kernels of ``library`` (staged in ``staging``) listed in ``signatures_file`` into
    ``out_dir``; runs in its own interpreter (``kernels_module``)."""
    import importlib
    import warnings

    sys.path.insert(0, staging)
    from numba.core.errors import NumbaPendingDeprecationWarning
    with warnings.catch_warnings():
        # numba 0.68 still ships pycc and has no replacement for it yet; the warning says no more than that
        warnings.simplefilter("ignore", NumbaPendingDeprecationWarning)
        from numba.pycc import CC
    compiled = importlib.import_module(f"{library}.compiled")
    cc = CC(compiled.AOT_MODULE, source_module=compiled)
    cc.output_dir = out_dir
    cc.target_cpu = TARGET_CPU
    for name, (module, qualname, signatures) in pickle.loads(Path(signatures_file).read_bytes()).items():
        if len(signatures) != 1:  # an export has one signature, and the module no dispatch by argument types
            raise ValueError(f"{module}.{qualname} was compiled for {len(signatures)} signatures ({signatures}): "
                             "a kernel compiled ahead of time must be called with one")
        function = getattr(importlib.import_module(f"{library}.{module}"), qualname).py_func
        cc.export(name, signatures[0])(function)
    cc.compile()


if __name__ == "__main__":
    _compile(*sys.argv[1:])
