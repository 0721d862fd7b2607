"""Which sources an FMU carries, and their content hash.

An FMU vendors the modules of ``flexarm`` and ``flexarm_fmu`` that its slave imports, directly or through
each other (found by reading their import statements), and nothing else: editing a module an FMU does not
import changes neither that FMU nor its vendored package names. An FMU vendors flat modules
(``flexarm/<name>.py``) only; the library's subpackages (stage 1, ``flexarm/inversion/``) are hashed, never
vendored (``subpackage_files``). The hash of the vendored files names the
vendored packages, so FMUs built from different sources never share a module in one process.
"""

from __future__ import annotations

import ast
import hashlib
from pathlib import Path

import flexarm
import flexarm_fmu

LIBRARY = "flexarm"
FMU_PACKAGE = "flexarm_fmu"


def package_dirs(library_dir=None) -> dict[str, Path]:
    """{package name: its source directory}; ``library_dir`` replaces the installed flexarm (to vendor other
    sources of it)."""
    return {LIBRARY: Path(library_dir) if library_dir else Path(flexarm.__file__).parent,
            FMU_PACKAGE: Path(flexarm_fmu.__file__).parent}


def _imports(path: Path, package: str, depth: int = 0) -> set[tuple[str, str]]:
    """(package, name) for every import in the file at ``path`` (a module of ``package``, ``depth`` subpackage
    levels below it): name is a module of the package, or an attribute imported from its __init__ (filtered out
    by the caller), or "__init__". Relative imports within the file's own subpackage are left out."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                top, _, rest = alias.name.partition(".")
                found |= {(top, "__init__"), (top, rest.split(".")[0] or "__init__")}
        elif isinstance(node, ast.ImportFrom):
            if 0 < node.level <= depth:
                continue
            top, _, rest = (node.module or "").partition(".")
            if node.level:
                top, rest = package, node.module or ""
            found.add((top, "__init__"))
            if rest:
                found.add((top, rest.split(".")[0]))
            else:
                found |= {(top, alias.name) for alias in node.names}
    return found


def vendored_modules(slave_module: str, dirs: dict[str, Path]) -> dict[str, list[str]]:
    """{package: [module names]} that the slave module ``flexarm_fmu.<slave_module>`` needs, itself included,
    and each package's ``__init__``."""
    return module_closure({(FMU_PACKAGE, "__init__"), (FMU_PACKAGE, slave_module)}, dirs)


def module_closure(start: set[tuple[str, str]], dirs: dict[str, Path],
                   covered: tuple[str, ...] = ()) -> dict[str, list[str]]:
    """{package: [module names]}: the (package, module) pairs of ``start`` and every module of ``dirs``' packages
    that they import, directly or through each other. Importing a subpackage is an error (it cannot be
    vendored) unless it is one of ``covered`` (accounted for by the caller)."""
    wanted = set(start)
    todo = list(wanted)
    while todo:
        package, module = todo.pop()
        for found in _imports(dirs[package] / f"{module}.py", package):
            if found[0] not in dirs or found in wanted:
                continue
            if (dirs[found[0]] / found[1] / "__init__.py").is_file() and found[1] not in covered:
                raise ValueError(f"{package}.{module} imports the subpackage {found[0]}.{found[1]}: only flat "
                                 f"modules can be vendored")
            if (dirs[found[0]] / f"{found[1]}.py").is_file():
                wanted.add(found)
                todo.append(found)
    return {package: sorted(m for p, m in wanted if p == package) for package in dirs}


def subpackage_files(name: str, library_dir: Path) -> list[Path]:
    """The files of the library's subpackage ``name`` (``<library_dir>/<name>/*.py``) and of the flat library
    modules they import, directly or through each other, the library's ``__init__`` included."""
    files = sorted((library_dir / name).glob("*.py"))
    start = {(LIBRARY, "__init__")} | {found for path in files for found in _imports(path, LIBRARY, depth=1)
                                       if found[0] == LIBRARY and (library_dir / f"{found[1]}.py").is_file()}
    flat = module_closure(start, {LIBRARY: library_dir}, covered=(name,))[LIBRARY]
    return files + [library_dir / f"{m}.py" for m in flat]


def files_hash(files: list[Path], root: Path) -> str:
    """SHA-256 over the files' paths relative to ``root`` and their contents."""
    h = hashlib.sha256()
    for f in sorted(files):
        h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def library_version(library_dir: Path) -> str:
    """``__version__`` as assigned in the library's ``__init__.py``."""
    for node in ast.parse((Path(library_dir) / "__init__.py").read_text(encoding="utf-8")).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "__version__" for t in node.targets):
            return ast.literal_eval(node.value)
    raise ValueError(f"{library_dir}/__init__.py assigns no __version__")
