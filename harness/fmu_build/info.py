"""What a built FMU was built from: its ``resources/build.json`` (arm, trajectory window, the controller's
nominal arm), read from the archive without unzipping it."""

from __future__ import annotations

import json
import zipfile


def build_config(fmu_path) -> dict:
    """The build configuration of an FMU of this project; ValueError for any other file."""
    try:
        with zipfile.ZipFile(fmu_path) as archive:
            return json.loads(archive.read("resources/build.json"))
    except (OSError, zipfile.BadZipFile, KeyError, json.JSONDecodeError) as exc:
        raise ValueError(f"{fmu_path}: not an FMU built by flexarm build ({exc})") from None
