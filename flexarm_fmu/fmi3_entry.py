"""The module pythonfmu3 imports in an FMI 3.0 FMU: copied verbatim to ``resources/<unique name>.py`` by the
build (``harness.fmu_build.fmi3_fmus``), beside the same vendored packages an FMI 2.0 FMU carries.

pythonfmu3 0.3.4 (its builder and its C++ loader) finds the slave class by reading this file's text for a
``class <Name>(... Fmi3Slave ...):`` line and takes ``<Name>`` from the imported module: ``Slave`` below,
the FMI 3.0 adapter (``flexarm_fmu.fmi3_slave``) of this FMU's FMI 2.0 slave.
"""

import importlib
import json
import os

from pythonfmu3 import Fmi3Slave

_resources = os.path.dirname(os.path.abspath(__file__))
with open(os.path.join(_resources, "build.json"), encoding="utf-8") as _file:
    _config = json.load(_file)
_Adapter = importlib.import_module(_config["packages"]["fmu"] + ".fmi3_slave").adapter(_resources, _config)


class Slave(_Adapter, Fmi3Slave):
    """The FMI 3.0 co-simulation slave of this FMU (see flexarm_fmu.fmi3_slave)."""
