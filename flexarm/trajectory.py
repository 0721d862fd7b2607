"""The stage-1 trajectory: what the stable inversion produces and the controller FMU bakes in.

File format (``FORMAT_VERSION`` = 1)
------------------------------------
A numpy ``.npz`` archive (zip, no pickled objects; loaded with ``allow_pickle=False``) holding one float
array per :class:`Trajectory` field, under the field's name, plus one ``metadata`` entry: a 1-D ``uint8``
array, the UTF-8 bytes of a JSON object. With N samples, n links and m = n * 2 * n_elements elastic
coordinates (n and n_elements from the metadata ``arm``):

==========================  ======  ===================================================
entry                       shape   content
==========================  ======  ===================================================
times                       (N,)    uniform grid, strictly increasing, N >= 2 (s)
q_rd, q_rd_dot, q_rd_ddot   (N, n)  desired joint angles and derivatives (Eq. 1)
q_f, q_f_dot, q_f_ddot      (N, m)  bounded elastic coordinates (Eq. 6)
y                           (N, n)  modified joint angles (rad)
tau_ff                      (N, n)  feedforward torque (Eq. 7, N.m)
tip_desired                 (N, 2)  end-effector reference (m)
metadata                    (B,)    uint8: the B bytes of a UTF-8 JSON object, keys below
==========================  ======  ===================================================

Required metadata keys (any further keys are kept as written):

===================  ======  =========================================================================
key                  type    content
===================  ======  =========================================================================
format_version       int     ``FORMAT_VERSION``; files of any other version are refused
package_version      str     ``flexarm.__version__`` of the writer
arm                  object  ``ArmParameters.to_dict()`` of the model the inversion used
arm_hash             str     ``ArmParameters.parameter_hash()`` of ``arm`` (checked on load)
duration_s           number  duration T of the tip path (s), > 0
circle or path       object  the tip path, exactly one of the two keys: ``circle`` (the paper's kind) with keys
                             ``centre``, ``diameter``, ``start``, ``direction``, ``revolutions``; or ``path``
                             (any other, ``flexarm.paths``) with key ``kind`` ("line", "move", "waypoints" or
                             "samples") and the kind's own keys (``start``/``end``, ``waypoints`` or ``samples``)
dls_damping_m        number  damping of the damped-least-squares inverse kinematics (m), >= 0
ilc                  object  ILC settings and results; keys ``settings`` (object), ``trials`` (int >= 0),
                             ``residual`` (number)
window_s             object  keys ``pre``, ``post``: rest time before t = 0 and after t = T (s), >= 0
===================  ======  =========================================================================

Optional keys that are checked when present:

===================  ======  =========================================================================
inversion            object  the model and output stage 1 solved: ``model`` ("nodal" or "craig-bampton"),
                             ``n_elements`` (the arm's), ``fixed_interface_modes`` (null for nodal, else
                             0 .. 2 n_elements - 3), ``gamma_slope_weight`` (in [0, 1]), ``output``
                             ("modified" or "exact-tip"); q_f is always stored on the nodal mesh
===================  ======  =========================================================================

The grid is uniform when every times[k] lies within 1e-9 h of times[0] + k h, h = (t_end - t_start) / (N - 1),
so the controller's index arithmetic is exact to 1e-9 of a sample. Every problem found while loading raises
one :class:`TrajectoryFileError` naming it and the file. Metadata round-trips through JSON: tuples come back
as lists (:func:`make_metadata` returns the JSON form).
"""

from __future__ import annotations

import json
import math
import os
import uuid
import zipfile
import zlib
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from .compiled import compiled_kernel
from .params import ArmParameters

FORMAT_VERSION = 1

GRID_TOLERANCE = 1e-9
"""Allowed deviation of a sample time from the uniform grid, relative to the step h."""

_REQUIRED_METADATA = ("format_version", "package_version", "arm", "arm_hash", "duration_s", "dls_damping_m", "ilc",
                      "window_s")
_CIRCLE_KEYS = ("centre", "diameter", "start", "direction", "revolutions")
_PATH_KEYS = {"line": ("start", "end"), "move": ("start", "end"), "waypoints": ("waypoints",),
              "samples": ("samples",)}
