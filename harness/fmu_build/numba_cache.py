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


def warm(staging: Path, staged: dict, cache_dir: Path, signatures_file: Path | None = None) -> float:
    """Compile the staged FMU's kernels (restored from / saved to ``cache_dir``); returns the seconds it took.
    ``signatures_file``: where the warm-up pickles the kernels' signatures (``flexarm.compiled.signatures``)."""
    start = time.perf_counter()
    pycache = staging / staged["library"] / "__pycache__"
    saved = cache_dir / "numba" / staged["library"]
    if saved.is_dir():
        shutil.copytree(saved, pycache, dirs_exist_ok=True, ignore=shutil.ignore_patterns("*.tmp"))
    run_warmup(staging, staged, signatures_file=signatures_file)
    saved.mkdir(parents=True, exist_ok=True)
    for f in compiled(staging, staged):
        if not (saved / f.name).exists():  # atomically: another build may be restoring from saved right now
            tmp = saved / f".{f.name}.{os.getpid()}.tmp"
            shutil.copy2(f, tmp)
            os.replace(tmp, saved / f.name)
    return time.perf_counter() - start


def run_warmup(staging: Path, staged: dict, modules_file: Path | None = None, signatures_file: Path | None = None,
               ahead_of_time: bool = False) -> None:
    """``python -m flexarm_fmu.warmup`` on the staged resources, in a fresh interpreter without NUMBA_*
    settings; the files it writes, and ``ahead_of_time``, as that module's docstring says."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    options = ["--ahead-of-time"] if ahead_of_time else []
    for option, path in (("--modules", modules_file), ("--signatures", signatures_file)):
        if path:  # absolute: the warm-up runs in the staging directory
            path = Path(path).resolve()
            path.parent.mkdir(parents=True, exist_ok=True)
            options += [option, str(path)]
    run = subprocess.run([sys.executable, "-m", "flexarm_fmu.warmup", str(staging), staged["entry"], *options],
                         env=env, cwd=str(staging), capture_output=True, text=True)
    if run.returncode:
        raise RuntimeError(f"warm-up of {staged['entry']} failed:\n{run.stdout}{run.stderr}")


def compiled(staging: Path, staged: dict) -> list[Path]:
    """The compiled kernel files of the staged library."""
    pycache = staging / staged["library"] / "__pycache__"
    return sorted(f for f in pycache.iterdir() if f.suffix in CACHE_SUFFIXES) if pycache.is_dir() else []
