"""``report.html``: what ``flexarm demo`` computed, on one page that a browser opens from disk (the figures are
embedded as data: URIs, so the file can be moved or mailed alone).

Sections: the results table (one row per variant and payload, in process and through the FMUs), the
paper-style figures side by side (one row per variant, one column per payload), the stage-1 figures, the
interfaces of the FMUs (from the interface table) and the benchmark figures (``harness.bench.loop_benchmark``).
"""

from __future__ import annotations

import base64
import html
from pathlib import Path

from flexarm_fmu import interface

from .fmu_build.loop_fmu import LOOP_IDENTIFIER, LOOP_OUTPUTS, LOOP_PARAMETERS

__all__ = ["write_report"]

_STYLE = """
body { font-family: sans-serif; margin: 1.5em; max-width: 1800px; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em 0; }
th, td { border: 1px solid #999; padding: 0.2em 0.5em; text-align: left; vertical-align: top; }
th { background: #eee; }
td.num { text-align: right; font-family: monospace; }
.figures td { border: none; }
.figures td { width: 50%; }
.figures img { width: 32.5%; }
.stage1 img { width: 24%; min-width: 200px; }
"""


def _image(path: Path, alt: str) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode()
    return f'<img alt="{html.escape(alt)}" title="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _table(header, rows, numeric=()) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f'<td class="num">{html.escape(str(c))}</td>' if i in numeric else
                                    f"<td>{html.escape(str(c))}</td>" for i, c in enumerate(row)) + "</tr>"
                   for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _results(rows) -> str:
    header = ["variant", "payload (kg)", "tip error max (mm)", "tip error rms (mm)", "joint error max (rad)",
              "wall (s)", "real-time factor"]
    return _table(header, [[r["variant"], f"{r['payload_kg']:g}", f"{r['tip_error_max_m'] * 1e3:.4g}",
                            f"{r['tip_error_rms_m'] * 1e3:.4g}",
                            " / ".join(f"{e:.2g}" for e in r["joint_error_max_rad"]),
                            f"{r['wall_s']:.1f}" if "wall_s" in r else "",
                            f"{r['rtf']:.2f}" if "rtf" in r else ""] for r in rows], numeric=(1, 2, 3, 5, 6))


def _figures(figures: dict) -> str:
    """figures: {(variant, payload_kg): [png paths]} -> one row per variant, one column per payload."""
    variants = list(dict.fromkeys(v for v, _ in figures))
    payloads = sorted({p for _, p in figures})
    head = "<tr><th>variant</th>" + "".join(f"<th>payload {p:g} kg</th>" for p in payloads) + "</tr>"
    body = ""
    for variant in variants:
        cells = "".join("<td>" + "".join(_image(path, f"{variant}, {p:g} kg: {Path(path).stem}")
                                         for path in figures.get((variant, p), [])) + "</td>" for p in payloads)
        body += f"<tr><th>{html.escape(variant)}</th>{cells}</tr>"
    return f'<table class="figures">{head}{body}</table>'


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
                 notes: str = "") -> Path:
    """Write the page to ``path``; ``rows``: the demo's metrics rows (``tracking_metrics`` plus variant and
    payload_kg), ``figures``: {(variant, payload_kg): [png paths]}, ``stage1_figures``: png paths,
    ``benchmark``: a ``loop_benchmark`` result or None."""
    stage1 = "".join(_image(p, Path(p).stem) for p in stage1_figures)
    page = (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>flexarm-fmu report</title>"
            f"<style>{_STYLE}</style></head><body>\n"
            "<h1>flexarm-fmu: stable inversion and robust control of the 3-link flexible arm</h1>\n"
            "<h2>Results</h2>\n" + _results(rows) + (f"<p>{html.escape(notes)}</p>\n" if notes else "")
            + "<h2>Closed loop (Figs. 7-10 style): joint error, tip error, tip path</h2>\n" + _figures(figures)
            + (f'<h2>Stage 1 (Figs. 3-6 style)</h2>\n<div class="stage1">{stage1}</div>\n' if stage1 else "")
            + "<h2>FMU interfaces</h2>\n" + _interfaces(n_links)
            + "<h2>Benchmark</h2>\n" + _benchmark(benchmark) + "\n</body></html>\n")
    path = Path(path)
    path.write_text(page, encoding="utf-8")
    return path
