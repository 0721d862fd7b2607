"""Parameter sweeps of the closed loop on Dask: one full ``harness.closed_loop.fmu_loop`` co-simulation per case, each in a
worker PROCESS with one thread (Python FMUs share their process's interpreter and module cache; they must
not run concurrently in one process).

    rows = run_batch(plant_fmu, controller_fmu, payload_sweep([0, 2.5, 5]), workers=2)
    write_table(rows, "sweep.csv"); plot_summary(rows, "sweep.png")

A case is a dict of plant parameters ({"payload_mass": 2.5, "youngs_modulus": 2.1e11, "density": 8300}),
plus optional run settings ``stop_time``, ``step``, ``coupling`` and controller parameters as
``"controller.<name>"``. Each row = the case + ``loop_report`` (``flexarm.metrics.tracking_metrics`` and how
the run ended) + ``status`` ("ok", "failed" = the run
stopped early, "error" = an exception or a lost worker) and ``error``. A failing case never stops the sweep.

``engine="inprocess"`` runs the same case with ``flexarm.simulate.run_variant`` instead: the plant FMU's arm
(its build.json) with the case's parameters, the controller FMU's baked trajectory and payload family,
Gauss-Seidel. The FMUs wrap exactly those components (bit-identical loops, tests/test_fmu_loop.py); a case
costs about the same either way (docs/benchmarks.md). Through the FMUs each worker process keeps them loaded
(``harness.master.InstancePool``): a case restores their state after initialisation instead of reloading them.

``flexarm batch`` runs sweeps, ``flexarm bench batch --runs N`` runs ``batch_benchmark``.
"""

from __future__ import annotations

import csv
import math
import os
import time
import traceback

import numpy as np

from .progress import progress_bar

RUN_KEYS = ("stop_time", "step", "coupling", "variant")
# the controller parameters of each variant the FMUs run (flexarm.simulate.VARIANTS)
VARIANT_PARAMETERS = {"robust": {}, "adaptive": {"controller.payload_estimation": True}}
# the variants only the in-process engine runs: the FMUs have no strain or tip-acceleration signals
IN_PROCESS_VARIANTS = ("tip-robust",)


ENGINES = ("fmu", "inprocess")
IN_PROCESS_PARAMETERS = ("payload_mass", "youngs_modulus", "density")  # what the in-process engine varies


def run_case(plant_fmu: str, controller_fmu: str, case: dict, engine: str = "fmu") -> dict:
    """One co-simulation (or, ``engine="inprocess"``, its in-process twin) in this process; never raises. Used
    by ``run_batch`` on the workers."""
    from .closed_loop import fmu_loop, loop_report
    from .master import fmi_log

    row = dict(case)
    t0 = time.perf_counter()
    try:
        plant_start = {k: v for k, v in case.items() if k not in RUN_KEYS and not k.startswith("controller.")}
        controller_start = {k[len("controller."):]: v for k, v in case.items() if k.startswith("controller.")}
        if engine == "inprocess":
            row.update(_run_in_process(plant_fmu, controller_fmu, case, plant_start))
            row["case_wall_s"] = time.perf_counter() - t0
            return row
        if engine != "fmu":
            raise ValueError(f"engine = {engine!r} must be one of {ENGINES}")
        payload = float(plant_start.pop("payload_mass", 0.0))
        n_log = len(fmi_log().messages)  # the log is per process: keep only this run's messages
        run = fmu_loop(plant_fmu, controller_fmu, payload_kg=payload, step=case.get("step", 1e-3),
                       coupling=case.get("coupling", "gauss-seidel"), stop_time=case.get("stop_time"),
                       plant_start=plant_start, controller_start=controller_start, pool=_pool())
        errors = [f"{inst}: {msg}" for inst, status, _, msg in run.log[n_log:] if status >= 3]
        if run.result.size < 2:
            raise RuntimeError(f"{run.message}; " + "; ".join(errors[-3:]))
        row.update(loop_report(run, payload))
        row["last_time_s"] = run.last_time
        row["status"] = "ok" if run.completed else "failed"
        row["error"] = "" if run.completed else "; ".join([run.message] + errors[-3:])
    except Exception as exc:  # noqa: BLE001 — a failed case is data, not the end of the sweep
        row.update(status="error", error=f"{type(exc).__name__}: {exc}",
                   traceback=traceback.format_exc(limit=5))
    row["case_wall_s"] = time.perf_counter() - t0
    return row


