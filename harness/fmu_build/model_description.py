"""The model description pythonfmu writes, completed from the interface table (``flexarm_fmu.interface``).

pythonfmu 0.7.0 writes no units, no UnitDefinitions, Outputs without dependencies (a false algebraic loop
for masters) and no InitialUnknowns, so ``fmpy validate`` fails on it. ``complete`` adds, for the
component's variables (which must be exactly the table's, in its order):

* ``unit`` on every Real with a unit in the table, and the UnitDefinitions of the units used;
* ModelStructure: every output with the dependencies of its signal (``Signal.depends_on``: the input
  signals it feeds through), and every output as an InitialUnknown;
* the elements in the schema's order, no generation date, and a placeholder GUID for the content GUID.
"""

from __future__ import annotations

from xml.etree import ElementTree as ET

from flexarm_fmu import interface

PLACEHOLDER_GUID = "{00000000-0000-0000-0000-000000000000}"
SCHEMA_ORDER = ["CoSimulation", "ModelExchange", "UnitDefinitions", "TypeDefinitions", "LogCategories",
                "DefaultExperiment", "VendorAnnotations", "ModelVariables", "ModelStructure"]


def declare_units(root, elements) -> None:
    """Set each (XML element, interface.Variable) pair's unit on the element (Real variables with a unit) and
    write the UnitDefinitions they use; the tool's own UnitDefinitions and ModelStructure are removed."""
    units = set()
    for element, v in elements:
        if v.signal.type == "Real" and v.signal.unit:
            element.set("unit", v.signal.unit)
            units.add(v.signal.unit)
    for old in root.findall("UnitDefinitions") + root.findall("ModelStructure"):
        root.remove(old)
    if units:
        definitions = ET.SubElement(root, "UnitDefinitions")
        for unit in sorted(units):
            ET.SubElement(definitions, "Unit", name=unit)


def in_schema_order(root, order) -> None:
    """Reorder root's children as the schema's sequence ``order`` requires (unknown tags last)."""
    children = sorted(root, key=lambda e: order.index(e.tag) if e.tag in order else len(order))
    for child in list(root):
        root.remove(child)
    root.extend(children)


def complete(md: bytes, role: str, n_links: int) -> bytes:
    root = ET.fromstring(md)
    root.attrib.pop("generationDateAndTime", None)
    root.set("guid", PLACEHOLDER_GUID)
    root.set("generationTool", "pythonfmu 0.7.0 + flexarm-fmu (harness.fmu_build)")
    table = interface.variables(role, n_links)
    written = list(root.find("ModelVariables"))
    if [sv.get("name") for sv in written] != [v.name for v in table]:
        raise ValueError(f"{role} model description variables {[sv.get('name') for sv in written]} differ "
                         f"from the interface table {[v.name for v in table]}")
    index = {v.name: i + 1 for i, v in enumerate(table)}
    declare_units(root, [(sv.find("Real"), v) for sv, v in zip(written, table)])
    structure = ET.SubElement(root, "ModelStructure")
    outputs = [v for v in table if v.signal.causality == "output"]
    if outputs:
        node = ET.SubElement(structure, "Outputs")
        for v in outputs:
            inputs = [u.name for u in table if u.signal.name in v.signal.depends_on and u.signal.causality == "input"]
            ET.SubElement(node, "Unknown", index=str(index[v.name]),
                          dependencies=" ".join(str(index[name]) for name in inputs))
        initial = ET.SubElement(structure, "InitialUnknowns")
        for v in outputs:
            ET.SubElement(initial, "Unknown", index=str(index[v.name]))
    in_schema_order(root, SCHEMA_ORDER)
    ET.indent(root, "  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)
