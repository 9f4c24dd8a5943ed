"""The replay driver, capture and board adapter against the real twin process (build/twin/pyranav-twin).

The twin is built by `make -C firmware all` (part of `make test`, which runs before pytest)."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from bench.boards.base import BoardCrashed, BoardTimeout
from bench.boards.twin import TwinBoard
from bench.replay import Session, encode_serial_stream, prepare_stream, replay
from protocols import spec



pytestmark = pytest.mark.usefixtures("twin_binary")   # tests/conftest.py


@pytest.fixture(scope="module")
def walk():
    from bench import synth
    rec = synth.walk(path="loop170", seed=21, errors="residual")
    return rec.head(8000)          # 8 s at 1 kHz: 5 s still start + 3 s of walking


def _replay(link, rec, **kw):
    b = TwinBoard(can=(link == "can"))
    b.start()
    sess = Session.open(b, link, keep_raw=True)
    ctrl = Session.open(b, "serial") if link == "can" else None
    try:
        res = replay(sess, rec, geometry="triad", params={"nav_output_divider": 8}, ctrl=ctrl, **kw)
    finally:
        sess.close()
        if ctrl:
            ctrl.close()
        b.stop()
    return res, sess


def test_lockstep_serial_no_loss_and_deterministic(walk, tmp_path):
    a, sa = _replay("serial", walk)
    b, sb = _replay("serial", walk)
    na, nb = a.capture.nav_log(a.n_samples), b.capture.nav_log(b.n_samples)
    # every sample consumed, one output per 8 samples, in order, nothing missing
    assert a.n_samples == 8000 and na.n_outputs == 1000
    np.testing.assert_array_equal(na.sample_seq, np.arange(7, 8000, 8))
    assert (na.stance_samples >= 0).all()
    c = a.link_counters()
    assert c["seq_gaps"] == 0 and c["crc_errors"] == 0 and c["host_decode_errors"] == 0 and c["overruns"] == 0
    assert c["frames_ok"] >= 8000 + 800          # imu + mag frames
    # same input bytes -> same navigation output (time from the samples, not the host clock)
    for f in ("pos", "vel", "quat", "cov", "parity", "stance", "fault_mask", "t_us"):
        np.testing.assert_array_equal(getattr(na, f), getattr(nb, f))
    assert a.version["board"] == "twin" and a.version["proto_version"] == spec.PROTOCOL_VERSION
    out = a.capture.save(tmp_path / "cap", a.n_samples)
    import pandas as pd
    df = pd.read_parquet(out / "nav.parquet")
    assert len(df) == 1000 and list(df.sample_seq[:2]) == [7, 15]
    assert (out / "raw.bin").stat().st_size == a.capture.bytes_rx > 1000 * 60


def test_lockstep_can_matches_serial(walk):
    s, _ = _replay("serial", walk.head(3000))
    c, _ = _replay("can", walk.head(3000))
    ns, nc = s.capture.nav_log(3000), c.capture.nav_log(3000)
    assert nc.n_outputs == ns.n_outputs == 375
    np.testing.assert_array_equal(nc.sample_seq, ns.sample_seq)
    # CAN carries the solution quantised (2^-10 m position): same navigation within the quantisation
    assert np.max(np.abs(nc.pos - ns.pos)) <= 2 ** -10
    np.testing.assert_array_equal(nc.stance_samples, ns.stance_samples)
    assert c.link_counters()["seq_gaps"] == 0


def test_crc_injection_is_counted_exactly(walk):
    res, _ = _replay("serial", walk.head(4000), corrupt=7)
    c = res.link_counters()
    assert res.corrupted.size == 7
    assert c["crc_errors"] == 7 and c["host_decode_errors"] == 0


def test_realtime_mode_paces_and_measures_latency(walk):
    rec = walk.head(1500)          # 1.5 s
    t0 = time.monotonic()
    res, _ = _replay("serial", rec, mode="realtime")
    wall = time.monotonic() - t0
    # paced by the timestamps: never faster than real time (slower only when the machine is starved)
    assert 1.49 <= res.wall_s < 4.0 and wall >= 1.49
    assert res.x_realtime <= 1.01
    lat = res.latency_s
    assert lat.size == res.capture.n_nav == 1500 // 8
    assert 0 < np.median(lat) < 0.2


def test_hung_board_is_detected_with_last_output_and_restarted(walk):
    b = TwinBoard()
    b.start()
    sess = Session.open(b, "serial")
    try:
        sess.ping()
        os.kill(b.proc.pid, signal.SIGSTOP)          # the board hangs
        t0 = time.monotonic()
        with pytest.raises(BoardTimeout) as ei:
            replay(sess, walk, stall_s=1.0)
        assert time.monotonic() - t0 < 10
        assert "READY" in ei.value.last_output      # the report carries what the board printed last
        os.kill(b.proc.pid, signal.SIGCONT)
    finally:
        sess.close()
    b.stop_timeout = 1.0
    b.reset()                                        # restarted: the run goes on
    sess = Session.open(b, "serial")
    try:
        res = replay(sess, walk.head(2000))
        assert res.divider == 1 and res.capture.n_nav == 2000
        assert b.restarts == 1
    finally:
        sess.close()
        b.stop()


def test_crashed_board_is_reported(walk):
    b = TwinBoard()
    b.start()
    sess = Session.open(b, "serial")
    try:
        sess.ping()
        os.kill(b.proc.pid, signal.SIGKILL)
        time.sleep(0.2)
        with pytest.raises(BoardCrashed) as ei:
            replay(sess, walk, stall_s=2.0)
        assert "exit code -9" in str(ei.value) or "died" in str(ei.value) or "gone" in str(ei.value)
    finally:
        sess.close()
        b.stop()
    assert b.health().alive is False


def test_serial_stream_encoding_interleaves_mag_in_time_order(walk):
    from protocols import serial as ps
    st = prepare_stream(walk.head(500))
    blob, ends, bad = encode_serial_stream(st)
    frames = [f for f in ps.Decoder().feed(blob)]
    kinds = [f.name for f in frames]
    assert kinds.count("imu_sample") == 500 and kinds.count("mag_sample") == st.mag.shape[0] == 50
    t = [f.t_us for f in frames]
    assert t == sorted(t)
    assert ends[-1] <= len(blob) and np.all(np.diff(ends) > 0)
