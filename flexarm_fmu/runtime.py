"""Start-up of a slave inside an FMU: the build configuration, the interpreter's paths, the vendored library.

An FMU's ``resources/`` holds this package and ``flexarm`` copied verbatim under names unique to the FMU's
role and sources (``flexarm_fmu_plant_<hash>``, ``flexarm_plant_<hash>``), ``build.json`` (the build
configuration) and the entry module pythonfmu imports (``flexarm_fmu.fmi2_entry``). Several FMUs share one
interpreter and one module cache (pythonfmu), so FMUs built from different versions of the sources must not
meet under one module name; the unique names keep them apart without editing any source text:

* the vendored library is imported under its unique name (``resources/`` is on ``sys.path``; its modules
  import each other relatively);
* the slave modules import ``flexarm`` by its real name. While the slave module is imported,
  :func:`library_as_flexarm` makes the name ``flexarm`` (and ``flexarm.<module>``) resolve to the vendored
  copy, then restores whatever the host process had under those names. The slave keeps the objects it bound
  at import, so it runs on its own copy.

Standard library only: it runs before numpy is importable under a non-Python host.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import sys

FIXED_MTIME = 315532800  # 1980-01-01T00:00:00Z: the mtime the build gives the vendored sources
BUILD_CONFIG = "build.json"
LIBRARY = "flexarm"


def read_build_config(resources: str) -> dict:
    """The build configuration the FMU carries in ``resources/build.json``."""
    with open(os.path.join(resources, BUILD_CONFIG), encoding="utf-8") as f:
        return json.load(f)


def add_build_site_dirs(resources: str) -> list[str]:
    """Under a C host the embedded interpreter sees only its base prefix: append the building interpreter's
    site-packages (``resources/site_dirs.txt``) when its X.Y matches this interpreter's."""
    added = []
    hint = os.path.join(resources, "site_dirs.txt")
    if not os.path.isfile(hint):
        return added
    with open(hint) as f:
        lines = f.read().split()
    if not lines or lines[0] != "%d.%d" % sys.version_info[:2]:
        return added
    for d in lines[1:]:
        if os.path.isdir(d) and d not in sys.path:
            sys.path.append(d)
            added.append(d)
    return added


def pin_source_mtimes(package_dir: str) -> int:
    """numba's on-disk cache (``__pycache__/*.nbi``) is keyed by the source file's (mtime, size). Unzipping
    gives the vendored sources a new mtime; setting it back to the build-time value lets numba reuse the
    kernels compiled at build time instead of compiling them again (~12 s). Returns the files changed."""
    changed = 0
    for root, _dirs, files in os.walk(package_dir):
        for name in files:
            if name.endswith(".py"):
                path = os.path.join(root, name)
                try:
                    if int(os.stat(path).st_mtime) != FIXED_MTIME:
                        os.utime(path, (FIXED_MTIME, FIXED_MTIME))
                        changed += 1
                except OSError:  # read-only resources: numba then compiles into its user-wide cache
                    pass
    return changed


def import_package(name: str):
    """Import a vendored package and every module in its directory, all under its unique name."""
    package = importlib.import_module(name)
    for entry in sorted(os.listdir(package.__path__[0])):
        if entry.endswith(".py") and entry != "__init__.py":
            importlib.import_module(f"{name}.{entry[:-3]}")
    return package


@contextlib.contextmanager
def library_as_flexarm(library):
    """While active, ``import flexarm`` / ``from flexarm.x import y`` give the vendored ``library`` and its
    modules (all imported already, see :func:`import_package`); afterwards ``sys.modules`` holds again what
    it held before under those names. A ``flexarm`` module the vendored copy does not have is an error."""
    prefix = library.__name__ + "."
    aliases = {LIBRARY: library}
    aliases.update({LIBRARY + "." + name[len(prefix):]: module for name, module in list(sys.modules.items())
                    if name.startswith(prefix)})
    saved = {name: sys.modules.get(name) for name in aliases}
    others = {name for name in sys.modules if name == LIBRARY or name.startswith(LIBRARY + ".")} - set(aliases)
    hidden = {name: sys.modules.pop(name) for name in others}  # the host's modules the copy does not have
    sys.modules.update(aliases)
    try:
        yield
    finally:
        strays = sorted(name for name in sys.modules if (name == LIBRARY or name.startswith(LIBRARY + "."))
                        and name not in aliases)
        for name in strays:
            del sys.modules[name]
        for name, module in saved.items():
            if module is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = module
        sys.modules.update(hidden)
        if strays:
            raise ImportError(f"the slave imported {', '.join(strays)}, which the FMU's vendored "
                              f"{library.__name__} does not contain")


def load_slave(resources: str, config: dict):
    """The slave class of the FMU whose resources directory is ``resources`` (``config``: its build.json),
    imported with the FMU's own copy of the library."""
    add_build_site_dirs(resources)
    packages = config["packages"]
    pin_source_mtimes(os.path.join(resources, packages["library"]))
    library = import_package(packages["library"])
    with library_as_flexarm(library):
        module = importlib.import_module(f"{packages['fmu']}.{config['slave_module']}")
    return getattr(module, config["slave_class"])
