"""The stage-1 trajectories a controller FMU bakes in: computed once per arm and tip path and cached, or a file.

The cache file is ``<cache>/trajectory-<key>.npz``, key = SHA-256 of the nominal arm's, the tip path's and the
stage-1 settings' parameters and of the library modules stage 1 runs (``flexarm.inversion`` and what it imports:
an edited integrator or model must not reuse a trajectory other sources computed), rewritten as a reproducible zip
(``np.savez`` stamps the current time) so that the FMU built from it is byte-identical on every build. The payload
family (``payload_family``) caches each member so, and the family file under the key of its members' keys.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import asdict
from pathlib import Path

from flexarm.inversion import InversionSettings, build_trajectory
from flexarm.params import ArmParameters
from flexarm.paths import summary
from flexarm.reference import CircleTrajectory
from flexarm.trajectory import load_trajectory, save_family, save_trajectory

from .archive import read_zip, write_zip
from .sources import LIBRARY, files_hash, package_dirs, subpackage_files

log = logging.getLogger(__name__)


def _stage1_sources_hash() -> str:
    """SHA-256 of the flexarm modules ``build_trajectory`` runs: the flexarm.inversion package and its imports."""
    library_dir = package_dirs()[LIBRARY]
    return files_hash(subpackage_files("inversion", library_dir), library_dir)


def stage1_cache_key(nominal: ArmParameters, path, settings: InversionSettings) -> str:
    """The cache key of stage 1 for these inputs (``path``: the circle or a path of ``flexarm.paths``) with the
    current library sources."""
    motion = ({"circle": asdict(path)} if isinstance(path, CircleTrajectory)
              else {"path": {**path.describe(), "duration": path.duration}})
    return hashlib.sha256(json.dumps({"arm": nominal.to_dict(), **motion,
                                      "settings": asdict(settings), "sources": _stage1_sources_hash()},
                                     sort_keys=True).encode()).hexdigest()[:16]


def stage1_trajectory(nominal: ArmParameters, tip_path, cache_dir: Path,
                      settings: InversionSettings | None = None) -> Path:
    """The file of ``flexarm.inversion.build_trajectory(nominal, tip_path, settings=settings)``, computed if not
    cached yet."""
    settings = settings or InversionSettings()
    path = Path(cache_dir) / f"trajectory-{stage1_cache_key(nominal, tip_path, settings)}.npz"
    if path.is_file():
        log.info("stage 1: %d-link arm (%s), %s, T = %g s, %g kg: from the cache %s", nominal.n_links,
                 nominal.geometry, summary(tip_path), tip_path.duration, nominal.payload_mass, path.parent)
    else:
        log.info("stage 1: %d-link arm (%s), %s, T = %g s, %g kg: stable inversion", nominal.n_links,
                 nominal.geometry, summary(tip_path), tip_path.duration, nominal.payload_mass)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.npz")
        save_trajectory(build_trajectory(nominal, tip_path, settings=settings), tmp)
        write_zip(tmp, read_zip(tmp))
        os.replace(tmp, path)
    return path


DEFAULT_PAYLOADS = (0.0, 2.5, 5.0)
"""kg: the default payload family. Linear interpolation on this grid moves the closed-loop tip by <= 1.7 um
against the exact stage-1 solution between grid points (measured at 1, 1.25, 3.5 and 3.75 kg,
tests/test_payload.py), 60 times within the 0.1 mm budget; each member adds ~5 MB to the controller FMU."""


def payload_family(nominal: ArmParameters, tip_path, cache_dir: Path, payloads=DEFAULT_PAYLOADS,
                   settings: InversionSettings | None = None) -> Path:
    """The family file (``flexarm.trajectory.save_family``) of the stage-1 solutions of ``nominal`` carrying
    each of ``payloads`` (kg) except its own payload, whose trajectory is the controller's ``trajectory.npz``."""
    members = sorted({float(m) for m in payloads} - {float(nominal.payload_mass)})
    if any(not m >= 0.0 for m in members):
        raise ValueError(f"payloads {list(payloads)} kg must be finite numbers >= 0")
    paths = [stage1_trajectory(nominal.replace(payload_mass=m), tip_path, cache_dir, settings) for m in members]
    key = hashlib.sha256(json.dumps([p.name for p in paths]).encode()).hexdigest()[:16]
    path = Path(cache_dir) / f"family-{key}.npz"
    if not path.is_file():
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.npz")
        save_family([load_trajectory(p) for p in paths], tmp)
        write_zip(tmp, read_zip(tmp))
        os.replace(tmp, path)
    return path
