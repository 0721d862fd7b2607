"""The numba kernels an FMU calls, compiled at build time and shipped in it.

``warm`` runs ``python -m flexarm_fmu.warmup`` on the staged resources in a fresh interpreter (so the kernels
are compiled for the vendored modules' unique names into ``<library>/__pycache__``) and keeps the compiled
files in ``<cache>/numba/<library>``, from where the next build of the same sources restores them.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

CACHE_SUFFIXES = (".nbi", ".nbc")


def warm(staging: Path, staged: dict, cache_dir: Path, modules_file: Path | None = None) -> float:
    """Compile the staged FMU's kernels (restored from / saved to ``cache_dir``); returns the seconds it took.
    ``modules_file``: where the warm-up writes the files of the modules it imported (JSON list)."""
    start = time.perf_counter()
    pycache = staging / staged["library"] / "__pycache__"
    saved = cache_dir / "numba" / staged["library"]
    if saved.is_dir():
        shutil.copytree(saved, pycache, dirs_exist_ok=True, ignore=shutil.ignore_patterns("*.tmp"))
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    extra = []
    if modules_file:  # absolute: the warm-up runs in the staging directory
        modules_file = Path(modules_file).resolve()
        modules_file.parent.mkdir(parents=True, exist_ok=True)
        extra = [str(modules_file)]
    run = subprocess.run([sys.executable, "-m", "flexarm_fmu.warmup", str(staging), staged["entry"], *extra], env=env,
                         cwd=str(staging), capture_output=True, text=True)
    if run.returncode:
        raise RuntimeError(f"numba warm-up of {staged['entry']} failed:\n{run.stdout}{run.stderr}")
    saved.mkdir(parents=True, exist_ok=True)
    for f in compiled(staging, staged):
        if not (saved / f.name).exists():  # atomically: another build may be restoring from saved right now
            tmp = saved / f".{f.name}.{os.getpid()}.tmp"
            shutil.copy2(f, tmp)
            os.replace(tmp, saved / f.name)
    return time.perf_counter() - start


def compiled(staging: Path, staged: dict) -> list[Path]:
    """The compiled kernel files of the staged library."""
    pycache = staging / staged["library"] / "__pycache__"
    return sorted(f for f in pycache.iterdir() if f.suffix in CACHE_SUFFIXES) if pycache.is_dir() else []
