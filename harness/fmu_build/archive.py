"""Reproducible zip archives (the FMUs, the cached trajectory) and the FMUs' content-derived GUID.

The same entries always give the same bytes: entries sorted by name, a fixed date, fixed modes (0755 for
shared libraries and programs in a bin/ folder, 0644 otherwise), deflated. The GUID is a UUID made of the SHA-256 of the entries, so an
FMU's GUID changes exactly when its content does.
"""

from __future__ import annotations

import hashlib
import os
import uuid
import zipfile
from pathlib import Path

FIXED_DATE = (1980, 1, 1, 0, 0, 0)


def read_zip(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as z:
        return {i.filename: z.read(i.filename) for i in z.infolist() if not i.is_dir()}


def write_zip(path: Path, entries: dict[str, bytes]) -> None:
    """Write ``entries`` {name: bytes} reproducibly to ``path`` (atomically: a temporary file replaced)."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, FIXED_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = (0o755 if name.endswith(".so") or "/bin/" in name else 0o644) << 16
            z.writestr(info, entries[name])
    os.replace(tmp, path)


def content_guid(entries: dict[str, bytes], ignore=lambda name: False) -> str:
    """``{uuid}`` from the SHA-256 of the entries' names and contents (entries for which ``ignore`` is true
    are left out)."""
    h = hashlib.sha256()
    for name in sorted(entries):
        if not ignore(name):
            h.update(name.encode() + b"\0" + hashlib.sha256(entries[name]).digest())
    return "{" + str(uuid.UUID(bytes=h.digest()[:16], version=5)) + "}"
