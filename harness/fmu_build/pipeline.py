"""The build itself: ``build_fmus`` (the plant and controller FMUs, FMI 2.0 or 3.0) and ``build_all`` (everything
``flexarm build`` writes), each step a module of this package (see its docstring)."""

from __future__ import annotations

import contextlib
import logging
import shutil
import site
import sys
import tempfile
import time
from importlib.metadata import version
from pathlib import Path

# imported with the package (see harness/fmu_build/__init__.py)
from pythonfmu.builder import FmuBuilder

from flexarm.params import PAPER_ARM, ArmParameters
from flexarm.paths import path_from_metadata
from flexarm.paths import summary as path_summary
from flexarm.reference import CircleTrajectory
from flexarm.trajectory import load_trajectory
from flexarm_fmu.interface import COMPONENTS, ROLES

from . import aot, fmi3_fmus, numba_cache
from .archive import content_guid, read_zip, write_zip
from .documentation import documentation
from .model_description import PLACEHOLDER_GUID, complete
from .portable import make_portable
from .shim import install_shim
from .sources import LIBRARY, library_version, package_dirs
from .staging import stage
from .trajectories import DEFAULT_PAYLOADS, payload_family, stage1_trajectory

log = logging.getLogger(__name__)

STEP_SIZE = 1e-3  # s: the FMUs' DefaultExperiment step, the communication step the controller is designed for
# The plant FMU's default link kinematics: with foreshortening, so that a plant meant to test the controller does
# not share the linear model's error on fast motions. Stage 1 inverts the same geometry by default, so the default
# build tracks at the model-match level; the paper's linear model is ``geometry="linear"`` for either.
PLANT_GEOMETRY = "quadratic"
# binaries/<platform> an FMU ships: those a test runs (fmpy, libcosim, the C host on Linux x86-64). pythonfmu
# also writes win64, without the libpython shim and run by no test here, so it is left out.
PLATFORMS = ("linux64",)