_BAKED: dict = {}  # per worker process: (plant FMU, controller FMU) -> (plant arm, trajectory, family)
_POOL = []  # per worker process: the harness.master.InstancePool its cases share


def _pool():
    """The loaded FMU instances of this process: a case restores the FMUs' state after initialisation instead
    of loading them again (``harness.master.InstancePool``)."""
    if not _POOL:
        import atexit

        from .master import InstancePool

        _POOL.append(InstancePool())
        atexit.register(_POOL[0].close)
    return _POOL[0]


def _baked(plant_fmu: str, controller_fmu: str):
    """The plant FMU's arm and the controller FMU's stage-1 trajectory and payload family, read once per
    process."""
    key = (str(plant_fmu), str(controller_fmu))
    if key not in _BAKED:
        import json
        import tempfile
        import zipfile

        from flexarm.params import ArmParameters
        from flexarm.payload import PayloadFamily
        from flexarm.trajectory import load_family, load_trajectory

        with zipfile.ZipFile(plant_fmu) as z:
            plant_arm = ArmParameters.from_dict(json.loads(z.read("resources/build.json"))["arm"])
        with zipfile.ZipFile(controller_fmu) as z, tempfile.TemporaryDirectory() as tmp:
            build = json.loads(z.read("resources/build.json"))
            nominal = ArmParameters.from_dict(build["nominal_arm"])
            trajectory = load_trajectory(z.extract(f"resources/{build['trajectory']}", tmp), expected_arm=nominal)
            members = [trajectory]
            if build.get("payload_family"):
                members += load_family(z.extract(f"resources/{build['payload_family']}", tmp), nominal)
        _BAKED[key] = plant_arm, trajectory, PayloadFamily(members)
    return _BAKED[key]


def _run_in_process(plant_fmu: str, controller_fmu: str, case: dict, plant_start: dict) -> dict:
    """``run_case`` with ``flexarm.simulate.run_variant`` on the FMUs' arm and trajectories (module docstring)."""
    from flexarm.metrics import tracking_metrics
    from flexarm.simulate import run_variant

    unsupported = sorted(set(plant_start) - set(IN_PROCESS_PARAMETERS)) + sorted(
        k for k in case if k == "coupling" or k.startswith("controller."))
    variant = case.get("variant", "robust")
    expected = VARIANT_PARAMETERS.get(variant, {})
    unsupported = [k for k in unsupported if k not in expected or case[k] != expected[k]]
    if unsupported:
        raise ValueError(f"the in-process engine runs Gauss-Seidel with the variant's own controller parameters "
                         f"and varies only {', '.join(IN_PROCESS_PARAMETERS)}: not {unsupported}")
    plant_arm, trajectory, family = _baked(plant_fmu, controller_fmu)
    n = plant_arm.n_links
    per_link = {k: (tuple(float(v) for v in plant_start[k]) if isinstance(plant_start[k], (list, tuple))
                    else (float(plant_start[k]),) * n) for k in ("youngs_modulus", "density") if k in plant_start}
    payload = float(plant_start.get("payload_mass", 0.0))
    result = run_variant(variant, payload, trajectory, plant_params=plant_arm.replace(**per_link),
                         step=float(case.get("step", 1e-3)), family=family, t_end=case.get("stop_time"))
    return {**tracking_metrics(result), "payload_kg": payload, "completed": True, "message": "",
            "last_time_s": float(result.times[-1]), "status": "ok", "error": ""}


def _cluster(workers, scheduler):
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        return Client(scheduler), None
    cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    return Client(cluster), cluster


