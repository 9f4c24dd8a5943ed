"""The twin process as a program: command line, announcements, exit codes, signals, commands over its pty, the
calibration store in a file (A/B slots: a corrupt newest slot falls back to the previous valid one, and status says
why), the unit-side refusals of bad calibrations with their named NACK codes, and the link state: a new TCP client
or a pause resets a half-received frame, an upload whose client vanished is abandoned, refused clients and
socketcand parse errors are counted in status, stream_config outside its yaml bounds is NACKed."""

from __future__ import annotations

import signal
import socket
import struct
import subprocess
import time
import zlib

import numpy as np
import pytest
import serial

from protocols import calib_blob, spec
from protocols import params as pparams
from protocols import serial as pserial

SLOT = 4096  # the twin's storage slot size (docs/firmware.md)


class Twin:
    """The twin on a pty (or, with --serial tcp:0, a TCP client), driven with pyserial / a socket and the codec."""

    def __init__(self, twin_binary, *args):
        self.proc = subprocess.Popen([twin_binary, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines = []
        while True:
            line = self.proc.stdout.readline().strip()
            assert line, f"twin exited before READY: {self.proc.stderr.read()}"
            self.lines.append(line)
            if line == "READY":
                break
        ser = [ln for ln in self.lines if ln.startswith("SERIAL ")][0].split()
        self.tcp = ser[1] == "tcp"
        if self.tcp:
            self.addr = ("127.0.0.1", int(ser[2].rsplit(":", 1)[1]))
            self.connect()
        else:
            assert ser[1] == "pty" and ser[2].startswith("/dev/pts/"), ser
            self.port = serial.Serial(ser[2], timeout=0.05)
        self.dec = pserial.Decoder()
        self.seq = 0

    def connect(self):
        """(TCP) a new client: the previous connection, if any, is closed first."""
        if getattr(self, "sock", None) is not None:
            self.sock.close()
        self.sock = socket.create_connection(self.addr, timeout=2)
        self.sock.settimeout(0.05)
        self.dec = pserial.Decoder()

    def write(self, data: bytes):
        if self.tcp:
            self.sock.sendall(data)
        else:
            self.port.write(data)

    def read(self) -> bytes:
        if not self.tcp:
            return self.port.read(4096)
        try:
            return self.sock.recv(4096)
        except socket.timeout:
            return b""

    def command(self, name, timeout=2.0, **fields):
        self.seq += 1
        self.write(pserial.encode(name, self.seq, 0, **fields))
        return self.reply(name, self.seq, timeout)

    def reply(self, name, seq, timeout=2.0):
        got, end = [], time.monotonic() + timeout
        tid = spec.message(name).type_id
        while time.monotonic() < end:
            for fr in self.dec.feed(self.read()):
                if isinstance(fr, pserial.FrameError) or fr.name == "hello":  # hello: boot banner, not a reply
                    continue
                got.append(fr)
                if fr.name in ("ack", "nack") and fr.fields["cmd_type"] == tid and fr.fields["cmd_seq"] == seq:
                    return fr, got[:-1]
        raise AssertionError(f"no reply to {name}")

    def ok(self, name, **fields):
        fr, data = self.command(name, **fields)
        assert fr.name == "ack", f"{name} NACKed: {spec.ERROR_NAMES.get(fr.fields.get('code'))}"
        return data

    def status(self) -> dict:
        (st,) = self.ok("get_status")
        return st.fields

    def stop(self):
        if self.tcp:
            self.sock.close()
        else:
            self.port.close()
        self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=5)


def test_help_and_bad_options(twin_binary):
    r = subprocess.run([twin_binary, "--help"], capture_output=True, text=True, timeout=5)
    assert r.returncode == 0 and "--serial pty|tcp:PORT" in r.stdout and "exit codes" in r.stdout
    for args, needle in ((["--bogus"], "unknown option"), (["--serial", "udp:1"], "--serial"),
                         (["--can", "tcp:70000"], "--can"), (["--unit-id", "4294967296"], "--unit-id"),
                         (["--unit-id", "-1"], "--unit-id"), (["--sensors", "5"], "--sensors"),
                         (["--sensors", "0"], "--sensors"), (["--storage"], "needs a value")):
        r = subprocess.run([twin_binary, *args], capture_output=True, text=True, timeout=5)
        assert r.returncode == 2, (args, r.returncode)
        assert needle in r.stderr, (args, r.stderr)


def test_storage_error_exit_code(twin_binary, tmp_path):
    r = subprocess.run([twin_binary, "--storage", str(tmp_path / "no" / "such" / "dir" / "f")], capture_output=True,
                       text=True, timeout=5)
    assert r.returncode == 3 and "storage" in r.stderr


def test_announcements_sigterm_and_idle_exit(twin_binary):
    p = subprocess.Popen([twin_binary, "--serial", "tcp:0", "--can", "tcp:0"], stdout=subprocess.PIPE, text=True)
    lines = [p.stdout.readline().strip() for _ in range(3)]
    assert lines[0].startswith("SERIAL tcp 127.0.0.1:") and int(lines[0].rsplit(":", 1)[1]) > 0
    assert lines[1].startswith("CAN socketcand 127.0.0.1:") and lines[1].endswith(" can0")
    assert lines[2] == "READY"
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=5) == 0
    t0 = time.monotonic()
    r = subprocess.run([twin_binary, "--exit-after-idle", "1"], capture_output=True, text=True, timeout=10)
    assert r.returncode == 0 and 0.9 < time.monotonic() - t0 < 5.0