def build_fmus(out_dir, nominal: ArmParameters | None = None, circle: CircleTrajectory | None = None, *,
               more_paths=(), trajectory=None, plant_arm: ArmParameters | None = None, cache_dir=None,
               library_dir=None, which=ROLES, shim: bool = True, settings=None, fmi: int = 2,
               payloads=DEFAULT_PAYLOADS, portable: bool = False) -> dict:
    """Build FlexArmPlant.fmu and RobustController.fmu into ``out_dir``.

    The controller bakes in the stage-1 trajectory of ``nominal`` (default ``PAPER_ARM`` without payload, with
    the plant's default geometry ``PLANT_GEOMETRY``)
    along ``circle`` (default ``CircleTrajectory()``), or the trajectory file ``trajectory`` (its arm is then
    the nominal model); then one more trajectory of the same arm along each of ``more_paths`` (tip paths of
    ``flexarm.paths``), selected by the controller's ``trajectory_index`` 1, 2, ... (0 is the first).
    ``plant_arm``: the plant FMU's default parameters (default: the nominal arm with the plant's default
    geometry, ``PLANT_GEOMETRY``); it starts at rest at the trajectory's first joint angles. ``cache_dir``
    (default ``out_dir/cache``) keeps the trajectory and the compiled kernels between builds; ``library_dir``:
    the flexarm sources to vendor (default: the installed package); ``settings``: the stage-1
    ``InversionSettings`` (default ones);
    ``fmi``: 2, or 3 for the FMI 3.0 versions (``harness.fmu_build.fmi3_fmus``; they reuse the kernels an FMI 2.0 build
    of the same sources compiled into ``cache_dir``);
    ``payloads`` (kg): the payload family the controller schedules its feedforward on (``flexarm.payload``),
    stage 1 solved for each and each path (none with a given trajectory file, for it or the paths); ``portable``: each
    FMU carries the Python it runs on and runs it out of the host's process (``harness.fmu_build.portable``).

    Returns {"plant": {...}, "controller": {...}, "trajectory": path, "payload_family": path or None,
    "more": [(trajectory path, payload family path or None), ...] of ``more_paths``, "seconds": s}, each FMU's
    entry with path, guid, package (the vendored library's name), seconds and warm_seconds (numba)."""
    start = time.perf_counter()
    out_dir = Path(out_dir)
    cache_dir = Path(cache_dir) if cache_dir else out_dir / "cache"
    family = None
    file_given = trajectory is not None  # a trajectory file brings no payload family: nor do the paths beside it
    if trajectory is None:
        nominal = nominal or PAPER_ARM.replace(payload_mass=0.0, geometry=PLANT_GEOMETRY)
        trajectory = stage1_trajectory(nominal, circle or CircleTrajectory(), cache_dir, settings)
        if set(map(float, payloads)) - {float(nominal.payload_mass)}:
            family = payload_family(nominal, circle or CircleTrajectory(), cache_dir, payloads, settings)
    elif nominal is not None or circle is not None:
        raise ValueError("give either a trajectory file or the arm and circle to compute one, not both")
    trajectory = Path(trajectory)
    loaded = load_trajectory(trajectory)
    nominal = loaded.arm
    more = []
    for path in more_paths:
        member = stage1_trajectory(nominal, path, cache_dir, settings)
        others = set() if file_given else set(map(float, payloads)) - {float(nominal.payload_mass)}
        more.append((member, payload_family(nominal, path, cache_dir, payloads, settings) if others else None))
    plant_arm = plant_arm or nominal.replace(geometry=PLANT_GEOMETRY)
    if plant_arm.n_elements < 1:
        raise ValueError(f"the plant FMU needs n_elements >= 1 (the plant arm has {plant_arm.n_elements})")
    if plant_arm.n_links != nominal.n_links:
        raise ValueError(f"the plant arm has {plant_arm.n_links} links, the trajectory's {nominal.n_links}")
    dirs = package_dirs(library_dir)
    config = {"start_time": loaded.t_start, "stop_time": loaded.t_end, "step_size": STEP_SIZE,
              "q0": [float(v) for v in loaded.q_rd[0]], "duration_s": loaded.metadata["duration_s"],
              "flexarm_version": library_version(dirs[LIBRARY]), "arm": plant_arm.to_dict()}
    baked = [(trajectory, family), *more]
    extra = {"plant": {}, "controller": {"nominal_arm": nominal.to_dict(), "trajectory": "trajectory.npz",
                                         "payload_family": "payload_family.npz" if family else None,
                                         "trajectories": [_baked_entry(k, *files) for k, files in enumerate(baked)]}}
    result = {"trajectory": trajectory, "payload_family": family, "more": more}
    for role in which:
        result[role] = _build_one(role, out_dir, {**config, **extra[role]}, dirs, cache_dir,
                                  baked if role == "controller" else None, shim, fmi, portable)
    result["seconds"] = time.perf_counter() - start
    return result


