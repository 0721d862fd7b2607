"""What several commands share: the arm and tip path options, the FMU folder, argument checks.

One name per concept in every command: ``--arm NAME=VALUE`` is a field of the arm (``flexarm.params
.ArmParameters``), ``--set COMPONENT.NAME=VALUE`` an FMU start value, ``--fmus DIR`` the folder of built FMUs a
command runs. Nothing here imports numpy or the library at module level: ``flexarm --help`` stays fast.
"""

from __future__ import annotations

import argparse
import logging
import math
from pathlib import Path

from flexarm_fmu import interface

DEFAULT_FMUS = "dist"
# shown in the help without importing the library; tests/test_cli.py checks they are the library's
DEFAULT_DURATION_S = 12.0
DEFAULT_CENTRE_M = (8.0, 3.0)
DEFAULT_DIAMETER_M = 2.0

log = logging.getLogger("harness.cli")


# ------------------------------------------------------------------------------------------- argument types
def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = float(text)
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text} is not a finite number > 0")
    return value


def non_negative_float(text: str) -> float:
    value = float(text)
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text} is not a finite number >= 0")
    return value


def fraction(text: str) -> float:
    """argparse type: a number in [0, 1)."""
    value = float(text)
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"{text} is not a number in [0, 1)")
    return value


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text} is not an integer >= 1")
    return value


def writable_dir(path) -> Path:
    """``path`` as a directory this process can write into, created if needed; checked before any work."""
    directory = Path(path)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        probe = directory / ".flexarm-write-check"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"cannot write into {directory}: {exc.strerror or exc}") from None
    return directory


def writable_file(path, suffixes: tuple[str, ...]) -> Path:
    """``path`` as a file of one of ``suffixes`` whose directory this process can write into."""
    file = Path(path)
    if file.suffix.lower() not in suffixes:
        raise ValueError(f"{file}: unknown extension {file.suffix or '(none)'!r}; one of {', '.join(suffixes)}")
    writable_dir(file.parent if str(file.parent) else ".")
    return file


# --------------------------------------------------------------------------------------- arm and tip path
CIRCLE_OPTIONS = {"centre": "--centre", "diameter": "--diameter", "revolutions": "--revolutions", "start": "--start"}


class _PathOption(argparse.Action):
    """--path FILE [T], --line X0 Y0 X1 Y1 [T], --move X0 Y0 X1 Y1 [T]: appended to ``args.paths`` as (flag,
    values) in command-line order, so that a build bakes its trajectories in the order they are given."""

    def __call__(self, parser, namespace, values, option_string=None):
        count = 1 if option_string == "--path" else 4
        if len(values) not in (count, count + 1):
            parser.error(f"{option_string} takes {self.metavar[0] if count == 1 else 'X0 Y0 X1 Y1'} and an optional "
                         f"duration T in s, got {len(values)} value(s): {' '.join(values)}")
        if option_string != "--path" or len(values) == 2:
            try:
                numbers = [float(v) for v in values[1 if option_string == "--path" else 0:]]
            except ValueError:
                parser.error(f"{option_string} {' '.join(values)}: not numbers")
            if not all(map(math.isfinite, numbers)) or (len(values) == count + 1 and not numbers[-1] > 0):
                parser.error(f"{option_string} {' '.join(values)}: the coordinates must be finite (m) and T > 0 (s)")
        namespace.paths = [*(getattr(namespace, "paths", None) or []), (option_string, list(values))]