def run_batch(plant_fmu, controller_fmu, cases: list[dict], workers=None, scheduler=None, progress=True,
              engine: str = "fmu") -> list[dict]:
    """Run every case (a full ``fmu_loop``, or its in-process twin: ``engine``, module docstring) on Dask, one
    case per task, rows in the order of ``cases``.

    Default: a ``LocalCluster(n_workers=workers or cores, threads_per_worker=1, processes=True)`` made and
    closed here; ``scheduler`` = an address (or a ``dask.distributed.Client``) uses an existing one (its
    workers must be single-threaded processes and see the FMU paths). A tqdm bar is shown only when
    ``progress`` and standard error is a terminal."""
    from dask.distributed import Client, as_completed

    if engine not in ENGINES:
        raise ValueError(f"engine = {engine!r} must be one of {ENGINES}")
    if isinstance(scheduler, Client):
        client, cluster, own = scheduler, None, False
    else:
        (client, cluster), own = _cluster(workers, scheduler), True
    try:
        futures = [client.submit(run_case, str(plant_fmu), str(controller_fmu), dict(case), engine, pure=False,
                                 key=f"case-{i}-{time.time_ns()}") for i, case in enumerate(cases)]
        index = {f.key: i for i, f in enumerate(futures)}
        rows: list[dict | None] = [None] * len(cases)
        bar = progress_bar(progress, total=len(cases), desc="co-simulations", unit="run")
        for future in as_completed(futures):
            i = index[future.key]
            try:
                rows[i] = future.result()
            except Exception as exc:  # noqa: BLE001 — the worker died (segfault, KilledWorker, ...)
                rows[i] = dict(cases[i], status="error", error=f"{type(exc).__name__}: {exc}")
            bar.update(1)
            bar.set_postfix_str(f"{sum(r is not None and r.get('status') != 'ok' for r in rows)} failed")
        bar.close()
        return rows
    finally:
        if own:
            client.close()
            if cluster is not None:
                cluster.close()


def payload_sweep(payloads, **common) -> list[dict]:
    """One case per payload mass (kg); ``common`` settings/parameters added to every case."""
    return [{"payload_mass": float(m), **common} for m in payloads]


def _nominal_material(nominal) -> dict:
    """{"youngs_modulus", "density"}: ``nominal``'s, else those of ``flexarm.params.PAPER_ARM`` (Table 1)."""
    from flexarm.params import PAPER_ARM

    return {"youngs_modulus": PAPER_ARM.youngs_modulus[0], "density": PAPER_ARM.density[0], **(nominal or {})}


def monte_carlo_cases(n: int, seed: int = 0, spread: float = 0.05, payload_range=(0.0, 5.0), nominal=None,
                      per_link: bool = False, **common) -> list[dict]:
    """``n`` cases: Young's modulus and density uniform within +-``spread`` of ``nominal`` (default those of
    ``flexarm.params.PAPER_ARM``, Table 1), payload uniform in ``payload_range``; reproducible from ``seed``.
    ``per_link``: each link draws its own E and rho (lists, one value per link; the in-process engine only)."""
    from flexarm.params import PAPER_ARM

    nominal = _nominal_material(nominal)
    rng = np.random.default_rng(seed)
    lo, hi = payload_range
    links = PAPER_ARM.n_links

    def draw(value):
        if per_link:
            return [float(value * f) for f in rng.uniform(1 - spread, 1 + spread, links)]
        return float(value * rng.uniform(1 - spread, 1 + spread))

    return [{"payload_mass": float(rng.uniform(lo, hi)), "youngs_modulus": draw(nominal["youngs_modulus"]),
             "density": draw(nominal["density"]), **common} for _ in range(n)]


def box_corners(spread: float = 0.05, payload_range=(0.0, 5.0), nominal=None, **common) -> list[dict]:
    """The 8 corners of the uncertainty box of ``monte_carlo_cases``: payload at either end of
    ``payload_range`` x Young's modulus and density (all links alike) at 1 -+ ``spread`` of ``nominal``."""
    nominal = _nominal_material(nominal)
    return [{"payload_mass": float(m), "youngs_modulus": float(nominal["youngs_modulus"] * e),
             "density": float(nominal["density"] * r), **common}
            for m in payload_range for e in (1 - spread, 1 + spread) for r in (1 - spread, 1 + spread)]


