"""The plant/controller loop as an SSP 1.0 package (``FlexArmLoop.ssp``), and running it with fmpy.ssp and libcosim.

``write_ssp`` writes a zip with ``SystemStructure.ssd`` at the root and the two FMUs under ``resources/``:
components ``plant`` and ``controller``, connectors and connections exactly
``flexarm_fmu.interface.connections(n)`` for the FMUs' number of links n,
parameter values as ``ssd:ParameterBindings`` holding an inline ``ssv:ParameterSet`` per component, all of the
one name ``PARAMETER_SET`` (the plant's ``payload_mass`` always among them), and a ``ssd:DefaultExperiment``
carrying the OSP ``FixedStepAlgorithm`` annotation (libcosim reads its step from it). The FMUs start the
trajectory at whatever start time a tool chooses, so no other value is needed for the paper's run.

What the two tools do with it (fmpy 0.3.32, libcosimpy 0.0.6):

* ``fmpy.ssp.simulation.simulate_ssp`` parses the inline bindings (``read_ssd`` puts them in
  ``component.parameterBindings``) but never applies them: only its ``parameter_set`` argument reaches the
  FMUs (``set_parameters``, names ``<component>.<variable>``). It also ignores the DefaultExperiment (stop
  time defaults to 1 s, step to 1 % of it) and the OSP annotation. ``run_ssp_fmpy`` therefore reads the
  bindings and the experiment itself and passes them explicitly. Further: every connector starts at 0.0
  (FMU start values and the initial outputs are not propagated), so in the first step the plant sees
  tau = 0 instead of the controller's initial output; a row stamped t holds the values *after* the step
  from t to t + h (outputs read after doStep), so the last row is stamped stop - h; only connectors are
  recorded (plant q, dq, tau; controller q, dq, tau — no tip_x etc.). ``run_ssp_fmpy`` re-stamps rows to
  t + h by default (``align=True``) so they line up with the master.
* Ecos 0.7.2 applies parameter values only from the parameter set named in ``init(start, name)`` (sets of one
  name in several components are merged; names are the bare variable names), and ignores the
  DefaultExperiment: ``harness.masters.run_ecos_ssp`` selects ``PARAMETER_SET``.
* ``libcosimpy.CosimExecution.from_ssp_file`` applies the inline bindings (whatever their set's name) and
  takes the step from the annotation (without it and without ``step_size`` it crashes the process). Its
  coupling is Jacobi with the initial outputs propagated before the first step, i.e. exactly
  ``simulate_system(coupling="jacobi")``.
  Every variable is observable (time-series observer); the series lacks the final sample, which
  ``run_ssp_libcosim`` appends from a last-value observer.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from fmpy import read_model_description

from flexarm_fmu import interface

from .closed_loop import fmu_links

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
PARAMETER_SET = "scenario"  # the name of every component's parameter set (tools that select one by name: Ecos)
SSV_TYPES = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean", "String": "String"}


def _split_parameters(parameters: dict | None) -> dict[str, dict]:
    """{"plant": {...}, "controller": {...}}, or "component.variable" keys, or bare names (= plant)."""
    split = {c: {} for c in interface.ROLES}
    for key, value in (parameters or {}).items():
        if key in interface.ROLES and isinstance(value, dict):
            split[key].update(value)
        elif "." in key and key.split(".", 1)[0] in interface.ROLES:
            component, name = key.split(".", 1)
            split[component][name] = value
        else:
            split["plant"][key] = value
    return split


def _value_xml(kind: str, value) -> str:
    if kind == "Real":
        text = repr(float(value))
    elif kind == "Integer":
        text = str(int(value))
    elif kind == "Boolean":
        text = "true" if value else "false"
    else:
        text = str(value)
    return f"<ssv:{kind} value={quoteattr(text)}/>"


def write_ssp(plant_fmu, controller_fmu, out_path, parameters: dict | None = None, step: float = 1e-3,
              start_time=None, stop_time=None) -> str:
    """Write the loop as an .ssp. ``out_path`` is the file, or a directory to put ``FlexArmLoop.ssp`` in.

    ``parameters``: {"plant": {"payload_mass": 2.5}, "controller": {...}}, or {"plant.payload_mass": 2.5},
    or bare names meaning the plant. Each is checked against the FMU's modelDescription and typed from it;
    the plant's ``payload_mass`` defaults to its start value, so the set always says which payload it runs.
    start/stop time default to the plant's DefaultExperiment. Returns the path written."""
    if not (isinstance(step, (int, float)) and math.isfinite(step) and step > 0):
        raise ValueError(f"step = {step!r} s must be a positive number")
    out = Path(out_path)
    if out.is_dir() or not out.suffix:
        out = out / "FlexArmLoop.ssp"
    out.parent.mkdir(parents=True, exist_ok=True)
    fmus = {"plant": Path(plant_fmu), "controller": Path(controller_fmu)}
    descriptions = {c: read_model_description(str(p)) for c, p in fmus.items()}
    experiment = descriptions["plant"].defaultExperiment
    start = float(start_time if start_time is not None else (experiment.startTime if experiment and experiment.startTime else 0.0))
    stop = float(stop_time if stop_time is not None else (experiment.stopTime if experiment and experiment.stopTime else 1.0))
    connections = interface.connections(fmu_links(fmus["plant"]))
    connectors = {c: [] for c in interface.ROLES}
    for source, output, target, input_ in connections:
        connectors[source].append((output, "output"))
        connectors[target].append((input_, "input"))
    sources = {role: f"resources/{interface.COMPONENTS[role].fmu_name}" for role in interface.ROLES}
    if fmus["plant"].name == fmus["controller"].name:
        raise ValueError("plant and controller FMUs must be different files")
    split = _split_parameters(parameters)
    if "payload_mass" not in split["plant"]:
        split["plant"]["payload_mass"] = _start_value(descriptions["plant"], "payload_mass")
    elements = []
    for component in interface.ROLES:
        variables = {v.name: v for v in descriptions[component].modelVariables}
        lines = [f'      <ssd:Component name="{component}" type="application/x-fmu-sharedlibrary" '
                 f'source="{sources[component]}">', "        <ssd:Connectors>"]
        for name, kind in connectors[component]:
            if name not in variables:
                raise ValueError(f"{component} FMU {fmus[component]} has no variable {name!r}")
            lines.append(f'          <ssd:Connector name={quoteattr(name)} kind="{kind}"><ssc:Real/></ssd:Connector>')
        lines.append("        </ssd:Connectors>")
        if split[component]:
            lines += ["        <ssd:ParameterBindings>", "          <ssd:ParameterBinding>",
                      "            <ssd:ParameterValues>",
                      f'              <ssv:ParameterSet version="1.0" name="{PARAMETER_SET}">',
                      "                <ssv:Parameters>"]
            for name, value in split[component].items():
                if name not in variables:
                    raise ValueError(f"{component} FMU {fmus[component]} has no parameter {name!r}")
                kind = SSV_TYPES[variables[name].type]
                lines.append(f"                  <ssv:Parameter name={quoteattr(name)}>{_value_xml(kind, value)}"
                             "</ssv:Parameter>")
            lines += ["                </ssv:Parameters>", "              </ssv:ParameterSet>",
                      "            </ssd:ParameterValues>", "          </ssd:ParameterBinding>",
                      "        </ssd:ParameterBindings>"]
        lines.append("      </ssd:Component>")
        elements += lines
    links = [f'      <ssd:Connection startElement="{s}" startConnector={quoteattr(o)} endElement="{t}" '
             f'endConnector={quoteattr(i)}/>' for s, o, t, i in connections]
    ssd = "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<ssd:SystemStructureDescription version="1.0" name="FlexArmLoop"',
        f'    xmlns:ssd="{NS["ssd"]}"', f'    xmlns:ssc="{NS["ssc"]}"', f'    xmlns:ssv="{NS["ssv"]}"',
        f'    xmlns:osp="{NS["osp"]}">',
        '  <ssd:System name="FlexArmLoop">', "    <ssd:Elements>", *elements, "    </ssd:Elements>",
        "    <ssd:Connections>", *links, "    </ssd:Connections>", "  </ssd:System>",
        f'  <ssd:DefaultExperiment startTime="{start!r}" stopTime="{stop!r}">',
        "    <ssd:Annotations>", '      <ssc:Annotation type="com.opensimulationplatform">',
        f'        <osp:Algorithm><osp:FixedStepAlgorithm baseStepSize="{float(step)!r}"/></osp:Algorithm>',
        "      </ssc:Annotation>", "    </ssd:Annotations>", "  </ssd:DefaultExperiment>",
        "</ssd:SystemStructureDescription>", ""])
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ssd)
        for component in interface.ROLES:
            z.write(fmus[component], sources[component])
    return str(out)


