"""Tip paths of stage 1 besides the paper's circle: straight lines, point-to-point moves, waypoint splines and
sampled paths.

Each path is a frozen dataclass with what stage 1 reads from the circle (``flexarm.reference.CircleTrajectory``):
``duration`` T (s) and ``evaluate(t)``, the tip position and its first four time derivatives (a
``ReferenceSample``); ``dataclasses.replace(path, duration=T)`` is the same path in another time, which the
search for the shortest valid duration uses. Besides, ``describe()`` is the path's record in the trajectory file
(metadata ``path``), ``summary()`` the path in words and ``where(t)`` the place of time t on the path, for
messages.

Every path starts and ends at rest with velocity, acceleration and jerk continuous everywhere (C3 at least, as
the joint accelerations q_rd'' of Eq. 1 and Eq. 6 need, and the IK's y''' of Eqs. 1-3): the tip rests at the
first point before t = 0 and at the last point after t = T.

* ``SegmentPath`` ``kind="move"``: rest-to-rest along the straight segment with the circle's 9th-order law
  s(t) (``flexarm.reference.timing_law``): the speed rises and falls over the whole of T, C4 at both ends.
* ``SegmentPath`` ``kind="line"``: the same segment at constant speed over the middle half of T, the speed
  ramped up over the first quarter and down over the last one by the 9th-order law (C5 everywhere). Peak
  acceleration 13.1 L / T^2 against 9.37 L / T^2 for the move of length L: a line is the more demanding of the
  two in the same time, and the one to choose when the constant speed matters (e.g. a process along the line).
* ``WaypointPath``: x, y waypoints joined by a quintic interpolating spline in the chord-length parameter u,
  traversed with u = s(t), the 9th-order law: smooth (C4) everywhere, so corners between waypoints are rounded;
  a turn of more than ``MAX_WAYPOINT_TURN_DEG`` at a waypoint (the path doubling back) is refused.
* ``SampledPath``: t, x, y samples joined by a 7th-order interpolating spline in time clamped to rest (velocity,
  acceleration and jerk zero) at both ends; the samples must start and end at rest, and must not turn by more
  than ``MAX_SAMPLE_TURN_DEG`` from one sample to the next (a corner) or change their curvature by more than
  ``MAX_CURVATURE_STEP`` of the path's largest curvature in one step (a jump in curvature). ``duration`` scales
  the samples' own time.

``read_path_file`` reads either from a CSV file (header ``x,y`` or ``t,x,y``). Every refusal is a
:class:`PathError` that says where (waypoint or sample, time, point) and by how much.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.interpolate import make_interp_spline

from .reference import DEFAULT_DURATION, CircleTrajectory, ReferenceSample, timing_law

MAX_WAYPOINT_TURN_DEG = 120.0
"""Largest turn (deg) between the segments into and out of a waypoint: beyond it the spline doubles back in a
tight loop whose curvature grows without bound as the turn approaches 180 deg."""
MAX_SAMPLE_TURN_DEG = 20.0
"""Largest turn (deg) from one sample segment to the next: a larger one is a corner, or samples too sparse for the
curvature there (a circle sampled at equal times along the 9th-order law passes from 45 samples per revolution:
its fastest step, mid-way, turns by 2.46 x 360 deg / 45)."""
MAX_CURVATURE_STEP = 0.25
"""Largest change of the samples' curvature from one sample to the next, relative to their largest curvature: a
jump in curvature (a line running into an arc) is a jump in the centripetal acceleration, i.e. unbounded jerk."""
REST_SPEED_RATIO = 0.05
"""Samples start (end) at rest when their first (last) step moves at most this fraction of their peak speed."""
_SHORT_STEP = 1e-3  # sample steps shorter than this fraction of the longest carry no direction (the rest ends)
LINE_RAMP = 0.25  # fraction of T over which a line's speed ramps up, and again down


class PathError(ValueError):
    """A tip path stage 1 cannot follow as given: the message says where and by how much."""


def _point(value, name) -> tuple[float, float]:
    point = tuple(float(c) for c in value)
    if len(point) != 2 or not all(math.isfinite(c) for c in point):
        raise PathError(f"{name} = {value!r} must be a finite (X, Y) pair in m")
    return point


def _duration(value) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise PathError(f"duration = {value!r} must be a positive finite number (s)")
    return float(value)


def _compose(derivatives, law) -> ReferenceSample:
    """The derivatives of p(u(t)) from p's derivatives in u (p1..p4, (N, 2) each) and u's in t (rows u0..u4 of
    ``law``), by Faa di Bruno's formula up to the 4th order."""
    p0, p1, p2, p3, p4 = derivatives
    s1, s2, s3, s4 = (row[:, None] for row in law[1:])
    return ReferenceSample(
        position=p0,
        velocity=p1 * s1,
        acceleration=p2 * s1**2 + p1 * s2,
        jerk=p3 * s1**3 + 3.0 * p2 * s1 * s2 + p1 * s3,
        snap=p4 * s1**4 + 6.0 * p3 * s1**2 * s2 + p2 * (3.0 * s2**2 + 4.0 * s1 * s3) + p1 * s4)


def _times(t) -> np.ndarray:
    t = np.atleast_1d(np.asarray(t, dtype=float))
    if t.ndim != 1:
        raise ValueError(f"t must be a scalar or a 1-D array of times, got shape {t.shape}")
    return t


def cruise_law(t, duration: float, ramp: float = LINE_RAMP) -> np.ndarray:
    """Rest-to-rest law s(t) from 0 to 1 with constant speed between ramp T and (1 - ramp) T, and its time
    derivatives up to the 4th: rows s, ds/dt, ..., d4s/dt4, shape (5,) + shape(t).

    The speed is V sigma(t / T_a) on the ramp up (T_a = ramp T, sigma the 9th-order law ``timing_law`` from 0
    to 1), V in the middle and the mirror image on the ramp down, V = 1 / (T - T_a) so that s(T) = 1. sigma's
    derivatives 1..4 vanish at both ends, so s is C5 at the ends of the ramps and at rest before 0 and after T.
    Position on the ramp: V T_a Sigma(u), Sigma(u) = 21 u^6 - 60 u^7 + 67.5 u^8 - 35 u^9 + 7 u^10, the integral
    of sigma (Sigma(1) = 1/2)."""
    t = np.asarray(t, dtype=float)
    ta = ramp * duration
    speed = 1.0 / (duration - ta)
    down = t > 0.5 * duration
    mirrored = np.where(down, duration - t, t)
    u = np.clip(mirrored / ta, 0.0, 1.0)
    sigma = timing_law(u, 1.0)  # sigma(u) and its derivatives in u
    integral = u**6 * (21.0 + u * (-60.0 + u * (67.5 + u * (-35.0 + 7.0 * u))))
    on_ramp = speed * ta * integral
    s = np.where(mirrored < ta, on_ramp, speed * (0.5 * ta + (np.clip(mirrored, 0.0, None) - ta)))
    rows = [speed * sigma[0], speed / ta * sigma[1], speed / ta**2 * sigma[2], speed / ta**3 * sigma[3]]
    sign = np.where(down, -1.0, 1.0)  # d/dt of the mirror image: odd orders keep the sign, even ones flip it
    return np.stack([np.where(down, 1.0 - s, s), rows[0], sign * rows[1], rows[2], sign * rows[3]])


@dataclass(frozen=True)
class SegmentPath:
    """The straight segment from ``start`` to ``end`` (m) in ``duration`` s: ``kind`` "move" (rest-to-rest by the
    9th-order law) or "line" (constant speed over the middle half); see the module docstring."""

    kind: str
    start: tuple[float, float]
    end: tuple[float, float]
    duration: float

    def __post_init__(self):
        if self.kind not in ("line", "move"):
            raise PathError(f"kind = {self.kind!r} must be 'line' or 'move'")
        object.__setattr__(self, "start", _point(self.start, "start"))
        object.__setattr__(self, "end", _point(self.end, "end"))
        object.__setattr__(self, "duration", _duration(self.duration))
        if math.dist(self.start, self.end) == 0.0:
            raise PathError(f"the {self.kind} from {self.start} to {self.end} m has length 0")

    def _law(self, t):
        return cruise_law(t, self.duration) if self.kind == "line" else timing_law(t, self.duration)

    def evaluate(self, t) -> ReferenceSample:
        law = self._law(_times(t))
        a, b = np.array(self.start), np.array(self.end)
        zero = np.zeros((law.shape[1], 2))
        return _compose((a + law[0][:, None] * (b - a), np.broadcast_to(b - a, zero.shape), zero, zero, zero), law)

    def describe(self) -> dict:
        return {"kind": self.kind, "start": list(self.start), "end": list(self.end)}

    def summary(self) -> str:
        how = "constant-speed line" if self.kind == "line" else "rest-to-rest move"
        return (f"{how} from ({self.start[0]:g}, {self.start[1]:g}) to ({self.end[0]:g}, {self.end[1]:g}) m "
                f"({math.dist(self.start, self.end):.4g} m)")

    def where(self, t: float) -> str:
        return f"{100 * float(self._law(np.array([t]))[0][0]):.0f} % along the {self.kind}"


