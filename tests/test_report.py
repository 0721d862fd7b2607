"""report.html (flexarm demo): one self-contained page, and what headless Chromium shows of it."""
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import flexarm
from flexarm.metrics import LoopTrace
from flexarm.plots import plot_closed_loop, plot_payload_estimate
from harness.report import format_length, run_metadata, write_report

# (variant, payload kg, error scale): 3.15e-4 m reads "315 µm", 2e-2 m "20.0 mm"
RUNS = (("robust", 0.0, 3.15e-4), ("robust", 5.0, 2e-2), ("rigid", 0.0, 5e-2))
MOTION_END_S = 0.8


def _trace(scale):
    t = np.linspace(0.0, 1.0, 50)
    circle = np.stack([np.cos(t), np.sin(t)], axis=1)
    zeros = np.zeros((50, 3))
    return LoopTrace(times=t, q_r=zeros + scale, qd_r=zeros, q_rd=zeros, tip=circle * (1 + scale),
                     tip_desired=circle, tau=zeros, tip_deflection=zeros, wall_s=0.5)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    rows, figures, csv_files = [], {}, []
    for variant, payload, scale in RUNS:
        figures[variant, payload] = plot_closed_loop(_trace(scale), out / "plots", f"{variant}_{payload:g}kg",
                                                     variant=variant, payload_kg=payload, motion_end=MOTION_END_S)
        rows.append({"variant": variant, "payload_kg": payload, "tip_error_max_m": scale, "tip_error_rms_m": scale / 2,
                     "joint_error_max_rad": [scale] * 3, "wall_s": 0.5, "rtf": 2.0})
        csv_files.append(out / "results" / f"{variant}_{payload:g}kg.csv")
    for path in csv_files:
        path.parent.mkdir(exist_ok=True)
        path.write_text("time,tip_error_m\n0,0\n")
    t = np.linspace(0.0, 1.0, 50)
    estimate = plot_payload_estimate(t, 5.0 * np.minimum(1.0, 2 * t), 5.0, out / "plots" / "payload_estimate_5kg.png",
                                     master="through the FMUs (fmpy master)", motion_end=MOTION_END_S)
    metadata = run_metadata(arm={"links": 3, "n_elements (plant)": 2, "plant geometry": "linear",
                                 "inversion geometry": "linear"},
                            master={"master": "fmpy", "coupling": "gauss-seidel", "step (s)": 1e-3})
    return write_report(out / "report.html", rows, figures, notes="synthetic rows", metadata=metadata,
                        csv_files=csv_files, estimate_figures=[estimate], motion_end_s=MOTION_END_S)


def _alt_texts(text):
    return re.findall(r'<img alt="([^"]*)"', text)


def test_report_is_one_self_contained_page(report):
    text = report.read_text()
    sources = re.findall(r'src="([^"]*)"', text)
    assert len(sources) == 10  # 3 figures for each of the 3 (variant, payload) cells, 1 payload estimate
    assert all(s.startswith("data:image/png;base64,") for s in sources)  # nothing to fetch beside it
    assert "<h2>Results</h2>" in text and "<td>robust</td>" in text
    for fmu in ("FlexArmPlant.fmu", "RobustController.fmu", "FlexArmLoop.fmu"):
        assert f"<h3>{fmu}" in text
    assert "input_delay_steps" in text and "flexarm bench --fmu" in text  # no benchmark given: says how


@pytest.mark.parametrize("metres, text", [(3.15e-4, "315 µm"), (2e-2, "20.0 mm"), (1.5, "1.50 m"),
                                          (4.2e-8, "42.0 nm"), (9.996e-4, "1.00 mm"), (0.0, "0 m")])
def test_lengths_take_the_prefix_of_their_value(metres, text):
    assert format_length(metres) == text


def test_results_table_prints_lengths_with_their_prefix(report):
    text = report.read_text()
    assert ">315 µm<" in text and ">158 µm<" in text and ">20.0 mm<" in text  # max, rms, max
    assert "0.315" not in text and "0.000315" not in text


