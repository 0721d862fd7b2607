"""Memory per FMU instance: instantiate, initialise, step, terminate and free one FMU many times in one process
and follow its resident memory (``flexarm bench --fmu-leak``; tests/test_fmu_leak.py runs a short version).

    python -m harness.leak FMU CYCLES WARMUP [collect]    # prints the result as JSON

runs in a fresh process of its own (the figures are about this process only). ``growth_per_cycle_b`` is the
least-squares slope of the resident set size over the cycles after ``warmup`` (a steady leak shows as a
constant slope; allocator noise of a few pages averages out over hundreds of cycles). With ``collect`` the
process runs Python's cyclic garbage collector after each cycle: the host's own per-instance garbage (fmpy's
ctypes library objects, numpy's header parser closures) then goes at once instead of whenever the collector
runs, which separates what the FMU keeps from what the host has not collected yet.
"""

from __future__ import annotations

import gc
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

STEPS = 10  # per cycle, 1 ms each
_PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * _PAGE


def cycles(fmu: str, n: int, warmup: int, collect: bool = False) -> dict:
    """Run ``n`` cycles of the FMU in this process; RSS after each."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    from .master import fmi_log

    unzipped = extract(fmu)
    md = read_model_description(unzipped)
    inputs = [v.valueReference for v in md.modelVariables if v.causality == "input"]
    outputs = [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    t0 = float(md.defaultExperiment.startTime)
    callbacks = fmi_log().callbacks
    rss = []
    for _ in range(n):
        slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName="leak")
        slave.instantiate(loggingOn=False, callbacks=callbacks)
        slave.setupExperiment(startTime=t0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        for k in range(STEPS):
            slave.setReal(inputs, [0.0] * len(inputs))
            slave.getReal(outputs)
            slave.doStep(t0 + k * 1e-3, 1e-3)
        slave.terminate()
        slave.freeInstance()
        if collect:
            gc.collect()
        rss.append(rss_bytes())
    after = np.array(rss[warmup:], float)
    slope = float(np.polyfit(np.arange(after.size), after, 1)[0]) if after.size > 1 else float("nan")
    return {"fmu": str(fmu), "cycles": n, "warmup": warmup, "steps_per_cycle": STEPS, "collect": collect,
            "rss_first_b": rss[0], "rss_warm_b": rss[warmup - 1] if warmup else rss[0], "rss_last_b": rss[-1],
            "growth_per_cycle_b": slope, "messages_logged": len(fmi_log().messages),
            "rss_every_50_b": rss[::50]}


def measure(fmu, n: int = 1000, warmup: int = 200, collect: bool = False) -> dict:
    """``cycles`` in a fresh interpreter (the result as a dict); the warm-up is at most a fifth of the cycles."""
    warmup = min(warmup, n // 5)
    with tempfile.TemporaryDirectory(prefix="flexarm_leak_") as tmp:  # the child unzips the FMU there
        proc = subprocess.run([sys.executable, "-m", "harness.leak", str(fmu), str(n), str(warmup)]
                              + (["collect"] if collect else []),
                              capture_output=True, text=True, check=True,
                              env={**os.environ, "OPENBLAS_NUM_THREADS": "1", "TMPDIR": tmp})
    return json.loads(proc.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    if len(sys.argv) not in (4, 5) or sys.argv[4:] not in ([], ["collect"]):
        sys.exit(__doc__)
    print(json.dumps(cycles(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), collect=len(sys.argv) == 5)))