def test_commands_ack_nack(twin_binary):
    tw = Twin(twin_binary, "--unit-id", "7")
    try:
        tw.ok("ping")
        (ver,) = tw.ok("get_version")
        assert ver.name == "version" and ver.fields["board"] == "twin" and ver.fields["proto_version"] == spec.PROTOCOL_VERSION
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


def _upload(tw, blob: bytes, activate=1, force_unit=0, slot=2):
    """The raw protocol exchange (no host-side checks): what the unit itself accepts or refuses."""
    tw.ok("calib_begin", total_len=len(blob), crc32=zlib.crc32(blob), slot=slot)
    for off in range(0, len(blob), 48):
        part = blob[off:off + 48]
        tw.ok("calib_chunk", offset=off, len=len(part), data=list(part) + [0] * (48 - len(part)))
    return tw.command("calib_end", activate=activate, force_unit=force_unit)[0]


def _blob(bias: float, *, unit: int = 7, n: int = 4, edit=None) -> bytes:
    """A valid blob of unit `unit` (calib_id = its content CRC); `edit(dict)` changes it before packing."""
    b = calib_blob.identity(n, unit_id=unit)
    for s in b["sensors"][:n]:
        s["accel_bias"] = [bias, 0.0, 0.0]
    if edit:
        edit(b)
    return calib_blob.pack(b)


def _cid(blob: bytes) -> int:
    return calib_blob.unpack(blob, check=False)["calib_id"]