def _turns(points) -> tuple[np.ndarray, np.ndarray]:
    """Turning angle (rad) at each interior point between its incoming and outgoing steps, and whether both
    steps are long enough to carry a direction (steps of a resting end are not)."""
    steps = np.diff(points, axis=0)
    lengths = np.hypot(steps[:, 0], steps[:, 1])
    cross = steps[:-1, 0] * steps[1:, 1] - steps[:-1, 1] * steps[1:, 0]
    dot = np.einsum("ij,ij->i", steps[:-1], steps[1:])
    long = lengths > _SHORT_STEP * lengths.max()
    return np.arctan2(cross, dot), long[:-1] & long[1:]


@dataclass(frozen=True)
class WaypointPath:
    """x, y ``waypoints`` (m, at least 2) joined by a quintic spline, rest to rest in ``duration`` s; see the
    module docstring. ``source``: the file it was read from (for messages; not part of the path)."""

    waypoints: tuple[tuple[float, float], ...]
    duration: float
    source: str = field(default="", compare=False)

    def __post_init__(self):
        points = tuple(_point(p, f"waypoint {i}") for i, p in enumerate(self.waypoints))
        object.__setattr__(self, "waypoints", points)
        object.__setattr__(self, "duration", _duration(self.duration))
        if len(points) < 2:
            raise PathError(f"{self._of()}a waypoint path needs at least 2 waypoints, got {len(points)}")
        array = np.array(points)
        gaps = np.hypot(*np.diff(array, axis=0).T)
        if np.any(gaps == 0.0):
            i = int(np.argmin(gaps))
            raise PathError(f"{self._of()}waypoints {i} and {i + 1} coincide at ({points[i][0]:g}, {points[i][1]:g}) "
                            f"m: every waypoint must differ from the one before")
        turns, _ = _turns(array)
        if turns.size and np.abs(turns).max() > math.radians(MAX_WAYPOINT_TURN_DEG):
            i = int(np.argmax(np.abs(turns))) + 1
            raise PathError(f"{self._of()}the path turns by {math.degrees(abs(turns[i - 1])):.1f} deg at waypoint {i} "
                            f"({points[i][0]:g}, {points[i][1]:g}) m: it doubles back there, and the spline would loop "
                            f"round in a tight curve; turns up to {MAX_WAYPOINT_TURN_DEG:g} deg are rounded, a larger "
                            f"one needs waypoints that round it, or two paths")
        chord = np.concatenate([[0.0], np.cumsum(gaps)])
        # chord-length parameter: equal steps of u cover about equal lengths, so the speed along the spline
        # follows the time law instead of bunching up on short segments
        natural = ([(3, np.zeros(2)), (4, np.zeros(2))],) * 2
        object.__setattr__(self, "_u", chord / chord[-1])
        object.__setattr__(self, "_spline", make_interp_spline(chord / chord[-1], array, k=5, bc_type=natural))

    def _of(self) -> str:
        return f"{self.source}: " if self.source else ""

    def evaluate(self, t) -> ReferenceSample:
        law = timing_law(_times(t), self.duration)
        u = law[0]
        return _compose([self._spline(u, nu) for nu in range(5)], law)

    def describe(self) -> dict:
        return {"kind": "waypoints", "waypoints": [list(p) for p in self.waypoints],
                **({"source": self.source} if self.source else {})}

    def summary(self) -> str:
        first, last = self.waypoints[0], self.waypoints[-1]
        return (f"spline through {len(self.waypoints)} waypoints{' of ' + self.source if self.source else ''} from "
                f"({first[0]:g}, {first[1]:g}) to ({last[0]:g}, {last[1]:g}) m")

    def where(self, t: float) -> str:
        u = float(timing_law(np.array([t]), self.duration)[0][0])
        i = min(int(np.searchsorted(self._u, u, side="right")) - 1, len(self.waypoints) - 2)
        return f"between waypoints {i} and {i + 1}"


