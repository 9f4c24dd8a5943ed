"""Imports of the bench's own captures (bench.importers.capture) and of plain CSV without header or time column."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench import recording as R
from bench.capture import Capture
from bench.replay import encode_serial_stream, prepare_stream, stream_config_fields
from bench.synth import walk
from protocols import serial as pserial

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def stream():
    rec = walk(path="straight", length_m=4, rate_hz=250, mag_rate_hz=50, seed=4, errors="residual")
    return prepare_stream(rec.head(600))


def _board_bytes(st, with_config=True) -> bytes:
    """What a board in LIVE mode sends: its stream_config (the reply to get_config), then samples and a nav frame."""
    cfg = pserial.encode("stream_config", 0, 0, **stream_config_fields(st, "triad")) if with_config else b""
    samples, _, _ = encode_serial_stream(st)
    nav = pserial.encode("nav_solution", 1, 0, sample_seq=3, pos=[0, 0, 0], vel=[0, 0, 0], quat=[1, 0, 0, 0],
                         cov=[0] * 9, parity=0, stance_bitmap=0, stance_count=0, stance=1, fault_mask=0, reserved=0)
    return cfg + samples + nav


def _check(got, st):
    assert got.n_samples == st.n and got.n_sensors == 4
    assert np.array_equal(got.t_us, st.t_us) and np.array_equal(got.seq, np.arange(st.n))
    assert np.array_equal(got.accel, st.accel) and np.array_equal(got.gyro, st.gyro)
    assert np.array_equal(got.status, st.status)
    assert np.array_equal(got.mag_t_us, st.mag_t_us) and np.array_equal(got.mag, st.mag)
    np.testing.assert_allclose(got.scales()[0], st.accel_lsb, rtol=1e-6)
    assert got.meta["rate_hz"] == pytest.approx(250.0)


def test_capture_directory_live_rec_and_raw_bin(stream, tmp_path):
    cap = Capture(keep_raw=True)
    data = _board_bytes(stream)
    for k in range(0, len(data), 1000):           # as received, in pieces
        cap.feed_bytes(data[k:k + 1000])
    d = cap.save(tmp_path / "cap")
    assert (d / "raw.bin").is_file() and (d / "live.rec" / "meta.json").is_file()
    assert R.detect_format(d) == "capture"
    got = R.load(d)
    _check(got, stream)
    assert "live.rec" in got.meta["notes"]
    # without live.rec: the raw byte log, decoded again with the protocol's decoder and its stream_config
    shutil.rmtree(d / "live.rec")
    got = R.load(d)
    _check(got, stream)
    assert got.meta["source"] == "capture" and not got.meta["import_warnings"]
    # a byte log under any name is recognised by its frames
    other = tmp_path / "sniffed.dat"
    other.write_bytes(data)
    assert R.detect_format(other) == "capture"
    p = subprocess.run([sys.executable, "-m", "pyranav", "import", str(d / "raw.bin"), "--out", str(tmp_path / "c.rec")],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    _check(R.load_native(tmp_path / "c.rec"), stream)


def test_capture_without_samples_or_config(stream, tmp_path):
    cap = Capture(keep_raw=True)
    nav = pserial.encode("nav_solution", 1, 0, sample_seq=3, pos=[0, 0, 0], vel=[0, 0, 0], quat=[1, 0, 0, 0],
                         cov=[0] * 9, parity=0, stance_bitmap=0, stance_count=0, stance=1, fault_mask=0, reserved=0)
    cap.feed_bytes(nav * 5)
    d = cap.save(tmp_path / "replay_cap")
    with pytest.raises(R.RecordingError, match="5 nav_solution frames.*a replay's capture holds the board's output"):
        R.load(d)
    raw = tmp_path / "raw.bin"
    raw.write_bytes(_board_bytes(stream, with_config=False))
    with pytest.warns(UserWarning, match="no stream_config"):
        got = R.load(raw)
    assert got.meta["import_warnings"] and got.n_samples == stream.n
    got = R.load(raw, accel_counts_per_mps2=float(stream.accel_lsb[0]), gyro_counts_per_radps=float(stream.gyro_lsb[0]),
                 mag_counts_per_uT=float(stream.mag_lsb[0]))
    _check(got, stream)


def test_headerless_six_column_si_log_at_a_given_rate(tmp_path):
    rng = np.random.default_rng(7)
    n = 2 * 820
    acc = rng.normal([0.1, -0.2, 9.8], 0.05, (n, 3))
    gyr = rng.normal(0.0, 0.01, (n, 3))
    path = tmp_path / "log.csv"
    np.savetxt(path, np.c_[acc, gyr], fmt="%.7f", delimiter=",")
    with pytest.raises(R.RecordingError, match="line 1: no header row: the first line is data; name the columns"):
        R.load(path)
    out = tmp_path / "log.rec"
    p = subprocess.run([sys.executable, "-m", "pyranav", "import", str(path), "--columns", "ax,ay,az,gx,gy,gz",
                        "--units", "si", "--rate", "820", "--out", str(out)], cwd=REPO, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    got = R.load_native(out)
    assert got.n_samples == n and got.meta["rate_hz"] == 820.0 and got.meta["geometry"]["mode"] == "single"
    assert np.array_equal(got.t_us, np.rint(np.arange(n) * 1e6 / 820).astype(np.int64))
    assert got.meta["timing"]["method"].startswith("no time column") and got.meta["gaps"]["count"] == 0
    si = got.si()
    np.testing.assert_allclose(si.accel[:, 0], np.round(acc, 7), atol=5e-7)
    np.testing.assert_allclose(si.gyro[:, 0], np.round(gyr, 7), atol=5e-7)


def test_headerless_variants_units_separators_and_skips(tmp_path):
    # whitespace separated, g and deg/s, a column to skip, a foreign header line replaced by --columns, seq gaps
    lines = ["idx gx gy gz ax ay az junk"] + [f"{k} 1.0 0 0 0 0 1 x" for k in (0, 1, 2, 3, 10, 11, 12)]
    path = tmp_path / "w.txt"
    path.write_text("\n".join(lines) + "\n")
    got = R.load(path, fmt="csv", columns="seq,gx,gy,gz,ax,ay,az,_", units="g-dps", rate_hz=100)
    assert np.array_equal(got.t_us, np.array([0, 1, 2, 3, 10, 11, 12]) * 10_000)
    np.testing.assert_allclose(got.si().accel[0, 0], [0, 0, R.G0], atol=1e-6)
    np.testing.assert_allclose(got.si().gyro[0, 0], [np.radians(1.0), 0, 0], atol=1e-6)
    assert got.meta["gaps"]["count"] == 1 and got.meta["gaps"]["gaps"][0]["missing"] == 6
    assert "replaced by the given columns" in got.meta["notes"]
    # raw counts need their scales; a header without a time column takes --rate
    path2 = tmp_path / "h.csv"
    path2.write_text("ax;ay;az;gx;gy;gz\n" + "1;2;2048;0;0;3\n" * 5)
    with pytest.raises(R.RecordingError, match="no time column"):
        R.load(path2, columns="ax,ay,az,gx,gy,gz")
    with pytest.raises(R.RecordingError, match="need the scale 'accel_counts_per_mps2'"):
        R.load(path2, columns="ax,ay,az,gx,gy,gz", rate_hz=50)
    got = R.load(path2, columns="ax,ay,az,gx,gy,gz", rate_hz=50, accel_counts_per_mps2=2048 / R.G0,
                 gyro_counts_per_radps=100)
    assert got.meta["count_dtype"] == "int16" and got.accel[0, 0, 2] == 2048 and got.t_us[-1] == 80_000
    (tmp_path / "c.csv").write_text("ax,ay,az,gx,gy,gz\n0,0,9.8,0,0,0\n0,0,9.8,0,0,0\n")
    got = R.load(tmp_path / "c.csv", units="si", rate_hz=10)          # a header, no time column
    assert np.array_equal(got.t_us, [0, 100_000])
    with pytest.raises(R.RecordingError, match=r"the given columns column 2: unknown column 'foo'"):
        R.load(path2, columns="ax,foo,az,gx,gy,gz", rate_hz=50)