_INVERSION_KEYS = ("model", "n_elements", "fixed_interface_modes", "gamma_slope_weight", "output")


class TrajectoryFileError(ValueError):
    """An invalid trajectory or trajectory file; ``problem`` says what is wrong, ``path`` which file (or None)."""

    def __init__(self, problem: str, path: str | os.PathLike | None = None):
        self.problem = problem
        self.path = None if path is None else os.fspath(path)
        super().__init__(problem if path is None else f"trajectory file {self.path}: {problem}")


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _missing(mapping: dict, keys) -> list[str]:
    return [k for k in keys if k not in mapping]


def _check_metadata(metadata) -> ArmParameters:
    """Check the metadata (version first, then required keys and the arm hash); return the arm it describes."""
    if not isinstance(metadata, dict):
        raise TrajectoryFileError(f"metadata must be a JSON object (dict), got {type(metadata).__name__}")
    version = metadata.get("format_version")
    if "format_version" in metadata and (type(version) is not int or version != FORMAT_VERSION):
        raise TrajectoryFileError(f"written with format version {version!r}, this flexarm reads version "
                                  f"{FORMAT_VERSION}")
    missing = _missing(metadata, _REQUIRED_METADATA)
    if missing:
        raise TrajectoryFileError(f"metadata is missing required key(s): {', '.join(missing)}")
    if not isinstance(metadata["package_version"], str):
        raise TrajectoryFileError(f"metadata package_version = {metadata['package_version']!r} must be a string")
    if not (_is_number(metadata["duration_s"]) and metadata["duration_s"] > 0.0):
        raise TrajectoryFileError(f"metadata duration_s = {metadata['duration_s']!r} must be a finite number > 0")
    if not (_is_number(metadata["dls_damping_m"]) and metadata["dls_damping_m"] >= 0.0):
        raise TrajectoryFileError(f"metadata dls_damping_m = {metadata['dls_damping_m']!r} must be a finite "
                                  f"number >= 0")
    if ("circle" in metadata) == ("path" in metadata):
        raise TrajectoryFileError("metadata must have exactly one of the keys circle and path (the tip path), "
                                  f"has {'both' if 'circle' in metadata else 'neither'}")
    path = metadata.get("path")
    if path is not None and not (isinstance(path, dict) and path.get("kind") in _PATH_KEYS):
        raise TrajectoryFileError(f"metadata path must be a JSON object with kind one of {', '.join(_PATH_KEYS)}, "
                                  f"got {path!r:.200}")
    path_keys = ("circle", _CIRCLE_KEYS) if path is None else ("path", _PATH_KEYS[path["kind"]])
    for key, keys in (path_keys, ("ilc", ("settings", "trials", "residual")), ("window_s", ("pre", "post"))):
        if not isinstance(metadata[key], dict):
            raise TrajectoryFileError(f"metadata {key} must be a JSON object (dict), got {metadata[key]!r}")
        missing = _missing(metadata[key], keys)
        if missing:
            raise TrajectoryFileError(f"metadata {key} is missing key(s): {', '.join(missing)}")
    ilc = metadata["ilc"]
    if not isinstance(ilc["settings"], dict):
        raise TrajectoryFileError(f"metadata ilc.settings must be a JSON object (dict), got {ilc['settings']!r}")
    if not (isinstance(ilc["trials"], int) and not isinstance(ilc["trials"], bool) and ilc["trials"] >= 0):
        raise TrajectoryFileError(f"metadata ilc.trials = {ilc['trials']!r} must be an integer >= 0")
    if not _is_number(ilc["residual"]):
        raise TrajectoryFileError(f"metadata ilc.residual = {ilc['residual']!r} must be a finite number")
    for key in ("pre", "post"):
        value = metadata["window_s"][key]
        if not (_is_number(value) and value >= 0.0):
            raise TrajectoryFileError(f"metadata window_s.{key} = {value!r} must be a finite number >= 0")
    if not isinstance(metadata["arm"], dict):
        raise TrajectoryFileError(f"metadata arm must be a JSON object (dict), got {metadata['arm']!r}")
    try:
        arm = ArmParameters.from_dict(metadata["arm"])
    except (TypeError, ValueError) as exc:
        raise TrajectoryFileError(f"metadata arm is not a valid ArmParameters: {exc}") from None
    if metadata["arm_hash"] != arm.parameter_hash():
        raise TrajectoryFileError(f"metadata arm_hash = {metadata['arm_hash']!r} does not match the arm "
                                  f"parameters (hash {arm.parameter_hash()!r}): the file was altered")
    if "inversion" in metadata:
        _check_inversion(metadata["inversion"], arm)
    return arm


