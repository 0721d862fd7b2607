"""A Python host that knows nothing of this project: fmpy's FMU2Slave on two extracted FMUs, the Gauss-Seidel
loop of tests/fmu_host/host.c, with numpy imported first (the host's own, of whatever version it has).

    python fmpy_host.py PLANT_DIR CONTROLLER_DIR STEPS H T0

prints one JSON line: the host's Python and numpy versions and the final q[1..3], tip_x, tip_y.
"""
import json
import sys

import numpy
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave

TAU = ["tau[1]", "tau[2]", "tau[3]"]
STATE = ["q[1]", "q[2]", "q[3]", "dq[1]", "dq[2]", "dq[3]"]


def load(directory, name, t0, t1):
    md = read_model_description(directory)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=directory, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    fmu.instantiate()
    fmu.setupExperiment(startTime=t0, stopTime=t1)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu, {v.name: v.valueReference for v in md.modelVariables}


def main(plant_dir, controller_dir, steps, h, t0):
    steps, h, t0 = int(steps), float(h), float(t0)
    plant, pv = load(plant_dir, "plant", t0, t0 + steps * h)
    controller, cv = load(controller_dir, "controller", t0, t0 + steps * h)
    for k in range(steps):
        controller.setReal([cv[n] for n in STATE], plant.getReal([pv[n] for n in STATE]))
        plant.setReal([pv[n] for n in TAU], controller.getReal([cv[n] for n in TAU]))
        plant.doStep(t0 + k * h, h)
        controller.doStep(t0 + k * h, h)
    final = plant.getReal([pv[n] for n in STATE[:3] + ["tip_x", "tip_y"]])
    for fmu in (plant, controller):
        fmu.terminate()
        fmu.freeInstance()
    print(json.dumps({"python": sys.version.split()[0], "numpy": numpy.__version__, "final": final}))


if __name__ == "__main__":
    main(*sys.argv[1:])