def test_calibration_persists_and_corrupt_slot_falls_back(twin_binary, tmp_path):
    store = tmp_path / "twin.store"
    a, b = _blob(0.01), _blob(0.02)
    tw = Twin(twin_binary, "--storage", str(store), "--unit-id", "7")
    try:
        assert _upload(tw, a).name == "ack"
        tw.ok("save", what=0x03)                    # generation 1 -> slot A
        assert _upload(tw, b).name == "ack"
        tw.ok("save", what=0x02)                    # generation 2 -> slot B
        st = tw.status()
        assert st["calib_id"] == _cid(b) and st["calib_slot"] == 1 and st["saved_slot"] == 1
        bad = bytearray(_blob(0.03))
        bad[100] ^= 0xFF                            # breaks the blob's CRC-32
        fr = _upload(tw, bytes(bad))
        assert fr.name == "nack" and fr.fields["code"] == spec.ERRORS["calib_bad_crc"]
    finally:
        assert tw.stop() == 0
    assert store.stat().st_size == 2 * SLOT
    tw = Twin(twin_binary, "--storage", str(store))       # restart: newest valid slot (B) is used
    try:
        st = tw.status()
        assert st["calib_id"] == _cid(b) and st["calib_slot"] == 1
        assert st["calib_origin"] == spec.ENUMS["calib_origin"]["stored"]
        (cd,) = tw.ok("calib_read", slot=2, offset=0, len=48)
        assert cd.fields["total_len"] == len(b)
        assert bytes(cd.fields["data"][:cd.fields["len"]]) == b[:48]
    finally:
        assert tw.stop() == 0
    data = bytearray(store.read_bytes())
    data[SLOT + 24 + 200] ^= 0x01                   # one flipped bit in slot B's payload (a bad flash write)
    store.write_bytes(bytes(data))
    tw = Twin(twin_binary, "--storage", str(store))       # B fails its CRC: A is used, and status says why
    try:
        st = tw.status()
        assert st["calib_id"] == _cid(a) and st["calib_slot"] == 0
        assert st["calib_origin"] == spec.ENUMS["calib_origin"]["fallback"]
        assert list(st["slot_state"]) == [spec.ENUMS["slot_state"]["valid"], spec.ENUMS["slot_state"]["bad_crc"]]
    finally:
        assert tw.stop() == 0
    data = bytearray(store.read_bytes())
    data[0:24] = b"\xff" * 24                       # A's header erased too (half-written): nothing valid
    store.write_bytes(bytes(data))
    tw = Twin(twin_binary, "--storage", str(store))
    try:
        st = tw.status()
        assert st["calib_id"] == 0 and st["calib_slot"] == 255
        assert st["calib_origin"] == spec.ENUMS["calib_origin"]["none"]
    finally:
        assert tw.stop() == 0


def _rewrite_record_blob(store, slot: int, edit) -> None:
    """Replace the calibration blob inside slot `slot`'s record with edit(blob dict), and fix every CRC (blob,
    record payload, header): a record that storage accepts, holding a blob that fails validation. Record layout:
    docs/firmware.md (storage.h)."""
    data = bytearray(store.read_bytes())
    base = slot * SLOT
    magic, fmt, hlen, gen, n, pcrc, hcrc = struct.unpack_from("<IHHIIII", data, base)
    pl = bytearray(data[base + hlen:base + hlen + n])
    n_params, clen = struct.unpack_from("<HH", pl, 0)
    off = 4 + 6 * n_params
    assert clen == calib_blob.BLOB_LEN
    b = calib_blob.unpack(bytes(pl[off:off + clen]))
    edit(b)
    b["calib_id"] = None                            # a consistent id: only the value check fails
    pl[off:off + clen] = calib_blob.pack(b)
    hdr = struct.pack("<IHHIII", magic, fmt, hlen, gen, n, zlib.crc32(bytes(pl)))
    data[base:base + hlen] = hdr + struct.pack("<I", zlib.crc32(hdr))
    data[base + hlen:base + hlen + n] = pl
    store.write_bytes(bytes(data))


def test_boot_falls_back_when_the_newest_blob_fails_validation(twin_binary, tmp_path):
    """Valid header and CRCs in the newest slot, but its blob has an all-zero gyro matrix: the older slot's
    calibration is used (not slot 255) and status says which slot and why."""
    store = tmp_path / "twin.store"
    a, b = _blob(0.01), _blob(0.02)
    tw = Twin(twin_binary, "--storage", str(store), "--unit-id", "7")
    try:
        for blob in (a, b):
            assert _upload(tw, blob).name == "ack"
            tw.ok("save", what=0x02)
    finally:
        assert tw.stop() == 0
    _rewrite_record_blob(store, 1, lambda d: d["sensors"][2].__setitem__("gyro_matrix", np.zeros(9, np.float32)))
    tw = Twin(twin_binary, "--storage", str(store), "--unit-id", "7")
    try:
        st = tw.status()
        assert st["calib_id"] == _cid(a) and st["calib_slot"] == 0
        assert st["calib_origin"] == spec.ENUMS["calib_origin"]["fallback"]
        assert st["slot_state"][1] == spec.ENUMS["slot_state"]["bad_calib"]
        assert st["calib_error"] == spec.ERRORS["calib_singular"]
        # the next save replaces the bad record, never the good one
        c = _blob(0.04)
        assert _upload(tw, c).name == "ack"
        tw.ok("save", what=0x02)
        st = tw.status()
        assert st["saved_slot"] == 1 and st["calib_slot"] == 1
    finally:
        assert tw.stop() == 0


