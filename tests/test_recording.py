"""Recording format: round trip, validation errors, SI conversion, the one recording API (cut, validate, geometry,
gaps), OpenShoe import of the repository walks."""

from __future__ import annotations

import json
import math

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


def test_openshoe_repository_walks_import():
    """The four OpenShoe walks in the repository's datasets/ (xz), read directly: every row, on the device grid."""
    from bench.importers.text import read_text
    walks = datasets.openshoe_walks()
    assert [datasets.logical_name(w) for w in walks] == [f"walk_100521_{k}.txt" for k in (2, 3, 30, 44)]
    for w in walks:
        rec = load(w)
        lines = [l for l in read_text(w).lines[4:] if l.strip()]
        nan_rows = sum("nan" in l for l in lines)
        assert rec.n_samples == len(lines) and rec.meta["import_warnings"] == []
        assert 249.5 < rec.meta["rate_hz"] < 250.0  # device clock ~250 Hz, measured against the host clock
        dt = np.diff(rec.t_us)
        assert dt.min() >= 4003 and dt.max() <= 4005  # uniform grid
        assert rec.meta["gaps"]["count"] == 0 and rec.gaps() == []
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
    monkeypatch.delenv("PYRANAV_DATASETS", raising=False)
    assert datasets.location() == (datasets.REPO_DATASETS, "repository datasets/")
    monkeypatch.setenv("PYRANAV_DATASETS", str(tmp_path / "nowhere"))
    assert datasets.location()[1] == "$PYRANAV_DATASETS"
    with pytest.raises(datasets.DatasetsMissing, match=r"\$PYRANAV_DATASETS=.*nowhere is not a directory"):
        datasets.datasets_root()
    assert datasets.datasets_root(required=False) is None and datasets.openshoe_walks(required=False) == []
    (tmp_path / "ds" / "openshoe").mkdir(parents=True)
    monkeypatch.setenv("PYRANAV_DATASETS", str(tmp_path / "ds"))
    with pytest.raises(datasets.DatasetsMissing, match="no OpenShoe walks"):
        datasets.openshoe_walks()
    (tmp_path / "ds" / "openshoe" / "walk_1.txt").write_text(openshoe_text())
    assert [p.name for p in datasets.openshoe_walks()] == ["walk_1.txt"]
    # an override may hold the walks plain or compressed; the plain file wins when both are there
    import lzma
    (tmp_path / "ds" / "openshoe" / "walk_2.txt.xz").write_bytes(lzma.compress(openshoe_text(n=7).encode()))
    assert [p.name for p in datasets.openshoe_walks()] == ["walk_1.txt", "walk_2.txt.xz"]
    assert datasets.resolve("openshoe/walk_2.txt").name == "walk_2.txt.xz"
    assert datasets.resolve("openshoe/walk_1.txt").name == "walk_1.txt"
    assert load(datasets.resolve("openshoe/walk_2.txt")).n_samples == 7


# ------------------------------------------------------------------------------- one recording API (issue 12)

FAULTS = [{"kind": "stuck", "sensor": 1, "channel": "gyro", "start_s": 3.0, "end_s": 5.0},
          {"kind": "dying", "sensor": 2, "start_s": 6.0, "ramp_s": 1.0}]


@pytest.fixture(scope="module")
def faulty_walk():
    from bench.synth import walk
    return walk(path="straight", length_m=6.0, seed=5, faults=FAULTS, errors="residual")


def test_head_and_crop_cut_the_fault_mask_too(faulty_walk, tmp_path):
    """Regression: hil.run.cut shortened the truth but not truth.fault_mask (7,028 truth rows, 14,057 mask entries),
    validate passed it and save() failed. Recording.head/crop are now the only cutters."""
    rec = faulty_walk
    n = rec.n_samples // 2
    assert rec.truth.fault_mask.shape == rec.truth.t_us.shape and rec.truth.fault_mask.any()
    for part in (rec.head(n), rec.crop(0.0, n / 1000.0)):
        tr = part.truth
        assert part.n_samples == n and len(tr.t_us) == n and tr.t_us[-1] == part.t_us[-1]
        for arr in (tr.p, tr.v, tr.q, tr.stance, tr.f_b, tr.w_b, tr.fault_mask):
            assert len(arr) == n
        assert np.array_equal(tr.fault_mask, rec.truth.fault_mask[:n])
        assert part.mag_t_us[-1] <= part.t_us[-1] and len(part.mag_t_us) == len(rec.mag_t_us[rec.mag_t_us <= part.t_us[-1]])
        part.validate()
        back = load(save(part, tmp_path / "half.rec"))
        assert np.array_equal(back.truth.fault_mask, tr.fault_mask)
        assert part.meta["closed_loop"] is False and part.meta["path_length_m"] is None
    late = rec.crop(4.0, 7.0)  # a middle part keeps its absolute times and its mask
    k = (rec.truth.t_us >= 4_000_000) & (rec.truth.t_us < 7_000_000)
    assert np.array_equal(late.truth.fault_mask, rec.truth.fault_mask[k]) and late.t_us[0] == 4_000_000
    assert rec.head(rec.n_samples + 5) is rec
    with pytest.raises(ValueError, match="leaves no samples"):
        rec.head(0)


