"""``FlexArmLoop.fmu``: the plant and the controller in one FMU, for tools that import a single block.

Built with fmu-manipulation-toolbox's FMU container (its own C runtime loads and steps the two FMUs inside)
from a CSV description written here from the interface table:

* sequential scheduling in the order plant, controller: the plant steps first and its q, dq are set on
  the controller before the controller steps and tau is read, so the controller gets the measurement of
  the same instant (Gauss-Seidel, no delay); it knows so from the plant's ``measurement_time``, linked like
  every other same-named port;
* outputs (``LOOP_OUTPUTS``): the tip, the tip reference, q and the tip deflections; parameters
  (``LOOP_PARAMETERS``): the payload, the controller's gains and time offset, under the embedded FMUs' names;
* the toolbox writes no units: they are added to the model description from the interface table, with
  their UnitDefinitions; binaries only for ``PLATFORMS`` (the toolbox also ships win64).
"""

from __future__ import annotations

import logging
import shutil
import tempfile
from pathlib import Path
from xml.etree import ElementTree as ET

from flexarm_fmu import interface

from .archive import read_zip, write_zip
from .model_description import SCHEMA_ORDER

LOOP_IDENTIFIER = "FlexArmLoop"
LOOP_OUTPUTS = (("plant", "tip"), ("controller", "tip_ref"), ("plant", "q"), ("plant", "w_tip"))
# time_offset shifts the trajectory's clock, as on the controller FMU
LOOP_PARAMETERS = (("plant", "payload_mass"), ("controller", "Kp"), ("controller", "Kv"), ("controller", "time_offset"))


def container_description(n_links: int) -> str:
    """The fmu-manipulation-toolbox CSV of the loop for an arm of ``n_links``."""
    fmu = {role: c.fmu_name for role, c in interface.COMPONENTS.items()}
    rows = ["rule;from_fmu;from_port;to_fmu;to_port"] + [f"FMU;{fmu[role]};;;" for role in interface.ROLES]
    rows += [f"LINK;{fmu[source]};{output};{fmu[target]};{input_}"
             for source, output, target, input_ in interface.connections(n_links)]
    rows += [f"OUTPUT;{fmu[role]};{name};;{name}" for role, signal in LOOP_OUTPUTS
             for name in interface.names(role, signal, n_links)]
    rows += [f"INPUT;;{name};{fmu[role]};{name}" for role, signal in LOOP_PARAMETERS
             for name in interface.names(role, signal, n_links)]
    return "\n".join(rows) + "\n"


def build_loop_fmu(out_dir, plant_fmu, controller_fmu, n_links: int, step: float, platforms) -> Path:
    """``out_dir/FlexArmLoop.fmu`` from the two FMUs, communication step ``step`` (s) inside."""
    from fmu_manipulation_toolbox.assembly import Assembly

    with tempfile.TemporaryDirectory(prefix="flexarm_loop_") as tmp:
        work = Path(tmp)
        for fmu in (plant_fmu, controller_fmu):
            shutil.copyfile(fmu, work / Path(fmu).name)
        description = work / f"{LOOP_IDENTIFIER}.csv"
        description.write_text(container_description(n_links))
        toolbox = logging.getLogger("fmu_manipulation_toolbox")
        level = toolbox.level
        # its warnings list the outputs the loop leaves unexposed on purpose (y, q_ref, ...) and the loop itself
        toolbox.setLevel(logging.ERROR)
        try:
            Assembly(description.name, default_step_size=step, default_auto_link=False, default_auto_input=False,
                     default_auto_output=False, default_sequential=True, fmu_directory=work).make_fmu()
        finally:
            toolbox.setLevel(level)
        entries = read_zip(work / f"{LOOP_IDENTIFIER}.fmu")
    for name in [n for n in entries if _platform(n) not in (None, *platforms)]:
        del entries[name]
    entries["modelDescription.xml"] = _with_units(entries["modelDescription.xml"], n_links)
    target = Path(out_dir) / f"{LOOP_IDENTIFIER}.fmu"
    write_zip(target, entries)
    return target


def _platform(name: str) -> str | None:
    """The platform folder of a binary (the container's own or an embedded FMU's), else None."""
    parts = name.split("/")
    return parts[parts.index("binaries") + 1] if "binaries" in parts[:-2] else None


def _with_units(md: bytes, n_links: int) -> bytes:
    units = {name: interface.COMPONENTS[role].signal(signal).unit for role, signal in LOOP_OUTPUTS + LOOP_PARAMETERS
             for name in interface.names(role, signal, n_links)}
    root = ET.fromstring(md)
    used = set()
    for sv in root.find("ModelVariables"):
        unit = units.get(sv.get("name"))
        if unit:
            sv.find("Real").set("unit", unit)
            used.add(unit)
    definitions = ET.Element("UnitDefinitions")
    for unit in sorted(used):
        ET.SubElement(definitions, "Unit", name=unit)
    root.append(definitions)
    children = sorted(root, key=lambda e: SCHEMA_ORDER.index(e.tag) if e.tag in SCHEMA_ORDER else len(SCHEMA_ORDER))
    for child in list(root):
        root.remove(child)
    root.extend(children)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)
