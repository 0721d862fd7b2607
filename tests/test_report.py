"""report.html (flexarm demo): one self-contained page, and what headless Chromium shows of it."""
import re
import shutil
import subprocess

import numpy as np
import pytest

from flexarm.metrics import LoopTrace
from flexarm.plots import plot_closed_loop
from harness.report import write_report


def _trace(scale):
    t = np.linspace(0.0, 1.0, 50)
    circle = np.stack([np.cos(t), np.sin(t)], axis=1)
    zeros = np.zeros((50, 3))
    return LoopTrace(times=t, q_r=zeros + scale, qd_r=zeros, q_rd=zeros, tip=circle * (1 + scale),
                     tip_desired=circle, tau=zeros, tip_deflection=zeros, wall_s=0.5)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    rows, figures = [], {}
    for variant, payload, scale in (("robust", 0.0, 1e-4), ("robust", 5.0, 2e-2), ("rigid", 0.0, 5e-2)):
        figures[variant, payload] = plot_closed_loop(_trace(scale), out / "plots", f"{variant}_{payload:g}")
        rows.append({"variant": variant, "payload_kg": payload, "tip_error_max_m": scale, "tip_error_rms_m": scale / 2,
                     "joint_error_max_rad": [scale] * 3, "wall_s": 0.5, "rtf": 2.0})
    return write_report(out / "report.html", rows, figures, notes="synthetic rows")


def test_report_is_one_self_contained_page(report):
    text = report.read_text()
    sources = re.findall(r'src="([^"]*)"', text)
    assert len(sources) == 9  # 3 figures for each of the 3 (variant, payload) cells
    assert all(s.startswith("data:image/png;base64,") for s in sources)  # nothing to fetch beside it
    assert "<h2>Results</h2>" in text and "<td>robust</td>" in text and ">20<" in text  # 2e-2 m in mm
    for fmu in ("FlexArmPlant.fmu", "RobustController.fmu", "FlexArmLoop.fmu"):
        assert f"<h3>{fmu}" in text
    assert "input_delay_steps" in text and "flexarm bench --fmu" in text  # no benchmark given: says how


def test_report_renders_in_headless_chromium(report, tmp_path):
    """What a user sees: Chromium opens the file from disk and draws the tables and the embedded figures."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("chromium not installed (Debian: apt-get install chromium)")
    shot = tmp_path / "report.png"
    subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                    f"--screenshot={shot}", "--window-size=1400,1600", report.as_uri()],
                   capture_output=True, timeout=120, check=True)
    from matplotlib.image import imread
    pixels = imread(shot)[..., :3]
    colours = np.unique((pixels.reshape(-1, 3) * 255).astype(np.uint8), axis=0)
    # text, table borders and the figures' blue/black/red lines: a page of plain text has a few grey levels
    blueish = (pixels[..., 2] > 0.6) & (pixels[..., 0] < 0.4)
    assert len(colours) > 200 and blueish.sum() > 500, (len(colours), int(blueish.sum()))
