"""Trajectory file format: round trip, validation errors, atomic writes and interpolation on the grid."""

import json
import os

import numpy as np
import pytest

import flexarm
import flexarm.trajectory as trajectory_module
from flexarm.params import PAPER_ARM, ArmParameters
from flexarm.trajectory import (ARRAY_FIELDS, FORMAT_VERSION, Trajectory, TrajectoryFileError, load_trajectory,
                                make_metadata, save_trajectory)

N = 50
CIRCLE = {"centre": [8.0, 3.0], "diameter": 2.0, "start": [9.0, 3.0], "direction": 1, "revolutions": 1.0}


def metadata_for(arm, **extra):
    return make_metadata(arm, duration_s=4.0, circle=CIRCLE, dls_damping_m=1e-3,
                         ilc={"settings": {"gain": 0.5}, "trials": 3, "residual": 1.5e-6},
                         window_s={"pre": 0.5, "post": 0.4}, **extra)


def synthetic(arm=PAPER_ARM, samples=N, seed=0):
    """Random references for ``arm`` (n links, m = n * 2 * n_elements) on t = -0.5 + 0.1 k."""
    n, m = arm.n_links, arm.n_links * 2 * arm.n_elements
    rng = np.random.default_rng(seed)
    columns = {"q_rd": n, "q_rd_dot": n, "q_rd_ddot": n, "q_f": m, "q_f_dot": m, "q_f_ddot": m, "y": n,
               "tau_ff": n, "tip_desired": 2}
    arrays = {name: rng.standard_normal((samples, c)) for name, c in columns.items()}
    return Trajectory(times=np.linspace(-0.5, -0.5 + 0.1 * (samples - 1), samples), **arrays,
                      metadata=metadata_for(arm, note="synthetic"))


def write_raw(path, entries, metadata):
    """An npz written without save_trajectory's checks; ``metadata`` a dict, or bytes used verbatim."""
    text = metadata if isinstance(metadata, bytes) else json.dumps(metadata).encode()
    np.savez(path, metadata=np.frombuffer(text, dtype=np.uint8), **entries)


def arrays_of(traj):
    return {name: getattr(traj, name) for name in ARRAY_FIELDS}


def load_error(path, **kwargs) -> str:
    with pytest.raises(TrajectoryFileError) as info:
        load_trajectory(path, **kwargs)
    message = str(info.value)
    assert str(path) in message
    return message


@pytest.fixture
def traj():
    return synthetic()


# --- round trip -------------------------------------------------------------------------------------------

def test_round_trip_is_bit_exact(tmp_path, traj):
    path = tmp_path / "traj.npz"
    save_trajectory(traj, path)
    back = load_trajectory(path, expected_arm=PAPER_ARM)
    for name in ARRAY_FIELDS:
        original, loaded = getattr(traj, name), getattr(back, name)
        assert loaded.dtype == original.dtype and loaded.shape == original.shape
        assert loaded.tobytes() == original.tobytes(), name
    assert back.metadata == traj.metadata
    assert back.metadata["format_version"] == FORMAT_VERSION == 1
    assert back.metadata["package_version"] == flexarm.__version__
    assert back.metadata["arm_hash"] == PAPER_ARM.parameter_hash()
    assert back.metadata["note"] == "synthetic"
    assert back.arm == PAPER_ARM


def test_round_trip_rigid_arm_without_elastic_coordinates(tmp_path):
    rigid = ArmParameters(n_elements=0)
    path = tmp_path / "rigid.npz"
    save_trajectory(synthetic(rigid), path)
    back = load_trajectory(path, expected_arm=rigid)
    assert back.q_f.shape == (N, 0) and back.q_rd.shape == (N, 3)


def test_file_is_plain_npz_with_json_metadata(tmp_path, traj):
    path = tmp_path / "traj.npz"
    save_trajectory(traj, path)
    with np.load(path, allow_pickle=False) as archive:
        assert sorted(archive.files) == sorted(ARRAY_FIELDS + ("metadata",))
        assert json.loads(archive["metadata"].tobytes().decode("utf-8")) == traj.metadata