def build_all(out_dir, nominal: ArmParameters | None = None, circle: CircleTrajectory | None = None, *,
              more_paths=(), trajectory=None, plant_arm: ArmParameters | None = None, cache_dir=None, settings=None,
              payloads=DEFAULT_PAYLOADS, portable: bool = False) -> dict:
    """What ``flexarm build`` writes into ``out_dir``: both FMUs (``build_fmus``, same arguments), their FMI 3.0
    versions in ``out_dir/fmi3``, the SSP ``FlexArmLoop.ssp`` and ``FlexArmLoop.fmu``, all of one build.

    Returns {"fmi2": build_fmus' result, "fmi3": the same for FMI 3.0, "ssp": path, "loop": path, "seconds"}."""
    from ..ssp import write_ssp
    from .loop_fmu import build_loop_fmu

    start = time.perf_counter()
    out_dir = Path(out_dir)
    cache_dir = Path(cache_dir) if cache_dir else out_dir / "cache"
    common = dict(trajectory=trajectory, plant_arm=plant_arm, cache_dir=cache_dir, portable=portable,
                  more_paths=more_paths, settings=settings, payloads=payloads)
    if trajectory is None:
        common.update(nominal=nominal, circle=circle)
    # the FMI 3.0 build after the FMI 2.0 one: it reuses its compiled kernels and trajectories from the cache
    fmi2 = build_fmus(out_dir, **common)
    fmi3 = build_fmus(out_dir / "fmi3", **common, fmi=3)
    log.info("SSP and FlexArmLoop.fmu")
    ssp = write_ssp(fmi2["plant"]["path"], fmi2["controller"]["path"], out_dir / "FlexArmLoop.ssp")
    n_links = len(load_trajectory(fmi2["trajectory"]).arm.lengths)
    loop = build_loop_fmu(out_dir, fmi2["plant"]["path"], fmi2["controller"]["path"], n_links, STEP_SIZE, PLATFORMS)
    return {"fmi2": fmi2, "fmi3": fmi3, "ssp": Path(ssp), "loop": Path(loop), "seconds": time.perf_counter() - start}


def _baked_entry(index: int, trajectory: Path, family: Path | None) -> dict:
    """The controller's record of baked trajectory ``index``: its resource files and, for the documentation and
    for a master that selects it, the path, its window and where the arm starts."""
    loaded = load_trajectory(trajectory)
    suffix = f"_{index}" if index else ""
    metadata = loaded.metadata
    return {"trajectory": f"trajectory{suffix}.npz",
            "payload_family": f"payload_family{suffix}.npz" if family else None,
            "path": path_summary(path_from_metadata(metadata)), "duration_s": metadata["duration_s"],
            "window_s": [loaded.t_start, loaded.t_end], "q0": [float(v) for v in loaded.q_rd[0]]}


def _trajectory_list(entries: list[dict]) -> str:
    """The baked trajectories in words, for the controller's documentation and model description."""
    return " ".join(f"trajectory_index = {k}: {e['path']} in T = {e['duration_s']:g} s (window [{e['window_s'][0]:g}, "
                    f"{e['window_s'][1]:g}] s; the plant starts at q0 = ({', '.join(f'{v:.6g}' for v in e['q0'])}) "
                    f"rad)." for k, e in enumerate(entries))