def _check_inversion(record, arm: ArmParameters) -> None:
    """The optional ``inversion`` record: the model and output stage 1 solved (see flexarm.inversion)."""
    if not isinstance(record, dict):
        raise TrajectoryFileError(f"metadata inversion must be a JSON object (dict), got {record!r}")
    missing = _missing(record, _INVERSION_KEYS)
    if missing:
        raise TrajectoryFileError(f"metadata inversion is missing key(s): {', '.join(missing)}")
    modes, weight = record["fixed_interface_modes"], record["gamma_slope_weight"]
    checks = (
        (record["model"] in ("nodal", "craig-bampton"), "model", "'nodal' or 'craig-bampton'"),
        (record["n_elements"] == arm.n_elements, "n_elements", f"the arm's n_elements = {arm.n_elements}"),
        ((modes is None) == (record["model"] == "nodal") and (modes is None or (
            type(modes) is int and 0 <= modes <= 2 * arm.n_elements - 3)), "fixed_interface_modes",
         f"null for the nodal model, else an integer 0 .. {2 * arm.n_elements - 3}"),
        (_is_number(weight) and 0.0 <= weight <= 1.0, "gamma_slope_weight", "a number in [0, 1]"),
        (record["output"] in ("modified", "exact-tip"), "output", "'modified' or 'exact-tip'"),
    )
    for ok, key, expected in checks:
        if not ok:
            raise TrajectoryFileError(f"metadata inversion.{key} = {record[key]!r} must be {expected}")


def _metadata_json(metadata: dict) -> str:
    try:
        return json.dumps(metadata, allow_nan=False, ensure_ascii=False)
    except (TypeError, ValueError) as exc:
        raise TrajectoryFileError(f"metadata is not JSON-serialisable: {exc}") from None


def make_metadata(arm: ArmParameters, *, duration_s: float, dls_damping_m: float, ilc: dict, window_s: dict,
                  **extra) -> dict:
    """Metadata for a trajectory computed for ``arm``: the required keys (versions and arm hash filled in)
    plus ``extra`` (among them the tip path, ``circle`` or ``path``), in the JSON form a file returns."""
    from . import __version__  # late: flexarm/__init__ defines it after importing its submodules

    metadata = {"format_version": FORMAT_VERSION, "package_version": __version__, "arm": arm.to_dict(),
                "arm_hash": arm.parameter_hash(), "duration_s": duration_s, "dls_damping_m": dls_damping_m,
                "ilc": ilc, "window_s": window_s, **extra}
    return json.loads(_metadata_json(metadata))


