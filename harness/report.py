"""``report.html``: what ``flexarm demo`` computed, on one page that a browser opens from disk (the figures are
embedded as data: URIs, so the page shows them wherever it is moved; the CSV links are relative to it).

Sections: the run (version, commit, date, arm, master: ``run_metadata``) and links to its CSV files, the
results table (one row per variant and payload, in process and through the FMUs; lengths with an SI prefix
chosen per value), the closed-loop figures (per variant a grid with one column per payload, each figure at
its natural size with its title as alt text, a click enlarges it), the online payload estimates, the
stage-1 figures, the interfaces of the FMUs (from the interface table) and the benchmark figures
(``harness.bench.loop_benchmark``).
"""

from __future__ import annotations

import base64
import datetime
import html
import itertools
import math
import os
import subprocess
from pathlib import Path
from urllib.parse import quote

import flexarm
from flexarm.plots import figure_size, figure_title
from flexarm_fmu import interface

from .fmu_build.loop_fmu import LOOP_IDENTIFIER, LOOP_OUTPUTS, LOOP_PARAMETERS

__all__ = ["write_report", "run_metadata", "format_length", "length_unit"]

# A figure is shown at its natural size (max-width keeps it inside a narrow window); a click on it makes it
# the :target, which this CSS turns into a full-window view, and a click on that view goes back (no script).
_STYLE = """
body { font-family: sans-serif; margin: 1.5em; max-width: 1800px; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em 0; }
th, td { border: 1px solid #999; padding: 0.2em 0.5em; text-align: left; vertical-align: top; }
th { background: #eee; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
table.metadata { max-width: 1200px; }
table.metadata th { white-space: nowrap; }
.grid { display: grid; grid-template-columns: repeat(auto-fit, minmax(min(100%, 790px), 1fr));
        gap: 1em 1.5em; align-items: start; margin-bottom: 1.5em; }
figure { margin: 0; }
figure img { max-width: 100%; height: auto; cursor: zoom-in; display: block; }
figure .close { display: none; }
figure:target { position: fixed; inset: 0; z-index: 10; background: #fff; padding: 1em; display: flex;
                flex-direction: column; }
figure:target > a.enlarge { flex: 1; min-height: 0; }
figure:target img { width: 100%; height: 100%; max-width: none; object-fit: contain; }
figure:target .close { display: block; position: absolute; inset: 0; cursor: zoom-out; }
"""

_PREFIXES = ((1.0, "m"), (1e-3, "mm"), (1e-6, "µm"), (1e-9, "nm"))


def length_unit(metres: float) -> tuple[float, str]:
    """(scale, name) of the largest of m, mm, µm, nm not above ``metres`` (nm below 1 nm)."""
    return next(((s, u) for s, u in _PREFIXES if abs(metres) >= s), _PREFIXES[-1])


def format_length(metres: float) -> str:
    """A length with three significant digits in m, mm, µm or nm, the prefix chosen for this value
    (3.15e-4 -> "315 µm", 0.02 -> "20.0 mm")."""
    metres = float(f"{metres:.3g}")  # rounded first, so 9.996e-4 is "1.00 mm", not "1000 µm"
    if metres == 0 or not math.isfinite(metres):
        return f"{metres:g} m"
    scale, unit = length_unit(metres)
    value = metres / scale
    decimals = max(0, 2 - math.floor(math.log10(abs(value))))
    return f"{value:.{decimals}f} {unit}"


def _git_commit() -> str:
    """The commit of the checkout flexarm is imported from, "not a git checkout" for an installed copy."""
    checkout = Path(flexarm.__file__).resolve().parent.parent

    def git(*args):
        return subprocess.run(["git", "-C", str(checkout), *args], capture_output=True, text=True, timeout=10,
                              check=True).stdout.strip()

    try:
        top, commit = git("rev-parse", "--show-toplevel", "HEAD").splitlines()
        # an installed copy inside some other repository (a venv in a checkout) is no checkout of flexarm
        if Path(top).resolve() != checkout:
            return "not a git checkout"
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, ValueError, subprocess.SubprocessError):
        return "not a git checkout"
    return commit + (" (with uncommitted changes)" if dirty else "")