@pytest.mark.parametrize("column, width", [("stance", None), ("f_b", 3), ("w_b", 3), ("fault_mask", None),
                                           ("p", 3), ("q", 4)])
def test_validate_checks_every_truth_column(faulty_walk, column, width):
    from dataclasses import replace
    tr = faulty_walk.truth
    short = getattr(tr, column)[:-1]
    bad = replace(faulty_walk, truth=replace(tr, **{column: short}))
    with pytest.raises(RecordingError) as err:
        bad.validate("w.rec")
    k = len(tr.t_us)
    assert f"w.rec, truth {column}: expected shape ({k}{',' if width is None else ', ' + str(width)})" in str(err.value)
    assert f"got ({k - 1}" in str(err.value)


def test_geometry_is_derived_in_one_place(faulty_walk, tmp_path):
    from reference import geometry as geo
    g = faulty_walk.geometry()
    assert np.array_equal(g.C, np.array(faulty_walk.meta["geometry"]["rotations"])) and g.n == 4
    assert np.array_equal(g.r, np.array(faulty_walk.meta["geometry"]["lever_arms_m"]))
    # nominal rotations: the pyramid of reference.geometry, alpha defaulting to ALPHA_OPT_DEG (never a literal)
    rec = small_recording(s=2)
    rec.meta["geometry"]["alpha_deg"] = None
    rec.meta["geometry"]["azimuths_deg"] = None
    nom = rec.geometry()
    ref = geo.pyramid(geo.ALPHA_OPT_DEG, present=(0, 1))
    assert nom.alpha_deg == geo.ALPHA_OPT_DEG and np.allclose(nom.C, ref.C, atol=1e-15)
    assert np.array_equal(nom.r, [[0.01, 0.0, 0.0]] * 2)
    rec.meta["geometry"]["alpha_deg"] = 30.0
    rec.meta["geometry"]["azimuths_deg"] = [10.0, 100.0]
    assert np.allclose(rec.geometry().C[1], geo.mounting_rotation(np.radians(30.0), np.radians(100.0)))
    from bench.navigation import geometry_of  # the old name is a wrapper
    assert np.array_equal(geometry_of(rec).C, rec.geometry().C)
    (tmp_path / "one.txt").write_text(openshoe_text())
    one = load(tmp_path / "one.txt")
    assert one.geometry().name == "single" and np.array_equal(one.geometry().C, [np.eye(3)])
    two = small_recording(s=2)
    two.meta["geometry"] = single_geometry()
    with pytest.raises(RecordingError, match="'single' needs 1 sensor, the recording has 2"):
        two.geometry()


def test_needs_requantise(faulty_walk):
    from hil.run import _needs_requantise
    assert faulty_walk.meta["count_dtype"] == "int16"
    assert faulty_walk.needs_requantise  # int16, but the magnetometer is in AK8963 axes
    wire = faulty_walk.requantise()
    assert not wire.needs_requantise and _needs_requantise(faulty_walk) and not _needs_requantise(wire)
    no_mag = small_recording()
    no_mag.mag = no_mag.mag_status = None
    no_mag.mag_t_us = np.zeros(0, np.int64)
    assert not no_mag.needs_requantise
    no_mag.meta["count_dtype"] = "int32"
    assert no_mag.needs_requantise


def test_gaps_stored_and_recomputed(tmp_path):
    """meta["gaps"] always describes the data: on save, on load, after a cut; Recording.gaps(max_periods)."""
    rec = small_recording(n=500)
    keep = np.r_[0:200, 207:300, 303:500]  # 7 samples lost (8 periods: a gap), then 3 lost (4 periods: not one)
    rec = rec._subset(keep, np.ones(len(rec.mag_t_us), bool), keep, "lost samples", False)
    g = rec.meta["gaps"]
    assert g["count"] == 1 and g["max_periods"] == 5.0 and g["missing_samples"] == 7
    assert g["gaps"][0] == {"index": 200, "t_start_s": pytest.approx(1.199), "duration_s": pytest.approx(0.008),
                            "missing": 7}
    assert [x.index for x in rec.gaps(3.0)] == [200, 293] and rec.gaps(10.0) == []
    assert rec.gap_summary(3.0)["count"] == 2
    back = load(save(rec, tmp_path / "g.rec"))
    assert back.meta["gaps"] == g
    raw = json.loads((tmp_path / "g.rec" / "meta.json").read_text())
    assert raw["gaps"]["count"] == 1
    assert back.head(150).meta["gaps"]["count"] == 0