@dataclass
class Trajectory:
    """Sampled stage-1 solution on a uniform time grid (all SI: s, rad, m, N.m).

    times (N,), q_rd / q_rd_dot / q_rd_ddot (N, n): desired joint angles and derivatives (Eq. 1, q_rd = y -
    Gamma q_f); q_f / q_f_dot / q_f_ddot (N, m): bounded elastic coordinates (Eq. 6); y (N, n): modified joint
    angles; tau_ff (N, n): feedforward torque (Eq. 7); tip_desired (N, 2): the end-effector reference.
    metadata: the keys of the module docstring's table (see :func:`make_metadata`).
    """

    times: np.ndarray
    q_rd: np.ndarray
    q_rd_dot: np.ndarray
    q_rd_ddot: np.ndarray
    q_f: np.ndarray
    q_f_dot: np.ndarray
    q_f_ddot: np.ndarray
    y: np.ndarray
    tau_ff: np.ndarray
    tip_desired: np.ndarray
    metadata: dict = field(default_factory=dict)

    @property
    def t_start(self) -> float:
        return float(self.times[0])

    @property
    def t_end(self) -> float:
        return float(self.times[-1])

    @property
    def step(self) -> float:
        """Grid step h = (t_end - t_start) / (N - 1)."""
        return (self.t_end - self.t_start) / (len(self.times) - 1)

    @property
    def arm(self) -> ArmParameters:
        """The arm the trajectory was computed for (from the metadata)."""
        return ArmParameters.from_dict(self.metadata["arm"])

    def validate(self) -> None:
        """Raise :class:`TrajectoryFileError` unless metadata, shapes, finiteness and the time grid are valid."""
        arm = _check_metadata(self.metadata)
        _metadata_json(self.metadata)
        n, m = arm.n_links, arm.n_links * 2 * arm.n_elements
        times = self.times
        if not isinstance(times, np.ndarray) or times.ndim != 1 or len(times) < 2:
            shape = getattr(times, "shape", type(times).__name__)
            raise TrajectoryFileError(f"field times has shape {shape}, expected (N,) with N >= 2")
        N = len(times)
        columns = {"q_rd": n, "q_rd_dot": n, "q_rd_ddot": n, "q_f": m, "q_f_dot": m, "q_f_ddot": m, "y": n,
                   "tau_ff": n, "tip_desired": 2}
        for name in ARRAY_FIELDS:
            value = getattr(self, name)
            expected = (N,) if name == "times" else (N, columns[name])
            if not isinstance(value, np.ndarray) or value.shape != expected:
                shape = getattr(value, "shape", type(value).__name__)
                raise TrajectoryFileError(f"field {name} has shape {shape}, expected {expected} "
                                          f"(N = {N} samples, n = {n} links, m = {m} elastic coordinates)")
            if not np.issubdtype(value.dtype, np.floating):
                raise TrajectoryFileError(f"field {name} has dtype {value.dtype}, expected a float array")
            bad = np.argwhere(~np.isfinite(value))
            if len(bad):
                index = tuple(int(i) for i in bad[0])
                label = ", ".join(map(str, index))
                raise TrajectoryFileError(f"field {name} is not finite: {name}[{label}] = {float(value[index])!r} "
                                          f"(first non-finite entry)")
        self.check_time_grid()

    def check_time_grid(self) -> None:
        """Raise :class:`TrajectoryFileError` unless times is strictly increasing and uniform (within
        GRID_TOLERANCE of the step), which ``sample_index`` relies on."""
        times = np.asarray(self.times, float)
        N = len(times)
        steps = np.diff(times)
        if not np.all(steps > 0.0):
            k = int(np.argmin(steps > 0.0)) + 1
            raise TrajectoryFileError(f"field times is not strictly increasing: times[{k}] = "
                                      f"{float(times[k])!r} <= times[{k - 1}] = {float(times[k - 1])!r}")
        h = self.step
        deviation = np.abs(times - (times[0] + h * np.arange(N)))
        k = int(np.argmax(deviation))
        if deviation[k] > GRID_TOLERANCE * h:
            raise TrajectoryFileError(f"field times is not a uniform grid: times[{k}] = {float(times[k])!r} is "
                                      f"{deviation[k]:.3g} s off times[0] + {k} h (h = {h!r} s, tolerance "
                                      f"{GRID_TOLERANCE:g} h)")

    def sample_index(self, t: float) -> tuple[int, float]:
        """Grid interval of time t: (k, w) with t = times[k] + w h, 0 <= w < 1, by index arithmetic.

        Held outside the grid: (0, 0.0) before t_start, (N - 1, 0.0) after t_end. Within 1e-9 of a sample
        (the grid's own tolerance) t snaps to it, w = 0.0, so samples are reproduced exactly.
        """
        if not math.isfinite(t):
            raise ValueError(f"t = {t!r} must be a finite time (s)")
        return grid_index(self.t_start, self.step, len(self.times) - 1, float(t))

    def interpolate(self, t: float) -> dict[str, np.ndarray]:
        """References at time t: every array field but ``times``, linear between samples, held outside."""
        k, w = self.sample_index(t)
        references = {}
        for name in ARRAY_FIELDS[1:]:
            samples = getattr(self, name)
            references[name] = samples[k].copy() if w == 0.0 else (1.0 - w) * samples[k] + w * samples[k + 1]
        return references


