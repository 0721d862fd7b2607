"""Dask batch of closed-loop co-simulations: rows, metrics, failures recorded without stopping the sweep."""

import csv
from pathlib import Path

import numpy as np
import pytest

from harness.batch import (box_corners, monte_carlo_cases, payload_sweep, plot_summary, run_batch, run_case, variant_cases,
                           write_table)

METRICS = ("tip_error_max_m", "tip_error_rms_m", "joint_error_max_rad", "joint_error_rms_rad",
           "max_tip_deflection_m", "payload_kg", "wall_s", "rtf", "completed", "message")


@pytest.fixture(scope="module")
def rows(fmu_pair):
    plant, controller, _ = fmu_pair
    cases = payload_sweep([0.0, 5.0, -1.0], stop_time=0.5)  # -1 kg: the plant must reject it
    return run_batch(plant, controller, cases, workers=2, progress=False)


def test_batch_rows_have_metrics(rows):
    assert [r["payload_mass"] for r in rows] == [0.0, 5.0, -1.0]  # order of the cases
    for r in rows[:2]:
        assert r["status"] == "ok", r.get("error")
        assert set(METRICS) <= set(r)
        assert r["completed"] and r["last_time_s"] == pytest.approx(0.5)
        assert len(r["joint_error_max_rad"]) == 3 and r["tip_error_max_m"] >= r["tip_error_rms_m"] >= 0


def test_batch_failed_case_recorded(rows):
    bad = rows[2]
    assert bad["status"] in ("failed", "error")
    assert "payload" in bad["error"] or "status" in bad["error"], bad["error"]
    print("failed case:", bad["status"], bad["error"])


def test_run_case_nonexistent_fmu(tmp_path):
    row = run_case(str(tmp_path / "missing.fmu"), str(tmp_path / "missing2.fmu"), {"payload_mass": 1.0})
    assert row["status"] == "error" and "missing.fmu" in row["error"] and row["payload_mass"] == 1.0


def test_table_and_plot(rows, tmp_path):
    path = write_table(rows, tmp_path / "rows.csv")
    with open(path) as f:
        table = list(csv.DictReader(f))
    assert len(table) == 3 and {"tip_error_max_m", "joint_error_max_rad_1", "status", "error"} <= set(table[0])
    png = plot_summary(rows, tmp_path / "summary.png")
    assert open(png, "rb").read(8) == b"\x89PNG\r\n\x1a\n"


def test_monte_carlo_cases():
    cases = monte_carlo_cases(200, seed=3, spread=0.05, payload_range=(0, 5))
    assert cases == monte_carlo_cases(200, seed=3)
    assert all(0 <= c["payload_mass"] <= 5 for c in cases)
    assert all(abs(c["youngs_modulus"] / 206e9 - 1) <= 0.05 and abs(c["density"] / 8253 - 1) <= 0.05 for c in cases)


def test_per_link_draws_and_box_corners():
    from flexarm.params import PAPER_ARM

    e0, rho0 = PAPER_ARM.youngs_modulus[0], PAPER_ARM.density[0]
    cases = monte_carlo_cases(50, seed=4, spread=0.1, per_link=True)
    e = np.array([c["youngs_modulus"] for c in cases]) / e0
    rho = np.array([c["density"] for c in cases]) / rho0
    assert e.shape == rho.shape == (50, PAPER_ARM.n_links)
    assert np.all(np.abs(e - 1) <= 0.1) and np.all(np.abs(rho - 1) <= 0.1)
    assert np.abs(e - 1).max() > 0.09  # the draws fill the box
    assert len({tuple(row) for row in e}) == 50 and not np.allclose(e[:, 0], e[:, 1])  # each link its own
    corners = box_corners(0.1)
    assert sorted((c["payload_mass"], round(c["youngs_modulus"] / e0, 6), round(c["density"] / rho0, 6))
                  for c in corners) == sorted((m, x, y) for m in (0.0, 5.0) for x in (0.9, 1.1) for y in (0.9, 1.1))


