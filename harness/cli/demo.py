"""``flexarm demo`` (the main job, ``harness.demo.run_demo``) and ``flexarm readme`` (the README's generated
results sections from the committed results file)."""

from __future__ import annotations

import json
from pathlib import Path

from . import options


def register(commands) -> None:
    demo = commands.add_parser("demo", help="the main job: the default FMUs built and the paper's scenario run "
                                            "through them and in process; tables, figures and report into --out")
    demo.add_argument("--out", default=options.DEFAULT_FMUS, help="output directory (default dist/)")
    demo.add_argument("--rest", type=options.non_negative_float, default=8.0,
                      help="s of held final reference after the trajectory (in-process runs)")
    demo.set_defaults(func=cmd_demo)

    readme = commands.add_parser("readme", help="rewrite the README's results sections from the committed results "
                                                "file")
    readme.add_argument("--results", default=None,
                        help="copy this results.json (flexarm demo's) over the committed one first")
    readme.add_argument("--committed", default="tests/data/results.json", help="the committed results file")
    readme.add_argument("--readme", default="README.md")
    readme.set_defaults(func=cmd_readme)


def cmd_demo(args) -> int:
    from harness.demo import run_demo
    from harness.results import RESULTS_FILE, render

    from .model import print_summary

    out = options.writable_dir(args.out)
    print_summary()
    results = run_demo(out, rest=args.rest)
    print(render(results)["stage2"])
    print(f"FMUs, FlexArmLoop.ssp, trajectory.npz, results (results.md, {RESULTS_FILE}, report.html), result CSVs "
          f"and plots written to {out}/")
    return 0


def cmd_readme(args) -> int:
    """Rewrite the README's generated results sections from the committed results file (after copying a new
    one there from ``--results``, on purpose)."""
    import shutil

    from harness.results import update_readme

    committed = Path(args.committed)
    if args.results:
        committed.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(args.results, committed)
    readme = Path(args.readme)
    text = readme.read_text()
    updated = update_readme(text, json.loads(committed.read_text()))
    if updated != text:
        readme.write_text(updated)
    print(f"{readme}: results sections {'rewritten' if updated != text else 'already up to date'} from {committed}")
    return 0