def test_unit_refuses_bad_calibrations_with_named_nacks(twin_binary):
    """What the host would refuse before sending, the unit refuses too (raw protocol, no host checks)."""
    def zero_gyro(d):
        d["sensors"][1]["gyro_matrix"] = np.zeros(9, np.float32)

    def near_singular_mag(d):
        d["sensors"][3]["mag_soft_iron"] = np.float32(np.diag([1.0, 1.0, 0.01]).ravel())   # kF ~ 141

    def nan_accel(d):
        d["sensors"][0]["accel_matrix"][4] = np.nan

    def other_id(d):
        d["calib_id"] = 0x1234

    tw = Twin(twin_binary, "--unit-id", "7")
    try:
        cases = [(_blob(0.0, edit=zero_gyro), "calib_singular"), (_blob(0.0, edit=near_singular_mag), "calib_singular"),
                 (_blob(0.0, edit=nan_accel), "calib_bad_value"), (_blob(0.0, n=3), "calib_sensor_count"),
                 (_blob(0.0, unit=8), "calib_wrong_unit"), (_blob(0.0, edit=other_id), "calib_bad_id")]
        for blob, code in cases:
            fr = _upload(tw, blob)
            assert fr.name == "nack" and spec.ERROR_NAMES[fr.fields["code"]] == code, code
        assert tw.status()["calib_id"] == 0          # none of them became active
        assert _upload(tw, _blob(0.0, unit=8), force_unit=1).name == "ack"
        assert tw.status()["calib_id"] == _cid(_blob(0.0, unit=8))
    finally:
        assert tw.stop() == 0
    tw = Twin(twin_binary, "--unit-id", "7", "--sensors", "3")   # a three-sensor unit takes a three-sensor file
    try:
        assert _upload(tw, _blob(0.0, n=3)).name == "ack"
        assert tw.status()["n_sensors"] == 3
    finally:
        assert tw.stop() == 0


def test_no_activate_stores_the_backup_and_reports_the_slot(twin_binary, tmp_path):
    store = tmp_path / "twin.store"
    a, b = _blob(0.01), _blob(0.02)
    tw = Twin(twin_binary, "--storage", str(store), "--unit-id", "7")
    try:
        assert _upload(tw, a).name == "ack"
        tw.ok("save", what=0x02)
        assert _upload(tw, b, activate=0).name == "ack"
        tw.ok("save", what=0x02)
        st = tw.status()
        assert st["calib_id"] == _cid(a) and st["calib_slot"] == 0 and st["saved_slot"] == 1
        (cd,) = tw.ok("calib_read", slot=1, offset=0, len=48)
        assert bytes(cd.fields["data"][:48]) == b[:48]
        (cd,) = tw.ok("calib_read", slot=0, offset=0, len=48)
        assert bytes(cd.fields["data"][:48]) == a[:48]   # the backup did not overwrite the record in use
        fr, _ = tw.command("calib_begin", total_len=len(a), crc32=zlib.crc32(a), slot=0)
        assert fr.name == "nack" and fr.fields["code"] == spec.ERRORS["calib_slot_in_use"]
    finally:
        assert tw.stop() == 0
    tw = Twin(twin_binary, "--storage", str(store))
    try:
        st = tw.status()
        assert st["calib_id"] == _cid(a) and st["calib_slot"] == 0   # a reboot keeps the active one
    finally:
        assert tw.stop() == 0