def test_make_metadata_returns_json_form():
    md = make_metadata(PAPER_ARM, duration_s=4.0, circle={**CIRCLE, "centre": (8.0, 3.0)}, dls_damping_m=0.0,
                       ilc={"settings": {}, "trials": 0, "residual": 0.0}, window_s={"pre": 0.0, "post": 0.0})
    assert md["circle"]["centre"] == [8.0, 3.0]
    assert md["arm"] == PAPER_ARM.to_dict()


# --- load errors ------------------------------------------------------------------------------------------

def test_missing_file(tmp_path):
    assert "file not found" in load_error(tmp_path / "absent.npz")


def test_directory_is_not_a_file(tmp_path):
    assert "not a regular file" in load_error(tmp_path)


@pytest.mark.parametrize("kind", ["garbage", "truncated", "npy"])
def test_corrupted_file(tmp_path, traj, kind):
    path = tmp_path / "bad.npz"
    if kind == "garbage":
        path.write_bytes(b"this is not a zip archive" * 10)
    elif kind == "truncated":
        save_trajectory(traj, path)
        path.write_bytes(path.read_bytes()[:-200])
    else:
        with open(path, "wb") as f:
            np.save(f, np.zeros(3))
    assert "not a valid .npz archive" in load_error(path)


def test_missing_fields_are_named(tmp_path, traj):
    path = tmp_path / "partial.npz"
    entries = arrays_of(traj)
    del entries["q_f"], entries["tau_ff"]
    write_raw(path, entries, traj.metadata)
    assert "missing field(s): q_f, tau_ff" in load_error(path)


def test_missing_metadata_entry(tmp_path, traj):
    path = tmp_path / "nometa.npz"
    np.savez(path, **arrays_of(traj))
    assert "missing field(s): metadata" in load_error(path)


@pytest.mark.parametrize("name, shape, expected", [
    ("q_rd", (N, 2), (N, 3)),
    ("q_rd_ddot", (N,), (N, 3)),
    ("q_f", (N, 6), (N, 12)),
    ("q_f_ddot", (N - 1, 12), (N, 12)),
    ("y", (N, 4), (N, 3)),
    ("tau_ff", (N, 12), (N, 3)),
    ("tip_desired", (N, 3), (N, 2)),
])
def test_wrong_shape_is_named(tmp_path, traj, name, shape, expected):
    path = tmp_path / "shape.npz"
    entries = arrays_of(traj)
    entries[name] = np.zeros(shape)
    write_raw(path, entries, traj.metadata)
    message = load_error(path)
    assert f"field {name} has shape {shape}, expected {expected}" in message
    assert "n = 3 links, m = 12 elastic coordinates" in message


def test_times_shape_and_too_few_samples(tmp_path, traj):
    path = tmp_path / "short.npz"
    entries = arrays_of(traj)
    entries["times"] = np.zeros((N, 1))
    write_raw(path, entries, traj.metadata)
    assert f"field times has shape {(N, 1)}, expected (N,) with N >= 2" in load_error(path)
    one = synthetic(samples=1)
    write_raw(path, arrays_of(one), one.metadata)
    assert "field times has shape (1,), expected (N,) with N >= 2" in load_error(path)


def test_non_float_array_is_refused(tmp_path, traj):
    path = tmp_path / "int.npz"
    entries = arrays_of(traj)
    entries["y"] = np.zeros((N, 3), dtype=np.int64)
    write_raw(path, entries, traj.metadata)
    assert "field y has dtype int64, expected a float array" in load_error(path)


@pytest.mark.parametrize("name, index, value", [("q_f_dot", (7, 3), np.nan), ("tau_ff", (0, 2), np.inf),
                                                ("times", (30,), -np.inf)])
def test_non_finite_entry_is_located(tmp_path, traj, name, index, value):
    path = tmp_path / "nan.npz"
    entries = arrays_of(traj)
    entries[name] = entries[name].copy()
    entries[name][index] = value
    entries[name][(-1,) * entries[name].ndim] = np.nan  # a later bad entry: only the first is named
    write_raw(path, entries, traj.metadata)
    label = ", ".join(map(str, index))
    assert f"field {name} is not finite: {name}[{label}] = {value!r}" in load_error(path)


def test_times_not_strictly_increasing(tmp_path, traj):
    path = tmp_path / "order.npz"
    entries = arrays_of(traj)
    entries["times"] = traj.times.copy()
    entries["times"][20] = entries["times"][19]
    write_raw(path, entries, traj.metadata)
    t19 = float(traj.times[19])
    assert f"times is not strictly increasing: times[20] = {t19!r} <= times[19] = {t19!r}" in load_error(path)


