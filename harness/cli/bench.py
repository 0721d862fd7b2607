"""``flexarm bench MODE``: the benchmarks (medians of repeats, ratios measured in the same run), one subcommand
each. ``python3 tasks.py bench`` runs plant, stage1, fmu and batch."""

from __future__ import annotations

import json
import statistics
import tempfile
import time
from pathlib import Path

from . import options


def register(commands) -> None:
    bench = commands.add_parser("bench", help="benchmarks: plant, accuracy, stage1, envelope, reduction, fmu, "
                                              "portable, leak, batch, build")
    modes = bench.add_subparsers(dest="mode", required=True, metavar="MODE")

    def mode(name, func, help_text, repeats=None, fmus=False):
        parser = modes.add_parser(name, help=help_text)
        if repeats is not None:
            parser.add_argument("--repeats", type=options.positive_int, default=repeats,
                                help=f"repeats, the median reported (default {repeats})")
        if fmus:
            options.add_fmus_option(parser)
        parser.add_argument("--json", action="store_true")
        parser.set_defaults(func=func)
        return parser

    mode("plant", bench_plant, "dynamics and integrator cost per mesh (M, V, g evaluation; plant step)", repeats=7)
    mode("accuracy", bench_accuracy, "tip error of the default integrator at h = 1 ms against a fine reference")
    mode("stage1", bench_stage1, "stage-1 trajectory time per mesh", repeats=3)
    envelope = mode("envelope", bench_envelope, "stage 1 on random arms and motions across the envelope")
    envelope.add_argument("--cases", type=options.positive_int, default=100, help="number of cases (default 100)")
    envelope.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    envelope.add_argument("--workers", type=options.positive_int, default=1,
                          help="cases run in parallel, one process each (default 1)")
    envelope.add_argument("--paths", action="store_true",
                          help="lines, point-to-point moves and waypoint paths instead of circles")
    mode("reduction", bench_reduction, "what the reduced inversion model costs and misses against the nodal one")
    fmu = mode("fmu", bench_fmu, "the closed loop through the FMUs against the in-process loop: the FMI 2.0 pair "
               "(built mesh and n_e = 8), the FMI 3.0 pair and FlexArmLoop.fmu, and where the time goes", repeats=5,
               fmus=True)
    fmu.add_argument("--elements", type=options.positive_int, metavar="N",
                     help="only the FMI 2.0 pair, with the plant FMU's n_elements set to N")
    mode("portable", bench_portable, "portable FMUs (built here from the cache) against the lean ones", repeats=5,
         fmus=True)
    leak = mode("leak", bench_leak, "resident memory over instantiate/step/free cycles in one process", fmus=True)
    leak.add_argument("--cycles", type=options.positive_int, default=1000, help="cycles per FMU (default 1000)")
    batch = mode("batch", bench_batch, "N co-simulations through the FMUs on Dask, 1 worker against 2", fmus=True)
    batch.add_argument("--runs", type=options.positive_int, default=16, help="co-simulations per measurement (16)")
    mode("build", bench_build, "both FMUs built from a warm cache (dist/cache)", repeats=3)


def _print_table(result, as_json: bool, header, rows) -> None:
    """The raw result as JSON, or its rows as a Markdown table."""
    if as_json:
        print(json.dumps(result))
        return
    for cells in (header, ["---"] * len(header), *rows):
        print("| " + " | ".join(str(cell) for cell in cells) + " |")


def bench_plant(args) -> int:
    from flexarm.plant_benchmark import benchmark, format_benchmark

    result = benchmark(repeats=args.repeats)
    print(json.dumps(result) if args.json else format_benchmark(result))
    return 0


def bench_accuracy(args) -> int:
    from flexarm.plant_benchmark import accuracy_benchmark

    result = accuracy_benchmark()
    _print_table(result, args.json, ("n_e", "torque step 50 N.m, 0.5 s: nodal / plant",
                                     "smooth_torque, 4 s: nodal / plant", "plant coordinates"),
                 [(ne, f"{row['nodal_torque_step_0.5s_m']:.2g} / {row['plant_torque_step_0.5s_m']:.2g} m",
                   f"{row['nodal_smooth_torque_4s_m']:.2g} / {row['plant_smooth_torque_4s_m']:.2g} m",
                   row["plant_modes"] or "nodal") for ne, row in result.items()])
    return 0


def bench_stage1(args) -> int:
    from flexarm.plant_benchmark import stage1_benchmark

    result = stage1_benchmark(repeats=args.repeats)
    if args.json:
        print(json.dumps(result))
        return 0
    for ne, entry in result.items():
        print(f"stage 1, n_e = {ne}: " + (f"{entry['median_s']:.2f} s (median of {len(entry['runs_s'])})"
                                         if "median_s" in entry else f"refused: {entry['refused']}"))
    return 0


def bench_envelope(args) -> int:
    from flexarm.envelope import envelope_benchmark

    result = envelope_benchmark(args.cases, args.seed, workers=args.workers,
                                progress=None if args.json else _envelope_progress, paths=args.paths)
    print(json.dumps(result, default=str) if args.json else _format_envelope(result))
    return 0 if not result["failed"] else 1


