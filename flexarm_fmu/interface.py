"""The interfaces of the two FMUs as data, for an arm of any number of links: the one table that the slaves,
the build (model description, documentation), the co-simulation master, the SSP writer and the command line
read.

Each :class:`Signal` is one row of the table: a scalar, a per-joint array (elements ``name[1]`` ..
``name[n]``) or a fixed set of named elements (``tip_x``, ``tip_y``). :func:`variables` expands a
component's rows for n links into FMI scalar variables, in the order they are registered (which gives them
their value references), each with its slot: its position among the component's variables of the same
causality and type, i.e. its place in the slave's input, output or parameter arrays.

The loop is connected by name: every input of one component is fed by the other component's output of the
same name (plant ``q[i]``, ``dq[i]`` -> controller; controller ``tau[i]`` -> plant), see :func:`connections`.

Standard library only: the FMUs import it before anything else is importable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

PER_JOINT = "per joint"  # Signal.size of an array with one element per link (joint)


@dataclass(frozen=True)
class Signal:
    """One row of an FMU interface.

    ``description`` is per element, ``{i}`` standing for the element's label (the joint number, or the
    element suffix such as ``x``). ``depends_on`` (outputs only) names the input signals the output depends
    on at the same instant (direct feedthrough; written as the model description's dependencies).
    ``rule`` (parameters only) names the values a parameter accepts, a key of :data:`VALUE_RULES`."""

    name: str
    type: str  # FMI type: Real, Integer, Boolean, String
    causality: str  # input, output, parameter
    variability: str  # continuous, discrete, fixed, tunable
    description: str
    unit: str = ""  # SI unit as declared in the UnitDefinitions; "" for none
    size: object = 1  # 1 (scalar) or PER_JOINT
    elements: tuple[str, ...] = ()  # named elements instead of a scalar or a per-joint array
    depends_on: tuple[str, ...] = ()
    rule: str = ""

    def labels(self, n_links: int) -> list[str]:
        if self.elements:
            return list(self.elements)
        if self.size == PER_JOINT:
            return [str(i) for i in range(1, n_links + 1)]
        return [""]

    def names(self, n_links: int) -> list[str]:
        """The FMI variable names of this signal for an arm of n_links."""
        if self.elements:
            return [f"{self.name}_{label}" for label in self.elements]
        if self.size == PER_JOINT:
            return [f"{self.name}[{label}]" for label in self.labels(n_links)]
        return [self.name]


@dataclass(frozen=True)
class Variable:
    """One FMI scalar variable of a component: a signal's element."""

    name: str
    signal: Signal
    index: int  # element index within the signal (0-based)
    label: str  # the element's label: joint number, element suffix, or "" for a scalar
    slot: int  # position among the component's variables of the same causality and type

    @property
    def description(self) -> str:
        return self.signal.description.format(i=self.label)


# Bounds of the parameters that scale the plant's work, the library's (flexarm.params.MAX_ELEMENTS, GEOMETRIES;
# repeated here because this module is standard library only, tests/test_fmu_hostile.py checks they agree).
MAX_ELEMENTS = 32
GEOMETRIES = ("linear", "quadratic")

# name: (what a value must be, the test); a Real must also be a finite number, an Integer an integer
VALUE_RULES = {
    "finite": ("a finite number", lambda v: True),
    ">0": ("a positive finite number", lambda v: v > 0.0),
    ">=0": ("a finite number >= 0", lambda v: v >= 0.0),
    "[0,1)": ("a finite number in [0, 1)", lambda v: 0.0 <= v < 1.0),
    ">=1": ("an integer >= 1", lambda v: v >= 1),
    "elements": (f"an integer in [1, {MAX_ELEMENTS}] (the limit of elements per link)",
                 lambda v: 1 <= v <= MAX_ELEMENTS),
    "geometry": (" or ".join(map(repr, GEOMETRIES)), lambda v: v in GEOMETRIES),
    "delay": ("-1 (from measurement_time), 0 or 1", lambda v: v in (-1, 0, 1)),
    # the upper end is the build's: the controller refuses an index past its baked trajectories itself
    "index": ("an integer from 0 to the number of baked trajectories - 1", lambda v: v >= 0),
}


def accepts(signal: Signal, value) -> bool:
    """Whether ``value`` is a valid value of parameter ``signal`` (its type and its rule)."""
    if signal.type == "Boolean":
        return isinstance(value, bool)
    if signal.type == "String":
        return isinstance(value, str) and (VALUE_RULES[signal.rule][1](value) if signal.rule else True)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return False
    if signal.type == "Integer" and int(value) != value:
        return False
    return VALUE_RULES[signal.rule][1](value) if signal.rule else True


def requirement(signal: Signal) -> str:
    """What a valid value of parameter ``signal`` is, in words."""
    if signal.type == "Boolean":
        return "true or false"
    if signal.type == "String" and not signal.rule:
        return "text"
    return VALUE_RULES[signal.rule][0] if signal.rule else f"a finite {signal.type}"


def _joint(name, causality, unit, description, **kw):
    variability = kw.pop("variability", "fixed" if causality == "parameter" else "continuous")
    return Signal(name, "Real", causality, variability, description, unit, size=PER_JOINT, **kw)


def _scalar(name, type_, causality, variability, description, unit="", **kw):
    return Signal(name, type_, causality, variability, description, unit, **kw)


VERSION = _scalar("flexarm_version", "String", "output", "discrete", "version of the vendored flexarm package")

PLANT = (
    _joint("tau", "input", "N.m", "joint torque {i} (held over the step)"),
    _joint("q", "output", "rad", "joint angle {i} (relative)"),
    _joint("dq", "output", "rad/s", "joint rate {i}"),
    Signal("tip", "Real", "output", "continuous", "exact FEM end-effector {i}", "m", elements=("x", "y")),
    _joint("y", "output", "rad", "modified joint angle {i} (Eq. 1)"),
    _joint("w_tip", "output", "m", "elastic tip deflection of link {i}"),
    VERSION,
    _scalar("payload_mass", "Real", "parameter", "fixed", "tip point mass", "kg", rule=">=0"),
    _scalar("n_elements", "Integer", "parameter", "fixed",
            f"Hermite beam elements per link (1 ... {MAX_ELEMENTS})", rule="elements"),
    _scalar("geometry", "String", "parameter", "fixed", "link kinematics: 'linear' (the paper's floating-frame "
            "model) or 'quadratic' (with foreshortening, so rotating links stiffen)", rule="geometry"),
    _scalar("modal_cutoff", "Real", "parameter", "fixed", "each link keeps its fixed-interface modes below this "
            "frequency (Craig-Bampton; 150 Hz: 6 coordinates per link from n_e = 3 up, higher is more accurate "
            "and slower)", "Hz", rule=">0"),
    _scalar("damping_ratio", "Real", "parameter", "fixed",
            "structural damping ratio of the first clamped-free mode of each link, in [0, 1)", "1", rule="[0,1)"),
    _joint("q0", "parameter", "rad", "initial joint angle {i} (at rest)", rule="finite"),
    _joint("length", "parameter", "m", "length of link {i} (Table 1)", rule=">0"),
    _joint("area", "parameter", "m2", "cross-section area of link {i} (Table 1; solid circular section)", rule=">0"),
    _scalar("youngs_modulus", "Real", "parameter", "fixed", "Young's modulus of all links (Table 1)", "Pa",
            rule=">0"),
    _scalar("density", "Real", "parameter", "fixed", "mass density of all links (Table 1)", "kg/m3", rule=">0"),
    _joint("motor_inertia", "parameter", "kg.m2", "reflected geared-motor inertia of joint {i}", rule=">=0"),
    _scalar("measurement_time", "Real", "output", "continuous", "the instant the outputs belong to (the "
            "plant's time): tells a controller fed by them how old they are", "s"),
)

CONTROLLER = (
    _joint("q", "input", "rad", "measured joint angle {i}"),
    _joint("dq", "input", "rad/s", "measured joint rate {i}"),
    _joint("tau", "output", "N.m", "joint torque {i} (Eq. 8)", depends_on=("q", "dq", "measurement_time")),
    _joint("q_ref", "output", "rad", "desired joint angle {i} q_rd"),
    Signal("tip_ref", "Real", "output", "continuous", "end-effector reference {i}", "m", elements=("x", "y")),
    VERSION,
    _scalar("Kp", "Real", "parameter", "tunable", "position gain (Eq. 8, paper Eq. 30)", "1/s2", rule=">=0"),
    _scalar("Kv", "Real", "parameter", "tunable", "velocity gain (Eq. 8, paper Eq. 30)", "1/s", rule=">=0"),
    _scalar("feedforward", "Boolean", "parameter", "tunable", "include the feedforward terms of Eq. 8"),
    _scalar("feedback", "Boolean", "parameter", "tunable", "include the PD feedback terms of Eq. 8"),
    _scalar("time_offset", "Real", "parameter", "fixed", "shift of the trajectory's clock: the trajectory starts "
            "at the experiment's start time plus time_offset, whatever the start time", "s", rule="finite"),
    _scalar("feedforward_lead", "Real", "parameter", "fixed", "feedforward read ahead of the sampling instant "
            "(default half the DefaultExperiment step, as flexarm.simulate)", "s", rule=">=0"),
    _scalar("input_delay_steps", "Integer", "parameter", "fixed", "how old the inputs q, dq are when tau is "
            "read: 0 current, 1 one communication step (predicted forward on the nominal model), -1 as "
            "measurement_time says (current when it is not connected)", rule="delay"),
    _scalar("payload_estimate", "Real", "output", "continuous", "payload the feedforward is scheduled on "
            "(payload_mass, or its online estimate; flexarm.payload)", "kg"),
    _scalar("payload_mass", "Real", "parameter", "fixed", "tip payload the arm carries, as far as known: the "
            "feedforward is scheduled on it (within the baked payload family's range)", "kg", rule=">=0"),
    _scalar("payload_estimation", "Boolean", "parameter", "fixed", "estimate the payload online from q, dq and "
            "the own torque, starting from payload_mass (flexarm.payload)"),
    _scalar("measurement_time", "Real", "input", "continuous", "the instant q, dq were measured (connect the "
            "plant's measurement_time): with input_delay_steps = -1 it tells whether they are current or one "
            "step old", "s"),
    _scalar("trajectory_index", "Integer", "parameter", "fixed", "which baked stage-1 trajectory the controller "
            "follows: 0 the first (the circle), 1, 2, ... the further paths of the build (listed in the FMU's "
            "documentation; the plant's q0 must be that trajectory's start)", rule="index"),
)


@dataclass(frozen=True)
class Component:
    """One FMU: its role name in the loop, its model identifier (FMU file and class name), its signals."""

    role: str
    model_identifier: str
    signals: tuple[Signal, ...]

    @property
    def fmu_name(self) -> str:
        return f"{self.model_identifier}.fmu"

    def signal(self, name: str) -> Signal:
        for signal in self.signals:
            if signal.name == name:
                return signal
        raise KeyError(f"{self.model_identifier} has no signal {name!r}")


COMPONENTS = {
    "plant": Component("plant", "FlexArmPlant", PLANT),
    "controller": Component("controller", "RobustController", CONTROLLER),
}
ROLES = tuple(COMPONENTS)  # the order the loop visits them in (the plant has no direct feedthrough)


def _check_links(n_links) -> int:
    if isinstance(n_links, bool) or not isinstance(n_links, int) or n_links < 1:
        raise ValueError(f"n_links = {n_links!r} must be an integer >= 1")
    return n_links


def variables(role: str, n_links: int) -> list[Variable]:
    """Every FMI variable of component ``role`` for an arm of ``n_links``, in registration order."""
    _check_links(n_links)
    out, counts = [], {}
    for signal in COMPONENTS[role].signals:
        for index, (name, label) in enumerate(zip(signal.names(n_links), signal.labels(n_links))):
            key = (signal.causality, signal.type)
            out.append(Variable(name, signal, index, label, counts.get(key, 0)))
            counts[key] = counts.get(key, 0) + 1
    return out


def names(role: str, signal: str, n_links: int) -> list[str]:
    """The FMI names of one signal of component ``role``, e.g. names("plant", "q", 3) = [q[1], q[2], q[3]]."""
    return COMPONENTS[role].signal(signal).names(n_links)


def connections(n_links: int) -> list[tuple[str, str, str, str]]:
    """The closed loop by name, [(source role, output, target role, input), ...]: each input of a component is
    fed by the other component's output of the same name; in the order of the targets' inputs, the
    controller's first (its inputs are read from the plant, which is visited first)."""
    out = []
    for target in reversed(ROLES):
        (source,) = [role for role in ROLES if role != target]
        provided = {v.name for v in variables(source, n_links) if v.signal.causality == "output"}
        out += [(source, v.name, target, v.name) for v in variables(target, n_links)
                if v.signal.causality == "input" and v.name in provided]
    return out


def links_of(role: str, variable_names, causality: str | None = None, type_: str | None = None) -> int:
    """The number of links of a component ``role`` whose variables (of ``causality`` and ``type_``, default
    all) are ``variable_names``, e.g. an FMU's model description or a result's columns: the element count of
    its first per-joint signal, checked against every variable the table then expects."""
    names_ = set(variable_names)
    signals = [s for s in COMPONENTS[role].signals if causality in (None, s.causality) and type_ in (None, s.type)]
    first = next(s for s in signals if s.size == PER_JOINT)
    n = 0
    while f"{first.name}[{n + 1}]" in names_:
        n += 1
    expected = {name for s in signals for name in s.names(max(n, 1))}
    if n == 0 or expected - names_:
        raise ValueError(f"not the {COMPONENTS[role].model_identifier} interface of flexarm-fmu: missing "
                         f"{', '.join(sorted(expected - names_))}")
    return n


def markdown_table(n_links: int) -> str:
    """The interfaces as the README's table (per signal, ``[1..n]`` for arrays)."""
    _check_links(n_links)

    def cell(role, causality):
        items = []
        for s in COMPONENTS[role].signals:
            if s.causality != causality or (s.type == "String" and causality == "output"):
                continue
            label = (f"`{s.name}[1..{n_links}]`" if s.size == PER_JOINT else
                     ", ".join(f"`{n}`" for n in s.names(n_links)))
            items.append(f"{label} ({s.unit})" if s.unit else label)
        return ", ".join(items)

    lines = ["| FMU | inputs | outputs | parameters |", "|---|---|---|---|"]
    for role, component in COMPONENTS.items():
        lines.append(f"| `{component.model_identifier}` | {cell(role, 'input')} | {cell(role, 'output')} | "
                     f"{cell(role, 'parameter')} |")
    return "\n".join(lines)
