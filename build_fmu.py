"""Build the plant and controller FMUs (FMI 2.0 co-simulation, pythonfmu 0.7.0).

Usage: python build_fmu.py [--out DIR] [--duration T] [--elements N] [--payload KG]
writes DIR/FlexArmPlant.fmu, DIR/RobustController.fmu and DIR/FlexArmLoop.ssp (default dist/).

What a build does, per FMU:
1. stage the slave script, flexarm and fmi_glue under names unique per FMU and per source version
   (``flexarm_plant_<h8>``, ``fmi_glue_plant_<h8'>``, ``flexarm_plant_fmu_<h8'>.py``; h = sha256 of the flexarm
   sources, h' = of flexarm + fmu_src), imports in the slave rewritten; build settings (arm, q0, window)
   injected into the script's ``BUILD_CONFIG``;
2. give the vendored sources a fixed mtime and warm numba on the vendored copy in a subprocess, so its
   ``__pycache__`` holds the compiled kernels (shipped in the FMU; the slave pins the mtime again after
   extraction so numba reuses them); the warmed cache is kept in ``dist/cache/numba/<package>``;
3. stage-1 trajectory (controller only): ``flexarm.inversion.build_trajectory`` for the nominal arm, cached
   in ``dist/cache/trajectory-<arm hash>-<T>.npz``, shipped as ``resources/trajectory.npz``;
4. ``pythonfmu`` build, then post-processing: units (from the ``[unit]`` suffix of each description) and
   UnitDefinitions, ModelStructure (Outputs dependencies, InitialUnknowns), schema order, the libpython
   shim as ``binaries/linux64/<id>.so`` (the real wrapper renamed ``<id>.pythonfmu.so``), documentation,
   GUID from the content, reproducible zip (sorted entries, fixed dates and modes).
"""

from __future__ import annotations

import argparse
import hashlib
import html
import io
import json
import os
import re
import shutil
import site
import subprocess
import sys
import sysconfig
import tempfile
import time
import uuid
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

ROOT = Path(__file__).resolve().parent
FMU_SRC = ROOT / "fmu_src"
FLEXARM_DIR = ROOT / "flexarm"
DEFAULT_CACHE = ROOT / "dist" / "cache"
FIXED_DATE = (1980, 1, 1, 0, 0, 0)
FIXED_MTIME = 315532800  # must equal fmi_glue.FIXED_MTIME
STEP_SIZE = 1e-3
# flexarm modules the FMUs never import (command line, plots, benchmarks): not vendored, not hashed, so
# editing them changes neither the FMUs nor their vendored package names
EXCLUDED = ("cli.py", "plots.py", "bench.py")
PLACEHOLDER_GUID = "{00000000-0000-0000-0000-000000000000}"
MD_ORDER = ["CoSimulation", "ModelExchange", "UnitDefinitions", "TypeDefinitions", "LogCategories",
            "DefaultExperiment", "VendorAnnotations", "ModelVariables", "ModelStructure"]
PAPER_REFERENCE = ("Stable-inversion robust control of planar flexible-link manipulators: stage 1 (stable "
                   "inversion, Eqs. 1-7) and stage 2 (robust law Eq. 8, gains Eq. 30); arm of Table 1.")

ROLES = {
    "plant": dict(script="flexarm_plant_fmu.py", cls="FlexArmPlant"),
    "controller": dict(script="robust_controller_fmu.py", cls="RobustController"),
}