def run_metadata(arm: dict, master: dict) -> dict:
    """The ``metadata`` of ``write_report``: flexarm's version, the git commit of its checkout ("not a git
    checkout" otherwise), the date (UTC) and the caller's ``arm`` and ``master`` descriptions."""
    return {"flexarm version": flexarm.__version__, "git commit": _git_commit(),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "arm": arm, "master": master}


def _image(path: Path, anchor: str) -> str:
    """One figure: the PNG at its natural size, its title (drawn in it) as alt text, enlarged by a click."""
    path = Path(path)
    width, height = figure_size(path)
    run, _, quantity = figure_title(path).rpartition("\n")  # the run's (wrapped) lines, then the quantity
    run = run.replace("\n", " ")
    title = html.escape(f"{run}: {quantity}" if run else quantity)
    data = base64.b64encode(path.read_bytes()).decode()
    return (f'<figure id="{anchor}"><a class="enlarge" href="#{anchor}" title="enlarge">'
            f'<img alt="{title}" title="{title}" width="{width}" height="{height}" '
            f'src="data:image/png;base64,{data}"></a><a class="close" href="#{anchor}-cell" title="back"></a>'
            "</figure>")


def _grid(cells, ids) -> str:
    """Figure paths (None: an empty cell) in a grid; ``ids``: the page's figure counter."""
    out = []
    for path in cells:
        anchor = f"figure-{next(ids)}"
        out.append(f'<div id="{anchor}-cell">{_image(path, anchor) if path is not None else ""}</div>')
    return f'<div class="grid">{"".join(out)}</div>'


def _table(header, rows, numeric=()) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f'<td class="num">{html.escape(str(c))}</td>' if i in numeric else
                                    f"<td>{html.escape(str(c))}</td>" for i, c in enumerate(row)) + "</tr>"
                   for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _metadata(metadata: dict | None) -> str:
    if not metadata:
        return "<p>No run metadata given.</p>"
    rows = []
    for key, value in metadata.items():
        if isinstance(value, dict):
            value = "; ".join(f"{k}: {v}" for k, v in value.items())
        rows.append(f"<tr><th>{html.escape(str(key))}</th><td>{html.escape(str(value))}</td></tr>")
    return f'<table class="metadata">{"".join(rows)}</table>'


def _csv_links(csv_files, directory: Path) -> str:
    if not csv_files:
        return ""
    items = "".join(f'<li><a href="{quote(Path(os.path.relpath(Path(p).resolve(), directory)).as_posix())}">'
                    f"{html.escape(Path(p).name)}</a></li>" for p in csv_files)
    return f"<p>Time series (CSV, next to this page):</p><ul>{items}</ul>\n"


def _results(rows) -> str:
    header = ["variant", "payload (kg)", "tip error max", "tip error rms", "joint error max (rad)",
              "wall (s)", "real-time factor"]
    return _table(header, [[r["variant"], f"{r['payload_kg']:g}", format_length(r["tip_error_max_m"]),
                            format_length(r["tip_error_rms_m"]),
                            " / ".join(f"{e:.2g}" for e in r["joint_error_max_rad"]),
                            f"{r['wall_s']:.1f}" if "wall_s" in r else "",
                            f"{r['rtf']:.2f}" if "rtf" in r else ""] for r in rows], numeric=(1, 2, 3, 5, 6))


def _figures(figures: dict, ids) -> str:
    """figures: {(variant, payload_kg): [png paths]} -> per variant a grid, one column per payload."""
    variants = list(dict.fromkeys(v for v, _ in figures))
    payloads = sorted({p for _, p in figures})
    out = []
    for variant in variants:
        per_payload = [list(figures.get((variant, p), [])) for p in payloads]
        rows = max(map(len, per_payload))
        cells = [paths[i] if i < len(paths) else None for i in range(rows) for paths in per_payload]
        out.append(f"<h3>{html.escape(variant)}</h3>\n{_grid(cells, ids)}")
    return "\n".join(out)