def _build_one(role: str, out_dir: Path, config: dict, dirs: dict, cache_dir: Path, trajectories: list | None,
               shim: bool, fmi: int = 2, portable: bool = False) -> dict:
    start = time.perf_counter()
    n_links = len(config["arm"]["lengths"])
    log.info("FMU: %s (FMI %d.0%s)", COMPONENTS[role].fmu_name, fmi, ", portable" if portable else "")
    with tempfile.TemporaryDirectory(prefix=f"flexarm_fmu_{role}_") as tmp:
        staging = Path(tmp) / "resources"
        staging.mkdir()
        staged = stage(role, staging, dirs, config)
        files = list(staged["files"])
        for (trajectory, family), entry in zip(trajectories or (), config.get("trajectories", ())):
            files.append(Path(shutil.copyfile(trajectory, staging / entry["trajectory"])))
            if family is not None:
                files.append(Path(shutil.copyfile(family, staging / entry["payload_family"])))
        files += _host_requirements(staging, portable)
        built_from = (f"Built from flexarm {config['flexarm_version']}, vendored as {staged['library']}; "
                      f"trajectory window [{config['start_time']}, {config['stop_time']}] s, "
                      f"{n_links} links, n_elements = {config['arm']['n_elements']}.")
        if trajectories is not None:
            built_from += (f" {len(trajectories)} baked trajectories, selected by the Integer parameter "
                           f"trajectory_index before initialisation: {_trajectory_list(config['trajectories'])}")
        if fmi == 3:
            files += fmi3_fmus.prepare(staging, staged, dirs, cache_dir)
            imported = aot.install(staging, staged, cache_dir, warm=False) if portable else None
            files = [f for f in files if f.exists()]  # prepare moved the FMU package to its FMI 3.0 name
            with _importing_from(staging, staged):
                built = fmi3_fmus.package(role, staging, staged, files, Path(tmp), out_dir, n_links, built_from, shim,
                                     imported, cache_dir)
            return {**built, "seconds": time.perf_counter() - start, "warm_seconds": 0.0}
        signatures = aot.signatures_file(staged, cache_dir) if portable else None
        warm_seconds = numba_cache.warm(staging, staged, cache_dir, signatures_file=signatures)
        imported = aot.install(staging, staged, cache_dir) if portable else None
        with _importing_from(staging, staged):
            fmu = FmuBuilder.build_FMU(staged["script"], dest=Path(tmp) / "out", project_files=files,
                                       canGetAndSetFMUstate=True, canSerializeFMUstate=True)
        entries = read_zip(fmu)
        identifier = COMPONENTS[role].model_identifier
        md = complete(entries["modelDescription.xml"], role, n_links)
        shimmed = (shim or portable) and install_shim(entries, identifier, "linux64", 2, Path(tmp), portable)
        if portable:
            make_portable(entries, identifier, imported, cache_dir, Path(tmp))
        entries["documentation/index.html"] = documentation(md, role, n_links, built_from, shimmed, portable)
        for f in [] if portable else numba_cache.compiled(staging, staged):  # portable: no numba to read them
            entries[f"resources/{staged['library']}/__pycache__/{f.name}"] = f.read_bytes()
        for name in [n for n in entries if n.startswith("binaries/") and n.split("/")[1] not in PLATFORMS]:
            del entries[name]
        # the compiled kernels are derived data (LLVM output is not byte-stable): left out of the GUID
        entries["modelDescription.xml"] = md
        guid = content_guid(entries, ignore=aot.compiled_kernels)
        entries["modelDescription.xml"] = md.replace(PLACEHOLDER_GUID.encode(), guid.encode())
        out_dir.mkdir(parents=True, exist_ok=True)
        target = out_dir / COMPONENTS[role].fmu_name
        write_zip(target, entries)
    return {"path": target, "guid": guid, "package": staged["library"], "seconds": time.perf_counter() - start,
            "warm_seconds": warm_seconds}


def _host_requirements(staging: Path, portable: bool = False) -> list[Path]:
    """What a host needs besides the FMU: the runtime packages and (lean FMUs) where the building interpreter had
    them."""
    requirements = staging / "requirements.txt"
    # a portable FMU's kernels are compiled ahead of time (harness.fmu_build.aot): it needs no numba
    carried = "carried in resources/runtime/python" if portable else "pythonfmu is bundled in resources/"
    packages = ("numpy", "scipy") if portable else ("numpy", "scipy", "numba")
    requirements.write_text(f"# runtime requirements of the vendored flexarm ({carried})\n"
                            + "".join(f"{p}=={version(p)}\n" for p in packages))
    if portable:
        return [requirements]
    site_dirs = staging / "site_dirs.txt"
    site_dirs.write_text(f"{sys.version_info[0]}.{sys.version_info[1]}\n" + "\n".join(site.getsitepackages()) + "\n")
    return [requirements, site_dirs]


@contextlib.contextmanager
def _importing_from(staging: Path, staged: dict):
    """pythonfmu's builder imports the staged entry module in this process: afterwards, forget the staged
    modules and the staging directory again."""
    try:
        yield
    finally:
        while str(staging) in sys.path:
            sys.path.remove(str(staging))
        for name in list(sys.modules):
            if any(name == prefix or name.startswith(prefix + ".")
                   for prefix in (staged["entry"], staged["library"], staged["fmu"])):
                del sys.modules[name]