# ------------------------------------------------------------------------------------------- hashing
def _tree_hash(*dirs: Path, suffixes=(".py", ".c", ".h")) -> str:
    h = hashlib.sha256()
    for d in dirs:
        for f in sorted(p for p in d.rglob("*") if p.is_file() and p.suffix in suffixes
                        and "__pycache__" not in p.parts and p.name not in EXCLUDED):
            h.update(f"{d.name}/{f.relative_to(d).as_posix()}".encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


# ------------------------------------------------------------------------------------------- vendoring
def _rewrite_imports(text: str, renames: dict[str, str]) -> str:
    for old, new in renames.items():
        text = re.sub(rf"^(\s*)import {old}(\s+as\s)", rf"\1import {new}\2", text, flags=re.M)
        text = re.sub(rf"^(\s*)import {old}(?=\s*(#|$))", rf"\1import {new} as {old}", text, flags=re.M)
        text = re.sub(rf"^(\s*)import {old}\.", rf"\1import {new}.", text, flags=re.M)
        text = re.sub(rf"^(\s*)from {old}(\s|\.)", rf"\1from {new}\2", text, flags=re.M)
    return text


def _stage(role: str, staging: Path, flexarm_dir: Path, config: dict, lib_hash: str, src_hash: str) -> dict:
    tag = "plant" if role == "plant" else "ctrl"
    pkg = f"flexarm_{tag}_{lib_hash[:8]}"
    glue = f"fmi_glue_{tag}_{src_hash[:8]}"
    script = f"{Path(ROLES[role]['script']).stem}_{src_hash[:8]}.py"
    renames = {"flexarm": pkg, "fmi_glue": glue}
    shutil.copytree(flexarm_dir, staging / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", *EXCLUDED))
    for f in (staging / pkg).rglob("*.py"):
        f.write_text(_rewrite_imports(f.read_text(), {"flexarm": pkg}))
    (staging / f"{glue}.py").write_text((FMU_SRC / "fmi_glue.py").read_text())
    text = (FMU_SRC / ROLES[role]["script"]).read_text()
    marker = "BUILD_CONFIG = {}  # filled in by build_fmu.py"
    if marker not in text:
        raise RuntimeError(f"{ROLES[role]['script']}: BUILD_CONFIG marker line missing")
    config = {**config, "package": pkg}
    text = text.replace(marker, "BUILD_CONFIG = " + repr(config) + "  # written by build_fmu.py")
    (staging / script).write_text(_rewrite_imports(text, renames))
    for f in list((staging / pkg).rglob("*.py")) + [staging / f"{glue}.py", staging / script]:
        os.utime(f, (FIXED_MTIME, FIXED_MTIME))
    return dict(pkg=pkg, glue=glue, script=staging / script, config=config)


_WARM = r"""
import importlib, json, sys, time
import numpy as np
staging, pkg, cfg = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
sys.path.insert(0, staging)
t = time.perf_counter()
fa = importlib.import_module(pkg)
model_mod = importlib.import_module(pkg + ".model")
integ = importlib.import_module(pkg + ".integrator")
control = importlib.import_module(pkg + ".control")
traj_mod = importlib.import_module(pkg + ".trajectory")
arm = fa.ArmParameters.from_dict(cfg["arm"])
model = model_mod.build_model(arm)
st = integ.initial_state(model, np.array(cfg["q0"], float), time=cfg["start_time"])
for k in range(3):
    st = integ.advance(model, st, np.array([1.0, -1.0, 0.5]) * (k + 1), 1e-3)
model_mod.tip_position(model, st.q); model_mod.modified_joint_angles(model, st.q)
model_mod.tip_deflections(model, st.q); model_mod.dynamics_terms(model, st.q, st.qd)
if cfg.get("trajectory_path"):
    nominal = fa.ArmParameters.from_dict(cfg["nominal_arm"])
    tr = traj_mod.load_trajectory(cfg["trajectory_path"], expected_arm=nominal)
    ref = control.TrajectoryInterpolator(tr)
    nm = model_mod.build_model(nominal)
    control.control_terms(nm, ref, control.ControllerSettings(), tr.t_start + 0.3, tr.q_rd[0], tr.q_rd_dot[0],
                          lead=5e-4)
print(f"warm {pkg}: {time.perf_counter() - t:.2f} s")
"""


def _warm_numba(staging: Path, pkg: str, config: dict, cache_dir: Path, trajectory_path: Path | None) -> float:
    """Compile the vendored kernels into staging/pkg/__pycache__ (restored from / saved to cache_dir)."""
    t = time.perf_counter()
    pyc = staging / pkg / "__pycache__"
    saved = cache_dir / "numba" / pkg
    if saved.is_dir():
        shutil.copytree(saved, pyc, dirs_exist_ok=True)
    cfg = {**config, "trajectory_path": str(trajectory_path) if trajectory_path else None}
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    subprocess.run([sys.executable, "-c", _WARM, str(staging), pkg, json.dumps(cfg)], check=True, env=env,
                   cwd=str(staging), capture_output=True, text=True)
    saved.mkdir(parents=True, exist_ok=True)
    for f in pyc.iterdir():
        if f.suffix in (".nbi", ".nbc") and not (saved / f.name).exists():
            shutil.copy2(f, saved / f.name)
    return time.perf_counter() - t


# ------------------------------------------------------------------------------------------- trajectory
def _reproducible_npz(path: Path) -> None:
    """Rewrite an .npz with fixed entry dates (np.savez stamps the current time)."""
    with zipfile.ZipFile(path) as z:
        entries = [(i.filename, z.read(i.filename)) for i in z.infolist()]
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in entries:
            zi = zipfile.ZipInfo(name, FIXED_DATE)
            zi.compress_type = zipfile.ZIP_DEFLATED
            zi.external_attr = 0o644 << 16
            z.writestr(zi, data)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)


def trajectory_file(nominal, duration: float, cache_dir: Path) -> Path:
    """The stage-1 trajectory for ``nominal`` and circle duration T, built once and cached."""
    from flexarm.inversion import build_trajectory
    from flexarm.reference import CircleTrajectory
    from flexarm.trajectory import save_trajectory

    cache_dir.mkdir(parents=True, exist_ok=True)
    path = cache_dir / f"trajectory-{nominal.parameter_hash()[:16]}-{duration!r}.npz"
    if not path.is_file():
        traj = build_trajectory(nominal, CircleTrajectory(duration=duration))
        tmp = path.with_name(path.name + f".{os.getpid()}.npz")
        save_trajectory(traj, tmp)
        _reproducible_npz(tmp)
        os.replace(tmp, path)
    return path


# ------------------------------------------------------------------------------------------- shim
def compile_shim(out: Path) -> Path | None:
    """The libpython-loading binaries/linux64/<id>.so; None if gcc is not available."""
    gcc = shutil.which("gcc")
    if gcc is None:
        return None
    libdir = sysconfig.get_config_var("LIBDIR")
    ldlib = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY")
    shim = FMU_SRC / "shim"
    cmd = [gcc, "-shared", "-fPIC", "-O2", "-o", str(out), str(shim / "fmu_shim.c"),
           f'-DLIBPYTHON_PATH="{Path(libdir) / ldlib}"', f'-DLIBPYTHON_SONAME="{ldlib}"',
           f'-DPYTHONHOME_DEFAULT="{sys.base_prefix}"', "-ldl", "-Wl,-z,nodelete", f"-I{shim}"]
    subprocess.run(cmd, check=True, capture_output=True)
    return out


# ------------------------------------------------------------------------------------------- post-process
_UNIT_RE = re.compile(r"\s\[([^\[\]]+)\]$")


def _rewrite_md(md: bytes, deps: dict, stop_time: float) -> tuple[bytes, list[dict]]:
    root = ET.fromstring(md)
    root.attrib.pop("generationDateAndTime", None)
    root.set("guid", PLACEHOLDER_GUID)
    root.set("generationTool", "pythonfmu 0.7.0 + flexarm-fmu build_fmu.py")
    mv = root.find("ModelVariables")
    svs = list(mv)
    index = {sv.get("name"): i + 1 for i, sv in enumerate(svs)}
    used, table = set(), []
    for sv in svs:
        desc = sv.get("description", "")
        m = _UNIT_RE.search(desc)
        unit = m.group(1) if m else ""
        typ = next(iter(sv))
        if unit and typ.tag == "Real":
            typ.set("unit", unit)
            used.add(unit)
        table.append(dict(name=sv.get("name"), causality=sv.get("causality", "local"),
                          variability=sv.get("variability", "continuous"), type=typ.tag, unit=unit,
                          start=typ.get("start", ""), description=_UNIT_RE.sub("", desc)))
    old = root.find("UnitDefinitions")
    if old is not None:
        root.remove(old)
    if used:
        ud = ET.Element("UnitDefinitions")
        for u in sorted(used):
            ET.SubElement(ud, "Unit", name=u)
        root.append(ud)
    de = root.find("DefaultExperiment")
    if de is not None:
        de.set("stopTime", repr(float(stop_time)))
    ms = root.find("ModelStructure")
    if ms is not None:
        root.remove(ms)
    ms = ET.Element("ModelStructure")
    outs = [sv for sv in svs if sv.get("causality") == "output"]
    if outs:
        on = ET.SubElement(ms, "Outputs")
        for sv in outs:
            d = deps.get(sv.get("name"), [])
            ET.SubElement(on, "Unknown", index=str(index[sv.get("name")]),
                          dependencies=" ".join(str(index[n]) for n in d))
        iu = ET.SubElement(ms, "InitialUnknowns")
        for sv in outs:
            if sv.get("initial", "calculated") in ("calculated", "approx"):
                ET.SubElement(iu, "Unknown", index=str(index[sv.get("name")]))
    root.append(ms)
    children = list(root)
    for c in children:
        root.remove(c)
    children.sort(key=lambda e: MD_ORDER.index(e.tag) if e.tag in MD_ORDER else 99)
    for c in children:
        root.append(c)
    ET.indent(root, "  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True), table


def _documentation(name: str, description: str, table: list[dict], extra: str) -> bytes:
    rows = "\n".join(
        f"<tr><td><code>{html.escape(v['name'])}</code></td><td>{v['causality']}</td><td>{v['variability']}</td>"
        f"<td>{v['type']}</td><td>{html.escape(v['unit'])}</td><td>{html.escape(v['start'])}</td>"
        f"<td>{html.escape(v['description'])}</td></tr>" for v in table)
    return (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{name}</title></head><body>\n"
            f"<h1>{name}</h1>\n<p>{html.escape(description)}</p>\n<p>{html.escape(extra)}</p>\n"
            f"<p>Reference: {html.escape(PAPER_REFERENCE)}</p>\n"
            "<table border=\"1\"><tr><th>name</th><th>causality</th><th>variability</th><th>type</th><th>unit</th>"
            f"<th>start</th><th>description</th></tr>\n{rows}\n</table>\n"
            "<p>Requirements: the Python interpreter the FMU was built with (libpython, numpy, scipy, numba; "
            "see resources/requirements.txt and resources/site_dirs.txt). Built with pythonfmu 0.7.0; the "
            "linux64 binary is a shim that loads libpython for non-Python hosts.</p>\n</body></html>\n").encode()


def post_process(fmu: Path, *, deps: dict, stop_time: float, extra_files: dict[str, bytes], doc_extra: str,
                 shim: bool = True) -> str:
    with zipfile.ZipFile(fmu) as z:
        entries = {i.filename: z.read(i.filename) for i in z.infolist() if not i.is_dir()}
    md = entries["modelDescription.xml"]
    root = ET.fromstring(md)
    mid = root.find("CoSimulation").get("modelIdentifier")
    entries["modelDescription.xml"], table = _rewrite_md(md, deps, stop_time)
    entries.update(extra_files)
    entries["documentation/index.html"] = _documentation(mid, root.get("description", ""), table, doc_extra)
    if shim:
        with tempfile.TemporaryDirectory() as td:
            out = compile_shim(Path(td) / "shim.so")
            if out is not None:
                so = f"binaries/linux64/{mid}.so"
                entries[f"binaries/linux64/{mid}.pythonfmu.so"] = entries.pop(so)
                entries[so] = out.read_bytes()
    # GUID from the content; the numba caches (__pycache__) are derived data and left out of it
    h = hashlib.sha256()
    for name in sorted(entries):
        if "/__pycache__/" in name:
            continue
        h.update(name.encode() + b"\0" + hashlib.sha256(entries[name]).digest())
    guid = "{" + str(uuid.UUID(bytes=h.digest()[:16], version=5)) + "}"
    entries["modelDescription.xml"] = entries["modelDescription.xml"].replace(PLACEHOLDER_GUID.encode(),
                                                                              guid.encode())
    tmp = fmu.with_name(fmu.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for name in sorted(entries):
            zi = zipfile.ZipInfo(name, FIXED_DATE)
            zi.compress_type = zipfile.ZIP_DEFLATED
            zi.external_attr = (0o755 if name.endswith(".so") else 0o644) << 16
            z.writestr(zi, entries[name])
    os.replace(tmp, fmu)
    return guid


# ------------------------------------------------------------------------------------------- build
def _requirements() -> bytes:
    from importlib.metadata import version
    lines = [f"{p}=={version(p)}" for p in ("numpy", "scipy", "numba")]
    return ("# runtime requirements of the vendored flexarm (pythonfmu is bundled in resources/)\n"
            + "\n".join(lines) + "\n").encode()


def _build_one(role: str, out_dir: Path, config: dict, *, flexarm_dir: Path, cache_dir: Path,
               trajectory_path: Path | None, shim: bool, lib_hash: str, src_hash: str) -> dict:
    from pythonfmu.builder import FmuBuilder

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=f"flexarm_fmu_{role}_") as td:
        staging = Path(td) / "src"
        staging.mkdir()
        st = _stage(role, staging, flexarm_dir, config, lib_hash, src_hash)
        warm = _warm_numba(staging, st["pkg"], st["config"], cache_dir, trajectory_path)
        req = Path(td) / "requirements.txt"
        req.write_bytes(_requirements())
        hint = Path(td) / "site_dirs.txt"
        hint.write_text(f"{sys.version_info[0]}.{sys.version_info[1]}\n" + "\n".join(site.getsitepackages()) + "\n")
        files = [staging / st["pkg"], staging / f"{st['glue']}.py", req, hint]
        extra = {}
        if trajectory_path is not None:
            extra["resources/trajectory.npz"] = trajectory_path.read_bytes()
        pyc = staging / st["pkg"] / "__pycache__"
        for f in sorted(pyc.iterdir()):
            if f.suffix in (".nbi", ".nbc"):
                extra[f"resources/{st['pkg']}/__pycache__/{f.name}"] = f.read_bytes()
        dest = Path(td) / "out"
        sys.path.insert(0, str(staging))
        try:
            fmu = FmuBuilder.build_FMU(st["script"], dest=dest, project_files=files,
                                       canGetAndSetFMUstate=True, canSerializeFMUstate=True)
        finally:
            while str(staging) in sys.path:
                sys.path.remove(str(staging))
            for name in (st["script"].stem, st["pkg"], st["glue"]):
                for m in list(sys.modules):
                    if m == name or m.startswith(name + "."):
                        del sys.modules[m]
        qdq = [f"q[{i}]" for i in (1, 2, 3)] + [f"dq[{i}]" for i in (1, 2, 3)]
        deps = {f"tau[{i}]": qdq for i in (1, 2, 3)} if role == "controller" else {}
        doc_extra = (f"Built from flexarm {config.get('flexarm_version')} (sources sha256 {lib_hash[:16]}), "
                     f"vendored as {st['pkg']}; trajectory window [{config['start_time']}, {config['stop_time']}] s, "
                     f"n_elements = {config['arm']['n_elements']}.")
        guid = post_process(fmu, deps=deps, stop_time=config["stop_time"], extra_files=extra, doc_extra=doc_extra,
                            shim=shim)
        out_dir.mkdir(parents=True, exist_ok=True)
        target = out_dir / f"{ROLES[role]['cls']}.fmu"
        shutil.copyfile(fmu, target)
    return dict(path=target, guid=guid, package=st["pkg"], seconds=time.perf_counter() - t0, warm_seconds=warm)


def build_fmus(out_dir="dist", duration: float | None = None, elements: int = 2, *, payload: float = 0.0,
               flexarm_dir=None, cache_dir=None, which=("plant", "controller"), shim: bool = True) -> dict:
    """Build FlexArmPlant.fmu and RobustController.fmu into out_dir; returns
    {"plant": {...}, "controller": {...}, "trajectory": path, "seconds": s} (each FMU: path, guid, package,
    seconds). duration: circle duration T (default flexarm.reference.DEFAULT_DURATION); elements: n_e of
    the plant default and of the nominal (trajectory) model; payload: the plant's default payload_mass (kg).
    flexarm_dir: the flexarm sources to vendor (default: this project's)."""
    from flexarm import __version__
    from flexarm.params import PAPER_ARM
    from flexarm.reference import DEFAULT_DURATION

    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    cache_dir = Path(cache_dir) if cache_dir else DEFAULT_CACHE
    flexarm_dir = Path(flexarm_dir) if flexarm_dir else FLEXARM_DIR
    duration = float(DEFAULT_DURATION if duration is None else duration)
    nominal = PAPER_ARM.replace(n_elements=int(elements), payload_mass=0.0)
    plant_arm = nominal.replace(payload_mass=float(payload))
    traj_path = trajectory_file(nominal, duration, cache_dir)
    from flexarm.trajectory import load_trajectory
    traj = load_trajectory(traj_path, expected_arm=nominal)
    version = _flexarm_version(flexarm_dir) or __version__
    lib_hash = _tree_hash(flexarm_dir)
    src_hash = hashlib.sha256((lib_hash + _tree_hash(FMU_SRC)).encode()).hexdigest()
    base = dict(start_time=traj.t_start, stop_time=traj.t_end, step_size=STEP_SIZE,
                q0=[float(v) for v in traj.q_rd[0]], flexarm_version=version, duration_s=duration)
    result = {"trajectory": traj_path}
    for role in which:
        config = dict(base, arm=plant_arm.to_dict()) if role == "plant" else \
            dict(base, arm=plant_arm.to_dict(), nominal_arm=nominal.to_dict(), trajectory="trajectory.npz")
        result[role] = _build_one(role, out_dir, config, flexarm_dir=flexarm_dir, cache_dir=cache_dir,
                                  trajectory_path=traj_path if role == "controller" else None, shim=shim,
                                  lib_hash=lib_hash, src_hash=src_hash)
    result["seconds"] = time.perf_counter() - t0
    return result


def _flexarm_version(flexarm_dir: Path) -> str | None:
    m = re.search(r'^__version__\s*=\s*["\']([^"\']+)["\']', (flexarm_dir / "__init__.py").read_text(), re.M)
    return m.group(1) if m else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "dist"), help="output directory (default dist/)")
    ap.add_argument("--duration", type=float, default=None, help="circle duration T in s (default 12)")
    ap.add_argument("--elements", type=int, default=2, help="beam elements per link n_e (default 2)")
    ap.add_argument("--payload", type=float, default=0.0, help="plant default payload_mass in kg (default 0)")
    args = ap.parse_args(argv)
    if args.elements < 1:
        ap.error(f"--elements {args.elements} must be >= 1")
    res = build_fmus(args.out, args.duration, args.elements, payload=args.payload)
    for role in ("plant", "controller"):
        r = res[role]
        print(f"{r['path']}  guid {r['guid']}  vendored {r['package']}  ({r['seconds']:.1f} s)")
    from harness.ssp import write_ssp

    ssp = write_ssp(res["plant"]["path"], res["controller"]["path"], Path(args.out) / "FlexArmLoop.ssp")
    print(f"{ssp}  (both FMUs, their connections and parameter values)")
    print(f"trajectory {res['trajectory']}; total {res['seconds']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
