"""The resources of one FMU, laid out in a directory before pythonfmu packs them.

    <entry>.py          flexarm_fmu/fmi2_entry.py, verbatim (the module pythonfmu imports)
    <library>/          the vendored flexarm modules (``sources.vendored_modules``), verbatim
    <fmu package>/      the vendored flexarm_fmu modules, verbatim
    build.json          the build configuration (``flexarm_fmu.runtime.read_build_config``)

Names, unique per FMU role and sources: library ``flexarm_<tag>_<h8>`` (h = hash of the vendored library),
FMU package ``flexarm_fmu_<tag>_<h8'>`` and entry ``flexarm_<tag>_fmu_<h8'>`` (h' = hash of everything
vendored). Every file gets the fixed mtime ``flexarm_fmu.runtime.FIXED_MTIME`` (numba's cache is keyed by it).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

from flexarm_fmu.interface import COMPONENTS
from flexarm_fmu.runtime import BUILD_CONFIG, FIXED_MTIME

from .sources import FMU_PACKAGE, LIBRARY, files_hash, vendored_modules

TAGS = {"plant": "plant", "controller": "ctrl"}


def stage(role: str, staging: Path, dirs: dict[str, Path], config: dict) -> dict:
    """Write the resources of the ``role`` FMU into ``staging``; returns {"entry": module name, "library",
    "fmu": package names, "config": the build configuration as written, "files": what was staged}."""
    slave_module, slave_class = f"{role}_slave", COMPONENTS[role].model_identifier  # flexarm_fmu/<role>_slave.py
    modules = vendored_modules(slave_module, dirs)
    sources = {package: [dirs[package] / f"{m}.py" for m in modules[package]] for package in dirs}
    entry_source = dirs[FMU_PACKAGE] / "fmi2_entry.py"
    lib_hash = files_hash(sources[LIBRARY], dirs[LIBRARY])
    all_hash = hashlib.sha256((lib_hash + files_hash(sources[FMU_PACKAGE] + [entry_source], dirs[FMU_PACKAGE]))
                              .encode()).hexdigest()
    tag = TAGS[role]
    names = {LIBRARY: f"{LIBRARY}_{tag}_{lib_hash[:8]}", FMU_PACKAGE: f"{FMU_PACKAGE}_{tag}_{all_hash[:8]}"}
    entry = f"{LIBRARY}_{tag}_fmu_{all_hash[:8]}"
    staged = []
    for package, files in sources.items():
        target = staging / names[package]
        target.mkdir(parents=True)
        for f in files:
            staged.append(Path(shutil.copyfile(f, target / f.name)))
    staged.append(Path(shutil.copyfile(entry_source, staging / f"{entry}.py")))
    config = {**config, "role": role, "slave_module": slave_module, "slave_class": slave_class,
              "packages": {"library": names[LIBRARY], "fmu": names[FMU_PACKAGE]}}
    (staging / BUILD_CONFIG).write_text(json.dumps(config, indent=1, sort_keys=True) + "\n")
    staged.append(staging / BUILD_CONFIG)
    for f in staged:
        os.utime(f, (FIXED_MTIME, FIXED_MTIME))
    return {"entry": entry, "library": names[LIBRARY], "fmu": names[FMU_PACKAGE], "config": config,
            "files": [staging / names[LIBRARY], staging / names[FMU_PACKAGE], staging / BUILD_CONFIG],
            "script": staging / f"{entry}.py"}