def add_arm_options(parser: argparse.ArgumentParser, elements_default: int | None = 2,
                    several_paths: bool = False) -> None:
    """The options that choose the arm (the paper scenario ``PAPER_ARM`` by default), the stage-1 tip path (the
    circle, a line, a move or a path file; ``several_paths``: the circle then any number of further paths) and the
    inversion model."""
    parser.add_argument("--elements", type=int, default=elements_default,
                        help=f"Hermite elements per link n_e (default {elements_default or 'see the command'})")
    parser.add_argument("--arm", dest="arm_set", action="append", default=[], metavar="NAME=VALUE",
                        help="an arm parameter (repeatable), e.g. payload_mass=2.5, youngs_modulus=1.9e11, "
                             "lengths=4.5,4.0,3.5 (the number of lengths sets the number of links; per-link fields "
                             "not given keep their values, added links repeat the last one's)")
    parser.add_argument("--duration", type=positive_float, default=None,
                        help=f"duration T of the motion in s (default {DEFAULT_DURATION_S:g}; a t,x,y path file keeps "
                             "its own time)")
    which = ("beside the circle (repeatable, baked in the order given: trajectory_index 1, 2, ...)" if several_paths
             else "instead of the circle")
    parser.add_argument("--path", dest="paths", action=_PathOption, nargs="+", metavar=("FILE", "T"), default=[],
                        help=f"a tip path from a CSV file {which}: header x,y (waypoints joined by a smooth spline, "
                             "rest to rest over T) or t,x,y (samples, rest at both ends; T rescales their time); "
                             "docs/stage1.md")
    parser.add_argument("--line", dest="paths", action=_PathOption, nargs="+", metavar=("X0 Y0 X1 Y1", "T"),
                        default=[], help=f"a straight line from (X0, Y0) to (X1, Y1) m {which}: constant speed over "
                                         "the middle half of T, smooth (9th-order) speed ramps over the first and last "
                                         "quarter")
    parser.add_argument("--move", dest="paths", action=_PathOption, nargs="+", metavar=("X0 Y0 X1 Y1", "T"),
                        default=[], help=f"a rest-to-rest point-to-point move from (X0, Y0) to (X1, Y1) m {which}, "
                                         "along the straight segment with the circle's 9th-order law over T")
    parser.add_argument("--centre", type=float, nargs=2, metavar=("X", "Y"), default=None,
                        help="circle centre in m (default {:g} {:g})".format(*DEFAULT_CENTRE_M))
    parser.add_argument("--diameter", type=positive_float, default=None,
                        help=f"circle diameter in m (default {DEFAULT_DIAMETER_M:g})")
    parser.add_argument("--direction", choices=["ccw", "cw"], default="ccw", help="sense of the circle (default ccw)")
    parser.add_argument("--revolutions", type=positive_float, default=None,
                        help="revolutions along the circle (default 1)")
    parser.add_argument("--start", type=float, nargs=2, metavar=("X", "Y"), default=None,
                        help="start point on the circle in m (default: the point at angle 0, right of the centre)")
    parser.add_argument("--modes", type=int, default=None,
                        help="fixed-interface modes per link of the Craig-Bampton inversion model, beside the two "
                             "tip constraint modes (default: chosen automatically, see flexarm.inversion)")


def _arm_value(name: str, text: str):
    """VALUE of --arm NAME=VALUE, typed like the ArmParameters field NAME."""
    import difflib

    from flexarm.params import ArmParameters

    fields = list(ArmParameters.__dataclass_fields__)
    if name not in fields:
        close = difflib.get_close_matches(name, fields, n=2, cutoff=0.6)
        hint = f"did you mean {' or '.join(close)}?" if close else f"one of {', '.join(fields)}"
        raise ValueError(f"--arm {name}=...: no such arm parameter; {hint}")
    if name == "geometry":
        return text
    if name == "n_elements":
        try:
            return int(text)
        except ValueError:
            raise ValueError(f"--arm n_elements={text}: not an integer") from None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--arm {name}={text}: not a number or a comma-separated list of numbers") from None
    return values[0] if len(values) == 1 and name not in ("lengths", "gravity") else values


