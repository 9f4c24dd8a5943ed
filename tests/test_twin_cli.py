"""The twin process as a program: command line, announcements, exit codes, signals, commands over its pty, and the
calibration store in a file (A/B slots: a corrupt newest slot falls back to the previous valid one)."""

from __future__ import annotations

import signal
import subprocess
import time

import numpy as np
import pytest
import serial

from bench.boards.twin import default_binary
from protocols import calib_blob, spec
from protocols import params as pparams
from protocols import serial as pserial

SLOT = 4096  # the twin's storage slot size (docs/firmware.md)


@pytest.fixture(scope="module")
def binary():
    b = default_binary()
    assert b.exists(), f"{b} missing: `make -C firmware all` builds the twin"
    return str(b)


class Twin:
    """The twin on a pty, driven with pyserial and the protocol codec."""

    def __init__(self, binary, *args):
        self.proc = subprocess.Popen([binary, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines = []
        while True:
            line = self.proc.stdout.readline().strip()
            assert line, f"twin exited before READY: {self.proc.stderr.read()}"
            self.lines.append(line)
            if line == "READY":
                break
        ser = [ln for ln in self.lines if ln.startswith("SERIAL ")][0].split()
        assert ser[1] == "pty" and ser[2].startswith("/dev/pts/"), ser
        self.port = serial.Serial(ser[2], timeout=0.05)
        self.dec = pserial.Decoder()
        self.seq = 0

    def command(self, name, timeout=2.0, **fields):
        self.seq += 1
        self.port.write(pserial.encode(name, self.seq, 0, **fields))
        got, end = [], time.monotonic() + timeout
        tid = spec.message(name).type_id
        while time.monotonic() < end:
            for fr in self.dec.feed(self.port.read(4096)):
                if isinstance(fr, pserial.FrameError) or fr.name == "hello":  # hello: boot banner, not a reply
                    continue
                got.append(fr)
                if fr.name in ("ack", "nack") and fr.fields["cmd_type"] == tid and fr.fields["cmd_seq"] == self.seq:
                    return fr, got[:-1]
        raise AssertionError(f"no reply to {name}")

    def ok(self, name, **fields):
        fr, data = self.command(name, **fields)
        assert fr.name == "ack", f"{name} NACKed: {spec.ERROR_NAMES.get(fr.fields.get('code'))}"
        return data

    def stop(self):
        self.port.close()
        self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=5)


def test_help_and_bad_options(binary):
    r = subprocess.run([binary, "--help"], capture_output=True, text=True, timeout=5)
    assert r.returncode == 0 and "--serial pty|tcp:PORT" in r.stdout and "exit codes" in r.stdout
    for args, needle in ((["--bogus"], "unknown option"), (["--serial", "udp:1"], "--serial"),
                         (["--can", "tcp:70000"], "--can"), (["--unit-id", "300"], "--unit-id"),
                         (["--storage"], "needs a value")):
        r = subprocess.run([binary, *args], capture_output=True, text=True, timeout=5)
        assert r.returncode == 2, (args, r.returncode)
        assert needle in r.stderr, (args, r.stderr)


def test_storage_error_exit_code(binary, tmp_path):
    r = subprocess.run([binary, "--storage", str(tmp_path / "no" / "such" / "dir" / "f")], capture_output=True,
                       text=True, timeout=5)
    assert r.returncode == 3 and "storage" in r.stderr


def test_announcements_sigterm_and_idle_exit(binary):
    p = subprocess.Popen([binary, "--serial", "tcp:0", "--can", "tcp:0"], stdout=subprocess.PIPE, text=True)
    lines = [p.stdout.readline().strip() for _ in range(3)]
    assert lines[0].startswith("SERIAL tcp 127.0.0.1:") and int(lines[0].rsplit(":", 1)[1]) > 0
    assert lines[1].startswith("CAN socketcand 127.0.0.1:") and lines[1].endswith(" can0")
    assert lines[2] == "READY"
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=5) == 0
    t0 = time.monotonic()
    r = subprocess.run([binary, "--exit-after-idle", "1"], capture_output=True, text=True, timeout=10)
    assert r.returncode == 0 and 0.9 < time.monotonic() - t0 < 5.0


def test_commands_ack_nack(binary):
    tw = Twin(binary, "--unit-id", "7")
    try:
        tw.ok("ping")
        (ver,) = tw.ok("get_version")
        assert ver.name == "version" and ver.fields["board"] == "twin" and ver.fields["proto_version"] == 1
        fr, _ = tw.command("set_mode", mode=9)
        assert fr.name == "nack" and fr.fields["code"] == spec.ERRORS["bad_mode"]
        fr, _ = tw.command("set_mode", mode=1)   # live: the twin has no sensors
        assert fr.name == "nack" and fr.fields["code"] == spec.ERRORS["not_supported"]
        p = pparams.get("detector_gamma")
        tw.ok("set_param", param_id=p.id, value=pparams.to_bits("detector_gamma", 12345.0))
        (pv,) = tw.ok("get_param", param_id=p.id)
        assert pparams.from_bits("detector_gamma", pv.fields["value"]) == 12345.0
        fr, _ = tw.command("set_param", param_id=p.id, value=pparams.to_bits("detector_gamma", -1.0))
        assert fr.fields["code"] == spec.ERRORS["param_out_of_bounds"]
        fr, _ = tw.command("get_param", param_id=999)
        assert fr.fields["code"] == spec.ERRORS["bad_param_id"]
        fr, _ = tw.command("calib_chunk", offset=0, len=4, data=[0] * 48)
        assert fr.fields["code"] == spec.ERRORS["calib_sequence"]
        (st,) = tw.ok("get_status")
        assert st.fields["mode"] == 0 and st.fields["crc_errors"] == 0
        # a corrupted frame is counted as a CRC error, not answered
        from cobs import cobs
        body = bytearray(cobs.decode(pserial.encode("ping", 99, 0)[:-1]))
        body[2] ^= 0x40                              # a seq byte: the CRC-16 no longer matches
        tw.port.write(cobs.encode(bytes(body)) + b"\x00")
        (st,) = tw.ok("get_status")
        assert st.fields["crc_errors"] == 1
    finally:
        assert tw.stop() == 0


