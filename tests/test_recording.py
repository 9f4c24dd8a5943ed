"""Recording format: round trip, validation errors, SI conversion, OpenShoe import of the shared walks."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench import datasets
from bench.recording import (AK8963_TO_SENSOR, G0, STATUS_MISSING, STATUS_SATURATED, Recording, RecordingError, Truth,
                             detect_format, load, make_meta, mpu9250_sensor_meta, save, single_geometry)


def small_recording(n=500, s=2, seed=3, with_truth=True) -> Recording:
    rng = np.random.default_rng(seed)
    sensors = [mpu9250_sensor_meta(f"mpu{i}") for i in range(s)]
    geo = {"mode": "array", "alpha_deg": 35.264, "azimuths_deg": [45.0, 135.0][:s],
           "lever_arms_m": [[0.01, 0.0, 0.0]] * s, "rotations": "nominal"}
    meta = make_meta(source="test", sensors=sensors, rate_hz=1000.0, mag_rate_hz=100.0, geometry=geo,
                     calibration_id="cal-7", closed_loop=True, path_length_m=12.5,
                     faults=[{"kind": "dropout", "sensor": 1, "t_start_s": 0.1, "t_end_s": 0.2}])
    t_us = 1_000_000 + np.arange(n, dtype=np.int64) * 1000
    accel = rng.integers(-32768, 32767, (n, s, 3), endpoint=True).astype(np.int16)
    gyro = rng.integers(-32768, 32767, (n, s, 3), endpoint=True).astype(np.int16)
    status = np.zeros((n, s), np.uint8)
    status[100:200, 1] = STATUS_MISSING
    m = n // 10
    mag = rng.integers(-300, 300, (m, s, 3)).astype(np.int16)
    mag_status = np.zeros((m, s), np.uint8)
    truth = None
    if with_truth:
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        truth = Truth(t_us.copy(), rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), q, rng.random(n) > 0.5,
                      rng.normal(size=(n, 3)), rng.normal(size=(n, 3)))
    return Recording(t_us, np.arange(n, dtype=np.int64), accel, gyro, status, meta, t_us[::10].copy(), mag, mag_status,
                     truth)


def test_round_trip_preserves_everything(tmp_path):
    rec = small_recording()
    out = save(rec, tmp_path / "a.rec")
    back = load(out)
    assert detect_format(out) == "native"
    for name in ("t_us", "seq", "accel", "gyro", "status", "mag_t_us", "mag", "mag_status"):
        a, b = getattr(rec, name), getattr(back, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    for name in ("t_us", "p", "v", "q", "stance", "f_b", "w_b"):
        assert np.array_equal(getattr(rec.truth, name), getattr(back.truth, name)), name
    assert back.meta["calibration_id"] == "cal-7" and back.meta["faults"] == rec.meta["faults"]
    assert back.meta["path_length_m"] == 12.5 and back.meta["closed_loop"] is True
    # overwriting replaces the old recording completely, no temporary directories are left behind
    rec2 = small_recording(n=50, with_truth=False)
    save(rec2, out)
    back2 = load(out)
    assert back2.n_samples == 50 and back2.truth is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.rec"]


def test_save_never_replaces_other_directories(tmp_path):
    other = tmp_path / "photos"
    other.mkdir()
    (other / "cat.jpg").write_bytes(b"meow")
    with pytest.raises(RecordingError, match="not a recording directory"):
        save(small_recording(n=10), other)
    assert (other / "cat.jpg").read_bytes() == b"meow"
    f = tmp_path / "notes.txt"
    f.write_text("keep")
    with pytest.raises(RecordingError, match="not a recording directory"):
        save(small_recording(n=10), f)
    assert f.read_text() == "keep"
    with pytest.raises(RecordingError, match="exists"):
        save(small_recording(n=10), save(small_recording(n=10), tmp_path / "r.rec"), overwrite=False)


def test_readable_with_pandas_as_documented(tmp_path):
    rec = small_recording(s=2)
    out = save(rec, tmp_path / "p.rec")
    imu = pd.read_parquet(out / "imu.parquet")
    meta = json.loads((out / "meta.json").read_text())
    assert list(imu.columns[:9]) == ["seq", "t_us", "ax0", "ay0", "az0", "gx0", "gy0", "gz0", "status0"]
    assert imu["ax1"].dtype == np.int16 and imu["status1"].dtype == np.uint8
    # the documented conversion: SI = counts / per-sensor scale
    ax1 = imu["ax1"].to_numpy() / meta["sensors"][1]["accel_counts_per_mps2"]
    assert np.allclose(ax1, rec.accel[:, 1, 0] / (2048.0 / G0))
    truth = pd.read_parquet(out / "truth.parquet")
    assert {"t_us", "px", "qw", "stance", "fx", "wz"} <= set(truth.columns)


def test_si_scales_ak8963_axes_and_missing():
    rec = small_recording()
    si = rec.si()
    assert np.allclose(si.accel[0, 0], rec.accel[0, 0] * G0 / 2048.0)
    assert np.allclose(si.gyro[0, 0], np.radians(rec.gyro[0, 0] / 16.4))
    # AK8963 x = MPU y, y = MPU x, z = -MPU z; 0.15 uT per count
    raw = rec.mag[3, 0] * 0.15
    assert np.allclose(si.mag[3, 0], [raw[1], raw[0], -raw[2]])
    assert np.allclose(AK8963_TO_SENSOR @ AK8963_TO_SENSOR, np.eye(3))
    assert np.isnan(si.accel[150, 1]).all() and np.isfinite(si.accel[150, 0]).all()
    assert si.t[1] - si.t[0] == pytest.approx(1e-3)


def test_requantise_saturates_and_flags():
    rec = small_recording()
    rec.meta["count_dtype"] = "int32"
    rec.accel = rec.accel.astype(np.int32)
    rec.gyro = rec.gyro.astype(np.int32)
    rec.accel[7, 0, 2] = 2048 * 40  # 40 g at 2048 counts/g: beyond +-16 g
    q = rec.requantise(accel_fs_g=16, gyro_fs_dps=2000)
    assert q.accel.dtype == np.int16 and q.accel[7, 0, 2] == 32767
    assert q.status[7, 0] & STATUS_SATURATED and not q.status[8, 0] & STATUS_SATURATED
    assert np.allclose(q.si().accel[9], rec.si().accel[9], atol=G0 / 2048)


def _corrupt(tmp_path, mutate):
    out = save(small_recording(), tmp_path / "c.rec")
    mutate(out)
    with pytest.raises(RecordingError) as err:
        load(out)
    return str(err.value)


def test_bad_json_names_line_and_column(tmp_path):
    msg = _corrupt(tmp_path, lambda p: (p / "meta.json").write_text('{"format": "pyranav-recording",\n  "version": 1,,\n}'))
    assert "meta.json" in msg and "line 2" in msg and "invalid JSON" in msg


def test_missing_meta_key_and_bad_type(tmp_path):
    def drop_rate(p):
        m = json.loads((p / "meta.json").read_text())
        del m["rate_hz"]
        (p / "meta.json").write_text(json.dumps(m))
    assert "key 'rate_hz'" in _corrupt(tmp_path, drop_rate)

    def bad_scale(p):
        m = json.loads((p / "meta.json").read_text())
        m["sensors"][1]["gyro_counts_per_radps"] = "fast"
        (p / "meta.json").write_text(json.dumps(m))
    msg = _corrupt(tmp_path, bad_scale)
    assert "sensors[1].gyro_counts_per_radps" in msg and "expected a number" in msg


def test_missing_column_and_time_going_backwards(tmp_path):
    def drop_col(p):
        df = pd.read_parquet(p / "imu.parquet").drop(columns=["gy1"])
        df.to_parquet(p / "imu.parquet")
    msg = _corrupt(tmp_path, drop_col)
    assert "imu.parquet" in msg and "column 'gy1'" in msg

    def backwards(p):
        df = pd.read_parquet(p / "imu.parquet")
        df.loc[42, "t_us"] = df.loc[40, "t_us"]
        df.to_parquet(p / "imu.parquet")
    msg = _corrupt(tmp_path, backwards)
    assert "row 42" in msg and "strictly increase" in msg

    def float_counts(p):
        df = pd.read_parquet(p / "imu.parquet")
        df["ax0"] = df["ax0"].astype(float)
        df.to_parquet(p / "imu.parquet")
    assert "expected integer" in _corrupt(tmp_path, float_counts)


def test_missing_truth_file_is_an_error(tmp_path):
    msg = _corrupt(tmp_path, lambda p: (p / "truth.parquet").unlink())
    assert "truth.parquet" in msg and "missing" in msg


def test_unknown_format(tmp_path):
    f = tmp_path / "x.bin"
    f.write_bytes(b"\x00\x01garbage")
    with pytest.raises(RecordingError, match="unknown format"):
        load(f)
    with pytest.raises(RecordingError, match="no such file"):
        load(tmp_path / "nope.rec")


# ------------------------------------------------------------------------------------------------ OpenShoe import

OPENSHOE_HEADER = ("\nInertial data.\n\nHeader:      a_x [g]:      a_y [g]:      a_z [g]: ar_x [rad/s]: ar_y [rad/s]: "
                   "ar_z [rad/s]:      Counter: Checksum:     Nr:   Filtered ts[s]: Unfiltered ts[s]:      Pred. ts[s]: "
                   "Freq. [Hz]:      m_x [G]:      m_y [G]:      m_z [G]:\n")


def openshoe_text(n=20, period=0.004):
    rows = []
    for i in range(n):
        mag = "+nan +nan +nan" if i % 5 == 3 else "-0.12 -0.01 -0.46"
        ts = 1000.0 + i * period + (0.0007 if i % 4 in (0, 3) else -0.0007)  # host jitter on a uniform device grid
        rows.append(f"0xcb -0.1 +0.15 +0.99 +0.005 -0.012 +0.001 {130516848 + 78720 * i} 0x15fd {i + 1} "
                    f"{ts:.6f} {ts:.6f} {ts:.6f} 250.0 {mag}")
    return OPENSHOE_HEADER + "\n".join(rows) + "\n"


def test_openshoe_synthetic_file(tmp_path):
    f = tmp_path / "data_inert.txt"
    f.write_text(openshoe_text())
    assert detect_format(f) == "openshoe"
    rec = load(f)
    assert rec.n_sensors == 1 and rec.n_samples == 20 and rec.meta["geometry"]["mode"] == "single"
    assert rec.meta["closed_loop"] is True
    assert np.all(np.diff(rec.t_us) == 4000)  # host jitter removed: the device grid
    si = rec.si()
    assert np.allclose(si.accel[0, 0], np.array([-0.1, 0.15, 0.99]) * G0, atol=1e-6)
    assert np.allclose(si.gyro[0, 0], [0.005, -0.012, 0.001], atol=1e-6)
    assert np.allclose(si.mag[0, 0], [-12.0, -1.0, -46.0], atol=1e-3)
    missing = (rec.mag_status[:, 0] & STATUS_MISSING) != 0
    assert list(np.flatnonzero(missing)) == [3, 8, 13, 18] and np.isnan(si.mag[3]).all()


@pytest.mark.parametrize("mutation, where", [
    # sample Nr k is on line 4 + k of the file
    (lambda t: t.replace(" 0x15fd 6 ", " 0x15fd ", 1), "line 10: expected 17"),
    (lambda t: t.replace("+0.15", "+0.1x5", 1), "line 5 column 3 (a_y): expected a number"),
    (lambda t: t.replace("0xcb", "cbz", 1), "line 5 column 1 (status)"),
    (lambda t: t.replace(" 0x15fd 9 ", " 0x15fd 3 ", 1), "line 13 column 10 (Nr): sample numbers must increase"),
    (lambda t: t.replace("Header:", "Hdr"), "no 'Header:' line"),
])
def test_openshoe_malformed(tmp_path, mutation, where):
    f = tmp_path / "bad.txt"
    f.write_text(mutation(openshoe_text()))
    with pytest.raises(RecordingError) as err:
        load(f, fmt="openshoe")
    assert where in str(err.value) and "bad.txt" in str(err.value)


def openshoe_walks():
    try:
        return datasets.openshoe_walks()
    except datasets.DatasetsMissing as exc:
        pytest.skip(f"shared datasets absent: {exc}")


@pytest.mark.datasets
def test_openshoe_shared_walks_import():
    walks = openshoe_walks()
    assert len(walks) >= 4
    for w in walks:
        rec = load(w)
        lines = [l for l in w.read_text().splitlines()[4:] if l.strip()]
        nan_rows = sum("nan" in l for l in lines)
        assert rec.n_samples == len(lines)
        assert 249.5 < rec.meta["rate_hz"] < 250.0  # device clock ~250 Hz, measured against the host clock
        dt = np.diff(rec.t_us)
        assert dt.min() >= 4003 and dt.max() <= 4005  # uniform grid
        assert int(((rec.mag_status[:, 0] & STATUS_MISSING) != 0).sum()) == nan_rows > 0
        si = rec.si()
        rest = si.accel[:200, 0]
        assert np.linalg.norm(rest.mean(0)) == pytest.approx(G0, rel=0.01)
        assert rest[:, 2].mean() > 0.98 * G0 * 0.98  # z up at rest: +1 g on z
        assert np.abs(si.gyro[:200, 0]).mean() < 0.02
        field = np.nanmean(si.mag[:200, 0], axis=0)
        assert 40 < np.linalg.norm(field) < 60  # Earth field, uT
        assert math.degrees(math.atan2(-field[2], math.hypot(field[0], field[1]))) > 60  # Stockholm dip ~73 deg
        assert rec.meta["timing"]["dropped_samples"] == 0


def test_datasets_location(monkeypatch, tmp_path):
    monkeypatch.setenv("PYRANAV_DATASETS", str(tmp_path / "nowhere"))
    with pytest.raises(datasets.DatasetsMissing, match=r"\$PYRANAV_DATASETS=.*nowhere is not a directory"):
        datasets.datasets_root()
    assert datasets.datasets_root(required=False) is None and datasets.openshoe_walks(required=False) == []
    (tmp_path / "ds" / "openshoe").mkdir(parents=True)
    monkeypatch.setenv("PYRANAV_DATASETS", str(tmp_path / "ds"))
    with pytest.raises(datasets.DatasetsMissing, match="no OpenShoe walks"):
        datasets.openshoe_walks()
    (tmp_path / "ds" / "openshoe" / "walk_1.txt").write_text(openshoe_text())
    assert [p.name for p in datasets.openshoe_walks()] == ["walk_1.txt"]