def test_run_metadata_is_on_the_page(report):
    run = report.read_text().split("<h2>Run</h2>", 1)[1].split("<h2>", 1)[0]
    assert f"<td>{flexarm.__version__}</td>" in run
    commit = re.search(r"<th>git commit</th><td>([^<]*)</td>", run).group(1)
    assert re.match(r"[0-9a-f]{40}", commit) or commit == "not a git checkout", commit
    assert re.search(r"<th>date</th><td>\d{4}-\d\d-\d\dT", run)
    assert "links: 3" in run and "plant geometry: linear" in run and "inversion geometry: linear" in run
    assert "master: fmpy" in run and "coupling: gauss-seidel" in run and "step (s): 0.001" in run


def test_csv_links_resolve_from_the_page(report):
    links = re.findall(r'<a href="([^"]*\.csv)">', report.read_text())
    assert len(links) == len(RUNS)
    assert all(not Path(link).is_absolute() and (report.parent / link).is_file() for link in links), links


def test_payload_estimate_figure_is_shown(report):
    assert [a for a in _alt_texts(report.read_text()) if "online payload estimate" in a]


def test_figure_titles_say_what_is_shown(report):
    titles = _alt_texts(report.read_text())
    assert not [t for t in titles if re.search(r"\w+_\d+kg", t)], titles  # no internal keys (robust_0kg)
    assert ("Robust feedback, 5 kg payload unknown to the controller: joint tracking error e_r (paper Fig. 9)"
            in titles), titles
    for number, quantity, payload in ((7, "joint", "no payload"), (8, "end-effector", "no payload"),
                                      (10, "end-effector", "5 kg")):
        assert [t for t in titles if t.startswith(f"Robust feedback, {payload}") and quantity in t
                and t.endswith(f"(paper Fig. {number})")], (number, titles)
    assert not [t for t in titles if t.startswith("Rigid") and "paper Fig." in t]  # the paper shows no baseline


def test_end_of_motion_is_stated(report):
    assert f"end of the motion (t = {MOTION_END_S:g} s)" in report.read_text()


def _chromium():
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("chromium not installed (Debian: apt-get install chromium)")
    return [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1700,1600"]


def test_report_renders_in_headless_chromium(report, tmp_path):
    """What a user sees: Chromium opens the file from disk and draws the tables and the embedded figures."""
    shot = tmp_path / "report.png"
    subprocess.run(_chromium() + [f"--screenshot={shot}", report.as_uri()], capture_output=True, timeout=120,
                   check=True)
    from matplotlib.image import imread
    pixels = imread(shot)[..., :3]
    colours = np.unique((pixels.reshape(-1, 3) * 255).astype(np.uint8), axis=0)
    # text, table borders and the figures' blue/black/red lines: a page of plain text has a few grey levels
    blueish = (pixels[..., 2] > 0.6) & (pixels[..., 0] < 0.4)
    assert len(colours) > 200 and blueish.sum() > 500, (len(colours), int(blueish.sum()))


def test_figures_are_shown_at_their_natural_width(report, tmp_path):
    """In a 1700 px window no figure is drawn narrower than its PNG (text in it as readable as in the file).
    A copy of the page with a probe script records what Chromium laid out; the report itself has no script."""
    probe = tmp_path / "probe.html"
    probe.write_text(report.read_text().replace("</body>", (
        "<script>addEventListener('load', () => { document.body.dataset.widths = [...document.images]"
        ".map(i => i.getBoundingClientRect().width + ':' + i.naturalWidth).join(' '); });</script></body>")))
    dom = subprocess.run(_chromium() + ["--virtual-time-budget=10000", "--dump-dom", probe.as_uri()],
                         capture_output=True, text=True, timeout=120, check=True).stdout
    widths = [tuple(map(float, pair.split(":"))) for pair in re.search(r'data-widths="([^"]*)"', dom).group(1).split()]
    assert len(widths) == 10 and all(natural > 500 for _, natural in widths), widths
    assert all(shown >= natural for shown, natural in widths), widths