def test_times_not_uniform(tmp_path, traj):
    path = tmp_path / "uneven.npz"
    h = traj.step
    entries = arrays_of(traj)
    entries["times"] = traj.times.copy()
    entries["times"][10] += 1e-6 * h
    write_raw(path, entries, traj.metadata)
    message = load_error(path)
    assert "times is not a uniform grid: times[10]" in message and "tolerance 1e-09 h" in message
    entries["times"] = traj.times.copy()
    entries["times"][10] += 1e-12 * h  # rounding-level jitter is within the tolerance
    write_raw(path, entries, traj.metadata)
    load_trajectory(path)


def test_other_format_version_is_refused(tmp_path, traj):
    path = tmp_path / "v2.npz"
    write_raw(path, arrays_of(traj), {**traj.metadata, "format_version": 2})
    assert "written with format version 2, this flexarm reads version 1" in load_error(path)


def test_unparsable_metadata(tmp_path, traj):
    path = tmp_path / "json.npz"
    write_raw(path, arrays_of(traj), b'{"format_version": 1, ')
    assert "metadata is not a UTF-8 JSON string" in load_error(path)
    write_raw(path, arrays_of(traj), b"[1, 2]")
    assert "metadata must be a JSON object (dict), got list" in load_error(path)


def test_missing_metadata_keys_are_named(tmp_path, traj):
    path = tmp_path / "keys.npz"
    metadata = {k: v for k, v in traj.metadata.items() if k not in ("dls_damping_m", "window_s")}
    write_raw(path, arrays_of(traj), metadata)
    assert "metadata is missing required key(s): dls_damping_m, window_s" in load_error(path)
    metadata = {k: v for k, v in traj.metadata.items() if k != "circle"}
    write_raw(path, arrays_of(traj), metadata)
    assert "exactly one of the keys circle and path (the tip path), has neither" in load_error(path)
    write_raw(path, arrays_of(traj), {**traj.metadata, "path": {"kind": "line", "start": [9, 3], "end": [8, 3]}})
    assert "has both" in load_error(path)
    metadata = {**metadata, "path": {"kind": "line", "start": [9, 3]}}
    write_raw(path, arrays_of(traj), metadata)
    assert "metadata path is missing key(s): end" in load_error(path)
    write_raw(path, arrays_of(traj), {**metadata, "path": {"kind": "spiral"}})
    assert "metadata path must be a JSON object with kind one of line, move, waypoints, samples" in load_error(path)
    metadata = {**traj.metadata, "ilc": {"settings": {}}}
    write_raw(path, arrays_of(traj), metadata)
    assert "metadata ilc is missing key(s): trials, residual" in load_error(path)


@pytest.mark.parametrize("key, value, expected", [
    ("duration_s", -1.0, "metadata duration_s = -1.0 must be a finite number > 0"),
    ("package_version", 1, "metadata package_version = 1 must be a string"),
    ("window_s", {"pre": "x", "post": 0.0}, "metadata window_s.pre = 'x' must be a finite number >= 0"),
    ("ilc", {"settings": {}, "trials": 1.5, "residual": 0.0}, "metadata ilc.trials = 1.5 must be an integer"),
    ("arm", {**PAPER_ARM.to_dict(), "colour": "red"}, "metadata arm is not a valid ArmParameters: unknown"),
])
def test_bad_metadata_values(tmp_path, traj, key, value, expected):
    path = tmp_path / "values.npz"
    write_raw(path, arrays_of(traj), {**traj.metadata, key: value})
    assert expected in load_error(path)


def test_tampered_arm_is_detected(tmp_path, traj):
    path = tmp_path / "tampered.npz"
    write_raw(path, arrays_of(traj), {**traj.metadata, "arm": {**traj.metadata["arm"], "payload_mass": 5.0}})
    message = load_error(path)
    assert "arm_hash" in message and "does not match the arm parameters" in message


