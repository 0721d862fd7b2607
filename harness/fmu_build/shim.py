"""The libpython shim an FMU ships as its binary, so that non-Python hosts load it: FMI 2.0
``binaries/linux64/<id>.so`` (``flexarm_fmu/shim/fmu_shim.c``), FMI 3.0 ``binaries/x86_64-linux/<id>.so``
(``fmu_shim3.c``), both around ``shim_python.h``; compiled with gcc against the building interpreter's
libpython."""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import flexarm_fmu

SHIM_SOURCES = Path(flexarm_fmu.__file__).parent / "shim"  # the C sources of the shims and of the portable proxy
FMI_HEADERS = SHIM_SOURCES / "fmi"  # the FMI 2.0 and 3.0 standard headers, as the Modelica Association publishes them
SOURCES = {2: "fmu_shim.c", 3: "fmu_shim3.c"}  # by FMI version


def compile_shim(out: Path, fmi: int = 2, portable: bool = False) -> Path | None:
    """Compile the shim for FMI version ``fmi`` (2 or 3) to ``out``; None if there is no gcc. ``portable``: with
    no path of this machine in it (the portable FMU's server gives libpython's path and PYTHONHOME)."""
    gcc = shutil.which("gcc")
    if gcc is None:
        return None
    libdir = sysconfig.get_config_var("LIBDIR")
    ldlib = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY")
    libpython, home = ("", "") if portable else (Path(libdir) / ldlib, sys.base_prefix)
    cmd = [gcc, "-shared", "-fPIC", "-O2", "-o", str(out), str(SHIM_SOURCES / SOURCES[fmi]),
           f'-DLIBPYTHON_PATH="{libpython}"', f'-DLIBPYTHON_SONAME="{ldlib}"',
           f'-DPYTHONHOME_DEFAULT="{home}"', f'-DBUILD_PYTHON="{sys.version_info[0]}.{sys.version_info[1]}"',
           "-ldl", "-Wl,-z,nodelete", f"-I{FMI_HEADERS}"]
    subprocess.run(cmd, check=True, capture_output=True)
    return out


def install_shim(entries: dict, identifier: str, platform: str, fmi: int, tmp: Path, portable: bool = False) -> bool:
    """In an FMU's ``entries``: the wrapper's ``binaries/<platform>/<identifier>.so`` renamed to
    ``<identifier>.pythonfmu.so`` (where the shim looks for it) and the compiled shim in its place. False, and
    ``entries`` unchanged, if there is no gcc."""
    binary = compile_shim(Path(tmp) / f"shim{fmi}.so", fmi, portable)
    if binary is None:
        return False
    so = f"binaries/{platform}/{identifier}.so"
    entries[f"binaries/{platform}/{identifier}.pythonfmu.so"] = entries.pop(so)
    entries[so] = binary.read_bytes()
    return True