@compiled_kernel
def grid_index(t_start, step, last, t):
    """(k, w) of time t on the uniform grid t_start + i step, i = 0 .. last: the arithmetic of
    ``Trajectory.sample_index``, compiled so the control loop's row blend uses the very same code."""
    s = (t - t_start) / step
    nearest = np.rint(s)  # half to even, like round()
    if abs(s - nearest) <= GRID_TOLERANCE:
        return min(max(int(nearest), 0), last), 0.0
    if s <= 0.0:
        return 0, 0.0
    if s >= last:
        return last, 0.0
    k = int(np.floor(s))
    return k, s - k


ARRAY_FIELDS = tuple(f.name for f in fields(Trajectory) if f.name != "metadata")
"""The array entries of a trajectory file, in field order (``times`` first)."""


def save_trajectory(trajectory: Trajectory, path: str | os.PathLike) -> None:
    """Validate ``trajectory`` and write it to ``path`` (exactly that name) atomically.

    The archive is written to a temporary file in the same directory, flushed to disk and moved over
    ``path`` with ``os.replace``: a crash or an invalid trajectory leaves any existing file untouched.
    """
    path = Path(path)
    try:
        trajectory.validate()
    except TrajectoryFileError as exc:
        raise TrajectoryFileError(f"not written: {exc.problem}", path) from None
    metadata = np.frombuffer(_metadata_json(trajectory.metadata).encode("utf-8"), dtype=np.uint8)
    _write_npz_atomically(path, metadata=metadata, **{name: getattr(trajectory, name) for name in ARRAY_FIELDS})