@dataclass(frozen=True)
class SampledPath:
    """t, x, y ``samples`` (s, m, m; times strictly increasing, at least 2) joined by a 7th-order spline clamped to
    rest at both ends; ``duration`` (default the samples' span) rescales their time. See the module docstring."""

    samples: tuple[tuple[float, float, float], ...]
    duration: float | None = None
    source: str = field(default="", compare=False)

    def __post_init__(self):
        array = np.array(self.samples, dtype=float)
        if array.ndim != 2 or array.shape[1] != 3 or len(array) < 2:
            raise PathError(f"{self._of()}a sampled path needs at least 2 rows of t, x, y, got shape {array.shape}")
        if not np.isfinite(array).all():
            row = int(np.argmax(~np.isfinite(array).all(axis=1)))
            raise PathError(f"{self._of()}sample {row} = {array[row].tolist()} is not finite")
        t, points = array[:, 0] - array[0, 0], array[:, 1:]
        steps = np.diff(t)
        if np.any(steps <= 0):
            i = int(np.argmax(steps <= 0))
            raise PathError(f"{self._of()}the sample times are not strictly increasing: t = {array[i + 1, 0]:g} s at "
                            f"sample {i + 1} after t = {array[i, 0]:g} s")
        object.__setattr__(self, "samples", tuple(tuple(row) for row in array.tolist()))
        object.__setattr__(self, "duration", _duration(t[-1] if self.duration is None else self.duration))
        self._check(t, points)
        rest = ([(1, np.zeros(2)), (2, np.zeros(2)), (3, np.zeros(2))],) * 2
        object.__setattr__(self, "_span", float(t[-1]))
        object.__setattr__(self, "_spline", make_interp_spline(t, points, k=7, bc_type=rest))

    def _of(self) -> str:
        return f"{self.source}: " if self.source else ""

    def _at(self, i) -> str:
        row = self.samples[i]
        return f"sample {i} (t = {row[0]:g} s, ({row[1]:g}, {row[2]:g}) m)"

    def _check(self, t, points):
        lengths = np.hypot(*np.diff(points, axis=0).T)
        if lengths.max() == 0.0:
            raise PathError(f"{self._of()}the samples do not move: every one is at ({points[0][0]:g}, "
                            f"{points[0][1]:g}) m")
        speed = lengths / np.diff(t)
        for end, k in (("start", 0), ("end", -1)):
            if speed[k] > REST_SPEED_RATIO * speed.max():
                raise PathError(f"{self._of()}the samples do not {end} at rest: {speed[k]:.3g} m/s over their "
                                f"{'first' if k == 0 else 'last'} step against a peak of {speed.max():.3g} m/s (at "
                                f"most {100 * REST_SPEED_RATIO:g} %); the path is clamped to rest at both ends")
        turns, valid = _turns(points)
        bad = np.flatnonzero(valid & (np.abs(turns) > math.radians(MAX_SAMPLE_TURN_DEG)))
        if bad.size:
            i = int(bad[np.argmax(np.abs(turns[bad]))]) + 1
            raise PathError(f"{self._of()}the path turns by {math.degrees(abs(turns[i - 1])):.1f} deg at "
                            f"{self._at(i)}: a corner (or samples too sparse for the curvature there; at most "
                            f"{MAX_SAMPLE_TURN_DEG:g} deg per step); round the corner or sample more finely")
        # Menger curvature of each interior sample and its neighbours, signed by the turn
        chord = np.hypot(*(points[2:] - points[:-2]).T)
        curvature = np.where(valid, 2.0 * np.sin(turns) / np.maximum(chord, 1e-300), np.nan)
        if np.isfinite(curvature).sum() >= 2 and np.nanmax(np.abs(curvature)) > 0.0:
            change = np.abs(np.diff(curvature))
            limit = MAX_CURVATURE_STEP * np.nanmax(np.abs(curvature))
            jumps = np.flatnonzero(np.nan_to_num(change, nan=0.0) > limit)
            if jumps.size:
                i = int(jumps[np.argmax(change[jumps])]) + 1
                before, after = math.degrees(abs(turns[i - 1])), math.degrees(abs(turns[i]))
                raise PathError(f"{self._of()}the curvature jumps from {curvature[i - 1]:.4g} to {curvature[i]:.4g} "
                                f"1/m between {self._at(i)} and sample {i + 1} (turning {before:.2f} then {after:.2f} "
                                f"deg): more than {100 * MAX_CURVATURE_STEP:g} % of the path's largest curvature in "
                                f"one step, a jump in the centripetal acceleration; blend the curvature in or sample "
                                f"more finely")

    def evaluate(self, t) -> ReferenceSample:
        t = _times(t)
        scale = self._span / self.duration  # the samples' time per unit of path time
        inside = ((t > 0.0) & (t < self.duration))[:, None]
        local = np.clip(t * scale, 0.0, self._span)
        values = [self._spline(local, nu) * scale**nu for nu in range(5)]
        # held at rest outside [0, T]: the clamped spline's derivatives 1..3 are zero at the ends anyway
        return ReferenceSample(values[0], *(np.where(inside, v, 0.0) for v in values[1:]))

    def describe(self) -> dict:
        return {"kind": "samples", "samples": [list(row) for row in self.samples],
                **({"source": self.source} if self.source else {})}

    def summary(self) -> str:
        first, last = self.samples[0], self.samples[-1]
        return (f"{len(self.samples)} samples{' of ' + self.source if self.source else ''} from ({first[1]:g}, "
                f"{first[2]:g}) to ({last[1]:g}, {last[2]:g}) m")

    def where(self, t: float) -> str:
        local = self.samples[0][0] + t * self._span / self.duration
        i = int(np.searchsorted([row[0] for row in self.samples], local, side="right")) - 1
        i = min(max(i, 0), len(self.samples) - 2)
        return f"between samples {i} and {i + 1}"