def _upload(tw, blob: bytes, activate=1):
    import zlib
    tw.ok("calib_begin", total_len=len(blob), crc32=zlib.crc32(blob), slot=0)
    for off in range(0, len(blob), 48):
        part = blob[off:off + 48]
        tw.ok("calib_chunk", offset=off, len=len(part), data=list(part) + [0] * (48 - len(part)))
    return tw.command("calib_end", activate=activate)[0]


def _blob(calib_id: int, bias: float) -> bytes:
    b = calib_blob.identity(4, unit_id=7, calib_id=calib_id)
    for s in b["sensors"]:
        s["accel_bias"] = [bias, 0.0, 0.0]
    return calib_blob.pack(b)


def test_calibration_persists_and_corrupt_slot_falls_back(binary, tmp_path):
    store = tmp_path / "twin.store"
    tw = Twin(binary, "--storage", str(store))
    try:
        assert _upload(tw, _blob(101, 0.01)).name == "ack"
        tw.ok("save", what=0x03)                    # generation 1 -> slot A
        assert _upload(tw, _blob(202, 0.02)).name == "ack"
        tw.ok("save", what=0x02)                    # generation 2 -> slot B
        (st,) = tw.ok("get_status")
        assert st.fields["calib_id"] == 202 and st.fields["calib_slot"] == 1
        bad = bytearray(_blob(303, 0.03))
        bad[100] ^= 0xFF                            # breaks the blob's CRC-32
        fr = _upload(tw, bytes(bad))
        assert fr.name == "nack" and fr.fields["code"] == spec.ERRORS["calib_bad_crc"]
    finally:
        assert tw.stop() == 0
    assert store.stat().st_size == 2 * SLOT
    tw = Twin(binary, "--storage", str(store))       # restart: newest valid slot (B) is used
    try:
        (st,) = tw.ok("get_status")
        assert st.fields["calib_id"] == 202 and st.fields["calib_slot"] == 1
        (cd,) = tw.ok("calib_read", slot=2, offset=0, len=48)
        assert cd.fields["total_len"] == len(_blob(202, 0.02))
        assert bytes(cd.fields["data"][:cd.fields["len"]]) == _blob(202, 0.02)[:48]
    finally:
        assert tw.stop() == 0
    data = bytearray(store.read_bytes())
    data[SLOT + 24 + 200] ^= 0x01                   # one flipped bit in slot B's payload (a bad flash write)
    store.write_bytes(bytes(data))
    tw = Twin(binary, "--storage", str(store))       # B fails its CRC: A (calib 101) is used
    try:
        (st,) = tw.ok("get_status")
        assert st.fields["calib_id"] == 101 and st.fields["calib_slot"] == 0
    finally:
        assert tw.stop() == 0
    data = bytearray(store.read_bytes())
    data[0:24] = b"\xff" * 24                       # A's header erased too (half-written): nothing valid
    store.write_bytes(bytes(data))
    tw = Twin(binary, "--storage", str(store))
    try:
        (st,) = tw.ok("get_status")
        assert st.fields["calib_id"] == 0 and st.fields["calib_slot"] == 255
    finally:
        assert tw.stop() == 0


def test_calibration_changes_navigation(binary):
    """An uploaded calibration is applied to the samples: a gyro bias in the calibration turns the heading."""
    from bench.replay import Session, replay
    from bench.boards.twin import TwinBoard
    from bench.synth.walk import walk
    rec = walk(path="straight", length_m=4.0, seed=2, errors="ideal", noise=False)
    yaws = []
    for bias in (0.0, 0.02):
        with TwinBoard(serial="pty") as board:
            sess = Session.open(board, "serial")
            b = calib_blob.identity(4, calib_id=5)
            for s in b["sensors"]:
                s["gyro_bias"] = [0.0, 0.0, bias]
            blob = calib_blob.pack(b)
            import zlib
            sess.command("calib_begin", total_len=len(blob), crc32=zlib.crc32(blob), slot=0)
            for off in range(0, len(blob), 48):
                part = blob[off:off + 48]
                sess.command("calib_chunk", offset=off, len=len(part), data=list(part) + [0] * (48 - len(part)))
            sess.command("calib_end", activate=1)
            res = replay(sess, rec, geometry="triad", params={"init_gyro_bias": 0, "init_row_offsets": 0})
            q = res.capture.nav_log(rec.n_samples).quat[-1]
            yaws.append(np.arctan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2)))
            sess.close()
    assert abs(yaws[1] - yaws[0]) > 0.05, yaws