def test_sensor_variants_run_in_process_only():
    with pytest.raises(ValueError, match="variant tip-robust runs in process only"):
        variant_cases(payload_sweep([0.0]), ["tip-robust"])
    assert variant_cases(payload_sweep([0.0]), ["tip-robust"], engine="inprocess") == [
        {"payload_mass": 0.0, "variant": "tip-robust"}]


def test_cli_batch_on_an_existing_scheduler(fmu_pair, tmp_path, capsys):
    """`flexarm batch --scheduler ADDRESS` sends the runs to a dask.distributed scheduler it did not start
    (how users outgrow one machine); the table, the plot and the JSON summary come back."""
    import json

    from dask.distributed import LocalCluster

    from harness.cli import main

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        code = main(["batch", "--fmus", str(Path(fmu_pair[0]).parent), "--payload", "0", "-1", "--scheduler",
                     cluster.scheduler_address, "--out", str(tmp_path / "sweep.csv"), "--json"])
        served = "case" in cluster.scheduler.task_prefixes  # the runs' task keys are case-<i>-<ns>
    assert code == 0 and served
    summary = json.loads(capsys.readouterr().out)
    assert summary["runs"] == 2 and summary["failed"] == 1  # -1 kg refused by the plant, recorded, not lost
    with open(summary["table"]) as f:
        table = list(csv.DictReader(f))
    assert table[0]["status"] == "ok" and table[1]["status"] in ("failed", "error")
    assert float(table[0]["last_time_s"]) == pytest.approx(12.5)
    assert open(summary["plot"], "rb").read(4) == b"\x89PNG"


def test_in_process_engine_is_the_fmu_loop(fmu_pair):
    """``--engine inprocess`` (what the 200-sample Monte Carlo uses) gives the FMU engine's metrics for a
    Monte Carlo case, both variants, over the first 1 s of the window (payload, E and rho off-nominal): the
    tracking errors identical to the last bit (the FMUs wrap the same components)."""
    plant, controller, _ = fmu_pair
    cases = variant_cases([{"payload_mass": 3.7, "youngs_modulus": 2.1e11 * 1.03, "density": 7800 * 0.98,
                            "stop_time": 0.5}])
    for case in cases:
        fmu, local = (run_case(plant, controller, case, engine=e) for e in ("fmu", "inprocess"))
        assert fmu["status"] == local["status"] == "ok", (fmu.get("error"), local.get("error"))
        for key in ("tip_error_max_m", "tip_error_rms_m", "joint_error_max_rad"):
            assert np.array_equal(fmu[key], local[key]), (case["variant"], key, fmu[key], local[key])
        # the FMU's deflection output and flexarm.model.tip_deflections round differently: 6e-16 relative
        np.testing.assert_allclose(fmu["max_tip_deflection_m"], local["max_tip_deflection_m"], rtol=1e-14)
    with pytest.raises(ValueError, match="engine"):
        run_batch(plant, controller, cases, engine="gpu")


def test_in_process_engine_is_the_fmu_loop_on_the_default_build(default_fmus):
    """The same on the default build (quadratic geometry, whose tip is where rounding could differ: the plant
    FMU's tip output and the in-process metrics' tip are one compiled function), with the instance pool a batch
    worker uses: identical to the last bit."""
    plant, controller = (str(default_fmus[role]["path"]) for role in ("plant", "controller"))
    case = {"payload_mass": 1.3, "youngs_modulus": 2.1e11 * 0.97, "density": 7800 * 1.04, "stop_time": 0.5}
    for _ in range(2):  # the second through the pooled instances of the first
        fmu, local = (run_case(plant, controller, case, engine=e) for e in ("fmu", "inprocess"))
        assert fmu["status"] == local["status"] == "ok", (fmu.get("error"), local.get("error"))
        for key in ("tip_error_max_m", "tip_error_rms_m", "joint_error_max_rad"):
            assert np.array_equal(fmu[key], local[key]), (key, fmu[key], local[key])
    assert "varies only" in run_case(plant, controller, {"length": 2.0}, engine="inprocess")["error"]