def _start_value(description, name: str) -> float:
    (variable,) = [v for v in description.modelVariables if v.name == name]
    return float(variable.start)


def read_experiment(path) -> dict:
    """start_time, stop_time, step (OSP annotation) and the inline parameter bindings {component: {name: value}}."""
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    info = {"start_time": 0.0, "stop_time": None, "step": None, "parameters": {}}
    experiment = root.find("ssd:DefaultExperiment", NS)
    if experiment is not None:
        info["start_time"] = float(experiment.get("startTime", 0.0))
        if experiment.get("stopTime") is not None:
            info["stop_time"] = float(experiment.get("stopTime"))
        algorithm = experiment.find(".//osp:FixedStepAlgorithm", NS)
        if algorithm is not None:
            info["step"] = float(algorithm.get("baseStepSize"))
    for component in root.findall("ssd:System/ssd:Elements/ssd:Component", NS):
        values = {}
        for parameter in component.findall(".//ssd:ParameterValues/ssv:ParameterSet/ssv:Parameters/ssv:Parameter", NS):
            for child in parameter:
                kind, text = child.tag.split("}")[1], child.get("value")
                values[parameter.get("name")] = (float(text) if kind == "Real" else int(text) if kind == "Integer"
                                                 else text == "true" if kind == "Boolean" else text)
        if values:
            info["parameters"][component.get("name")] = values
    return info