def _half_ping(seq: int) -> bytes:
    fr = pserial.encode("ping", seq, 0)
    return fr[:len(fr) // 2]


def test_half_frame_then_disconnect_next_client_is_answered(twin_binary):
    tw = Twin(twin_binary, "--serial", "tcp:0")
    try:
        before = tw.status()
        tw.write(_half_ping(500))                    # half a frame, then the client vanishes
        tw.sock.close()
        tw.sock = None
        time.sleep(0.1)
        tw.connect()
        fr, _ = tw.command("ping")                   # the next client's first command
        assert fr.name == "ack"
        st = tw.status()
        assert st["crc_errors"] == before["crc_errors"] and st["frame_errors"] == before["frame_errors"]
        assert st["resyncs"] == before["resyncs"] + 1 and st["sessions"] >= before["sessions"] + 2
    finally:
        assert tw.stop() == 0


def test_half_frame_on_a_pty_is_dropped_after_the_resync_timeout(twin_binary):
    tw = Twin(twin_binary)
    try:
        ms = pparams.get("link_resync_ms").default
        tw.write(_half_ping(500))
        time.sleep(ms / 1000 + 0.2)
        fr, _ = tw.command("ping")
        assert fr.name == "ack"
        st = tw.status()
        assert st["crc_errors"] == 0 and st["frame_errors"] == 0 and st["resyncs"] == 1
    finally:
        assert tw.stop() == 0


def test_upload_of_a_vanished_client_is_abandoned(twin_binary):
    blob = _blob(0.01)
    tw = Twin(twin_binary, "--serial", "tcp:0", "--unit-id", "7")
    try:
        tw.ok("calib_begin", total_len=len(blob), crc32=zlib.crc32(blob), slot=2)
        tw.ok("calib_chunk", offset=0, len=48, data=list(blob[:48]))
        fr, _ = tw.command("calib_read", slot=2, offset=0, len=48)
        assert fr.fields["code"] == spec.ERRORS["busy"]            # while the upload is open
        tw.connect()                                                # the uploader is gone, a new session
        fr, _ = tw.command("calib_read", slot=2, offset=0, len=48)
        assert fr.name == "ack"
        tw.ok("save", what=0x01)
        assert tw.status()["uploads_abandoned"] == 1
        # on the same session, an upload left idle longer than calib_upload_timeout_ms
        p = pparams.get("calib_upload_timeout_ms")
        tw.ok("set_param", param_id=p.id, value=p.min)
        tw.ok("calib_begin", total_len=len(blob), crc32=zlib.crc32(blob), slot=2)
        time.sleep(p.min / 1000 + 0.2)
        tw.ok("save", what=0x01)
        assert tw.status()["uploads_abandoned"] == 2
    finally:
        assert tw.stop() == 0


def test_status_counts_refused_can_clients_and_parse_errors(twin_binary):
    tw = Twin(twin_binary, "--can", "tcp:0")
    port = int([ln for ln in tw.lines if ln.startswith("CAN ")][0].split()[2].rsplit(":", 1)[1])
    socks = []
    try:
        for _ in range(5):                           # the bus takes 4 clients: the fifth is refused
            s = socket.create_connection(("127.0.0.1", port), timeout=2)
            socks.append(s)
            assert s.recv(16).startswith(b"< hi >") or len(socks) == 5
        time.sleep(0.2)
        s = socks[0]
        s.sendall(b"< open can0 >")
        s.recv(64)
        s.sendall(b"< rawmode >")
        s.recv(64)
        s.sendall(b"< send 12Z 1 00 >< bogus >")     # two elements it cannot parse
        time.sleep(0.2)
        st = tw.status()
        assert st["refused_clients"] == 1 and st["can_parse_errors"] == 2
    finally:
        for s in socks:
            s.close()
        assert tw.stop() == 0


def _config(**change) -> dict:
    from protocols import golden
    return dict(golden.stream_config_ok(), **change)


def test_stream_config_outside_its_bounds_is_nacked(twin_binary):
    """Sent raw (no host check): the unit NACKs with a named code, keeps the old config, and the Python encoder
    side refuses the same values before sending."""
    from bench.replay import Stream, stream_config_fields
    from protocols import bounds
    tw = Twin(twin_binary)
    try:
        tw.ok("set_mode", mode=spec.ENUMS["mode"]["replay"])
        cases = [({"sample_rate": 1e5}, "bad_config"), ({"mag_rate": float("nan")}, "bad_config"),
                 ({"accel_lsb": [208.8, 1e-30, 208.8, 208.8]}, "bad_config"), ({"n_sensors": 5}, "bad_config"),
                 ({"sensor_pos": [0, 1, 1, 3]}, "duplicate_sensor"),
                 ({"geometry": 0, "n_sensors": 2}, "unobservable")]
        for change, code in cases:
            tw.seq += 1
            tw.write(pserial.encode("stream_config", tw.seq, 0, **_config(**change)))
            fr, _ = tw.reply("stream_config", tw.seq)
            assert fr.name == "nack" and spec.ERROR_NAMES[fr.fields["code"]] == code, (change, code)
            if code == "bad_config":
                with pytest.raises(bounds.BoundsError):
                    bounds.check("stream_config", _config(**change))
        tw.seq += 1
        tw.write(pserial.encode("stream_config", tw.seq, 0, **_config(sample_rate=250.0)))
        (cfg,) = tw.ok("get_config")                 # a valid one is taken silently
        assert cfg.fields["sample_rate"] == 250.0
        assert tw.status()["frame_errors"] == 0
    finally:
        assert tw.stop() == 0
    st = Stream(n=1, rate_hz=1e5, t_us=np.zeros(1, np.int64), accel=np.zeros((1, 4, 3), np.int16),
                gyro=np.zeros((1, 4, 3), np.int16), status=np.zeros((1, 4), np.uint8), n_sensors=4,
                accel_lsb=np.full(4, 208.8, np.float32), gyro_lsb=np.full(4, 939.7, np.float32),
                mag_lsb=np.zeros(4, np.float32), mag_t_us=np.zeros(0, np.int64), mag=None, mag_status=None,
                mag_rate_hz=0.0, t0_us=0)
    with pytest.raises(bounds.BoundsError, match="sample_rate"):
        stream_config_fields(st, "triad")


def test_wrapper_passes_options_to_the_twin(tmp_path):
    """`pyranav twin -- OPTIONS` and `pyranav twin OPTIONS` both run the twin with those options."""
    import sys
    for argv in (["--", "--serial", "tcp:0", "--exit-after-idle", "1", "--unit-id", "4294967295"],
                 ["--serial", "tcp:0", "--exit-after-idle", "1"]):
        r = subprocess.run([sys.executable, "-m", "pyranav", "twin", *argv], capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 0, r.stderr
        assert r.stdout.startswith("SERIAL tcp 127.0.0.1:") and "READY" in r.stdout
    r = subprocess.run([sys.executable, "-m", "pyranav", "twin", "--", "--help"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0 and "--sensors N" in r.stdout
    r = subprocess.run([sys.executable, "-m", "pyranav", "twin", "--", "--bogus"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "unknown option '--bogus'" in r.stderr


def test_calibration_changes_navigation(twin_binary):
    """An uploaded calibration is applied to the samples: a gyro bias in the calibration turns the heading."""
    from bench.replay import Session, replay
    from bench.boards.twin import TwinBoard
    from bench.synth.walk import walk
    rec = walk(path="straight", length_m=4.0, seed=2, errors="ideal", noise=False)
    yaws = []
    for bias in (0.0, 0.02):
        with TwinBoard(serial="pty") as board:
            sess = Session.open(board, "serial")
            b = calib_blob.identity(4, unit_id=board.unit_id)
            for s in b["sensors"]:
                s["gyro_bias"] = [0.0, 0.0, bias]
            blob = calib_blob.pack(b)
            sess.command("calib_begin", total_len=len(blob), crc32=zlib.crc32(blob), slot=2)
            for off in range(0, len(blob), 48):
                part = blob[off:off + 48]
                sess.command("calib_chunk", offset=off, len=len(part), data=list(part) + [0] * (48 - len(part)))
            sess.command("calib_end", activate=1)
            res = replay(sess, rec, geometry="triad", params={"init_gyro_bias": 0, "init_row_offsets": 0})
            q = res.capture.nav_log(rec.n_samples).quat[-1]
            yaws.append(np.arctan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2)))
            sess.close()
    assert abs(yaws[1] - yaws[0]) > 0.05, yaws