def _interfaces(n_links: int) -> str:
    out = []
    for role, component in interface.COMPONENTS.items():
        rows = [[v.name, v.signal.causality, v.signal.type, v.signal.unit, v.description]
                for v in interface.variables(role, n_links)]
        out.append(f"<h3>{component.fmu_name}</h3>" + _table(["name", "causality", "type", "unit", "description"],
                                                             rows))
    loop = [[name, causality, interface.COMPONENTS[role].signal(signal).unit,
             f"{interface.COMPONENTS[role].model_identifier}.{name}"]
            for causality, signals in (("output", LOOP_OUTPUTS), ("parameter", LOOP_PARAMETERS))
            for role, signal in signals for name in interface.names(role, signal, n_links)]
    out.append(f"<h3>{LOOP_IDENTIFIER}.fmu (both inside, Gauss-Seidel)</h3>"
               + _table(["name", "causality", "unit", "of the embedded FMU"], loop))
    return "".join(out)


def _benchmark(result: dict | None) -> str:
    if result is None:
        return "<p>Not measured in this run: <code>flexarm bench --fmu</code> measures it.</p>"
    s, f, rtf = result["per_step_us"], result["fraction"], result["rtf"]
    rows = [["closed loop through both FMUs (fmpy master)", f"{s['fmu']:.0f}", "100", f"{rtf['fmu']:.2f}"],
            ["  plant physics", f"{s['physics']:.0f}", f"{100 * f['physics']:.0f}", ""],
            ["  control law", f"{s['control']:.0f}", f"{100 * f['control']:.0f}", ""],
            ["  FMI overhead", f"{s['fmi_overhead']:.0f}", f"{100 * f['fmi_overhead']:.0f}", ""],
            ["in-process loop (no FMI)", "", "", f"{rtf['in_process']:.2f}"]]
    return (f"<p>{result['simulated_s']:g} s simulated at h = 1 ms, median of {result['repeats']} run(s); FMU loop / "
            f"in-process = {result['fmu_over_in_process']:.2f}.</p>"
            + _table(["what", "per step (us)", "share (%)", "real-time factor"], rows, numeric=(1, 2, 3)))


def write_report(path, rows, figures: dict, stage1_figures=(), benchmark: dict | None = None, n_links: int = 3,
                 notes: str = "", *, metadata: dict | None = None, csv_files=(), estimate_figures=(),
                 motion_end_s: float | None = None) -> Path:
    """Write the page to ``path``; ``rows``: the demo's metrics rows (``tracking_metrics`` plus variant and
    payload_kg), ``figures``: {(variant, payload_kg): [png paths]}, ``stage1_figures``: png paths,
    ``benchmark``: a ``loop_benchmark`` result or None, ``metadata``: ``run_metadata(...)`` (any dict of
    name -> value or name -> {name: value}), ``csv_files``: the CSV paths written, linked relative to the page,
    ``estimate_figures``: the ``plot_payload_estimate`` PNGs, ``motion_end_s``: the trajectory's end (s), the
    dotted line in the time plots."""
    path = Path(path)
    ids = itertools.count(1)
    motion_end = (f"<p>The dotted vertical line in the time plots marks the end of the motion (t = "
                  f"{motion_end_s:g} s); after it the final reference is held.</p>\n" if motion_end_s is not None
                  else "")
    estimates = (f"<h2>Online payload estimate (adaptive variant)</h2>\n{_grid(estimate_figures, ids)}\n"
                 if estimate_figures else "")
    stage1 = (f"<h2>Stage 1: the reference trajectory (paper Figs. 3-6)</h2>\n{_grid(stage1_figures, ids)}\n"
              if stage1_figures else "")
    page = (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>flexarm-fmu report</title>"
            f"<style>{_STYLE}</style></head><body>\n"
            "<h1>flexarm-fmu: stable inversion and robust control of the 3-link flexible arm</h1>\n"
            "<h2>Run</h2>\n" + _metadata(metadata) + _csv_links(csv_files, path.resolve().parent)
            + "<h2>Results</h2>\n" + _results(rows) + (f"<p>{html.escape(notes)}</p>\n" if notes else "")
            + "<h2>Closed loop: joint error, tip error, tip path (robust feedback: paper Figs. 7-10)</h2>\n"
            + motion_end + _figures(figures, ids) + "\n" + estimates + stage1
            + "<h2>FMU interfaces</h2>\n" + _interfaces(n_links)
            + "<h2>Benchmark</h2>\n" + _benchmark(benchmark) + "\n</body></html>\n")
    path.write_text(page, encoding="utf-8")
    return path
