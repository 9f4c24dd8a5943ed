"""The bench side of the twin's simulated-unit control channel (firmware/ports/twin/twin_sim.h has the messages).

    ch = SimChannel("127.0.0.1", port)        # the twin's `SIM tcp 127.0.0.1:PORT` announcement
    ch.clock(lockstep=True)                   # the unit's clock follows the samples (CI); False: real time
    ch.chip(0, who_am_i=0x71, asa=(176, 177, 165)); ch.power()
    ch.samples(acc, gyr, temp, mag, mag_valid, dt_us=1000)   # (n, S, 3) int16 counts at +-16 g / +-2000 deg/s
    ch.fault(2, "drdy", 2)
    ch.query()                                # {"t_us": ..., "applied": ..., "chips": [{...}]}: a barrier

The channel is the simulated physics, bench -> twin (a QUERY is answered with text lines), not a board link: the
board's own links stay serial and CAN. Samples are encoded with numpy (a record per message), ~1 us per sample.
"""

from __future__ import annotations

import socket
import struct
import threading
from typing import Any

import numpy as np

from common.errors import DeviceError

CLOCK, CHIP, POWER, FAULT, SAMPLE, QUERY = 0x01, 0x02, 0x03, 0x04, 0x10, 0x20
FAULT_KINDS = {"who_am_i": 1, "drdy": 2, "freeze": 3, "hofl": 4, "absent": 5}
DRDY_MODES = {"ok": 0, "int_dead": 1, "stopped": 2}
FS_16G_2000DPS = 0x33          # accel_fs 3 (+-16 g) | gyro_fs 3 (+-2000 deg/s) << 4: the driver's defaults


class SimChannelError(DeviceError):
    """The twin's control channel failed (refused, closed, or an answer that makes no sense)."""


def _dtype(n: int) -> np.dtype:
    chip = [("flags", "u1"), ("acc", "<i2", (3,)), ("temp", "<i2"), ("gyr", "<i2", (3,)), ("mag", "<i2", (3,))]
    return np.dtype([("type", "u1"), ("len", "<u2"), ("dt", "<u2"), ("fs", "u1"), ("n", "u1"),
                     ("chip", np.dtype(chip), (n,))])


def encode_samples(acc: np.ndarray, gyr: np.ndarray, temp: np.ndarray, mag: np.ndarray, mag_valid: np.ndarray,
                   dt_us: int = 1000, fs: int = FS_16G_2000DPS) -> bytes:
    """SAMPLE messages for n samples of S chips: acc, gyr, mag (n, S, 3), temp (n, S) int16 counts, mag_valid (n,)
    (the AK8963 register values are new in that sample)."""
    acc = np.asarray(acc)
    n, s = acc.shape[:2]
    if not 1 <= s <= 4 or not 1 <= int(dt_us) <= 65535:
        raise ValueError(f"{s} chips, dt {dt_us} us: expected 1..4 chips and dt 1..65535 us")
    rec = np.zeros(n, _dtype(s))
    rec["type"], rec["len"], rec["dt"], rec["fs"], rec["n"] = SAMPLE, 4 + 21 * s, int(dt_us), fs, s
    c = rec["chip"]
    c["flags"] = np.asarray(mag_valid, bool)[:, None].astype(np.uint8)
    c["acc"], c["gyr"], c["mag"], c["temp"] = acc, gyr, mag, temp
    return rec.tobytes()


def _msg(kind: int, payload: bytes = b"") -> bytes:
    return struct.pack("<BH", kind, len(payload)) + payload


def parse_query(text: str) -> dict[str, Any]:
    """A QUERY answer (STATS / CHIP / LOG / W lines) as a dict."""
    out: dict[str, Any] = {"chips": [], "writes": []}
    for line in text.splitlines():
        parts = line.split()
        if not parts or parts[0] == "END":
            continue
        kv = {k: int(v) for k, _, v in (p.partition("=") for p in parts[1:] if "=" in p)}
        if parts[0] == "STATS":
            out.update(kv)
        elif parts[0] == "CHIP":
            out["chips"].append({"chip": int(parts[1]), **kv})
        elif parts[0] == "LOG":
            out["log_chip"] = int(parts[1])
        elif parts[0] == "W":
            out["writes"].append((int(parts[1], 16), int(parts[2], 16), int(parts[3])))
    return out


class SimChannel:
    def __init__(self, host: str, port: int, timeout: float = 30.0):
        try:
            self.sock = socket.create_connection((host, int(port)), timeout=timeout)
        except OSError as exc:
            raise SimChannelError(f"simulated unit control channel {host}:{port}: {exc}") from None
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.timeout = timeout
        self.lock = threading.Lock()    # whole messages from whichever thread sends
        self.sent_samples = 0
        self._rx = b""

    def send(self, data: bytes) -> None:
        try:
            with self.lock:
                self.sock.sendall(data)
        except OSError as exc:
            raise SimChannelError(f"simulated unit control channel: {exc}") from None

    def clock(self, lockstep: bool) -> None:
        self.send(_msg(CLOCK, bytes([1 if lockstep else 0])))

    def chip(self, chip: int, *, present: bool = True, who_am_i: int = 0x71, mag_present: bool = True,
             asa: tuple[int, int, int] = (128, 128, 128)) -> None:
        self.send(_msg(CHIP, bytes([chip, int(present), who_am_i & 0xFF, int(mag_present), *[int(a) for a in asa]])))

    def power(self) -> None:
        self.send(_msg(POWER))

    def fault(self, chip: int, kind: str, value: int = 1) -> None:
        if kind not in FAULT_KINDS:
            raise ValueError(f"fault kind {kind!r}: expected one of {', '.join(FAULT_KINDS)}")
        self.send(_msg(FAULT, bytes([chip, FAULT_KINDS[kind], int(value) & 0xFF])))

    def samples(self, acc, gyr, temp, mag, mag_valid, dt_us: int = 1000, fs: int = FS_16G_2000DPS) -> None:
        data = encode_samples(acc, gyr, temp, mag, mag_valid, dt_us, fs)
        self.send(data)
        self.sent_samples += len(acc)

    def query(self, what: int = 0, idle=None, timeout: float | None = None) -> dict[str, Any]:
        """Statistics (what 0) or chip what-1's register write log; in lockstep every earlier message has been
        played when the answer comes. `idle()` is called while waiting: a lockstep twin plays on only while the
        host drains its output, so whoever reads the board's link must keep reading (e.g. Session.poll)."""
        import time
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        with self.lock:
            try:
                self.sock.sendall(_msg(QUERY, bytes([what])))
                self.sock.settimeout(0.02 if idle else max(0.01, deadline - time.monotonic()))
                while b"END\n" not in self._rx:
                    try:
                        chunk = self.sock.recv(65536)
                    except socket.timeout:
                        if time.monotonic() > deadline:
                            raise SimChannelError(f"simulated unit: no query answer within "
                                                  f"{self.timeout if timeout is None else timeout:g} s (a lockstep "
                                                  "twin waits for its output to be read)") from None
                        if idle:
                            idle()
                        continue
                    if not chunk:
                        raise SimChannelError("simulated unit control channel closed while waiting for a query answer")
                    self._rx += chunk
            except OSError as exc:
                raise SimChannelError(f"simulated unit control channel: {exc}") from None
            finally:
                try:
                    self.sock.settimeout(self.timeout)
                except OSError:
                    pass
            text, _, self._rx = self._rx.partition(b"END\n")
        return parse_query(text.decode("ascii", "replace"))

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass
