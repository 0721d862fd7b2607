"""The FMI 3.0 co-simulation versions of the two FMUs (pythonfmu3 0.3.4), from the same staged resources.

Per FMU, after ``staging`` laid out the same vendored packages as for FMI 2.0:

1. the entry module's text is ``flexarm_fmu/fmi3_entry.py`` (pythonfmu3 finds the slave class by reading it),
   ``flexarm_fmu/fmi3_slave.py`` (the adapter that runs the FMI 2.0 slave) joins the vendored package and
   pythonfmu's Python files are vendored too (the FMI 2.0 slave classes derive from ``pythonfmu.Fmi2Slave``);
2. the numba kernels are those the FMI 2.0 build of the same sources compiled (same vendored library name; a
   portable build: its ahead-of-time module, ``harness.fmu_build.aot``);
3. pythonfmu3's build, then the model description completed like the FMI 2.0 one (units and their
   UnitDefinitions, ModelStructure with the outputs' dependencies as value references, InitialUnknowns),
   binaries only for ``PLATFORMS_FMI3``, the libpython shim (``flexarm_fmu/shim/fmu_shim3.c``) as
   ``binaries/x86_64-linux/<id>.so`` with pythonfmu3's binary renamed ``<id>.pythonfmu.so`` (as FMI 2.0 does)
   and the instantiation token derived from the content.

Arrays stay scalar variables (``q[1]``, ``q[2]``, ...), exactly as in FMI 2.0, so a model built for one
version connects to the other by the same names.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from xml.etree import ElementTree as ET

# Imported with this module, before any FMI 3.0 FMU runs in the process: an FMU's loader puts its resources (with
# the copy of pythonfmu3 the builder vendors there, without the wrapper binaries) on sys.path, and a builder
# imported from that copy would build FMUs without binaries.
from pythonfmu3.builder import FmuBuilder

from flexarm_fmu import interface
from flexarm_fmu.runtime import BUILD_CONFIG, FIXED_MTIME

from .aot import compiled_kernels
from .archive import content_guid, read_zip, write_zip
from .documentation import documentation
from .model_description import declare_units, in_schema_order
from .portable import make_portable
from .shim import install_shim
from .sources import FMU_PACKAGE

# the platform tests run them on (fmpy, the C host); pythonfmu3 also ships x86_64-windows, without the shim
PLATFORMS_FMI3 = ("x86_64-linux",)
PLACEHOLDER_TOKEN = "{00000000-0000-0000-0000-000000000000}"
SCHEMA_ORDER = ["CoSimulation", "ModelExchange", "UnitDefinitions", "TypeDefinitions", "LogCategories",
                "DefaultExperiment", "ModelVariables", "ModelStructure"]


def prepare(staging: Path, staged: dict, dirs: dict, cache_dir: Path) -> list[Path]:
    """Turn FMI 2.0 staged resources into FMI 3.0 ones (steps 1-2), in place: ``staged`` then names the FMI 3.0
    entry module and FMU package (``_fmi3`` appended: an FMI 2.0 and an FMI 3.0 FMU of the same sources may
    share a process, and its module cache); returns the extra project files."""
    fmu_package = staging / staged["fmu"]
    staged["fmu"] += "_fmi3"
    fmu_package.rename(staging / staged["fmu"])
    staged["script"].unlink()
    staged["entry"] += "_fmi3"
    staged["script"] = Path(shutil.copyfile(dirs[FMU_PACKAGE] / "fmi3_entry.py", staging / f"{staged['entry']}.py"))
    adapter = Path(shutil.copyfile(dirs[FMU_PACKAGE] / "fmi3_slave.py", staging / staged["fmu"] / "fmi3_slave.py"))
    config_file = staging / BUILD_CONFIG
    config = json.loads(config_file.read_text())
    config["packages"]["fmu"] = staged["fmu"]
    config_file.write_text(json.dumps(config, indent=1, sort_keys=True) + "\n")
    import pythonfmu
    vendored = staging / "pythonfmu"
    vendored.mkdir()
    for source in Path(pythonfmu.__file__).parent.glob("*.py"):
        shutil.copyfile(source, vendored / source.name)
    for f in [staged["script"], adapter, config_file, *vendored.iterdir()]:
        os.utime(f, (FIXED_MTIME, FIXED_MTIME))
    compiled = Path(cache_dir) / "numba" / staged["library"]
    if compiled.is_dir():
        shutil.copytree(compiled, staging / staged["library"] / "__pycache__", dirs_exist_ok=True)
    return [vendored, staging / staged["fmu"]]


def package(role: str, staging: Path, staged: dict, files: list, tmp: Path, out_dir: Path, n_links: int,
            built_from: str, shim: bool = True, portable: list[str] | None = None, cache_dir: Path | None = None) -> dict:
    """pythonfmu3's build of the prepared resources and the finished FMU in ``out_dir`` (step 3); ``shim``: install
    the FMI 3.0 libpython shim as the binary (``harness.fmu_build.shim``; left out without gcc); ``portable``: the
    files the slave imports (a portable FMU, ``harness.fmu_build.portable``, its bundle cached in ``cache_dir``)."""
    fmu = FmuBuilder.build_FMU(staged["script"], dest=tmp / "out3", project_files=files,
                               canGetAndSetFMUState=True, canSerializeFMUState=True)
    entries = read_zip(fmu)
    for name in [n for n in entries if n.startswith("binaries/") and n.split("/")[1] not in PLATFORMS_FMI3]:
        del entries[name]
    md = complete(entries["modelDescription.xml"], role, n_links)
    identifier = interface.COMPONENTS[role].model_identifier
    shimmed = (shim or portable is not None) and install_shim(entries, identifier, PLATFORMS_FMI3[0], 3, tmp,
                                                              portable is not None)
    if portable is not None:
        make_portable(entries, identifier, portable, cache_dir, tmp, fmi=3)
    entries["documentation/index.html"] = documentation(md, role, n_links, built_from, shimmed, portable is not None)
    # portable: no numba to read them
    for f in [] if portable is not None else sorted((staging / staged["library"] / "__pycache__").glob("*.nb[ic]")):
        entries[f"resources/{staged['library']}/__pycache__/{f.name}"] = f.read_bytes()
    entries["modelDescription.xml"] = md
    token = content_guid(entries, ignore=compiled_kernels)
    entries["modelDescription.xml"] = md.replace(PLACEHOLDER_TOKEN.encode(), token.encode())
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / interface.COMPONENTS[role].fmu_name
    write_zip(target, entries)
    return {"path": target, "guid": token, "package": staged["library"]}


def complete(md: bytes, role: str, n_links: int) -> bytes:
    """pythonfmu3's model description with units, UnitDefinitions, dependencies and InitialUnknowns from
    the interface table, no generation date and a placeholder instantiation token."""
    root = ET.fromstring(md)
    root.attrib.pop("generationDateAndTime", None)
    root.set("instantiationToken", PLACEHOLDER_TOKEN)
    root.set("generationTool", "pythonfmu3 0.3.4 + flexarm-fmu (harness.fmu_build.fmi3_fmus)")
    table = {v.name: v for v in interface.variables(role, n_links)}
    written = {sv.get("name"): sv for sv in root.find("ModelVariables")}
    if set(written) != set(table) | {"time"}:
        raise ValueError(f"{role} FMI 3.0 variables {sorted(written)} differ from the interface table")
    vr = {name: sv.get("valueReference") for name, sv in written.items()}
    declare_units(root, [(written[name], v) for name, v in table.items()])
    structure = ET.SubElement(root, "ModelStructure")
    outputs = [v for v in table.values() if v.signal.causality == "output"]
    for v in outputs:
        inputs = [u.name for u in table.values() if u.signal.name in v.signal.depends_on and u.signal.causality == "input"]
        ET.SubElement(structure, "Output", valueReference=vr[v.name],
                      dependencies=" ".join(vr[name] for name in inputs))
    for v in outputs:
        ET.SubElement(structure, "InitialUnknown", valueReference=vr[v.name])
    in_schema_order(root, SCHEMA_ORDER)
    ET.indent(root, "  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)
