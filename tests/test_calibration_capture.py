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


class SocketcandUnit(threading.Thread):
    """The same unit on CAN: a socketcand text-protocol server on 127.0.0.1 (python-can's socketcand interface
    connects to it), commands and ACKs through the protocol's tunnel ids, samples as the protocol's frame groups."""

    def __init__(self, rec):
        super().__init__(daemon=True)
        import socket
        self.rec = rec
        self.srv = socket.socket()
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(1)
        self.port = self.srv.getsockname()[1]
        self.stop_flag = False
        self.sent = 0
        self.streaming = False

    @staticmethod
    def _line(m) -> bytes:
        data = "".join(f"{b:02X}" for b in bytes(m.data))     # one hex string, as socketcand sends it
        return f"< frame {m.arbitration_id:03X} {time.time():.6f} {data} >".encode()

    def run(self):
        self.srv.settimeout(0.2)
        while not self.stop_flag:              # the board's probe connects first and closes: serve each in turn
            try:
                conn, _ = self.srv.accept()
            except TimeoutError:
                continue
            self.serve(conn)
        self.srv.close()

    def serve(self, conn):
        import can
        from protocols import can as pcan
        import select
        conn.settimeout(None)                   # blocking sends (the client may be busy); reads polled by select
        conn.sendall(b"< hi >")
        asm = pcan.FrameAssembler()
        batch = pcan.encode_batch("imu_sample", np.arange(self.rec.n_samples), self.rec.t_us,
                                  accel=self.rec.accel, gyro=self.rec.gyro, status=self.rec.status)
        buf = b""
        while not self.stop_flag:
            try:
                if select.select([conn], [], [], 0.002 if self.streaming else 0.01)[0]:
                    chunk = conn.recv(65536)
                    if not chunk:
                        conn.close()
                        return
                    buf += chunk
            except OSError:
                return
            while b">" in buf:
                msg, buf = buf.split(b">", 1)
                words = msg.decode().strip().lstrip("<").split()
                if not words:
                    continue
                if words[0] in ("open", "rawmode"):
                    conn.sendall(b"< ok >")
                elif words[0] == "send":
                    cid, n = int(words[1], 16), int(words[2], 16)
                    data = bytes(int(x, 16) for x in words[3:3 + n])
                    for fr in asm.feed(can.Message(arbitration_id=cid, data=data, is_extended_id=False)):
                        if not hasattr(fr, "fields"):
                            continue
                        if fr.name == "stream_start":
                            self.streaming = True
                        if fr.name == "stream_stop":
                            self.streaming = False
                        for m in pcan.encode("ack", fr.seq, 0, cmd_type=spec.message(fr.name).type_id,
                                             cmd_seq=fr.seq):
                            conn.sendall(self._line(m))
            if self.streaming and self.sent < self.rec.n_samples:
                k = min(self.rec.n_samples, self.sent + 50)
                conn.sendall(b"".join(self._line(m) for i in range(self.sent, k) for m in batch[i]))
                self.sent = k
        conn.close()


def test_capture_over_can_with_given_scaling(tmp_path):
    import logging
    logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)
    from calibration.capture import stream_config_from
    from calibration.session import TARGETS
    targets = np.array([np.array(v, float) / np.linalg.norm(v) for v in TARGETS.values()])
    # 50 Hz and quick turns keep the frame count small: python-can's socketcand client parses ~10k frames/s
    rec = calibration_session(len(targets) + 2, seed=72, rate_hz=50, hold_s=3.5, move_s=1.0,
                              dirs=np.vstack([targets, targets[:2] * -1 + 0.3]))
    unit = SocketcandUnit(rec)
    unit.start()
    board = HardwareBoard(can=f"socketcand:can0,host=127.0.0.1,port={unit.port}")
    board.start()
    a_cps, g_cps, _ = rec.scales()
    lines = []
    try:
        # the emulated unit speaks the single-frame tunnel only (no ISO-TP): a unit of the older protocol
        from bench.capture import Capture
        from bench.replay import CanChannel
        sess = Session(CanChannel(board.open_link("can"), Capture(), tunnel=True), board)
        cfg = stream_config_from(4, 50.0, float(a_cps[0]), float(g_cps[0]))
        out = capture(sess, tmp_path / "can.rec", min_poses=12, hold_s=3.0, max_s=120, printer=lines.append,
                      stream_config=cfg)
        sess.close()
    finally:
        unit.stop_flag = True
        board.stop()
        unit.join(5)
    assert "session sufficient" in lines[-1]
    cap = load(out)
    np.testing.assert_array_equal(cap.accel, rec.accel[:cap.n_samples])
    np.testing.assert_allclose(cap.scales()[0], a_cps, rtol=1e-6)
    assert len(solve(cap).poses) >= 12
