"""Capture: decoding of a board's byte stream into tables, stance bitmaps, live samples -> recording, save."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from bench import recording as R
from bench.capture import Capture
from protocols import serial as ps


def _nav(seq, bitmap, count, stance=1, fault=0):
    return ps.encode("nav_solution", seq, seq * 1000, sample_seq=seq, pos=[seq * 0.01, -seq * 0.02, 0.5],
                     vel=[0.1, 0.2, 0.3], quat=[1, 0, 0, 0], cov=[0.1] * 9, parity=1.5, stance_bitmap=bitmap,
                     stance_count=count, stance=stance, fault_mask=fault)


def test_nav_tables_and_stance_bitmap_any_chunking(tmp_path):
    # outputs every 4 samples; bitmap bit i = stance at sample_seq - i
    stream = _nav(3, 0b1011, 4) + b"\x00garbage\x00" + _nav(7, 0b0000, 4) + _nav(11, 0b1111, 4, fault=4)
    cap = Capture(keep_raw=True)
    for i in range(0, len(stream), 7):          # arbitrary chunk boundaries
        cap.feed_bytes(stream[i:i + 7])
    nav = cap.nav_log(12)
    np.testing.assert_array_equal(nav.sample_seq, [3, 7, 11])
    # 0b1011 at seq 3: samples 3, 2, 0 in stance, 1 not
    np.testing.assert_array_equal(nav.stance_samples, [1, 0, 1, 1, 0, 0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_allclose(nav.pos[:, 1], [-0.06, -0.14, -0.22], rtol=1e-6)
    assert list(nav.fault_mask) == [0, 0, 4]
    assert cap.host_decode_errors == 1 and sum(cap.errors.values()) == 1
    out = cap.save(tmp_path / "cap", 12)
    assert (out / "raw.bin").read_bytes() == stream
    df = pd.read_parquet(out / "nav.parquet")
    assert list(df.sample_seq) == [3, 7, 11] and df.py.iloc[-1] == np.float32(-0.22)
    ev = json.loads((out / "events.json").read_text())
    assert ev["n_nav"] == 3 and sum(ev["host_decode_errors"].values()) == 1


def test_live_samples_become_a_recording(tmp_path):
    cfg = ps.encode("stream_config", 0, 0, n_sensors=4, geometry=1, sample_format=0, sample_rate=1000.0,
                    mag_rate=100.0, alpha=0.6155, accel_lsb=[2048 / 9.80665] * 4, gyro_lsb=[939.65] * 4,
                    mag_lsb=[1 / 0.15] * 4, calib_id=7)
    rng = np.random.default_rng(1)
    acc = rng.integers(-3000, 3000, (20, 4, 3))
    gyr = rng.integers(-3000, 3000, (20, 4, 3))
    frames = cfg + ps.encode_batch("imu_sample", 100, (np.arange(20) * 1000 + 4294960000) % (1 << 32),
                                   accel=acc, gyro=gyr, status=np.zeros((20, 4), int))
    frames += ps.encode("mag_sample", 0, 4294965000, mag=np.ones((4, 3), int) * 333, status=[0] * 4)
    cap = Capture()
    cap.feed_bytes(frames)
    rec = cap.to_recording(source="live-test")
    assert rec.n_samples == 20 and rec.n_sensors == 4
    assert np.all(np.diff(rec.t_us) == 1000)          # u32 wrap of the device clock unwrapped
    np.testing.assert_array_equal(rec.accel, acc)
    si = rec.si()
    np.testing.assert_allclose(si.accel, acc / (2048 / 9.80665), rtol=1e-6)
    assert si.mag.shape == (1, 4, 3)
    np.testing.assert_allclose(si.mag[0, 0], 333 * 0.15, rtol=1e-5)
    p = R.save(rec, tmp_path / "live.rec")
    back = R.load(p)
    np.testing.assert_array_equal(back.gyro, gyr)


def test_snapshots_are_consistent_while_another_thread_feeds():
    """bench live draws from the capture while the replay thread feeds it: every snapshot must be whole (this
    used to fail with "cannot reshape array" when a frame landed between the passes over the list)."""
    import threading
    fields = {"pos": [0.0, 0.0, 0.5], "vel": [0.0] * 3, "quat": [1.0, 0, 0, 0], "cov": [0.1] * 9, "parity": 0.0,
              "stance_bitmap": 1, "stance_count": 1, "stance": 1, "fault_mask": 0}
    cap = Capture()
    n_frames = 20_000
    stop = threading.Event()

    # The feeder pauses at a few checkpoints until the reader has taken a snapshot, so snapshots mid-feed happen
    # by construction (left to the scheduler, a loaded machine once gave the reader a single snapshot); between
    # checkpoints both threads run freely, which is where a torn read would show.
    checkpoints = {2_000, 7_000, 13_000}
    reader_went = threading.Event()

    def feed() -> None:
        for i in range(n_frames):
            if stop.is_set():
                return
            if i in checkpoints:
                reader_went.clear()
                reader_went.wait(timeout=30)
            cap.feed_frame("nav_solution", i, i * 1000, {**fields, "sample_seq": i, "pos": [i * 0.01, 0.0, 0.5]})
    t = threading.Thread(target=feed)
    t.start()
    sizes = []
    try:
        while t.is_alive():
            nav = cap.nav_snapshot()
            k = nav.n_outputs
            assert nav.pos.shape == (k, 3) and nav.cov.shape == (k, 9) and nav.t_us.shape == (k,)
            np.testing.assert_array_equal(nav.sample_seq, np.arange(k))       # a prefix: nothing torn or skipped
            np.testing.assert_allclose(nav.pos[:, 0], np.arange(k) * 0.01)
            sizes.append(k)
            reader_went.set()
    finally:
        stop.set()
        t.join()
    assert len(sizes) >= len(checkpoints) and sizes == sorted(sizes), "snapshots must grow"
    assert any(0 < s < n_frames for s in sizes), "no snapshot was taken while the feeder ran"
    assert cap.nav_snapshot().n_outputs == n_frames