def arm_and_paths(args, base=None):
    """(arm, tip paths, stage-1 settings) the options describe: the paths are the circle followed by every
    --path/--line/--move in the order given; ``base``: the arm before the options (default the paper scenario
    ``PAPER_ARM``). Every path file is read and checked here, before any work."""
    from flexarm.inversion import InversionSettings
    from flexarm.params import PAPER_ARM
    from flexarm.paths import SegmentPath, read_path_file
    from flexarm.reference import CircleTrajectory

    arm = base or PAPER_ARM
    if args.elements is not None:
        arm = arm.replace(n_elements=args.elements)
    changes = {}
    for item in args.arm_set:
        name, sep, text = item.partition("=")
        if not sep:
            raise ValueError(f"--arm {item!r}: expected NAME=VALUE")
        changes[name.strip()] = _arm_value(name.strip(), text.strip())
    arm = arm.replace(**changes)
    centre = tuple(args.centre) if args.centre is not None else DEFAULT_CENTRE_M
    diameter = args.diameter if args.diameter is not None else DEFAULT_DIAMETER_M
    start = tuple(args.start) if args.start is not None else (centre[0] + diameter / 2, centre[1])
    duration = args.duration if args.duration is not None else DEFAULT_DURATION_S
    circle = CircleTrajectory(centre=centre, diameter=diameter, start=start,
                              direction=1 if args.direction == "ccw" else -1,
                              revolutions=args.revolutions if args.revolutions is not None else 1.0,
                              duration=duration)
    paths = [circle]
    for flag, values in args.paths:
        own = float(values[-1]) if len(values) in (2, 5) else None  # the path's own T (_PathOption checked it)
        if flag == "--path":
            paths.append(read_path_file(values[0], own if own is not None else args.duration))
        else:
            numbers = [float(v) for v in values[:4]]
            paths.append(SegmentPath(flag[2:], numbers[:2], numbers[2:], own if own is not None else duration))
    return arm, paths, InversionSettings(modes=args.modes)


def arm_and_path(args, base=None):
    """(arm, tip path, stage-1 settings) of a command that solves one path: the circle, or the one
    --path/--line/--move given instead of it (with a circle option beside it, or more than one, refused)."""
    arm, paths, settings = arm_and_paths(args, base)
    if len(paths) > 2:
        raise ValueError(f"{' '.join(flag for flag, _ in args.paths)}: this command solves one tip path; "
                         "flexarm build takes several")
    if len(paths) == 2:
        circle = [flag for dest, flag in {**CIRCLE_OPTIONS, "direction": "--direction"}.items()
                  if getattr(args, dest) not in (None, "ccw")]
        if circle:
            raise ValueError(f"{', '.join(circle)} describe(s) the circle; {args.paths[0][0]} gives another path")
    return arm, paths[-1], settings


# ------------------------------------------------------------------------------------------------- FMUs
def add_fmus_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fmus", metavar="DIR", default=None,
                        help=f"the folder of built FMUs to run (flexarm build --out DIR; default {DEFAULT_FMUS}/, "
                             "where the default FMUs are built first if there are none)")


def fmus(args, fmi: int = 2) -> tuple[str, str]:
    """(plant FMU, controller FMU) in ``--fmus DIR`` (FMI 3.0: in DIR/fmi3). FMUs that exist are run as they
    are; only the default folder without FMUs gets the default build first (and says so)."""
    directory = Path(args.fmus or DEFAULT_FMUS)
    folder = directory / "fmi3" if fmi == 3 else directory
    paths = [folder / interface.COMPONENTS[role].fmu_name for role in interface.ROLES]
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        if args.fmus is not None:
            raise ValueError(f"--fmus {directory}: no {' or '.join(missing)} in {folder} (flexarm build --out "
                             f"{directory} writes them)")
        from harness.fmu_build import build_all

        log.info("no FMUs in %s/ yet: building the default ones first (as flexarm build does)", directory)
        build_all(directory)
    from harness.closed_loop import fmu_links

    for path in paths:
        try:
            fmu_links(path)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}; FMUs built by another version of flexarm-fmu? Rebuild them with "
                             f"flexarm build --out {directory}") from None
    return str(paths[0]), str(paths[1])


def what_ran(plant: str, controller: str) -> str:
    """The build of a pair of FMUs in words: links, elements, the plant's and the inversion's geometry."""
    from harness.fmu_build.info import build_config

    plant_arm, nominal = build_config(plant)["arm"], build_config(controller)["nominal_arm"]
    return (f"{len(plant_arm['lengths'])}-link arm, n_e = {plant_arm['n_elements']}, plant geometry "
            f"{plant_arm['geometry']}, stage 1 inverted on the {nominal['geometry']} model")