def _times(path, start_time, stop_time, step):
    info = read_experiment(path)
    start = info["start_time"] if start_time is None else float(start_time)
    stop = info["stop_time"] if stop_time is None else float(stop_time)
    step = info["step"] if step is None else float(step)
    if stop is None or step is None:
        raise ValueError(f"{path}: no stop time / step in the SSD; pass them")
    return info, start, stop, step


def run_ssp_fmpy(path, start_time=None, stop_time=None, step=None, parameters: dict | None = None,
                 apply_bindings: bool = True, align: bool = True) -> np.ndarray:
    """Run the .ssp with ``fmpy.ssp.simulate_ssp``; returns its structured array ('time', 'plant.q[1]', ...
    — the connectors only).

    fmpy ignores the SSD's inline bindings and experiment: with ``apply_bindings`` they are passed as its
    ``parameter_set`` (``parameters`` = extra/overriding {component: {name: value}}), and start/stop/step
    come from the SSD unless given. ``align`` re-stamps each row to t + step, the time its values belong to
    (fmpy stamps the values after the step t -> t + step with t)."""
    from fmpy.ssp.ssd import Parameter, ParameterSet
    from fmpy.ssp.simulation import simulate_ssp

    info, start, stop, step = _times(path, start_time, stop_time, step)
    values = {c: dict(v) for c, v in (info["parameters"] if apply_bindings else {}).items()}
    for component, given in _split_parameters(parameters).items():
        values.setdefault(component, {}).update(given)
    parameter_set = ParameterSet(name="bindings")
    for component, given in values.items():
        for name, value in given.items():
            parameter = Parameter(name=f"{component}.{name}")
            parameter.value = value
            parameter_set.parameters.append(parameter)
    result = simulate_ssp(str(path), start_time=start, stop_time=stop - 0.5 * step, step_size=step,
                          parameter_set=parameter_set if parameter_set.parameters else None)
    if align:
        result = result.copy()
        result["time"] = start + step * np.arange(1, len(result) + 1)
    return result


def run_ssp_libcosim(path, start_time=None, stop_time=None, step=None, record: dict | None = None) -> np.ndarray:
    """Run the .ssp with libcosim (``CosimExecution.from_ssp_file``: bindings applied, step from the OSP
    annotation unless ``step`` is given). Returns a structured array like the master's: 'time' plus
    '<component>.<variable>' for ``record`` = {component: [names]} (default: every Real output of both,
    plus the plant's Real parameters), one row per communication point from start to stop."""
    from libcosimpy.CosimEnums import CosimVariableCausality, CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    info, start, stop, step = _times(path, start_time, stop_time, step)
    log_output_level(CosimLogLevel.WARNING)
    step_ns = int(round(step * 1e9))
    n = int(round((stop - start) / step))
    execution = CosimExecution.from_ssp_file(str(path), step_size=step_ns)
    series = CosimObserver.create_time_series(buffer_size=n + 10)
    last = CosimObserver.create_last_value()
    execution.add_observer(series)
    execution.add_observer(last)
    columns = []
    for component in interface.ROLES:
        index = execution.slave_index_from_instance_name(component)
        if index is None:
            raise ValueError(f"{path}: no component {component!r}")
        variables = {v.name.decode(): v for v in execution.slave_variables(index)}
        wanted = (record or {}).get(component) if record else [
            name for name, v in variables.items() if v.type == CosimVariableType.REAL.value and (
                v.causality == CosimVariableCausality.OUTPUT.value
                or (component == "plant" and v.causality == CosimVariableCausality.PARAMETER.value))]
        for name in wanted or []:
            if name not in variables:
                raise ValueError(f"{component} has no variable {name!r}")
            series.start_time_series(index, variables[name].reference, CosimVariableType.REAL)
            columns.append((index, variables[name].reference, f"{component}.{name}"))
    ok = execution.simulate_until(target_time=int(round(stop * 1e9)))
    reached = execution.status().current_time / 1e9
    if not ok or abs(reached - stop) > 0.5 * step:
        raise RuntimeError(f"libcosim stopped at t = {reached} s of {stop} s (simulate_until -> {ok})")
    rows = np.full((n + 1, len(columns) + 1), np.nan)
    rows[:, 0] = start + step * np.arange(n + 1)
    for j, (index, reference, _) in enumerate(columns, 1):
        times, _, values = series.time_series_real_samples(index, reference, 0, n + 1)
        k = np.rint((np.asarray(times, dtype=float) / 1e9 - start) / step).astype(int)
        keep = (k >= 0) & (k <= n)
        rows[k[keep], j] = np.asarray(values, dtype=float)[keep]
        rows[n, j] = last.last_real_values(index, [reference])[0]
    dtype = [("time", float)] + [(name, float) for *_, name in columns]
    return np.array([tuple(r) for r in rows], dtype=dtype)