def read_path_file(path, duration: float | None = None) -> WaypointPath | SampledPath:
    """The path of a CSV file with a header: ``x,y`` (waypoints, m, traversed in ``duration`` s, default the
    circle's ``DEFAULT_DURATION``) or ``t,x,y`` (samples, s and m; ``duration`` rescales their time, None keeps
    it). Blank lines and lines starting with # are skipped."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise PathError(f"{path}: cannot read the path file: {getattr(exc, 'strerror', None) or exc}") from None
    rows = [row for row in csv.reader(line for line in text.splitlines() if line.strip()
                                      and not line.lstrip().startswith("#"))]
    if not rows:
        raise PathError(f"{path}: empty path file (expected a header x,y or t,x,y and one row per point)")
    header = [name.strip().lower() for name in rows[0]]
    if header not in (["x", "y"], ["t", "x", "y"]):
        raise PathError(f"{path}: header {','.join(rows[0])!r} must be 'x,y' (waypoints) or 't,x,y' (samples)")
    values = []
    for number, row in enumerate(rows[1:], 2):
        try:
            if len(row) != len(header):
                raise ValueError
            values.append(tuple(float(v) for v in row))
        except ValueError:
            raise PathError(f"{path}: data row {number - 1} {','.join(row)!r} is not {len(header)} numbers "
                            f"({','.join(header)})") from None
    if header == ["x", "y"]:
        return WaypointPath(tuple(values), DEFAULT_DURATION if duration is None else duration, source=str(path))
    return SampledPath(tuple(values), duration, source=str(path))


def path_metadata(path) -> dict:
    """The trajectory file's record of ``path``: ``{"circle": ...}`` for the circle (the format's first record),
    else ``{"path": describe()}``."""
    if isinstance(path, CircleTrajectory):
        return {"circle": {"centre": list(path.centre), "diameter": path.diameter, "start": list(path.start),
                           "direction": path.direction, "revolutions": path.revolutions}}
    return {"path": path.describe()}


def path_from_metadata(metadata: dict):
    """The path a trajectory file's metadata records (inverse of :func:`path_metadata` with ``duration_s``)."""
    duration = metadata["duration_s"]
    if "circle" in metadata:
        return CircleTrajectory(duration=duration, **{k: (tuple(v) if isinstance(v, list) else v)
                                                       for k, v in metadata["circle"].items()})
    record = dict(metadata["path"])
    kind = record.pop("kind")
    if kind in ("line", "move"):
        return SegmentPath(kind, record["start"], record["end"], duration)
    if kind == "waypoints":
        return WaypointPath(tuple(map(tuple, record["waypoints"])), duration, source=record.get("source", ""))
    if kind == "samples":
        return SampledPath(tuple(map(tuple, record["samples"])), duration, source=record.get("source", ""))
    raise PathError(f"unknown path kind {kind!r}")


def summary(path) -> str:
    """The path in words, the circle's as the command line always wrote it."""
    if isinstance(path, CircleTrajectory):
        turns = f"{path.revolutions:g} revolution{'s' if path.revolutions != 1 else ''}"
        return (f"{turns} {'ccw' if path.direction > 0 else 'cw'} of the {path.diameter:g} m circle about "
                f"({path.centre[0]:g}, {path.centre[1]:g}) m")
    return path.summary()


def where(path, t: float) -> str:
    """Time t on the path, for messages: " (between waypoints 2 and 3)", or "" for the circle."""
    return "" if isinstance(path, CircleTrajectory) else f" ({path.where(t)})"


__all__ = ["PathError", "SegmentPath", "WaypointPath", "SampledPath", "cruise_law", "read_path_file",
           "path_metadata", "path_from_metadata", "summary", "where", "MAX_WAYPOINT_TURN_DEG", "MAX_SAMPLE_TURN_DEG",
           "MAX_CURVATURE_STEP", "REST_SPEED_RATIO"]
