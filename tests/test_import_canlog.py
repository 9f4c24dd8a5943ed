"""python-can log imports (bench.importers.canlog): logs written by can.Logger of the bench's CAN frames re-import to
the samples that were sent - one logged during a real replay into the twin over socketcand, the others from the
replay's own frame encoder - in every format python-can writes (.blf .asc .log .trc .mf4 .csv)."""

from __future__ import annotations

import time

import can
import numpy as np
import pytest

from bench import recording as R
from bench.replay import Session, encode_can_stream, prepare_stream, replay
from bench.synth import walk
from protocols import can as pcan


@pytest.fixture(scope="module")
def short():
    return walk(path="straight", length_m=6, rate_hz=250, mag_rate_hz=50, seed=2, errors="residual")


def _same_samples(got: R.Recording, st, n_sensors: int):
    assert got.n_samples == st.n and got.n_sensors == n_sensors
    assert np.array_equal(got.t_us, st.t_us) and np.array_equal(got.seq, np.arange(st.n))
    assert np.array_equal(got.accel, st.accel[:, :n_sensors]) and np.array_equal(got.gyro, st.gyro[:, :n_sensors])
    assert np.array_equal(got.status, st.status[:, :n_sensors])
    assert np.array_equal(got.mag_t_us, st.mag_t_us) and np.array_equal(got.mag, st.mag[:, :n_sensors])
    a, g, m = got.scales()
    np.testing.assert_allclose(a, st.accel_lsb[:n_sensors], rtol=1e-6)   # float32 on the wire
    np.testing.assert_allclose(g, st.gyro_lsb[:n_sensors], rtol=1e-6)
    np.testing.assert_allclose(m, st.mag_lsb[:n_sensors], rtol=1e-6)


def test_blf_logged_during_a_real_can_replay_into_the_twin(short, tmp_path):
    from bench.boards.twin import TwinBoard, default_binary
    assert default_binary().exists(), "twin not built: `make build` (make test does)"
    rec = short
    log = tmp_path / "replay.blf"
    logger = can.Logger(str(log))
    with TwinBoard(serial="pty", can=True) as board:
        ctrl = Session.open(board, "serial")   # version/stream_config/status do not fit the CAN tunnel
        sess = Session.open(board, "can")
        link = sess.ch.link
        send, recv = link.send_message, link.recv

        def logged_send(msg):                  # every frame the bench sends, as python-can logs a bus
            send(msg)
            msg.timestamp = time.time()
            logger.on_message_received(msg)

        def logged_recv(timeout=0.0):
            msg = recv(timeout)
            if msg is not None:
                logger.on_message_received(msg)
            return msg
        link.send_message, link.recv = logged_send, logged_recv
        res = replay(sess, rec, geometry="triad", ctrl=ctrl)
        sess.close()
        ctrl.close()
    logger.stop()
    assert res.capture.n_nav > 0
    with pytest.warns(UserWarning, match="no stream_config"):
        got = R.load(log)
    assert R.detect_format(log) == "canlog" and got.meta["source"] == "canlog"
    _same_samples(got, prepare_stream(rec), 4)
    assert got.meta["geometry"]["mode"] == "array" and got.meta["rate_hz"] == pytest.approx(250.0)
    assert "nav_solution" in got.meta["notes"]             # the board's output, logged too, is left out
    assert got.meta["gaps"]["count"] == 0


def _frames(rec, n: int):
    st = prepare_stream(rec.head(n))
    return st, encode_can_stream(st, pcan)


def _write(path, groups, st, extra=()):
    """Each sample's frames at its time (log time 1000 s + t) with can.Logger; `extra` frames mid-way."""
    t = np.r_[st.t_us, st.t_us + st.t_us[-1] + 4000][:len(groups)] * 1e-6 + 1000.0
    with can.Logger(str(path)) as lg:
        for i, g in enumerate(groups):
            for k, m in enumerate(g):
                m.timestamp = float(t[i] + k * 1e-5)
                lg.on_message_received(m)
            for m in extra if i == len(groups) // 2 else ():
                m.timestamp = float(t[i] + 5e-4)
                lg.on_message_received(m)


@pytest.mark.parametrize("suffix", [".asc", ".log", ".trc", ".mf4", ".csv"])
def test_every_python_can_format_round_trips(short, tmp_path, suffix):
    st, groups = _frames(short, 150 if suffix == ".mf4" else 400)
    other = [*pcan.encode("nav_solution", 0, 0, sample_seq=7, pos=[1, 2, 3], vel=[0, 0, 0], quat=[1, 0, 0, 0],
                          cov=[0] * 9, parity=0, stance_bitmap=0, stance_count=0, stance=1, fault_mask=0, reserved=0),
             can.Message(arbitration_id=0x7ff, data=b"\x01\x02", is_extended_id=False),     # another device
             can.Message(arbitration_id=0x123, data=b"", is_error_frame=True)]
    path = tmp_path / f"x{suffix}"
    _write(path, groups, st, other)
    assert R.detect_format(path) == "canlog"
    with pytest.warns(UserWarning):
        got = R.load(path)
    _same_samples(got, st, 4)
    notes = got.meta["notes"]
    assert "nav_solution 1" in notes and "can_unknown_id 1" in notes
    if suffix not in (".trc", ".csv"):      # formats that keep error frames
        assert "1 error/remote/CAN FD frames skipped" in notes


def test_single_sensor_scales_and_errors(tmp_path):
    rec = walk(path="straight", length_m=4, rate_hz=250, mag_rate_hz=50, seed=3, mode="single")
    st, groups = _frames(rec, 300)
    path = tmp_path / "one.blf"
    _write(path, groups, st)
    got = R.load(path, accel_counts_per_mps2=200.0, gyro_counts_per_radps="900", mag_counts_per_uT=[6.0])
    assert got.n_sensors == 1 and got.meta["geometry"]["mode"] == "single" and not got.meta["import_warnings"]
    assert got.scales()[0][0] == 200.0 and got.scales()[1][0] == 900.0 and got.scales()[2][0] == 6.0
    assert np.array_equal(got.accel[:, 0], st.accel[:, 0])
    # two replays in one log: refused, not silently joined
    path2 = tmp_path / "two.blf"
    _write(path2, groups + groups, st)
    with pytest.raises(R.RecordingError, match="more than one stream"):
        R.load(path2, fmt="canlog", accel_counts_per_mps2=200.0, gyro_counts_per_radps=900.0, mag_counts_per_uT=6.0)
    path3 = tmp_path / "none.blf"
    with can.Logger(str(path3)) as lg:
        lg.on_message_received(can.Message(arbitration_id=0x7ff, data=b"\x00", timestamp=1.0))
    with pytest.raises(R.RecordingError, match="no imu_sample frames among 1 CAN messages"):
        R.load(path3)
    with pytest.raises(R.RecordingError, match="expected 1 or 1 positive numbers"):
        R.load(path, accel_counts_per_mps2="1 2")
