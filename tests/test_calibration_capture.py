"""`calibrate capture` end to end over a real pty: a unit that streams a static multi-pose session in LIVE mode
(the twin has no sensors, so a small protocol-speaking streamer on the pty's master side plays the unit: real
framing, real pyserial link, the real bench Session and Capture), the guide stops the capture when the session is
sufficient, and the saved recording solves."""

from __future__ import annotations

import os
import threading
import time

import numpy as np

from bench.boards.hardware import HardwareBoard
from bench.recording import load
from bench.replay import Session
from bench.synth.calibration import calibration_session
from calibration.capture import capture
from calibration.session import solve
from protocols import serial as pserial
from protocols import spec


class StreamingUnit(threading.Thread):
    """Answers commands with ACK, get_config with stream_config, and streams the recording after stream_start."""

    def __init__(self, fd: int, rec):
        super().__init__(daemon=True)
        self.fd, self.rec = fd, rec
        self.streaming = False
        self.stop_flag = False
        self.sent = 0
        one = [len(pserial.encode("imu_sample", i, int(rec.t_us[i]), accel=rec.accel[i], gyro=rec.gyro[i],
                                  status=rec.status[i])) for i in range(rec.n_samples)]
        self.ends = np.cumsum(one)
        self.wire = pserial.encode_batch("imu_sample", np.arange(rec.n_samples), rec.t_us, accel=rec.accel,
                                         gyro=rec.gyro, status=rec.status)

    def _send(self, name, seq, t_us=0, **f):
        os.write(self.fd, pserial.encode(name, seq, t_us, **f))

    def run(self):
        dec = pserial.Decoder()
        os.set_blocking(self.fd, False)
        r = self.rec
        sc = r.scales()
        n = r.n_samples
        while not self.stop_flag:
            try:
                data = os.read(self.fd, 4096)
            except BlockingIOError:
                data = b""
            except OSError:
                return
            for fr in dec.feed(data):
                if not isinstance(fr, pserial.Frame):
                    continue
                if fr.name == "get_config":
                    self._send("stream_config", 0, n_sensors=r.n_sensors, geometry=1, sample_format=0, reserved=0,
                               sample_rate=r.meta["rate_hz"], mag_rate=0.0, alpha=float(np.arctan(1 / np.sqrt(2))),
                               accel_lsb=sc[0], gyro_lsb=sc[1], mag_lsb=[0.0] * 4, calib_id=0)
                if fr.name == "stream_start":
                    self.streaming = True
                if fr.name == "stream_stop":
                    self.streaming = False
                self._send("ack", fr.seq, cmd_type=spec.message(fr.name).type_id, cmd_seq=fr.seq)
            if self.streaming and self.sent < n:
                k = min(n, self.sent + 200)
                os.set_blocking(self.fd, True)
                os.write(self.fd, self.wire[self.ends[self.sent - 1] if self.sent else 0:self.ends[k - 1]])
                os.set_blocking(self.fd, False)
                self.sent = k
                time.sleep(0.001)
            elif not data:
                time.sleep(0.002)


def test_capture_guides_stops_when_sufficient_and_saves_a_solvable_session(tmp_path, capsys):
    from bench.synth.calibration import fibonacci_dirs
    from calibration.session import TARGETS
    targets = np.array([np.array(v, float) / np.linalg.norm(v) for v in TARGETS.values()])
    dirs = np.vstack([targets, fibonacci_dirs(3)])                 # faces and corners, then 3 more
    rec = calibration_session(len(dirs), seed=71, rate_hz=100, hold_s=3.5, dirs=dirs)
    master, slave = os.openpty()
    import tty
    tty.setraw(slave)
    unit = StreamingUnit(master, rec)
    unit.start()
    board = HardwareBoard(serial=os.ttyname(slave))
    board.start()
    lines = []
    try:
        sess = Session.open(board, "serial")
        out = capture(sess, tmp_path / "cap.rec", min_poses=12, hold_s=3.0, init_s=2.0, max_s=120,
                      printer=lines.append)
        sess.close()
    finally:
        unit.stop_flag = True
        board.stop()
        unit.join(5)
        os.close(master)
        os.close(slave)
    text = "\n".join(lines)
    assert "keep it still for 2 s" in lines[0]
    assert "pose 1 accepted" in text and "12/12 poses" in text
    assert "session sufficient" in lines[-1]
    # it stopped once sufficient, before the unit ran out of poses
    assert unit.sent < rec.n_samples
    cap = load(out)
    assert cap.n_sensors == 4 and cap.n_samples <= unit.sent
    np.testing.assert_array_equal(cap.accel, rec.accel[:cap.n_samples])
    res = solve(cap)
    assert len(res.poses) >= 12
    assert max(np.sqrt(np.mean(s.accel.resid_after ** 2)) for s in res.sensors) < 0.5e-3 * 9.80665