def _envelope_progress(row) -> None:
    outcome = row["status"] if row["status"] != "refused" else f"refused: {row['error'][:110]}"
    motion = row["path"] if "path" in row else f"{row['revolutions']:g} rev"
    print(f"  case {row['index']:3d}: {row['n_links']} links, n_e = {row['n_elements']}, {row['payload_kg']:.2f} kg, "
          f"T = {row['duration_s']:.1f} s, {motion}, {row['cpu_s']:.1f} s: {outcome}", flush=True)


def _format_envelope(result) -> str:
    lines = [f"stage-1 envelope, {result['cases']} random cases (seed {result['seed']}): {result['converged']} "
             f"converged, {result['refused_physical']} refused for a physical limit ({result['impasse']} impasse), "
             f"{len(result['failed'])} failed",
             f"  convergence rate on the physically valid cases: {result['convergence_rate'] * 100:.1f} %",
             f"  stage-1 CPU time per converged case: median {result['cpu_s_median']:.2f} s, max "
             f"{result['cpu_s_max']:.2f} s (one core); per refusal: median {result['refused_cpu_s_median']:.2f} s, "
             f"max {result['refused_cpu_s_max']:.2f} s",
             f"  worst: open-loop replay {result['worst_replay_m']:.2g} m, exact tip {result['worst_tip_m']:.2g} m, "
             f"Eq. 5 residual {result['worst_residual']:.2g}"]
    lines += [f"  FAILED case {r['index']}: {r.get('error') or r.get('failed')}" for r in result["failed"]]
    return "\n".join(lines)


def bench_reduction(args) -> int:
    from flexarm.envelope import reduction_cost

    rows = reduction_cost()
    _print_table(rows, args.json, ("n_e", "inversion model", "fixed-interface modes", "replay on the nodal mesh (m)",
                                   "stage 1 (s, CPU)"),
                 [(r["n_elements"], r["model"], r["fixed_interface_modes"], f"{r['replay_on_nodal_m']:.2g}",
                   f"{r['stage1_cpu_s']:.2f}") for r in rows])
    return 0


def bench_fmu(args) -> int:
    from harness.bench import (format_benchmark_table, format_loop_benchmark, fmu_benchmark_table,
                               loop_benchmark)

    fmus = options.fmus(args)
    if args.elements is not None:
        result = loop_benchmark(*fmus, repeats=args.repeats, n_elements=args.elements)
        print(json.dumps(result) if args.json else format_loop_benchmark(result))
        return 0
    results = fmu_benchmark_table(Path(fmus[0]).parent, repeats=args.repeats)
    print(json.dumps(results) if args.json else format_benchmark_table(results))
    return 0


def bench_portable(args) -> int:
    from harness.bench import format_portable_benchmark, portable_benchmark
    from harness.fmu_build import build_fmus

    lean = options.fmus(args)
    with tempfile.TemporaryDirectory(prefix="flexarm_portable_") as tmp:
        built = build_fmus(tmp, cache_dir=Path(lean[0]).parent / "cache", portable=True)
        result = portable_benchmark({"lean": lean, "portable": (str(built["plant"]["path"]),
                                                                str(built["controller"]["path"]))},
                                    repeats=args.repeats)
    print(json.dumps(result) if args.json else format_portable_benchmark(result))
    return 0


def bench_leak(args) -> int:
    from harness.leak import measure

    results = [measure(fmu, n=args.cycles, collect=collect) for fmu in options.fmus(args) for collect in (False, True)]
    print(json.dumps(results) if args.json else "\n".join(
        f"{Path(r['fmu']).name}: {r['cycles']} instantiate/initialise/{r['steps_per_cycle']} steps/free cycles in "
        f"one process{', gc.collect() after each' if r['collect'] else ''}: resident memory "
        f"{r['rss_first_b'] / 2**20:.1f} -> {r['rss_last_b'] / 2**20:.1f} MiB, "
        f"{r['growth_per_cycle_b'] / 1024:.2f} KiB per cycle after cycle {r['warmup']}" for r in results))
    return 0


def bench_batch(args) -> int:
    from harness.batch import batch_benchmark

    result = batch_benchmark(*options.fmus(args), n_runs=args.runs)
    print(json.dumps(result) if args.json else
          f"{result['n_runs']} co-simulations through the FMUs on Dask (median of {result['repeats']}): 1 worker "
          f"{result['wall_s'][1]:.1f} s, 2 workers {result['wall_s'][2]:.1f} s, speed-up {result['ratio']:.2f}\n"
          f"per case on 1 worker: through the FMUs {result['per_case_s']['fmu']:.2f} s, in process "
          f"{result['per_case_s']['inprocess']:.2f} s, FMUs / in process = {result['fmu_over_inprocess']:.2f}")
    return 0


def bench_build(args) -> int:
    from harness.fmu_build import build_fmus

    cache = Path(options.DEFAULT_FMUS) / "cache"
    walls = []
    for _ in range(args.repeats):  # warm: the stage-1 trajectory and the compiled kernels from the cache
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            build_fmus(tmp, cache_dir=cache)
            walls.append(time.perf_counter() - start)
    print(json.dumps({"build_wall_s": walls}) if args.json else
          f"both FMUs built {args.repeats}x from the cache in {cache}: median {statistics.median(walls):.1f} s "
          f"(min {min(walls):.1f}, max {max(walls):.1f})")
    return 0
