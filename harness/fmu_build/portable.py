"""Portable FMUs (``flexarm build --portable``): each FMU carries the Python it runs on and runs it out of the
host's process, so it needs no Python on the machine and meets none in a Python host.

An FMU built so holds, besides what a lean FMU holds (FMI 2.0 names; FMI 3.0: ``binaries/x86_64-linux``,
``fmu_proxy3.c``, ``fmu_server3.c``):

* ``binaries/linux64/<id>.so``: the proxy (``flexarm_fmu/shim/fmu_proxy.c``). Instantiation starts the
  runtime server and forwards every call to it over a socket pair;
* ``resources/runtime/bin/fmu-server`` (``fmu_server.c``): the server process, which loads
* ``resources/runtime/fmu/<id>.so``, the lean FMU's binary (the libpython shim, built without any path of the
  building machine) beside pythonfmu's ``<id>.pythonfmu.so``, and through it
* ``resources/runtime/python``: libpython, the standard library without its tests, GUI, build tooling and
  terminal, database and TLS modules (``STDLIB_EXCLUDED``), and
  the packages the slave imported during the build's warm-up with its kernels compiled ahead of time
  (``harness.fmu_build.aot``: the vendored library holds them as an extension module, and the slave imports
  neither numba nor llvmlite), each without tests,
  headers, C sources and type stubs; of a package made of independent subpackages (``PRUNED_PACKAGES``:
  scipy) only the subpackages the slave imported. Shared libraries are stripped of their symbol tables;
  every module is precompiled to an unchecked-hash .pyc, so the first start after unzipping compiles
  nothing; the shared libraries the extension modules need beyond the C library (libffi, libstdc++, ...)
  are copied into ``python/lib``, where the server's loader path points.

The bundle depends only on the building interpreter and its packages, so it is made once and kept in
``<cache>/portable/``.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import py_compile
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from .archive import read_zip, write_zip
from .shim import FMI_HEADERS, SHIM_SOURCES

RUNTIME = "resources/runtime"
PYTHON_HOME = f"{RUNTIME}/python"
SERVER = f"{RUNTIME}/bin/fmu-server"
INNER = f"{RUNTIME}/fmu"
BUNDLE_FORMAT = 6  # bump when what goes into the bundle changes: the cached bundles are then made anew

# the standard library's parts no slave imports: tests, GUI and build tooling, and the extension modules of
# terminals, databases, TLS, audio and system accounts (with the libraries only they link: libsqlite3, libssl,
# readline, ncurses, libnsl and Kerberos)
STDLIB_EXCLUDED = {"test", "tests", "idle_test", "idlelib", "tkinter", "turtledemo", "ensurepip", "lib2to3", "pydoc_data", "venv",
                   "site-packages", "dist-packages", "__pycache__", "curses", "sqlite3"}
STDLIB_EXCLUDED_PATTERN = re.compile(r"^(config-\d.*|_test.*|_tkinter.*|xxlimited.*|_ctypes_test.*|_xxtestfuzz.*|"
                                     r"_curses.*|readline\..*|_sqlite3\..*|_ssl\..*|nis\..*|spwd\..*|_crypt\..*|"
                                     r"ossaudiodev\..*|audioop\..*|syslog\..*)$")
# in every package: tests, headers, sources and stubs
PACKAGE_EXCLUDED_DIRS = {"tests", "test", "__pycache__", "include", "_pyinstaller"}
PACKAGE_EXCLUDED_SUFFIXES = {".pyi", ".h", ".hpp", ".c", ".cpp", ".pxd", ".pyx", ".f", ".f90", ".a", ".lib", ".typed"}
# packages of independent subpackages: only the subpackages the slave imported are carried
PRUNED_PACKAGES = {"scipy"}
# this project's own packages: the FMU runs its vendored copies of them
OWN_PACKAGES = {"flexarm", "flexarm_fmu", "harness"}
# libraries every Linux system has (the C library and the compiler's runtime): not carried
SYSTEM_LIBRARIES = re.compile(r"^(ld-linux.*|linux-vdso.*|libc|libm|libdl|libpthread|librt|libutil|libresolv|"
                              r"libgcc_s|libcrypt)\.so.*$")


def libpython_soname() -> str:
    """The name the bundled libpython has in ``python/lib`` (the building interpreter's)."""
    return sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY")


# by FMI version: the proxy's and the server's sources, the binaries folder
RUNTIME_SOURCES = {2: ("fmu_proxy.c", "fmu_server.c", "binaries/linux64"),
                   3: ("fmu_proxy3.c", "fmu_server3.c", "binaries/x86_64-linux")}


def compile_runtime_binaries(tmp: Path, fmi: int = 2) -> dict[str, Path]:
    """The proxy (shared library) and the server (executable) for FMI version ``fmi``; {} without gcc."""
    gcc = shutil.which("gcc")
    if gcc is None:
        return {}
    proxy, server = tmp / f"proxy{fmi}.so", tmp / f"fmu-server{fmi}"
    proxy_source, server_source, _ = RUNTIME_SOURCES[fmi]
    common = ["-O2", f"-I{FMI_HEADERS}"]
    subprocess.run([gcc, "-shared", "-fPIC", *common, "-o", str(proxy), str(SHIM_SOURCES / proxy_source),
                    f'-DLIBPYTHON_SONAME="{libpython_soname()}"'], check=True, capture_output=True)
    subprocess.run([gcc, *common, "-o", str(server), str(SHIM_SOURCES / server_source), "-ldl"],
                   check=True, capture_output=True)
    return {"proxy": proxy, "server": server}


def make_portable(entries: dict, identifier: str, imported: list[str], cache_dir: Path, tmp: Path,
                  fmi: int = 2) -> None:
    """Turn a lean FMU's ``entries`` (FMI version ``fmi``, its binary already the libpython shim) into a portable
    one."""
    binaries = compile_runtime_binaries(tmp, fmi)
    if not binaries:
        raise RuntimeError("a portable FMU needs gcc (the proxy and the runtime server are compiled at build time)")
    platform = RUNTIME_SOURCES[fmi][2]
    entries[f"{INNER}/{identifier}.so"] = entries.pop(f"{platform}/{identifier}.so")
    entries[f"{INNER}/{identifier}.pythonfmu.so"] = entries.pop(f"{platform}/{identifier}.pythonfmu.so")
    entries[f"{platform}/{identifier}.so"] = binaries["proxy"].read_bytes()
    entries[SERVER] = binaries["server"].read_bytes()
    resources = {name.split("/")[1] for name in entries if name.startswith("resources/")}
    bundle = python_bundle(imported, set(resources), Path(cache_dir))
    inner_elves = [entries[f"{INNER}/{identifier}.so"], entries[f"{INNER}/{identifier}.pythonfmu.so"], entries[SERVER]]
    entries.update({f"{PYTHON_HOME}/{name}": data for name, data in bundle.items()})
    entries.update({f"{PYTHON_HOME}/lib/{name}": data
                    for name, data in native_dependencies(inner_elves, set(bundle), tmp).items()})


def python_bundle(imported: list[str], already_there: set[str], cache_dir: Path) -> dict[str, bytes]:
    """{path under python/: bytes} of the bundled interpreter for a slave that imported ``imported`` (files),
    made once per interpreter, package versions and imported set (kept in ``cache_dir/portable``)."""
    sources = _bundle_sources(imported, already_there)
    key = hashlib.sha256(json.dumps({"format": BUNDLE_FORMAT, "python": sys.version,
                                     "sources": sorted(sources)}).encode()).hexdigest()[:16]
    cached = cache_dir / "portable" / f"python-{key}.zip"
    if cached.is_file():
        return read_zip(cached)
    bundle = {}
    with tempfile.TemporaryDirectory(prefix="flexarm_bundle_") as tmp:
        work = Path(tmp)

        def add(item):
            name, source = item
            if source.suffix == ".py":
                bundle[name] = source.read_bytes()
                compiled = work / (hashlib.sha256(name.encode()).hexdigest() + ".pyc")
                try:
                    py_compile.compile(str(source), cfile=str(compiled), dfile=name, doraise=True,
                                       invalidation_mode=py_compile.PycInvalidationMode.UNCHECKED_HASH)
                except py_compile.PyCompileError:
                    return  # a file no interpreter of this version can import (e.g. Python 2 templates)
                parent, stem = name.rsplit("/", 1) if "/" in name else ("", name)
                tag = sys.implementation.cache_tag
                bundle[f"{parent}/__pycache__/{stem[:-3]}.{tag}.pyc".lstrip("/")] = compiled.read_bytes()
            elif _is_elf(source):
                bundle[name] = _stripped(source, work)
            else:
                bundle[name] = source.read_bytes()

        with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
            list(pool.map(add, sorted(sources.items())))
        bundle.update(native_dependencies([bundle[n] for n in bundle if n.endswith(".so") or ".so." in n],
                                          set(bundle), work, prefix="lib/"))
    cached.parent.mkdir(parents=True, exist_ok=True)
    tmp_zip = cached.with_name(f"{cached.stem}.{os.getpid()}.tmp.zip")
    write_zip(tmp_zip, bundle)
    os.replace(tmp_zip, cached)
    return bundle


def _bundle_sources(imported: list[str], already_there: set[str]) -> dict[str, Path]:
    """{path under python/: source file}: libpython, the standard library and the imported packages."""
    version = f"python{sys.version_info[0]}.{sys.version_info[1]}"
    stdlib = Path(sysconfig.get_paths(vars={"installed_base": sys.base_prefix, "base": sys.base_prefix})["stdlib"])
    libdir = Path(sysconfig.get_config_var("LIBDIR"))
    sources = {f"lib/{libpython_soname()}": (libdir / libpython_soname()).resolve()}
    for root, dirs, files in os.walk(stdlib):
        dirs[:] = [d for d in dirs if d not in STDLIB_EXCLUDED and not STDLIB_EXCLUDED_PATTERN.match(d)]
        for f in files:
            if not STDLIB_EXCLUDED_PATTERN.match(f) and not f.endswith((".pyc", ".a", ".exe")):
                path = Path(root) / f
                sources[f"lib/{version}/{path.relative_to(stdlib).as_posix()}"] = path
    site_dirs = [Path(d).resolve() for d in sys.path if d and Path(d).name in ("site-packages", "dist-packages")]
    imported_paths = [Path(f).resolve() for f in imported]
    tops: dict[str, Path] = {}
    for path in imported_paths:
        for site in site_dirs:
            if site in path.parents:
                top = path.relative_to(site).parts[0]
                name = top.split(".")[0] if path.parent == site else top
                if name not in OWN_PACKAGES and name not in already_there:
                    tops[top] = site
    imported_set = set(imported_paths)
    target = f"lib/{version}/site-packages"
    for top, site in sorted(tops.items()):
        for path in _package_files(site / top, imported_set, top.split(".")[0] in PRUNED_PACKAGES):
            sources[f"{target}/{path.relative_to(site).as_posix()}"] = path
        for libs in [site / f"{top}.libs", *_dist_info(top, site)]:
            if libs.is_dir():
                for path in libs.rglob("*"):
                    if path.is_file() and path.name != "RECORD":
                        sources[f"{target}/{path.relative_to(site).as_posix()}"] = path
    return sources


def _package_files(top: Path, imported: set[Path], pruned: bool):
    if top.is_file():
        yield top
        return
    used_dirs = {p.parent for p in imported}
    for root, dirs, files in os.walk(top):
        here = Path(root)

        def wanted(d):
            sub = here / d
            if d in PACKAGE_EXCLUDED_DIRS and not any(sub == u or sub in u.parents for u in used_dirs):
                return False
            if pruned and here == top and (sub / "__init__.py").is_file():
                return any(sub == u or sub in u.parents for u in used_dirs)
            return True

        dirs[:] = [d for d in dirs if wanted(d)]
        for f in files:
            path = here / f
            if path.suffix not in PACKAGE_EXCLUDED_SUFFIXES and not f.endswith(".pyc"):
                yield path


def _dist_info(top: str, site: Path) -> list[Path]:
    """The .dist-info folders of the distributions that provide the top-level package ``top``."""
    names = importlib.metadata.packages_distributions().get(top.split(".")[0], [])
    found = []
    for name in names:
        pattern = re.sub(r"[-_.]+", "_", name).lower()
        found += [d for d in site.glob("*.dist-info") if re.sub(r"[-_.]+", "_", d.name.split("-")[0]).lower() == pattern]
    return found


def _is_elf(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(4) == b"\x7fELF"


def _has_symbol_table(data: bytes) -> bool:
    """Whether a 64-bit little-endian ELF image has a .symtab section (SHT_SYMTAB), the part strip removes."""
    if len(data) < 64 or data[4] != 2 or data[5] != 1:
        return False
    offset, entry, count = (int.from_bytes(data[0x28:0x30], "little"), int.from_bytes(data[0x3A:0x3C], "little"),
                            int.from_bytes(data[0x3C:0x3E], "little"))
    return any(int.from_bytes(data[offset + i * entry + 4:offset + i * entry + 8], "little") == 2 for i in range(count)
               if offset + (i + 1) * entry <= len(data))


def _stripped(path: Path, work: Path) -> bytes:
    """The shared library without its symbol table (which the loader does not use), where stripping leaves a
    library the loader still maps: a library that auditwheel's patchelf rewrote breaks under strip ("ELF load
    command address/offset not page-aligned"), so it is kept as it is; so is every library without strip."""
    strip = shutil.which("strip")
    data = path.read_bytes()
    if strip is None or not _has_symbol_table(data):
        return data
    out = work / (hashlib.sha256(str(path).encode()).hexdigest() + ".so")
    out.write_bytes(data)
    stripped = subprocess.run([strip, "--strip-unneeded", str(out)], capture_output=True).returncode == 0
    if not stripped or subprocess.run(["ldd", str(out)], capture_output=True).returncode:
        return data
    return out.read_bytes()


def native_dependencies(elves: list[bytes], present: set[str], work: Path, prefix: str = "") -> dict[str, bytes]:
    """{prefix + soname: bytes} of the shared libraries that ``elves`` (ELF images) need beyond the C library's
    and what the bundle already has (``present`` names), found by the loader (``ldd``)."""
    have = {name.rsplit("/", 1)[-1] for name in present}
    found: dict[str, Path] = {}
    for i, data in enumerate(elves):
        probe = work / f"probe-{i}.so"
        probe.write_bytes(data)
        run = subprocess.run(["ldd", str(probe)], capture_output=True, text=True)
        for line in run.stdout.splitlines():
            m = re.match(r"\s*(\S+) => (/\S+)", line)
            if m and not SYSTEM_LIBRARIES.match(m.group(1)) and m.group(1) not in have and "libpython" not in m.group(1):
                found[m.group(1)] = Path(m.group(2))
        probe.unlink()
    return {prefix + name: _stripped(path, work) for name, path in sorted(found.items())}