def _write_npz_atomically(path: Path, **arrays) -> None:
    """Compressed .npz at ``path``, written to a temporary file beside it and renamed: a reader never sees a
    partial file."""
    temp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}.tmp")
    try:
        with open(temp, "xb") as f:
            np.savez_compressed(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(temp, path)
    except BaseException:
        temp.unlink(missing_ok=True)
        raise


def _read_npz(path) -> dict:
    """The arrays of the .npz file at ``path`` (no pickles); TrajectoryFileError if it is not one."""
    if not os.path.isfile(path):
        raise TrajectoryFileError("file not found" if not os.path.exists(path) else "not a regular file", path)
    try:
        archive = np.load(path, allow_pickle=False)
        if not isinstance(archive, np.lib.npyio.NpzFile):
            raise ValueError(f"it holds a single {type(archive).__name__}")
        with archive:
            entries = {name: archive[name] for name in archive.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise TrajectoryFileError(f"not a valid .npz archive (corrupted or another format): {exc}", path) from None
    return entries


def _read_metadata(raw: np.ndarray, path) -> dict:
    """The JSON metadata entry (UTF-8 bytes stored as uint8)."""
    try:
        if raw.dtype != np.uint8 or raw.ndim != 1:
            raise ValueError(f"entry has dtype {raw.dtype} and shape {raw.shape}, expected UTF-8 bytes (uint8)")
        return json.loads(raw.tobytes().decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise TrajectoryFileError(f"metadata is not a UTF-8 JSON string: {exc}", path) from None


def load_trajectory(path: str | os.PathLike, expected_arm: ArmParameters | None = None) -> Trajectory:
    """Read and validate a trajectory file; raise :class:`TrajectoryFileError` on any problem.

    With ``expected_arm``, the file must have been computed for exactly those parameters (the caller's
    nominal model); otherwise the error lists every differing parameter with both values.
    """
    entries = _read_npz(path)
    missing = _missing(entries, ARRAY_FIELDS + ("metadata",))
    if missing:
        raise TrajectoryFileError(f"missing field(s): {', '.join(missing)}", path)
    metadata = _read_metadata(entries.pop("metadata"), path)
    trajectory = Trajectory(metadata=metadata, **{name: entries[name] for name in ARRAY_FIELDS})
    try:
        trajectory.validate()
    except TrajectoryFileError as exc:
        raise TrajectoryFileError(exc.problem, path) from None
    if expected_arm is not None and expected_arm.parameter_hash() != metadata["arm_hash"]:
        expected = expected_arm.to_dict()
        differences = [f"built for {key} = {value!r}, the model has {key} = {expected.get(key)!r}"
                       for key, value in trajectory.arm.to_dict().items() if expected.get(key) != value]
        raise TrajectoryFileError(f"computed for a different arm: {'; '.join(differences)}", path)
    return trajectory


# ------------------------------------------------------------------------------------------ payload families

FAMILY_FORMAT_VERSION = 1
FAMILY_KIND = "flexarm payload family"


def check_family(members, path=None) -> list[Trajectory]:
    """The members of a payload family sorted by payload; :class:`TrajectoryFileError` unless each is a valid
    trajectory, their payloads are distinct, and they share the time grid, the tip path and every other arm
    parameter (stage 1 of one arm and motion at several tip payloads)."""
    members = sorted(members, key=lambda tr: tr.arm.payload_mass)
    if not members:
        raise TrajectoryFileError("a payload family needs at least one member", path)
    for trajectory in members:
        try:
            trajectory.validate()
        except TrajectoryFileError as exc:
            raise TrajectoryFileError(f"member at {trajectory.metadata.get('arm', {}).get('payload_mass')!r} kg: "
                                      f"{exc.problem}", path) from None
    first = members[0]
    base = {**first.arm.to_dict(), "payload_mass": None}
    payloads = [tr.arm.payload_mass for tr in members]
    if len(set(payloads)) != len(payloads):
        raise TrajectoryFileError(f"payloads {payloads} kg are not distinct", path)
    for trajectory in members[1:]:
        label = f"member at {trajectory.arm.payload_mass!r} kg"
        other = {**trajectory.arm.to_dict(), "payload_mass": None}
        if other != base:
            differences = [key for key in base if base[key] != other.get(key)]
            raise TrajectoryFileError(f"{label} is for another arm than the member at {payloads[0]!r} kg "
                                      f"(differs in {', '.join(differences)}); members differ in payload_mass only",
                                      path)
        if trajectory.times.shape != first.times.shape or not np.array_equal(trajectory.times, first.times):
            raise TrajectoryFileError(f"{label} has another time grid than the member at {payloads[0]!r} kg", path)
        for key in ("circle", "path", "duration_s", "window_s"):
            if trajectory.metadata.get(key) != first.metadata.get(key):
                raise TrajectoryFileError(f"{label} has {key} = {trajectory.metadata.get(key)!r:.200}, the member "
                                          f"at {payloads[0]!r} kg {first.metadata.get(key)!r:.200}", path)
    return members


def save_family(members, path: str | os.PathLike) -> None:
    """Write stage-1 trajectories of one arm and motion at several payloads into one file, atomically.

    Family file (``FAMILY_FORMAT_VERSION`` = 1): a numpy ``.npz`` archive (no pickled objects) with P members
    sorted by payload, N samples each:

    ==========================  ==========  ================================================================
    entry                       shape       content
    ==========================  ==========  ================================================================
    payloads_kg                 (P,)        the members' tip payloads, strictly increasing (kg)
    times                       (N,)        the members' common uniform grid (s)
    every other array field     (P, N, w)   member p's field of the trajectory file format, stacked
    metadata                    (B,)        uint8 UTF-8 JSON: ``kind`` = FAMILY_KIND, ``format_version``,
                                            ``members``: the P members' metadata (trajectory file format)
    ==========================  ==========  ================================================================

    Loading rebuilds every member and validates it as a trajectory file (:func:`load_family`), then checks
    them as a family (:func:`check_family`)."""
    path = Path(path)
    try:
        members = check_family(members)
    except TrajectoryFileError as exc:
        raise TrajectoryFileError(f"not written: {exc.problem}", path) from None
    metadata = {"kind": FAMILY_KIND, "format_version": FAMILY_FORMAT_VERSION,
                "members": [tr.metadata for tr in members]}
    arrays = {name: np.stack([getattr(tr, name) for tr in members]) for name in ARRAY_FIELDS[1:]}
    arrays["times"] = members[0].times
    arrays["payloads_kg"] = np.array([tr.arm.payload_mass for tr in members], float)
    arrays["metadata"] = np.frombuffer(_metadata_json(metadata).encode("utf-8"), dtype=np.uint8)
    _write_npz_atomically(path, **arrays)


def load_family(path: str | os.PathLike, expected_arm: ArmParameters | None = None) -> list[Trajectory]:
    """Read and validate a payload-family file (:func:`save_family`); its members sorted by payload.

    With ``expected_arm``, the members must be for exactly that arm but for the payload (its payload_mass is
    ignored). Every problem raises one :class:`TrajectoryFileError` naming the file."""
    entries = _read_npz(path)
    missing = _missing(entries, ARRAY_FIELDS + ("payloads_kg", "metadata"))
    if missing:
        raise TrajectoryFileError(f"missing field(s) of a payload family: {', '.join(missing)}", path)
    metadata = _read_metadata(entries.pop("metadata"), path)
    if not isinstance(metadata, dict) or metadata.get("kind") != FAMILY_KIND:
        raise TrajectoryFileError(f"not a payload family (metadata kind must be {FAMILY_KIND!r})", path)
    version = metadata.get("format_version")
    if type(version) is not int or version != FAMILY_FORMAT_VERSION:
        raise TrajectoryFileError(f"family written with format version {version!r}, this flexarm reads version "
                                  f"{FAMILY_FORMAT_VERSION}", path)
    payloads, member_metadata = entries["payloads_kg"], metadata.get("members")
    P = len(member_metadata) if isinstance(member_metadata, list) else -1
    if payloads.ndim != 1 or payloads.shape[0] != P or P < 1:
        raise TrajectoryFileError(f"payloads_kg has shape {payloads.shape}, metadata members "
                                  f"{P if P >= 0 else 'is not a list'}: expected one payload per member", path)
    if not np.all(np.diff(payloads) > 0):
        raise TrajectoryFileError(f"payloads_kg = {payloads.tolist()} is not strictly increasing", path)
    members = []
    for p in range(P):
        fields_ = {"times": entries["times"]}
        for name in ARRAY_FIELDS[1:]:
            if entries[name].ndim < 1 or entries[name].shape[0] != P:
                raise TrajectoryFileError(f"field {name} has shape {entries[name].shape}, expected ({P}, N, ...)",
                                          path)
            fields_[name] = entries[name][p]
        members.append(Trajectory(metadata=member_metadata[p], **fields_))
    members = check_family(members, path)
    for p, trajectory in enumerate(members):
        if trajectory.arm.payload_mass != float(payloads[p]):
            raise TrajectoryFileError(f"payloads_kg[{p}] = {float(payloads[p])!r} is not its member's payload_mass "
                                      f"{trajectory.arm.payload_mass!r}", path)
    if expected_arm is not None:
        expected = {**expected_arm.to_dict(), "payload_mass": None}
        actual = {**members[0].arm.to_dict(), "payload_mass": None}
        if expected != actual:
            differences = [f"built for {key} = {value!r}, the model has {key} = {expected.get(key)!r}"
                           for key, value in actual.items() if expected.get(key) != value]
            raise TrajectoryFileError(f"family computed for a different arm: {'; '.join(differences)}", path)
    return members


__all__ = ["FORMAT_VERSION", "GRID_TOLERANCE", "ARRAY_FIELDS", "Trajectory", "TrajectoryFileError",
           "make_metadata", "save_trajectory", "load_trajectory", "FAMILY_FORMAT_VERSION", "FAMILY_KIND",
           "check_family", "save_family", "load_family"]