def variant_cases(cases: list[dict], variants=("robust", "adaptive"), engine: str = "fmu") -> list[dict]:
    """Every case once per controller variant (``VARIANT_PARAMETERS``; with ``engine="inprocess"`` also
    ``IN_PROCESS_VARIANTS``), labelled by ``variant``."""
    known = (*VARIANT_PARAMETERS, *IN_PROCESS_VARIANTS) if engine == "inprocess" else tuple(VARIANT_PARAMETERS)
    unknown = [v for v in variants if v not in known]
    if unknown:
        only = [v for v in unknown if v in IN_PROCESS_VARIANTS]
        if only:
            raise ValueError(f"variant {only[0]} runs in process only (--engine inprocess): the FMUs have no strain "
                             "or tip-acceleration signals")
        raise ValueError(f"variants {unknown} have no FMU parameters (one of {', '.join(known)})")
    return [{**case, "variant": v, **VARIANT_PARAMETERS.get(v, {})} for case in cases for v in variants]


def variant_summary(rows: list[dict]) -> dict:
    """Per variant: the distribution of the tip error max over its successful runs (median, 95th percentile,
    max, in m) and how many runs there were and failed."""
    out = {}
    for variant in dict.fromkeys(r.get("variant", "robust") for r in rows):
        mine = [r for r in rows if r.get("variant", "robust") == variant]
        errors = np.array([r["tip_error_max_m"] for r in mine if r.get("status") == "ok"], float)
        out[variant] = {"runs": len(mine), "failed": len(mine) - errors.size,
                        **({"median_m": float(np.median(errors)), "p95_m": float(np.percentile(errors, 95)),
                            "max_m": float(errors.max())} if errors.size else {})}
    return out


def summary_table(summary: dict) -> str:
    """``variant_summary`` as a markdown table (mm)."""
    lines = ["| variant | runs (failed) | tip error max: median (mm) | 95th percentile (mm) | max (mm) |",
             "|---|---|---|---|---|"]
    for variant, s in summary.items():
        figures = (" | ".join(f"{s[k] * 1e3:.3g}" for k in ("median_m", "p95_m", "max_m")) if "max_m" in s
                   else "- | - | -")
        lines.append(f"| {variant} | {s['runs']} ({s['failed']}) | {figures} |")
    return "\n".join(lines)


def _flat(rows):
    """Rows with list metrics split into <name>_1, _2, ... columns; the column order of first appearance."""
    flat, columns = [], []
    for row in rows:
        out = {}
        for key, value in row.items():
            if key == "traceback":
                continue
            if isinstance(value, (list, tuple)):
                for j, v in enumerate(value, 1):
                    out[f"{key}_{j}"] = v
            else:
                out[key] = value
        for key in out:
            if key not in columns:
                columns.append(key)
        flat.append(out)
    return flat, columns


TABLE_SUFFIXES = (".csv", ".parquet")


def write_table(rows: list[dict], path) -> str:
    """CSV with LF line ends (list metrics as <name>_1.._n columns), or Parquet if ``path`` ends .parquet and
    pyarrow is present (else a ValueError saying so); any other extension is refused."""
    flat, columns = _flat(rows)
    path = str(path)
    if not path.lower().endswith(TABLE_SUFFIXES):
        raise ValueError(f"{path}: a results table is {' or '.join(TABLE_SUFFIXES)}")
    if path.endswith(".parquet"):
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError as exc:
            raise ValueError("writing .parquet needs pyarrow (pip install pyarrow); use a .csv path") from exc
        pq.write_table(pa.Table.from_pylist([{c: r.get(c) for c in columns} for r in flat]), path)
        return path
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        for r in flat:
            writer.writerow({c: r.get(c, "") for c in columns})
    return path


