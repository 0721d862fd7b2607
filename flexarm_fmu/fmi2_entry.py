"""The module pythonfmu imports in an FMU: copied verbatim to ``resources/<unique name>.py`` by the build.

It finds the FMU's own copy of this package through ``build.json`` beside it and lets
``flexarm_fmu.runtime`` load the slave class under the FMU's unique names. pythonfmu 0.7.0 looks for the
class in two ways: its C++ loader imports this module, then executes its text again, once per instance,
with the module's globals and fresh locals, and takes the Fmi2Slave subclass it finds among those locals
(``Slave``); its builder looks the class up by its own name (``FlexArmPlant``, ``RobustController``). The
later executions only rebind the class: the directory the module was first loaded from may be gone by then
(a host that extracted the FMU again for a new instance).
"""

import importlib
import json
import os

# pythonfmu 0.7.0 releases a reference to this module's globals each time it instantiates the FMU (findClass
# Py_DECREFs the borrowed result of PyModule_GetDict), after executing this text: take one reference per
# execution, so the dict outlives every instance (one list slot per instantiation).
globals().setdefault("_references_released_by_pythonfmu", []).append(globals())
if "Slave" in globals():
    # A later execution: findClass only needs the name under which the module holds the slave class ("Slave",
    # an Fmi2Slave subclass found in the locals), then takes the class itself from the module. It keeps
    # (never releases) the repr of every class in the MRO of what it finds, a new string each time for the
    # real class (5 classes, ~1 KiB per instantiation): it finds this stand-in instead, whose MRO reprs
    # are the same string objects every time (only object's is new).
    Slave = globals()["_SlaveName"]
else:
    class _SameRepr(type):
        def __repr__(cls):
            return cls.REPR  # one string object per class, whoever asks

    class _Fmi2SlaveName(metaclass=_SameRepr):
        REPR = "<class 'pythonfmu.Fmi2Slave'>"  # findClass matches "<class '...\.Fmi2Slave'" in the MRO

    class _SlaveName(_Fmi2SlaveName):
        REPR = "<class 'entry.Slave'>"

    _resources = os.path.dirname(os.path.abspath(__file__))
    with open(os.path.join(_resources, "build.json"), encoding="utf-8") as _file:
        _config = json.load(_file)
    Slave = importlib.import_module(_config["packages"]["fmu"] + ".runtime").load_slave(_resources, _config)
    globals()[Slave.__name__] = Slave
