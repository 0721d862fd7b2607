"""The serialised FMU state (``fmi2SerializeFMUstate`` / ``fmi2DeSerializeFMUstate``): a versioned binary format
of plain numbers and text, decoded without executing anything (no pickle, no eval, no object construction
from the bytes beyond floats, integers and strings).

Layout, all little-endian (format version 1)::

    offset size  field
    0      8     magic  b"FLXFMUST"
    8      2     format version, uint16 (= FORMAT_VERSION)
    10     16    role of the FMU that saved it ("plant", "controller"), ASCII, NUL padded
    26     40    GUID of the FMU that saved it (modelDescription.xml), ASCII, NUL padded
    66     4     payload length in bytes, uint32
    70     4     CRC-32 (zlib) of the payload, uint32
    74     ...   payload: records, one per named value, until the payload length is used up

    record: name length uint8, name (UTF-8), kind uint8, count uint32, data
      kind "d": count float64        kind "q": count int64        kind "?": count bytes 0/1
      kind "s": count bytes of UTF-8 text                         kind "n": None (count 0, no data)

A decoded :class:`SavedState` holds the role, the GUID and the records as {name: value}; ``problem`` says why
bytes were refused (then ``values`` is empty). What the names are and which kinds and sizes they must have is
the slave's business (it checks them before it changes anything, ``glue.FlexarmSlave.set_fmu_state``).
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

MAGIC = b"FLXFMUST"
FORMAT_VERSION = 1
HEADER = struct.Struct("<8sH16s40sII")
KIND_COUNT = struct.Struct("<1sI")  # what follows a record's name: its kind and count
MAX_PAYLOAD = 64 * 1024 * 1024  # bytes: far above any state of the bounded mesh, far below a host's memory
_ARRAYS = {b"d": np.dtype("<f8"), b"q": np.dtype("<i8"), b"?": np.dtype("u1")}


class SavedState:
    """One FMU state: {name: float64/int64/bool ndarray, str or None}, tagged with the FMU's role and GUID."""

    def __init__(self, role: str, guid: str, values: dict, problem: str | None = None):
        self.role, self.guid, self.values, self.problem = role, guid, values, problem


def encode(state: SavedState) -> bytes:
    parts = []
    for name, value in state.values.items():
        key = name.encode()
        if value is None:
            kind, count, data = b"n", 0, b""
        elif isinstance(value, str):
            data = value.encode()
            kind, count = b"s", len(data)
        else:
            array = np.asarray(value)
            kind = {"f": b"d", "i": b"q", "u": b"q", "b": b"?"}[array.dtype.kind]
            array = np.ascontiguousarray(array.ravel(), _ARRAYS[kind])
            count, data = array.size, array.tobytes()
        parts += [struct.pack("<B", len(key)), key, kind, struct.pack("<I", count), data]
    payload = b"".join(parts)
    return HEADER.pack(MAGIC, FORMAT_VERSION, state.role.encode(), state.guid.encode(), len(payload),
                       zlib.crc32(payload)) + payload


def decode(data: bytes, role: str) -> SavedState:
    """The state in ``data`` if it is a version-1 state of a ``role`` FMU, else one whose ``problem`` says why."""
    data = bytes(data)

    def refused(why):
        return SavedState(role, "", {}, f"{len(data)} bytes refused: {why}")

    if not data:
        return refused("empty (no state)")
    if len(data) < HEADER.size:
        if MAGIC.startswith(data[:len(MAGIC)]):
            return refused(f"truncated: shorter than the {HEADER.size}-byte header")
        return refused(f"not a flexarm FMU state (no {MAGIC.decode()} header)")
    magic, version, saved_role, guid, length, crc = HEADER.unpack_from(data)
    if magic != MAGIC:
        return refused(f"not a flexarm FMU state (no {MAGIC.decode()} header)")
    if version != FORMAT_VERSION:
        return refused(f"state format version {version}, this FMU reads version {FORMAT_VERSION}")
    saved_role, guid = _text(saved_role), _text(guid)
    if saved_role != role:
        return refused(f"saved by a {saved_role!r} FMU, this is the {role!r} FMU")
    payload = data[HEADER.size:]
    if len(payload) != length or length > MAX_PAYLOAD:
        return refused(f"truncated or extended: the header announces {length} payload bytes, {len(payload)} follow")
    if zlib.crc32(payload) != crc:
        return refused("checksum mismatch (corrupted bytes)")
    values, at = {}, 0
    try:
        while at < length:
            size = payload[at]
            name = payload[at + 1:at + 1 + size].decode()
            kind, count = KIND_COUNT.unpack_from(payload, at + 1 + size)
            at += 1 + size + KIND_COUNT.size
            if kind == b"n":
                value = None
            elif kind == b"s":
                value = payload[at:at + count].decode()
                at += count
            elif kind in _ARRAYS:
                nbytes = count * _ARRAYS[kind].itemsize
                if at + nbytes > length:
                    raise ValueError(f"record {name!r} runs past the payload")
                value = np.frombuffer(payload, _ARRAYS[kind], count, at).copy()
                value = value.astype(bool) if kind == b"?" else value
                at += nbytes
            else:
                raise ValueError(f"record {name!r} has unknown kind {kind!r}")
            if at > length or name in values:
                raise ValueError(f"record {name!r} malformed")
            values[name] = value
    except (ValueError, IndexError, struct.error, UnicodeDecodeError) as exc:
        return refused(f"malformed payload: {exc}")
    return SavedState(saved_role, guid, values)


def _text(field: bytes) -> str:
    return field.rstrip(b"\0").decode("ascii", "replace")
