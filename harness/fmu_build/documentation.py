"""``documentation/index.html`` of an FMU: its variables from the interface table (with the start values of
its model description) and what a host needs to run it."""

from __future__ import annotations

import html
import sys
from xml.etree import ElementTree as ET

from flexarm_fmu import interface

MASTERS = ("<p>Masters: the same result under every co-simulation master, from any start time. The trajectory "
           "starts at the experiment's start time (shifted by <code>time_offset</code>, default 0). Connect "
           "every input to the other FMU's output of the same name, including the plant's "
           "<code>measurement_time</code>: a master that exchanges every output after the step (Jacobi order, "
           "libcosim, Ecos, an FMU container in parallel mode) hands the controller q, dq of t<sub>k</sub> while "
           "tau is read at t<sub>k+1</sub>, and measurement_time tells it so; it then evaluates Eq. 8 on the "
           "joint state predicted for t<sub>k+1</sub> from the nominal model and the torque the plant held. "
           "Inputs of the same instant (Gauss-Seidel, a sequential container) are used as they are. Without "
           "measurement_time connected the inputs are taken as current (a master one step behind then tracks "
           "less closely, and stays stable); <code>input_delay_steps</code> = 1 or 0 overrides it. The torque "
           "the plant holds is the first tau read after the controller's doStep: reading it again changes "
           "nothing.</p>\n")

PLATFORMS = ("<p>Platforms: Linux x86-64 only (<code>binaries/linux64</code>), the one platform the project's "
             "tests run the FMUs on (fmpy, libcosim and a C host). On Windows or macOS, run the FMU in a Linux "
             "environment (WSL 2, a container or a virtual machine) with the Python installation described "
             "above; pythonfmu's Windows binary is left out because nothing tests it there.</p>\n")

FMI3_REQUIREMENTS = ("FMI 3.0 co-simulation, built with pythonfmu3 0.3.4 around the same slave as the FMI 2.0 FMU; "
                     "arrays are scalar variables (q[1], q[2], ...) as in FMI 2.0. Platforms: Linux x86-64 only "
                     "(binaries/x86_64-linux), the one platform the project's tests run it on (fmpy and a C host); "
                     "on Windows or macOS use a Linux environment (WSL 2, a container or a virtual machine).</p>\n")
SHIM = {True: ("<p>The binary is a shim that loads libpython (with global symbols, as numpy's extension modules "
               "need) and starts the interpreter for non-Python hosts, then the wrapper's real binary "
               "(&lt;id&gt;.pythonfmu.so beside it); no LD_PRELOAD or environment variables are needed.</p>\n"),
        False: ("<p>Built without the libpython shim (no gcc at build time): a non-Python host must load libpython "
                "with global symbols first (e.g. LD_PRELOAD).</p>\n")}

PORTABLE = ("<p>Portable FMU: it carries Python {python} (libpython, the standard library and the packages listed in "
            "resources/requirements.txt) in resources/runtime/python and runs it in a process of its own "
            "(resources/runtime/bin/fmu-server, started by the binary at instantiation and connected to it by a "
            "socket pair): the host needs no Python, and a Python host of any version keeps its own interpreter "
            "and packages. If that process dies, calls return fmi2Error with its exit status or signal in the "
            "log.</p>\n")

PAPER_REFERENCE = ("Stable-inversion robust control of planar flexible-link manipulators: stage 1 (stable "
                   "inversion, Eqs. 1-7) and stage 2 (robust law Eq. 8, gains Eq. 30); arm of Table 1.")


def documentation(md: bytes, role: str, n_links: int, built_from: str, shimmed: bool, portable: bool = False) -> bytes:
    """The page of an FMU with model description ``md``; ``shimmed``: its binary is the libpython shim;
    ``portable``: it carries its Python (``harness.fmu_build.portable``)."""
    python = "%d.%d" % sys.version_info[:2]
    root = ET.fromstring(md)
    name = root.find("CoSimulation").get("modelIdentifier")
    fmi3 = root.get("fmiVersion") == "3.0"  # FMI 3.0 keeps the start on the variable element itself
    starts = {sv.get("name"): (sv if fmi3 else next(iter(sv))).get("start", "") for sv in root.find("ModelVariables")}
    rows = "\n".join(
        f"<tr><td><code>{html.escape(v.name)}</code></td><td>{v.signal.causality}</td>"
        f"<td>{v.signal.variability}</td><td>{v.signal.type}</td><td>{html.escape(v.signal.unit)}</td>"
        f"<td>{html.escape(starts[v.name])}</td><td>{html.escape(v.description)}"
        + (f" (valid: {html.escape(interface.requirement(v.signal))})" if v.signal.causality == "parameter" else "")
        + "</td></tr>" for v in interface.variables(role, n_links))
    return (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{name}</title></head><body>\n"
            f"<h1>{name}</h1>\n<p>{html.escape(root.get('description', ''))}</p>\n<p>{html.escape(built_from)}</p>\n"
            f"<p>Reference: {html.escape(PAPER_REFERENCE)}</p>\n" + (MASTERS if role == "controller" else "") +
            "<table border=\"1\"><tr><th>name</th><th>causality</th><th>variability</th><th>type</th><th>unit</th>"
            f"<th>start</th><th>description</th></tr>\n{rows}\n</table>\n"
            + (PORTABLE.format(python=sys.version.split()[0]) + "<p>Built with pythonfmu 0.7.0.</p>\n" + PLATFORMS
               if portable else
               f"<p>Requirements: Python {python}, the interpreter the FMU was built with (libpython, numpy, scipy, "
               "numba; see resources/requirements.txt and resources/site_dirs.txt; a portable build, "
               "<code>flexarm build --portable</code>, needs none of them). "
               + (FMI3_REQUIREMENTS if fmi3 else "Built with pythonfmu 0.7.0.</p>\n" + PLATFORMS) + SHIM[shimmed]) +
            "</body></html>\n").encode()