def plot_summary(rows: list[dict], path, *, seed: int | None = None) -> str:
    """PNG: max and RMS exact-tip error vs payload for the successful rows, failed cases marked on the x axis;
    titled with the number of runs (and the Monte Carlo ``seed``, if given). Several variants share a log
    axis, labelled in one SI length unit as plain numbers."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    from .report import length_unit

    ok = [r for r in rows if r.get("status") == "ok"]
    bad = [r for r in rows if r.get("status") != "ok"]
    errors = [r[key] for r in ok for key in ("tip_error_max_m", "tip_error_rms_m") if r[key] > 0]
    # the unit of the errors' geometric mean keeps the labels short at both ends
    scale, unit = length_unit(math.exp(np.mean(np.log(errors)))) if errors else (1e-3, "mm")
    fig, ax = plt.subplots(figsize=(6.4, 4))
    variants = list(dict.fromkeys(r.get("variant") for r in ok))
    # a payload sweep (nothing else varies) is a curve; Monte Carlo cases (E, rho vary too) are a scatter
    scatter = any(r.get(k) != ok[0].get(k) for r in ok for k in ("youngs_modulus", "density")) if ok else False
    for variant in variants:  # one series per controller variant (payload sweeps without one: a single series)
        mine = [r for r in ok if r.get("variant") == variant]
        m = np.array([r.get("payload_mass", r.get("payload_kg", math.nan)) for r in mine], dtype=float)
        order = np.argsort(m)
        tag = f"{variant}: " if variant else ""
        for key, style, label in (("tip_error_max_m", "o-", "max"), ("tip_error_rms_m", "s--", "RMS")):
            ax.plot(m[order], np.array([r[key] for r in mine])[order] / scale, style[0] if scatter else style,
                    ms=3, alpha=0.7 if scatter else 1.0, label=f"{tag}tip error {label}")
    if len(variants) > 1:
        ax.set_yscale("log")
        decades = math.log10(max(errors) / min(errors)) if errors else 0.0
        # labels as dense as the range needs, all of one kind (matplotlib mixes 10^k and 2x10^k on short ones)
        subs = np.arange(1.0, 10.0) if decades < 1 else (1.0, 2.0, 5.0) if decades < 3 else (1.0,)
        ax.yaxis.set_major_locator(LogLocator(subs=subs))
        ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _: np.format_float_positional(y, trim="-")))
        ax.yaxis.set_minor_formatter(NullFormatter())
    if bad:  # at the bottom edge: a log axis has no 0
        ax.plot([r.get("payload_mass", math.nan) for r in bad], [0] * len(bad), "rx", clip_on=False,
                transform=ax.get_xaxis_transform(), label=f"{len(bad)} failed")
    ax.set_xlabel("payload mass (kg)")
    ax.set_ylabel(f"tip error ({unit})")
    ax.set_title(f"Exact tip error against payload: {len(rows)} runs"
                 + (f", {len(bad)} failed" if bad else "") + (f", seed {seed}" if seed is not None else ""))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)


def batch_benchmark(plant_fmu, controller_fmu, n_runs: int = 16, stop_time=None, workers=(1, 2),
                    repeats: int = 3) -> dict:
    """The same ``n_runs`` payload cases on 1 worker and on 2 workers through the FMUs, and on 1 worker with
    ``engine="inprocess"``, ``repeats`` times each (interleaved on 1 worker); median wall times, the speed-up
    ratio of the medians and the cost per case of the two engines. Cluster start-up is excluded (the cluster is
    started, warmed with one run per worker and engine, then timed)."""
    from dask.distributed import Client, LocalCluster

    cases = payload_sweep(np.linspace(0.0, 5.0, n_runs), **({"stop_time": stop_time} if stop_time else {}))
    samples = {}
    inprocess = []
    for n in workers:
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
                Client(cluster) as client:
            warm = dict(cases[0], stop_time=0.01)
            client.run(lambda: None)
            engines = ("fmu", "inprocess") if n == 1 else ("fmu",)
            for engine in engines:
                run_batch(plant_fmu, controller_fmu, [warm] * n, scheduler=client, progress=False, engine=engine)
            samples[n] = []
            for _ in range(repeats):
                for engine in engines:
                    t0 = time.perf_counter()
                    rows = run_batch(plant_fmu, controller_fmu, cases, scheduler=client, progress=False,
                                     engine=engine)
                    (samples[n] if engine == "fmu" else inprocess).append(time.perf_counter() - t0)
                    failed = [r for r in rows if r["status"] != "ok"]
                    if failed:
                        raise RuntimeError(f"{len(failed)} benchmark runs failed: {failed[0].get('error')}")
    walls = {n: float(np.median(v)) for n, v in samples.items()}
    lo, hi = workers
    per_case = {"fmu": walls[lo] / n_runs, "inprocess": float(np.median(inprocess)) / n_runs}
    return {"n_runs": n_runs, "repeats": repeats, "wall_s": walls, "samples_s": samples,
            "inprocess_samples_s": inprocess, "ratio": walls[lo] / walls[hi],
            "per_run_s": {n: w / n_runs * n for n, w in walls.items()}, "per_case_s": per_case,
            "fmu_over_inprocess": per_case["fmu"] / per_case["inprocess"]}