def test_expected_arm_mismatch_lists_parameters(tmp_path, traj):
    path = tmp_path / "traj.npz"
    save_trajectory(traj, path)
    message = load_error(path, expected_arm=PAPER_ARM.replace(payload_mass=5.0, damping_ratio=0.02))
    assert "computed for a different arm" in message
    assert "built for payload_mass = 0.0, the model has payload_mass = 5.0" in message
    assert "built for damping_ratio = 0.01, the model has damping_ratio = 0.02" in message
    assert "lengths" not in message
    assert load_trajectory(path).arm == PAPER_ARM  # no expected arm: no comparison


# --- saving -----------------------------------------------------------------------------------------------

def test_save_leaves_no_temporary_files(tmp_path, traj):
    save_trajectory(traj, tmp_path / "a.npz")
    save_trajectory(synthetic(seed=1), tmp_path / "a.npz")  # overwrite
    assert sorted(os.listdir(tmp_path)) == ["a.npz"]
    assert np.array_equal(load_trajectory(tmp_path / "a.npz").q_f, synthetic(seed=1).q_f)


def test_invalid_trajectory_is_never_written(tmp_path, traj):
    path = tmp_path / "good.npz"
    save_trajectory(traj, path)
    before = path.read_bytes()
    bad = synthetic(seed=1)
    bad.q_rd[3, 1] = np.nan
    with pytest.raises(TrajectoryFileError, match=r"not written: field q_rd is not finite: q_rd\[3, 1\]") as info:
        save_trajectory(bad, path)
    assert str(path) in str(info.value)
    assert path.read_bytes() == before and sorted(os.listdir(tmp_path)) == ["good.npz"]
    with pytest.raises(TrajectoryFileError, match="not JSON-serialisable"):
        save_trajectory(Trajectory(**arrays_of(traj), metadata={**traj.metadata, "extra": object()}), path)
    with pytest.raises(TrajectoryFileError, match="missing required key"):
        save_trajectory(Trajectory(**arrays_of(traj)), path)
    assert path.read_bytes() == before and sorted(os.listdir(tmp_path)) == ["good.npz"]


def test_crash_while_writing_keeps_old_file(tmp_path, traj, monkeypatch):
    path = tmp_path / "good.npz"
    save_trajectory(traj, path)
    before = path.read_bytes()

    def crash(file, **entries):
        file.write(b"PK\x03\x04 half an archive")
        raise KeyboardInterrupt

    monkeypatch.setattr(trajectory_module.np, "savez_compressed", crash)
    with pytest.raises(KeyboardInterrupt):
        save_trajectory(synthetic(seed=1), path)
    assert path.read_bytes() == before and sorted(os.listdir(tmp_path)) == ["good.npz"]


def test_validate_accepts_valid_trajectory(traj):
    traj.validate()


# --- interpolation ----------------------------------------------------------------------------------------

def test_interpolation_exact_at_grid_points(traj):
    for k in range(N):
        refs = traj.interpolate(float(traj.times[k]))
        assert traj.sample_index(float(traj.times[k])) == (k, 0.0)
        assert set(refs) == set(ARRAY_FIELDS) - {"times"}
        for name, value in refs.items():
            assert np.array_equal(value, getattr(traj, name)[k]), (name, k)


def test_interpolation_linear_between_samples(traj):
    h = traj.step
    for k in (0, 17, N - 2):
        for w in (0.25, 0.5, 0.9):
            t = traj.t_start + (k + w) * h
            index, weight = traj.sample_index(t)
            assert index == k and weight == pytest.approx(w, abs=1e-12)
            for name, value in traj.interpolate(t).items():
                samples = getattr(traj, name)
                np.testing.assert_allclose(value, samples[k] + w * (samples[k + 1] - samples[k]),
                                           rtol=0, atol=1e-12)


def test_interpolation_holds_outside_grid(traj):
    for t, k in ((traj.t_start - 3.0, 0), (traj.t_start - 1e-3, 0), (traj.t_end + 1e-3, N - 1),
                 (traj.t_end + 100.0, N - 1)):
        assert traj.sample_index(t) == (k, 0.0)
        for name, value in traj.interpolate(t).items():
            assert np.array_equal(value, getattr(traj, name)[k])


def test_interpolation_returns_copies_and_rejects_non_finite_time(traj):
    traj.interpolate(traj.t_start)["q_rd"][:] = 99.0
    assert not np.any(traj.q_rd == 99.0)
    with pytest.raises(ValueError, match="finite time"):
        traj.interpolate(float("nan"))
