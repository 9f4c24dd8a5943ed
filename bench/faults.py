"""Fault campaign: the bench and the board under link faults, board deaths, interrupted saves and sensor faults.

    from bench import faults
    result = faults.run_campaign(faults.CampaignConfig(seed=1), log=print)   # every figure with its goal
    result["passed"], result["failed_goals"]

Faults are injected with real parts between the bench and the real board process:
- `FaultProxy`: a TCP proxy between the bench's SerialLink (pyserial `socket://`) and a board's TCP serial port (the
  twin's `--serial tcp:0`, QEMU's `-serial tcp:...`). Each direction has a transform: `SerialInjector` flips bytes
  (random errors) or overwrites bursts at a seeded rate, inside the frames chosen as targets (stream samples bench ->
  board, nav_solution board -> bench), and keeps a wire model of what the receiver must see: every original frame
  delivered intact or lost, every damaged segment between delimiters judged with the protocol's own decoder
  (`protocols.serial.decode_one`, which checks in the C parser's order). `CanInjector` does the same for the
  socketcand text protocol: it drops `< send >` frames (bench -> board) and `< frame >` frames (board -> bench) of
  the sample / nav frame groups at a seeded rate.
- `ProxiedBoard` wraps a started board and publishes the proxies' addresses as its links, so `bench.replay` runs
  unchanged on top.
- Board deaths: SIGKILL / SIGSTOP of the board process at a seeded sample of the stream (the proxy or the replay's
  progress callback pulls the trigger); the figure is the time until the bench raises BoardCrashed / BoardTimeout
  (what the HIL runner reports as ERROR, with the board's last output).
- Interrupted saves: `bench/faults_shim.c` (an LD_PRELOAD library, built here into build/faults/) SIGKILLs the twin
  inside its K-th pwrite to the storage file after M bytes of it, so a save is cut at an exact, seeded point.
- Sensor faults: `bench.synth.walk` fault kinds in each array position, replayed into the twin; time to flag from the
  nav output's fault mask and navigation error against truth, relative to the fault-free run.

Every figure carries its goal (`goal()` dicts: name, value, op, limit, passed); `run_campaign` collects them.
Everything is seeded: the same seed gives the same faults at the same bytes.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
from cobs import cobs

from bench.boards.base import Board, BoardError
from bench.boards.twin import TwinBoard
from bench.transport import parse_can_spec, parse_serial_spec
from protocols import serial as pserial
from protocols import spec

if TYPE_CHECKING:
    from protocols.spec import GeometryName, LinkKind

REPO = Path(__file__).resolve().parents[1]
SHIM_SRC = Path(__file__).with_name("faults_shim.c")
SHIM_SO = REPO / "build" / "faults" / "faults_shim.so"
Log = Callable[[str], None]
SAMPLE_MESSAGES = ("imu_sample", "imu_compact", "mag_sample")
# device health counter that counts each decode error of the C parser (app_on_serial_rx)
DEVICE_COUNTER = {"bad_crc": "crc_errors", "oversize": "overruns"}


def goal(name: str, value: Any, op: str, limit: Any, unit: str = "", note: str = "") -> dict[str, Any]:
    """One figure against its goal. op: '<=', '>=', '==' (value None = not measured = failed)."""
    if value is None:
        ok = False
    elif op == "<=":
        ok = value <= limit
    elif op == ">=":
        ok = value >= limit
    elif op == "==":
        ok = value == limit
    else:
        raise ValueError(f"goal {name}: unknown op {op!r}")
    out = {"name": name, "value": value, "op": op, "limit": limit, "unit": unit, "passed": bool(ok)}
    if note:
        out["note"] = note
    return out


# ------------------------------------------------------------------------------------------------ corruption

class Corrupter:
    """Seeded byte corruption over the bytes it is shown, in order (positions count only those bytes, so the pattern
    does not depend on how the stream is chunked).

    kind "random": every byte independently with probability `rate` is XORed with a random non-zero value.
    kind "burst":  bursts of `burst` = (min, max) bytes (uniform length) overwritten with random bytes; burst starts
                   are spaced so that `rate` of the bytes lie in a burst.
    """

    def __init__(self, kind: str, rate: float, seed: int, burst: tuple[int, int] = (4, 64)):
        if kind not in ("random", "burst"):
            raise ValueError(f"corruption kind {kind!r}: expected 'random' or 'burst'")
        if not 0.0 < rate < 1.0:
            raise ValueError(f"corruption rate {rate}: expected 0 < rate < 1")
        self.kind, self.rate, self.burst = kind, float(rate), (int(burst[0]), int(burst[1]))
        self.rng = np.random.default_rng(seed)
        self.pos = 0
        self.bytes_changed = 0
        self.events = 0           # errors (random) or bursts started
        if kind == "random":
            self.next = int(self.rng.geometric(self.rate)) - 1
        else:
            self._p_start = self.rate / (0.5 * (self.burst[0] + self.burst[1]))
            self._new_burst(int(self.rng.geometric(self._p_start)) - 1)

    def _new_burst(self, start: int) -> None:
        n = int(self.rng.integers(self.burst[0], self.burst[1] + 1))
        self.b_start, self.b_end = start, start + n
        self.b_bytes = self.rng.integers(0, 256, n, dtype=np.uint8)

    def apply(self, buf: bytearray, lo: int, hi: int) -> list[int]:
        """Corrupt buf[lo:hi] in place (the next hi - lo stream positions); returns the indices of changed bytes."""
        end = self.pos + (hi - lo)
        changed: list[int] = []
        if self.kind == "random":
            while self.next < end:
                i = lo + self.next - self.pos
                buf[i] ^= int(self.rng.integers(1, 256))
                changed.append(i)
                self.events += 1
                self.next += int(self.rng.geometric(self.rate))
        else:
            while self.b_start < end:
                a, b = max(self.b_start, self.pos), min(self.b_end, end)
                if a == self.b_start:
                    self.events += 1
                for p in range(a, b):
                    v = int(self.b_bytes[p - self.b_start])
                    i = lo + p - self.pos
                    if buf[i] != v:
                        buf[i] = v
                        changed.append(i)
                if self.b_end > end:
                    break
                self._new_burst(self.b_end + int(self.rng.geometric(self._p_start)) - 1)
        self.pos = end
        self.bytes_changed += len(changed)
        return changed


# ------------------------------------------------------------------------------------------------ serial wire model

@dataclass
class FrameId:
    name: str
    seq: int
    t_us: int


def frame_header(content: bytes) -> FrameId | None:
    """Type, seq and time of one intact COBS frame (without its delimiter); None if it is not one."""
    try:
        body = cobs.decode(content)
    except cobs.DecodeError:
        return None
    if len(body) < spec.HEADER_LEN:
        return None
    type_id, seq, t_us = spec.HEADER.unpack_from(body)
    msg = spec.BY_ID.get(type_id)
    return FrameId(msg.name if msg else f"type_{type_id:#04x}", seq, t_us)


class SerialInjector:
    """One direction of a serial link: corrupts the target frames and models what the receiver decodes.

    target(FrameId) -> bool picks the frames that may be corrupted (the rest pass untouched); with_delimiter: the
    frame's 0x00 may be hit too (bench -> board; merges frames), else only its content (board -> bench, so flow
    credits and replies keep their delimiters). drop: frames (name, seq) removed whole instead (a control run).
    on_frame(FrameId): called for every original frame before it is forwarded (kill triggers).

    Wire model (the receiver's view, exact for the C parser and protocols.serial.Decoder alike):
        delivered / lost    original frames that arrive intact / do not (content, own delimiter or the previous
                            frame's delimiter changed)
        bad_segments        damaged segments between delimiters, by the decoder's error name (bad_crc, cobs, ...)
        collisions          damaged segments that decode as a valid frame (a corrupt frame the receiver accepts)
    """

    def __init__(self, corrupter: Corrupter | None = None, target: Callable[[FrameId], bool] | None = None, *,
                 with_delimiter: bool = True, drop: set[tuple[str, int]] | None = None,
                 on_frame: Callable[[FrameId], None] | None = None):
        self.corrupter = corrupter
        self.target = target or (lambda f: False)
        self.with_delimiter = with_delimiter
        self.drop = drop or set()
        self.on_frame = on_frame
        self._buf = bytearray()
        self._prev_delim_changed = False
        self._seg = bytearray()
        self._seg_dirty = False
        self.frames: Counter[str] = Counter()
        self.targeted: Counter[str] = Counter()
        self.touched: Counter[str] = Counter()
        self.lost: list[tuple[str, int]] = []
        self.delivered: Counter[str] = Counter()
        self.dropped: list[tuple[str, int]] = []
        self.bad_segments: Counter[str] = Counter()
        self.collisions: list[str] = []
        self.bytes_in = 0
        self.lock = threading.Lock()

    def feed(self, data: bytes) -> bytes:
        with self.lock:
            self.bytes_in += len(data)
            self._buf += data
            z = self._buf.rfind(0)
            if z < 0:
                return b""
            block = bytes(self._buf[:z + 1])
            del self._buf[:z + 1]
            out = bytearray()
            for content in block.split(b"\0")[:-1]:
                out += self._frame(content)
            return bytes(out)

    def _frame(self, content: bytes) -> bytes:
        fid = frame_header(content) if content else None
        if fid is None:            # not a frame of ours (never in the bench's or the board's output): pass it on
            self._model(bytearray(content + b"\0"), [])
            return content + b"\0"
        if self.on_frame is not None:
            self.on_frame(fid)
        self.frames[fid.name] += 1
        if (fid.name, fid.seq) in self.drop:
            self.dropped.append((fid.name, fid.seq))
            return b""
        frame = bytearray(content + b"\0")
        changed: list[int] = []
        if self.corrupter is not None and self.target(fid):
            self.targeted[fid.name] += 1
            changed = self.corrupter.apply(frame, 0, len(frame) if self.with_delimiter else len(frame) - 1)
        if changed:
            self.touched[fid.name] += 1
        last = len(frame) - 1
        if changed or self._prev_delim_changed:
            self.lost.append((fid.name, fid.seq))
        else:
            self.delivered[fid.name] += 1
        self._prev_delim_changed = bool(changed) and changed[-1] == last
        self._model(frame, changed)
        return bytes(frame)

    def _model(self, frame: bytearray, changed: list[int]) -> None:
        """Segment the forwarded bytes at 0x00 as the receiver does and judge every damaged segment."""
        if not changed and not self._seg and not self._seg_dirty:
            return                                   # the common case: an intact frame on an intact boundary
        ch = set(changed)
        start = 0
        n = len(frame)
        while start <= n:
            z = frame.find(0, start)
            if z < 0:
                self._seg += frame[start:]
                self._seg_dirty = self._seg_dirty or any(i >= start for i in ch)
                return
            self._seg += frame[start:z]
            dirty = self._seg_dirty or any(start <= i <= z for i in ch)
            if self._seg and dirty:
                self._judge(bytes(self._seg))
            self._seg = bytearray()
            self._seg_dirty = z in ch                # a 0x00 made by corruption starts mid-frame
            start = z + 1
            if start == n:
                return

    def _judge(self, seg: bytes) -> None:
        item = pserial.decode_one(seg)
        if isinstance(item, pserial.FrameError):
            self.bad_segments[item.name] += 1
        else:
            self.collisions.append(f"{item.name} seq {item.seq}")

    def expected_device_counters(self) -> dict[str, int]:
        """What the board's health counters must show for the damaged segments (app_on_serial_rx)."""
        out = {"crc_errors": 0, "overruns": 0, "frame_errors": 0}
        for name, k in self.bad_segments.items():
            out[DEVICE_COUNTER.get(name, "frame_errors")] += k
        return out

    def lost_seqs(self, name: str) -> list[int]:
        return sorted(s for n, s in self.lost if n == name)

    def summary(self) -> dict[str, Any]:
        c = self.corrupter
        return {"frames": dict(self.frames), "targeted": dict(self.targeted), "touched": dict(self.touched),
                "lost": dict(Counter(n for n, _ in self.lost)), "dropped": len(self.dropped),
                "bytes": self.bytes_in, "bytes_changed": c.bytes_changed if c else 0,
                "error_events": c.events if c else 0, "bad_segments": dict(self.bad_segments),
                "collisions": list(self.collisions)}


def seq_gap_count(all_seqs: int | range, lost: list[int]) -> int:
    """The device's seq_gaps count for a stream whose samples `lost` never arrive: one per run of consecutive lost
    seqs followed by a received sample (app.c sample_clock)."""
    if not lost:
        return 0
    n = all_seqs if isinstance(all_seqs, int) else len(all_seqs)
    runs = 0
    prev = None
    for s in lost:
        if prev is None or s != prev + 1:
            runs += 1
        prev = s
    if lost[-1] == n - 1:    # a run at the very end has no received sample after it
        runs -= 1
    return runs


# ------------------------------------------------------------------------------------------------ socketcand

class CanInjector:
    """One direction of a socketcand text link: drops CAN frames of the chosen ids at a seeded rate.

    Elements `< ... >` are forwarded whole; `< send ID LEN b0 ... >` (bench -> board) and `< frame ID T HEX >`
    (board -> bench) whose id is in `ids` are numbered in order (index k, their ids kept in `seen`). While the number
    of `count_id` frames seen so far (commit frames: whole messages) is in `window` = [lo, hi), each such frame is
    dropped with probability `rate`; with `drop` given, exactly those indices are dropped instead (a control run).
    `forwarded` keeps (k, id, data) of every passed frame of those ids for the wire model (can_wire_model)."""

    def __init__(self, ids: set[int], *, rate: float = 0.0, seed: int = 0, window: tuple[int, int] = (0, 1 << 62),
                 count_id: int | None = None, drop: set[int] | None = None, kind: str = "send"):
        self.ids = ids
        self.rate = rate
        self.rng = np.random.default_rng(seed)
        self.lo, self.hi = window
        self.count_id = count_id
        self.n_counted = 0
        self.drop = drop
        self.kind = kind
        self._buf = ""
        self.k = 0
        self.seen: list[int] = []
        self.dropped: list[int] = []
        self.forwarded: list[tuple[int, int, bytes]] = []
        self.elements = 0
        self.bytes_in = 0
        self.lock = threading.Lock()

    def _parse(self, body: str) -> tuple[int, bytes] | None:
        parts = body.split()
        if not parts or parts[0] != self.kind:
            return None
        try:
            if self.kind == "send":
                cid, n = int(parts[1], 16), int(parts[2], 16)
                data = bytes(int(x, 16) for x in parts[3:3 + n])
            else:
                cid = int(parts[1], 16)
                data = bytes.fromhex(parts[3]) if len(parts) > 3 else b""
        except (IndexError, ValueError):
            return None
        return cid, data

    def feed(self, data: bytes) -> bytes:
        with self.lock:
            self.bytes_in += len(data)
            buf = self._buf + data.decode("ascii", "replace")
            out = []
            pos = 0
            while True:
                a = buf.find("<", pos)
                if a < 0:
                    pos = len(buf)
                    break
                b = buf.find(">", a)
                if b < 0:
                    pos = a
                    break
                pos = b + 1
                elem = buf[a:pos]
                self.elements += 1
                parsed = self._parse(elem[1:-1])
                if parsed is not None and parsed[0] in self.ids:
                    k = self.k
                    self.k += 1
                    self.seen.append(parsed[0])
                    if self.drop is not None:
                        lose = k in self.drop
                    else:
                        lose = self.lo <= self.n_counted < self.hi and self.rng.random() < self.rate
                    if parsed[0] == self.count_id:
                        self.n_counted += 1
                    if lose:
                        self.dropped.append(k)
                        continue
                    self.forwarded.append((k, parsed[0], parsed[1]))
                out.append(elem)
            self._buf = buf[pos:]
            return "".join(out).encode("ascii")


def can_wire_model(forwarded: list[tuple[int, int, bytes]]) -> dict[str, Any]:
    """What a receiver's CAN assembler (C proto_can_asm_feed, mirrored by protocols.can.FrameAssembler) makes of the
    forwarded frames: messages by name with their seqs, and decode errors by name."""
    import can
    from protocols import can as pcan
    asm = pcan.FrameAssembler()
    msgs: dict[str, list[int]] = {}
    status_missing: dict[str, int] = {}
    errors: Counter[str] = Counter()
    for _k, cid, data in forwarded:
        for item in asm.feed(can.Message(arbitration_id=cid, data=data, is_extended_id=False, check=False)):
            if isinstance(item, pserial.FrameError):
                errors[item.name] += 1
            else:
                msgs.setdefault(item.name, []).append(int(item.seq))
                st = item.fields.get("status")
                if st is not None and np.any(np.asarray(st) & 0x01):
                    status_missing[item.name] = status_missing.get(item.name, 0) + 1
    return {"messages": msgs, "errors": dict(errors), "with_missing_sensor": status_missing}


# ------------------------------------------------------------------------------------------------ TCP proxy

class Passthrough:
    def __init__(self) -> None:
        self.bytes_in = 0

    def feed(self, data: bytes) -> bytes:
        self.bytes_in += len(data)
        return data


class FaultProxy:
    """A TCP proxy on 127.0.0.1 in front of a board's port: `up` transforms bench -> board bytes, `down` board ->
    bench. One client at a time (a new one is served after the previous closed). When the board closes its side
    (it died) the bench's side is closed at once, so the bench sees the death as it would without the proxy."""

    def __init__(self, upstream_port: int, up: Any = None, down: Any = None, name: str = "proxy"):
        self.upstream = ("127.0.0.1", int(upstream_port))
        self.up = up or Passthrough()
        self.down = down or Passthrough()
        self.name = name
        self._srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._srv.bind(("127.0.0.1", 0))
        self._srv.listen(4)
        self._srv.settimeout(0.1)
        self.port = int(self._srv.getsockname()[1])
        self._closed = threading.Event()
        self._conns: list[socket.socket] = []
        self._thread = threading.Thread(target=self._serve, name=f"{name}-accept", daemon=True)
        self.connections = 0
        self.errors: list[str] = []

    def start(self) -> "FaultProxy":
        self._thread.start()
        return self

    def _serve(self) -> None:
        while not self._closed.is_set():
            try:
                client, _ = self._srv.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            try:
                board = socket.create_connection(self.upstream, timeout=5.0)
            except OSError as exc:
                self.errors.append(f"cannot reach the board at {self.upstream}: {exc}")
                client.close()
                continue
            self.connections += 1
            for s in (client, board):
                s.settimeout(None)
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._conns = [client, board]
            pumps = [threading.Thread(target=self._pump, args=(client, board, self.up), daemon=True),
                     threading.Thread(target=self._pump, args=(board, client, self.down), daemon=True)]
            for t in pumps:
                t.start()
            for t in pumps:
                t.join()
            for s in (client, board):
                s.close()

    def _pump(self, src: socket.socket, dst: socket.socket, xform: Any) -> None:
        try:
            while True:
                data = src.recv(1 << 16)
                if not data:
                    break
                out = xform.feed(data)
                if out:
                    dst.sendall(out)
        except OSError:
            pass
        finally:
            for s, how in ((dst, socket.SHUT_RDWR), (src, socket.SHUT_RDWR)):
                try:
                    s.shutdown(how)
                except OSError:
                    pass

    def close(self) -> None:
        self._closed.set()
        for s in self._conns + [self._srv]:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()
        self._thread.join(2.0)


class ProxiedBoard(Board):
    """A board whose serial (TCP) and/or CAN (socketcand) links pass through fault proxies. Lifecycle, health and
    last output are the inner board's; serial_spec / can_spec point at the proxies."""

    def __init__(self, inner: Board, *, serial: tuple[Any, Any] | None = None, can: tuple[Any, Any] | None = None):
        super().__init__(name=inner.name, unit_id=inner.unit_id)
        self.inner = inner
        self.kind = inner.kind
        self.links_offered = inner.links_offered
        self._serial_x = serial
        self._can_x = can
        self.proxies: dict[str, FaultProxy] = {}

    @property
    def proc(self) -> Any:
        return getattr(self.inner, "proc", None)

    def start(self) -> None:
        self.inner.start()
        self.serial_spec, self.can_spec = self.inner.serial_spec, self.inner.can_spec
        try:
            if self._serial_x is not None:
                url = self.inner.serial_spec.url if self.inner.serial_spec else ""
                if not url.startswith("socket://"):
                    raise BoardError(f"{self.name}: the serial fault proxy needs a TCP serial port, got {url!r}")
                port = int(url.rsplit(":", 1)[1])
                px = FaultProxy(port, *self._serial_x, name=f"{self.name}-serial").start()
                self.proxies["serial"] = px
                self.serial_spec = parse_serial_spec(f"socket://127.0.0.1:{px.port}")
            if self._can_x is not None:
                if self.inner.can_spec is None:
                    raise BoardError(f"{self.name}: no CAN link to put a proxy on")
                cfg = dict(self.inner.can_spec.config)
                px = FaultProxy(int(cfg["port"]), *self._can_x, name=f"{self.name}-can").start()
                self.proxies["can"] = px
                cfg["port"] = px.port
                self.can_spec = parse_can_spec(cfg)
        except BaseException:
            self.stop()
            raise

    def stop(self) -> None:
        for px in self.proxies.values():
            px.close()
        self.proxies = {}
        self.inner.stop()

    def is_alive(self) -> bool:
        return self.inner.is_alive()

    def exit_code(self) -> int | None:
        return self.inner.exit_code()

    def last_output(self, n: int = 40) -> str:
        return self.inner.last_output(n)


# ------------------------------------------------------------------------------------------------ save-kill shim

def build_shim(cc: str = "gcc") -> Path:
    """Compile bench/faults_shim.c into build/faults/faults_shim.so (again only when the source is newer)."""
    if SHIM_SO.exists() and SHIM_SO.stat().st_mtime >= SHIM_SRC.stat().st_mtime:
        return SHIM_SO
    SHIM_SO.parent.mkdir(parents=True, exist_ok=True)
    tmp = SHIM_SO.with_suffix(f".{os.getpid()}.tmp")
    cmd = [cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-shared", "-fPIC", "-o", str(tmp), str(SHIM_SRC),
           "-ldl"]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise BoardError(f"cannot build the save-kill shim ({' '.join(cmd)}): {exc}") from exc
    if r.returncode != 0:
        raise BoardError(f"cannot build the save-kill shim ({' '.join(cmd)}):\n{r.stderr.strip()}")
    os.replace(tmp, SHIM_SO)
    return SHIM_SO


class ShimTwin(TwinBoard):
    """The twin with faults_shim.so preloaded: SIGKILLed inside its kill_at-th storage pwrite after kill_bytes."""

    def __init__(self, *, shim: Path, storage: str, kill_at: int = 0, kill_bytes: int = -1, log_writes: bool = False,
                 **kw: Any):
        super().__init__(storage=storage, **kw)
        self.shim, self.kill_at, self.kill_bytes, self.log_writes = shim, kill_at, kill_bytes, log_writes

    def env(self) -> dict[str, str]:
        e = dict(os.environ)
        e.update(LD_PRELOAD=str(self.shim), PN_FAULT_STORAGE=str(self.storage), PN_FAULT_KILL_AT=str(self.kill_at),
                 PN_FAULT_KILL_BYTES=str(self.kill_bytes), PN_FAULT_LOG="1" if self.log_writes else "0")
        return e


# ------------------------------------------------------------------------------------------------ campaign

@dataclass
class CampaignConfig:
    """What the campaign runs; defaults fit `pyranav bench faults` in well under 10 minutes on 2 shared cores."""

    seed: int = 1
    parts: tuple[str, ...] = ("serial", "can", "death", "save", "sensor")
    walk: dict[str, Any] = field(default_factory=lambda: {"path": "figure8", "length_m": 45.0, "errors": "residual"})
    serial_cases: tuple[tuple[str, float], ...] = (("random", 0.001), ("random", 0.01), ("burst", 0.01))
    serial_seconds: float | None = None      # cut of the 1 kHz walk for the serial runs (None: whole walk)
    can_rate_hz: float = 250.0
    can_seconds: float = 20.0
    can_loss: float = 0.01
    save_kills: int = 100
    death_boards: tuple[str, ...] = ("twin-tcp", "twin-pty", "qemu")
    death_signals: tuple[str, ...] = ("SIGKILL", "SIGSTOP")
    stall_s: float = 1.0                     # lockstep: no flow credit for this long = hung board
    fault_kinds: tuple[str, ...] = ("stuck", "bias_jump", "dropout", "saturation", "dying")
    fault_sensors: tuple[int, ...] = (0, 1, 2, 3)
    stance_kinds: tuple[str, ...] = ("bias_jump",)   # also started mid-stance (the phase decides its flag time)
    fault_after_s: float = 15.0              # faults start at the first toe-off (foot-flat) after this time
    fault_divider: int = 1                   # nav_output_divider of the sensor-fault runs: the mask of every sample
    max_flag_ms: float = 50.0
    max_error_ratio: float = 1.5
    max_detect_s: float = 2.0


def _walk(cfg: CampaignConfig, **over: Any):
    from bench.synth import walk
    spec = {**cfg.walk, "seed": cfg.seed, **over}
    return walk(**spec)


def _stream_of(rec, seconds: float | None = None):
    from bench.replay import prepare_stream
    st = prepare_stream(rec)
    if seconds:
        from dataclasses import replace
        n = min(st.n, int(round(seconds * st.rate_hz)))
        m = int(np.searchsorted(st.mag_t_us, st.t_us[n - 1], side="right")) if st.mag is not None else 0
        st = replace(st, n=n, t_us=st.t_us[:n], accel=st.accel[:n], gyro=st.gyro[:n], status=st.status[:n],
                     mag_t_us=st.mag_t_us[:m], mag=None if st.mag is None else st.mag[:m],
                     mag_status=None if st.mag_status is None else st.mag_status[:m])
    return st


def _nav_table(cap, n: int) -> dict[int, tuple]:
    nav = cap.nav_log(n)
    return {int(s): (int(nav.t_us[i]), nav.pos[i].tobytes(), nav.vel[i].tobytes(), nav.quat[i].tobytes(),
                     nav.cov[i].tobytes(), float(nav.parity[i]), int(nav.stance[i]), int(nav.fault_mask[i]))
            for i, s in enumerate(nav.sample_seq)}


def _replay_via(board: Board, st, *, link: LinkKind = "serial", geometry: GeometryName = "triad", params: dict | None = None,
                stall_s: float = 10.0, progress=None, sample_format: str = "full"):
    from bench.replay import Session, replay
    sess, ctrl = Session.open_pair(board, link)
    try:
        return replay(sess, None, stream=st, geometry=geometry, params=params or {"nav_output_divider": 10},
                      stall_s=stall_s, progress=progress, ctrl=ctrl, sample_format=sample_format)
    finally:
        sess.close()
        if ctrl is not None:
            ctrl.close()


def serial_case(st, kind: str, rate: float, seed: int, log: Log = lambda s: None) -> dict[str, Any]:
    """One corruption rate on the serial link, both directions, and its control run (same stream, the lost frames
    removed whole, nothing corrupted): every counter must account for every injected fault, and every nav output
    the bench accepts must equal the control run's."""
    lo_us, hi_us = 1_000_000, int(st.t_us[-1]) - 500_000   # not the alignment second, not the end of the stream

    def up_target(f: FrameId) -> bool:
        return f.name in SAMPLE_MESSAGES and lo_us <= f.t_us < hi_us

    def down_target(f: FrameId) -> bool:
        return f.name == "nav_solution" and lo_us <= f.t_us < hi_us
    ss = np.random.SeedSequence([seed, int(rate * 1e6), 0 if kind == "random" else 1])
    s_up, s_down = (int(s.generate_state(1)[0]) for s in ss.spawn(2))
    up = SerialInjector(Corrupter(kind, rate, s_up), up_target, with_delimiter=True)
    down = SerialInjector(Corrupter(kind, rate, s_down), down_target, with_delimiter=False)
    t0 = time.monotonic()
    board = ProxiedBoard(TwinBoard(serial="tcp"), serial=(up, down))
    with board:
        res = _replay_via(board, st)
    faulty_s = time.monotonic() - t0
    log(f"    faulty run {faulty_s:.1f} s: {sum(up.touched.values())} frames hit bench->board, "
        f"{sum(down.touched.values())} board->bench")
    ctrl_up = SerialInjector(drop=set(up.lost))
    board = ProxiedBoard(TwinBoard(serial="tcp"), serial=(ctrl_up, None))
    with board:
        ctl = _replay_via(board, st)
    dev, dev_c = res.link_counters(), ctl.link_counters()
    exp = up.expected_device_counters()
    lost_imu = up.lost_seqs("imu_sample")
    exp_gaps = seq_gap_count(st.n, lost_imu)
    nav_f, nav_c = _nav_table(res.capture, st.n), _nav_table(ctl.capture, st.n)
    lost_nav = set(down.lost_seqs("nav_solution"))
    bench_bad = sum(1 for s, v in nav_f.items() if nav_c.get(s) != v)
    missing = set(nav_c) - set(nav_f)
    dev_excess = dev["frames_ok"] - dev_c["frames_ok"]
    figures = {
        "kind": kind, "rate": rate, "samples": st.n, "wall_s": round(time.monotonic() - t0, 2),
        "bench_to_board": up.summary(), "board_to_bench": down.summary(),
        "device": {k: dev[k] for k in ("frames_ok", "crc_errors", "frame_errors", "overruns", "seq_gaps")},
        "device_expected": {**exp, "seq_gaps": exp_gaps, "frames_ok": dev_c["frames_ok"] + len(up.collisions)},
        "control_device": {k: dev_c[k] for k in ("frames_ok", "crc_errors", "frame_errors", "overruns", "seq_gaps")},
        "lost_samples": len(lost_imu), "nav_outputs": len(nav_f), "nav_outputs_control": len(nav_c),
        "nav_lost": len(missing), "nav_lost_expected": len(lost_nav),
        "host_decode_errors": dev["host_decode_errors"],
        "host_decode_errors_expected": sum(down.bad_segments.values()),
        "corrupt_accepted_device": max(0, dev_excess) + len(up.collisions),
        "corrupt_accepted_bench": bench_bad + len(down.collisions),
    }
    name = f"serial.{kind}_{rate * 100:g}pct"
    accounted = (all(dev[k] == exp[k] for k in exp) and dev["seq_gaps"] == exp_gaps
                 and dev_excess == len(up.collisions))
    bench_accounted = (missing == lost_nav and dev["host_decode_errors"] == sum(down.bad_segments.values()))
    figures["goals"] = [
        goal(f"{name}.corrupt_frames_accepted", figures["corrupt_accepted_device"] + figures["corrupt_accepted_bench"],
             "==", 0, "frames", "device frames accepted beyond the intact ones + nav outputs that differ from the "
             "control run"),
        goal(f"{name}.device_counters_account", bool(accounted), "==", True, "",
             f"crc/frame/overrun errors {[dev[k] for k in exp]} vs {list(exp.values())} injected; seq gaps "
             f"{dev['seq_gaps']} vs {exp_gaps} injected"),
        goal(f"{name}.bench_counters_account", bool(bench_accounted), "==", True, "",
             f"nav outputs lost {len(missing)} vs {len(lost_nav)} destroyed; decode errors "
             f"{dev['host_decode_errors']} vs {sum(down.bad_segments.values())} damaged segments"),
    ]
    return figures


def _can_ids(*messages: str) -> set[int]:
    from protocols import canmap
    return {fr.id + i for g in canmap.GROUPS if g.message in messages for fr in g.frames for i in range(fr.n_inst)}


def _commit_ids() -> set[int]:
    from protocols import canmap
    return {fr.id for g in canmap.GROUPS for fr in g.frames if fr.commit}


def can_case(st, loss: float, seed: int, divider: int = 10, log: Log = lambda s: None) -> dict[str, Any]:
    """CAN (socketcand) with `loss` of the sample frames (bench -> board) and of the nav frames (board -> bench)
    dropped, and its control run (the same drops, plus every frame of a sample whose commit frame was lost, so the
    same samples arrive): device and bench counters against the wire model, nav outputs against the control's."""
    from protocols import canmap
    sample_ids, nav_ids, commits = _can_ids(*SAMPLE_MESSAGES), _can_ids("nav_solution"), _commit_ids()
    imu_sync = next(fr.id for g in canmap.GROUPS if g.message == "imu_sample" for fr in g.frames if fr.commit)
    nav_sync = next(fr.id for g in canmap.GROUPS if g.message == "nav_solution" for fr in g.frames if fr.commit)
    # targets: not the alignment second, not the last half second of the stream
    window = (int(st.rate_hz), st.n - int(st.rate_hz / 2))
    nav_window = (window[0] // divider, window[1] // divider)
    ss = np.random.SeedSequence([seed, int(loss * 1e6), 2])
    s_up, s_down = (int(s.generate_state(1)[0]) for s in ss.spawn(2))
    up = CanInjector(sample_ids, rate=loss, seed=s_up, window=window, count_id=imu_sync, kind="send")
    down = CanInjector(nav_ids, rate=loss, seed=s_down, window=nav_window, count_id=nav_sync, kind="frame")
    t0 = time.monotonic()
    params = {"nav_output_divider": divider}
    board = ProxiedBoard(TwinBoard(serial="pty", can=True), can=(up, down))
    with board:
        res = _replay_via(board, st, link="can", params=params)
    log(f"    faulty run {time.monotonic() - t0:.1f} s: {len(up.dropped)} sample frames and {len(down.dropped)} nav "
        "frames dropped")
    # control: whole groups of the samples whose commit frame was dropped
    dropped = set(up.dropped)
    ctl_drop = set(dropped)
    flat = up.seen
    start = 0
    for k, cid in enumerate(flat):
        if cid in commits:
            if k in dropped:
                ctl_drop.update(range(start, k + 1))
            start = k + 1
    ctl_up = CanInjector(sample_ids, drop=ctl_drop, kind="send")
    board = ProxiedBoard(TwinBoard(serial="pty", can=True), can=(ctl_up, None))
    with board:
        ctl = _replay_via(board, st, link="can", params=params)
    m_up, m_down = can_wire_model(up.forwarded), can_wire_model(down.forwarded)
    dev, dev_c = res.link_counters(), ctl.link_counters()
    imu_seqs = m_up["messages"].get("imu_sample", [])
    exp_gaps = int(np.count_nonzero(np.diff(np.asarray(imu_seqs, np.int64)) != 1)) if imu_seqs else 0
    exp_frame_errors = sum(m_up["errors"].values())
    nav_f, nav_c = _nav_table(res.capture, st.n), _nav_table(ctl.capture, st.n)
    delivered_nav = set(m_down["messages"].get("nav_solution", []))
    missing = set(nav_c) - set(nav_f)
    bench_bad = sum(1 for s, v in nav_f.items() if nav_c.get(s) != v)
    n_commit_lost = sum(1 for k in dropped if flat[k] in commits)
    figures = {
        "loss": loss, "samples": st.n, "rate_hz": st.rate_hz, "wall_s": round(time.monotonic() - t0, 2),
        "sample_frames": len(flat), "sample_frames_dropped": len(dropped),
        "commit_frames_dropped": n_commit_lost, "data_frames_dropped": len(dropped) - n_commit_lost,
        "samples_lost": st.n - len(imu_seqs),
        "samples_with_sensor_marked_missing": m_up["with_missing_sensor"].get("imu_sample", 0),
        "mag_samples_with_sensor_marked_missing": m_up["with_missing_sensor"].get("mag_sample", 0),
        "nav_frames": down.k, "nav_frames_dropped": len(down.dropped),
        "device": {k: dev[k] for k in ("frames_ok", "frame_errors", "seq_gaps")},
        "device_expected": {"frame_errors": exp_frame_errors, "seq_gaps": exp_gaps, "frames_ok": dev_c["frames_ok"]},
        "device_error_kinds_expected": m_up["errors"],
        "control_device": {k: dev_c[k] for k in ("frames_ok", "frame_errors", "seq_gaps")},
        "nav_outputs": len(nav_f), "nav_outputs_control": len(nav_c), "nav_lost": len(missing),
        "nav_lost_expected": len(set(nav_c) - delivered_nav),
        "host_decode_errors": dev["host_decode_errors"], "host_decode_errors_expected": sum(m_down["errors"].values()),
        "corrupt_accepted": bench_bad + max(0, dev["frames_ok"] - dev_c["frames_ok"]),
    }
    accounted = (dev["frame_errors"] == exp_frame_errors and dev["seq_gaps"] == exp_gaps
                 and dev["frames_ok"] == dev_c["frames_ok"])
    bench_accounted = (figures["nav_lost"] == figures["nav_lost_expected"]
                       and dev["host_decode_errors"] == figures["host_decode_errors_expected"])
    name = f"can.loss_{loss * 100:g}pct"
    figures["goals"] = [
        goal(f"{name}.corrupt_frames_accepted", figures["corrupt_accepted"], "==", 0, "frames",
             "nav outputs that differ from the control run + device messages beyond the control's"),
        goal(f"{name}.device_losses_counted", bool(accounted), "==", True, "",
             f"frame errors {dev['frame_errors']} vs {exp_frame_errors} expected (abandoned/incomplete groups); seq "
             f"gaps {dev['seq_gaps']} vs {exp_gaps}"),
        goal(f"{name}.bench_losses_counted", bool(bench_accounted), "==", True, "",
             f"nav outputs lost {figures['nav_lost']} vs {figures['nav_lost_expected']}; decode errors "
             f"{dev['host_decode_errors']} vs {figures['host_decode_errors_expected']}"),
    ]
    return figures


def _death_board(kind: str):
    if kind == "qemu":
        from bench.boards.qemu import QemuBoard, default_elf
        if not default_elf().exists():
            raise BoardError(f"QEMU image {default_elf()} does not exist: run `make build`")
        return QemuBoard()
    if kind == "twin-tcp":
        return TwinBoard(serial="tcp")
    if kind == "twin-pty":
        return TwinBoard(serial="pty")
    raise ValueError(f"death board {kind!r}: expected twin-tcp, twin-pty or qemu")


def death_case(board_kind: str, sig_name: str, st, kill_seq: int, *, stall_s: float = 1.5,
               max_detect_s: float = 2.0) -> dict[str, Any]:
    """Kill (SIGKILL) or hang (SIGSTOP) the board process when sample `kill_seq` is on its way, mid-stream; the figure
    is the time until the bench raises BoardCrashed / BoardTimeout with the board's last output (which the HIL runner
    reports as ERROR). TCP boards are triggered by the proxy as the frame passes; the pty twin by the replay's
    progress callback (the first report at or after kill_seq)."""
    sig = getattr(signal, sig_name)
    inner = _death_board(board_kind)
    fired: dict[str, Any] = {}
    holder: dict[str, Board] = {}

    def pull(seq: int) -> None:
        if fired:
            return
        proc = holder["board"].proc
        os.kill(proc.pid, sig)
        fired.update(t=time.monotonic(), seq=seq, pid=proc.pid)

    progress = None
    if board_kind == "twin-pty":
        board: Board = inner

        def progress(sent: int, n: int) -> None:
            if sent >= kill_seq and sent < n:
                pull(sent)
    else:
        def on_frame(f: FrameId) -> None:
            if f.name in ("imu_sample", "imu_compact") and f.seq >= kill_seq:
                pull(f.seq)
        board = ProxiedBoard(inner, serial=(SerialInjector(on_frame=on_frame), None))
    holder["board"] = board
    out: dict[str, Any] = {"board": board_kind, "signal": sig_name, "kill_at_sample": kill_seq, "stall_s": stall_s,
                           "samples": st.n}
    err: BoardError | None = None
    t_err = None
    try:
        board.start()
        try:
            _replay_via(board, st, stall_s=stall_s, progress=progress,
                        params={"nav_output_divider": 10})
        except BoardError as exc:
            t_err = time.monotonic()
            err = exc
    except BoardError as exc:     # the board did not even start: no figure
        out.update(status="NOT RUN", error=str(exc).splitlines()[0])
    finally:
        if fired and sig == signal.SIGSTOP:
            try:
                os.kill(fired["pid"], signal.SIGKILL)   # our own frozen board: end it, then reap it
            except ProcessLookupError:
                pass
        board.stop()
    if "status" not in out:
        if err is None:
            out.update(status="NOT DETECTED", detect_s=None, error="replay finished without an error",
                       killed=bool(fired))
        else:
            out.update(status="ERROR", detect_s=round(t_err - fired["t"], 4) if fired else None,
                       killed_at_sample=fired.get("seq"), exception=type(err).__name__,
                       error=str(err).split("\n  last output:")[0], last_output=err.last_output,
                       exit_code=inner.exit_code())
    name = f"death.{board_kind}.{sig_name}"
    out["goals"] = [
        goal(f"{name}.detect_s", out.get("detect_s"), "<=", max_detect_s, "s",
             f"from {sig_name} to the bench's {out.get('exception', 'error')}"),
        goal(f"{name}.reported_with_last_output", out.get("status") == "ERROR" and bool(out.get("last_output")),
             "==", True, "", "status ERROR and the board's last output in the report"),
    ]
    return out


# the parameter saved with each record: its value tells which of the two saves a record holds (with the blob)
SAVE_PARAM = "nav_output_divider"
SAVE_ALL = 0x03      # protocols/messages.yaml flags save: params | calib


def _calib_blobs(unit_id: int) -> tuple[bytes, bytes]:
    from protocols import calib_blob as cb
    out = []
    for k in range(2):
        b = cb.identity(n_sensors=4, unit_id=unit_id)   # calib_id: the content CRC, the only id the unit accepts
        for i, s in enumerate(b["sensors"]):
            s["accel_bias"] = np.array([0.01 * (i + 1), -0.02 * (k + 1), 0.03], np.float32)
            s["gyro_bias"] = np.array([0.001 * (k + 1), 0.002, -0.001 * (i + 1)], np.float32)
        out.append(cb.pack(b))
    return out[0], out[1]


def _read_record(sess, blobs: tuple[bytes, bytes], values: tuple[int, int]) -> dict[str, Any]:
    """Which of the two records the unit holds after a restart: its active calibration and the saved parameter."""
    from calibration import device   # same floor: the one upload/download implementation (calibration/device.py)
    from calibration.errors import CalibrationError
    try:
        blob = device.download(sess, slot=device.SLOT_ACTIVE)
    except CalibrationError as exc:
        blob, note = b"", str(exc)
    else:
        note = ""
    param = int(sess.get_param(SAVE_PARAM))
    st = sess.get_status()
    which_blob = {blobs[0]: 0, blobs[1]: 1}.get(blob)
    which_param = {values[0]: 0, values[1]: 1}.get(param)
    return {"blob": which_blob, "param": which_param, "calib_id": int(st.get("calib_id", 0)),
            "calib_slot": int(st.get("calib_slot", 255)), "note": note}


def _kill_point(rng: np.random.Generator, writes: list[int]) -> tuple[int, int]:
    """(write K, bytes M) of one cut: a third in the erase writes, a third in the payload write, a third in the
    header write that commits the record (half of those after its last byte: the record is complete, the kill
    lands before the ACK), the byte cut uniform within the write."""
    stratum = int(rng.integers(0, 3))
    if stratum == 0 and len(writes) > 2:
        k = int(rng.integers(1, len(writes) - 1))
    else:
        k = len(writes) - 1 if stratum == 1 else len(writes)
    n = writes[k - 1]
    if k == len(writes) and rng.random() < 0.5:
        return k, n
    return k, int(rng.integers(0, n + 1))


def save_kills(n: int, seed: int, log: Log = lambda s: None, workdir: str | None = None) -> dict[str, Any]:
    """n saves cut by SIGKILL at seeded points (write K of the save, after M of its bytes): after each restart the
    unit must hold the previous record or the new one, whole (calibration and parameters of the same save)."""
    from bench.replay import Session
    from calibration import device
    shim = build_shim()
    rng = np.random.default_rng([seed, 4])
    unit = 1
    blobs = _calib_blobs(unit)
    values = (7, 13)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="pyranav-savekill-", dir=workdir) as tmp:
        storage = str(Path(tmp) / "storage.bin")
        Path(storage).write_bytes(b"\xff" * 8192)   # erased A/B slots (4096 bytes each, as the twin creates them)

        def save(sess, which: int) -> None:
            sess.set_param(SAVE_PARAM, values[which])
            device.upload(sess, blobs[which], activate=True, save=False)
            sess.command("save", what=SAVE_ALL)

        # 1. a clean save of record 0, with every storage write logged: the writes of one save and their sizes
        b = ShimTwin(shim=shim, storage=storage, log_writes=True, unit_id=unit)
        with b:
            sess = Session.open(b, "serial")
            sess.ping()
            first = b.last_output(400).count("[faultshim]")
            save(sess, 0)
            time.sleep(0.05)
            lines = [ln for ln in b.last_output(400).splitlines() if "[faultshim] pwrite" in ln][first:]
            sess.close()
        writes = [int(ln.rsplit("n=", 1)[1]) for ln in lines]
        if not writes:
            raise BoardError("the save-kill shim saw no storage write during a save (is LD_PRELOAD honoured?)")
        log(f"    a save is {len(writes)} storage writes ({sum(writes)} bytes)")
        current = 0
        cases = []
        for i in range(n + 1):
            # the twin of round i checks what round i-1 left, then saves the other record and dies in it
            last = i == n
            k, m = _kill_point(rng, writes)
            b = ShimTwin(shim=shim, storage=storage, kill_at=0 if last else k, kill_bytes=m, unit_id=unit)
            try:
                b.start()
                sess = Session.open(b, "serial")
                sess.ping()
                if i:
                    rec = _read_record(sess, blobs, values)
                    prev = cases[-1]
                    prev.update(rec)
                    held = rec["blob"] if rec["blob"] == rec["param"] else None
                    prev["outcome"] = ("old" if held == prev["old"] else "new" if held == 1 - prev["old"] else
                                       "neither")
                    if held is not None:
                        current = held
                if last:
                    sess.close()
                    break
                cases.append({"round": i, "old": current, "kill_write": k, "kill_bytes": m,
                              "write_bytes": writes[k - 1]})
                try:
                    save(sess, 1 - current)
                    cases[-1]["save_acked"] = True      # the kill point was not reached: a plain save
                except BoardError:
                    cases[-1]["save_acked"] = False
                sess.close()
                try:
                    cases[-1]["exit_code"] = b.proc.wait(5.0) if b.proc else None
                except subprocess.TimeoutExpired:     # not killed: stop() ends it, the goal counts it
                    cases[-1]["exit_code"] = None
            finally:
                b.stop()
            if (i + 1) % 20 == 0:
                log(f"    {i + 1}/{n} kills ({time.monotonic() - t0:.0f} s)")
    outcomes = Counter(c.get("outcome", "unchecked") for c in cases)
    killed = sum(1 for c in cases if c.get("exit_code") == -signal.SIGKILL)
    by_write = Counter((c["kill_write"], c.get("outcome")) for c in cases)
    out = {"kills": n, "killed_by_sigkill": killed, "writes_per_save": len(writes), "write_sizes": writes,
           "old": outcomes.get("old", 0), "new": outcomes.get("new", 0), "neither": outcomes.get("neither", 0),
           "unchecked": outcomes.get("unchecked", 0),
           "by_write": {str(k): {o: c for (kk, o), c in by_write.items() if kk == k}
                        for k in range(1, len(writes) + 1)},
           "wall_s": round(time.monotonic() - t0, 1),
           "cases": [{k: v for k, v in c.items() if k in ("round", "kill_write", "kill_bytes", "outcome", "calib_id",
                                                          "calib_slot", "exit_code")} for c in cases]}
    out["goals"] = [
        goal("save_kills.old_or_new", out["old"] + out["new"], "==", n, "restarts",
             f"{out['old']} old, {out['new']} new, {out['neither']} neither (calibration and parameters of one save)"),
        goal("save_kills.killed_in_save", killed, "==", n, "kills", "the twin died by SIGKILL inside the save"),
    ]
    return out


def fault_spec(kind: str, sensor: int, start_s: float, end_s: float) -> dict[str, Any]:
    """The synth fault (bench.synth.walk FAULT_KINDS) of one campaign case."""
    f: dict[str, Any] = {"kind": kind, "sensor": sensor, "start_s": start_s}
    if kind == "bias_jump":
        f.update(channel="gyro", value=[0.5, 0.0, 0.0])     # rad/s, as the nightly fault scenario
    elif kind == "dropout":
        f["end_s"] = end_s                                   # dead for the rest of the walk
    elif kind == "saturation":
        f["channel"] = "accel"                               # default level 2 g
    elif kind not in ("stuck", "dying"):
        raise ValueError(f"sensor fault {kind!r}: expected stuck, bias_jump, dropout, saturation or dying")
    return f


def _track(res, rec) -> dict[str, Any]:
    nav = res.capture.nav_log(rec.n_samples)
    tp = rec.truth.p - rec.truth.p[0]                       # nav origin = the still start
    idx = np.clip(nav.sample_seq, 0, tp.shape[0] - 1)
    err = np.linalg.norm(nav.pos - tp[idx], axis=1)
    return {"seq": nav.sample_seq, "mask": nav.fault_mask.astype(np.int64), "err": err,
            "rms_m": float(np.sqrt(np.mean(err ** 2))) if err.size else None,
            "end_m": float(err[-1]) if err.size else None}


def sensor_fault_case(board: Board, cfg: CampaignConfig, kind: str, sensor: int, onset_s: float,
                      free: dict[str, Any]) -> dict[str, Any]:
    from bench.recording import STATUS_SATURATED
    rec = _walk(cfg, faults=[fault_spec(kind, sensor, onset_s, 1e4)])
    rate = float(rec.meta["rate_hz"])
    onset = int(math.ceil(onset_s * rate))
    if kind == "saturation":       # the fault exists from the first clipped sample on
        sat = np.nonzero(rec.status[onset:, sensor] & STATUS_SATURATED)[0]
        onset = onset + int(sat[0]) if sat.size else None
    res = _replay_via(board, _stream_of(rec), params={"nav_output_divider": cfg.fault_divider})
    tr = _track(res, rec)
    bit = (tr["mask"] >> sensor) & 1
    out: dict[str, Any] = {"kind": kind, "sensor": sensor, "fault": fault_spec(kind, sensor, onset_s, 1e4),
                           "onset_s": None if onset is None else onset / rate}
    if onset is not None:
        after = np.nonzero((tr["seq"] >= onset) & (bit == 1))[0]
        before = np.nonzero((tr["seq"] < onset) & (tr["mask"] != 0))[0]
        out["false_alarms"] = int(before.size)
        if after.size:
            k = int(after[0])
            out["flag_ms"] = float((tr["seq"][k] - onset) / rate * 1e3)
            out["excluded_after_flag_pct"] = float(100.0 * bit[k:].mean())
        else:
            out["flag_ms"] = None
    out["rms_error_m"] = tr["rms_m"]
    out["end_error_m"] = tr["end_m"]
    out["error_ratio"] = (tr["rms_m"] / free["rms_m"]) if tr["rms_m"] is not None and free["rms_m"] else None
    return out


def fault_onsets(rec, after_s: float) -> dict[str, float]:
    """Onset times of the campaign's faults: mid-swing (50 ms after the first toe-off past after_s) and mid-stance
    (100 ms after the first foot-flat past after_s), from the walk's stride events."""
    ev = rec.meta["synth"]["stride_events_s"]
    out = {}
    for phase, key, dt in (("swing", "toe_off", 0.05), ("stance", "foot_flat", 0.10)):
        t = np.asarray(ev[key], float)
        t = t[t > after_s]
        out[phase] = round(float(t[0] if t.size else after_s) + dt, 3)
    return out


def sensor_faults(cfg: CampaignConfig, log: Log = lambda s: None, free_rec=None) -> dict[str, Any]:
    """Every fault kind in every array position against the fault-free run of the same seeded walk (same noise).
    The faults start mid-swing (fault_onsets): a stuck or clipped channel is visible at once there, a bias hides
    behind the signal-proportional term of the parity threshold; the kinds in cfg.stance_kinds also start
    mid-stance."""
    t0 = time.monotonic()
    free_rec = free_rec if free_rec is not None else _walk(cfg)
    onsets = fault_onsets(free_rec, cfg.fault_after_s)
    runs = [(k, s, "swing") for k in cfg.fault_kinds for s in cfg.fault_sensors]
    runs += [(k, s, "stance") for k in cfg.stance_kinds for s in cfg.fault_sensors]
    board = TwinBoard(serial="pty")
    cases = []
    with board:
        free = _track(_replay_via(board, _stream_of(free_rec), params={"nav_output_divider": cfg.fault_divider}),
                      free_rec)
        free_alarms = int(np.count_nonzero(free["mask"]))
        log(f"    fault-free: RMS error {free['rms_m']:.3f} m, end {free['end_m']:.3f} m, {free_alarms} flagged "
            "outputs")
        for kind, s, phase in runs:
            c = sensor_fault_case(board, cfg, kind, s, onsets[phase], free)
            c["phase"] = phase
            cases.append(c)
            fl = "not flagged" if c.get("flag_ms") is None else f"flagged {c['flag_ms']:.0f} ms"
            log(f"    {kind} sensor {s} ({phase}): {fl}, RMS error {c['rms_error_m']:.3f} m "
                f"(x{c['error_ratio']:.2f}) [{time.monotonic() - t0:.0f} s]")
    goals = [goal("sensor.fault_free_false_alarms", free_alarms, "==", 0, "outputs",
                  "fault-free run: outputs with any sensor flagged")]
    for c in cases:
        name = f"sensor.{c['kind']}{'' if c['phase'] == 'swing' else '@' + c['phase']}.s{c['sensor']}"
        goals.append(goal(f"{name}.flag_ms", c.get("flag_ms"), "<=", cfg.max_flag_ms, "ms",
                          f"from the fault onset ({c['onset_s']} s, {c['phase']}) to the first nav output with the "
                          f"sensor's fault bit (outputs every {cfg.fault_divider} samples; not measured = never "
                          "flagged)"))
        goals.append(goal(f"{name}.error_ratio", None if c["error_ratio"] is None else round(c["error_ratio"], 3),
                          "<=", cfg.max_error_ratio, "x", "RMS position error vs truth / the fault-free run's"))
    return {"walk": {**cfg.walk, "seed": cfg.seed, "samples": free_rec.n_samples,
                     "rate_hz": free_rec.meta["rate_hz"], "path_length_m": free_rec.meta["path_length_m"]},
            "onsets_s": onsets, "nav_output_divider": cfg.fault_divider,
            "fault_free": {"rms_error_m": free["rms_m"], "end_error_m": free["end_m"], "flagged_outputs": free_alarms},
            "cases": cases, "wall_s": round(time.monotonic() - t0, 1), "goals": goals}


# ------------------------------------------------------------------------------------------------ fuzzing

FUZZ_DIR = REPO / "build" / "fuzz"
FUZZ_BIN = FUZZ_DIR / "fuzz_app"


def fuzz_run(runs: int, seed: int = 1, log: Log = lambda s: None, nice: int = 10) -> dict[str, Any]:
    """The firmware's libFuzzer harness (firmware/tests/fuzz/fuzz_app.c: serial parser, CAN reassembler, command and
    sample handlers; clang ASan+UBSan, built by the firmware Makefile as for `make fuzz`) for `runs` executions."""
    make = ["make", "-s", "-C", str(REPO / "firmware"), str(FUZZ_BIN), str(FUZZ_DIR / "corpus" / ".seeded")]
    r = subprocess.run(make, capture_output=True, text=True)
    if r.returncode != 0:
        raise BoardError(f"cannot build the fuzzer ({' '.join(make)}):\n{(r.stderr or r.stdout).strip()[-2000:]}")
    before = set(FUZZ_DIR.glob("crash-*")) | set(FUZZ_DIR.glob("leak-*")) | set(FUZZ_DIR.glob("timeout-*"))
    cmd = ["nice", "-n", str(nice), str(FUZZ_BIN), f"-runs={int(runs)}", f"-seed={seed}", "-print_final_stats=1",
           f"-artifact_prefix={FUZZ_DIR}/", "corpus"]
    t0 = time.monotonic()
    stats: dict[str, float] = {}
    tail: list[str] = []
    last_log = t0
    cov = None
    proc = subprocess.Popen(cmd, cwd=FUZZ_DIR, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stderr:       # type: ignore[union-attr]
            line = line.rstrip()
            tail = (tail + [line])[-30:]
            if line.startswith("stat::"):           # stat::number_of_executed_units: 3000
                k, _, v = line[len("stat::"):].partition(":")
                try:
                    stats[k.strip()] = float(v)
                except ValueError:
                    pass
            elif line.startswith("#") and " cov: " in line:
                cov = int(line.split(" cov: ")[1].split()[0])
                if time.monotonic() - last_log > 60:
                    last_log = time.monotonic()
                    log(f"    fuzz: {line.split()[0][1:]} executions, cov {cov} "
                        f"({time.monotonic() - t0:.0f} s)")
        rc = proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    wall = time.monotonic() - t0
    after = set(FUZZ_DIR.glob("crash-*")) | set(FUZZ_DIR.glob("leak-*")) | set(FUZZ_DIR.glob("timeout-*"))
    artifacts = sorted(str(p) for p in after - before)
    execs = int(stats.get("number_of_executed_units", 0))
    out = {"target": "firmware/tests/fuzz/fuzz_app.c (clang -fsanitize=fuzzer,address,undefined)",
           "runs_asked": int(runs), "seed": seed, "executions": execs, "wall_s": round(wall, 1),
           "exec_per_s": round(execs / wall, 1) if wall > 0 else None, "coverage_edges": cov,
           "new_units": int(stats.get("new_units_added", 0)), "peak_rss_mb": stats.get("peak_rss_mb"),
           "exit_code": rc, "crashes": len(artifacts) + (1 if rc != 0 and not artifacts else 0),
           "artifacts": artifacts, "command": " ".join(cmd[3:]), "log_tail": tail if rc != 0 else []}
    out["goals"] = [goal("fuzz.executions", execs, ">=", int(runs), "runs"),
                    goal("fuzz.crashes", out["crashes"], "==", 0, "", "sanitizer reports, traps, timeouts, leaks")]
    return out


# ------------------------------------------------------------------------------------------------ the campaign

def _machine() -> dict[str, Any]:
    import platform
    out: dict[str, Any] = {"host": platform.node(), "cpus": os.cpu_count(), "python": platform.python_version()}
    try:
        out["load_avg_start"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        pass
    try:
        out["git"] = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                                    text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.TimeoutExpired):
        out["git"] = None
    return out


def run_campaign(cfg: CampaignConfig, log: Log = lambda s: None, fuzz_runs: int = 0) -> dict[str, Any]:
    """Run the parts in cfg.parts (+ the fuzzer when fuzz_runs > 0); every part's figures and goals, all goals
    in "goals", the failed ones in "failed_goals". A part that cannot run becomes a failed goal `<part>.ran`."""
    import traceback
    from dataclasses import asdict
    t0 = time.monotonic()
    out: dict[str, Any] = {"machine": _machine(), "config": asdict(cfg)}

    def say(msg: str) -> None:
        log(f"[faults {time.monotonic() - t0:5.0f} s] {msg}")
    recs: dict[str, Any] = {}

    def walk_1k():
        if "1k" not in recs:
            say(f"synthetic walk {cfg.walk} seed {cfg.seed}, 1 kHz")
            recs["1k"] = _walk(cfg)
        return recs["1k"]

    def walk_can():
        if "can" not in recs:
            say(f"synthetic walk at {cfg.can_rate_hz:g} Hz")
            recs["can"] = _walk(cfg, rate_hz=cfg.can_rate_hz, mag_rate_hz=cfg.can_rate_hz / 5)
        return recs["can"]

    def part_serial() -> dict[str, Any]:
        st = _stream_of(walk_1k(), cfg.serial_seconds)
        res = {}
        for kind, rate in cfg.serial_cases:
            say(f"serial, {kind} byte errors at {rate * 100:g} % ({st.n} samples, both directions)")
            res[f"{kind}_{rate * 100:g}pct"] = serial_case(st, kind, rate, cfg.seed, log=say)
        return res

    def part_can() -> dict[str, Any]:
        st = _stream_of(walk_can(), cfg.can_seconds)
        say(f"CAN, {cfg.can_loss * 100:g} % frame loss ({st.n} samples at {st.rate_hz:g} Hz, both directions)")
        return {f"loss_{cfg.can_loss * 100:g}pct": can_case(st, cfg.can_loss, cfg.seed, log=say)}

    def part_death() -> dict[str, Any]:
        rng = np.random.default_rng([cfg.seed, 3])
        cases = []
        for b in cfg.death_boards:
            st = _stream_of(walk_can(), cfg.can_seconds) if b == "qemu" else _stream_of(walk_1k(), 30.0)
            for sg in cfg.death_signals:
                lo, hi = (100, 400) if b == "qemu" else (int(0.2 * st.n), int(0.7 * st.n))
                k = int(rng.integers(lo, hi))
                say(f"{b}: {sg} at sample {k} of {st.n}")
                c = death_case(b, sg, st, k, stall_s=cfg.stall_s, max_detect_s=cfg.max_detect_s)
                say(f"    {c['status']}" + (f" after {c['detect_s']:.3f} s: {c.get('error', '')}"
                                            if c.get("detect_s") is not None else f": {c.get('error', '')}"))
                cases.append(c)
        return {"cases": cases, "goals": [g for c in cases for g in c.pop("goals")]}

    def part_save() -> dict[str, Any]:
        say(f"{cfg.save_kills} saves of the twin's calibration cut by SIGKILL")
        return save_kills(cfg.save_kills, cfg.seed, log=say)

    def part_sensor() -> dict[str, Any]:
        say(f"sensor faults {list(cfg.fault_kinds)} x sensors {list(cfg.fault_sensors)}")
        return sensor_faults(cfg, log=say, free_rec=walk_1k())

    def part_fuzz() -> dict[str, Any]:
        say(f"libFuzzer over the parser and command handler, {fuzz_runs:.3g} executions")
        return fuzz_run(int(fuzz_runs), cfg.seed, log=say)

    parts = {"serial": part_serial, "can": part_can, "death": part_death, "save": part_save, "sensor": part_sensor}
    todo = [p for p in cfg.parts if p in parts] + (["fuzz"] if fuzz_runs > 0 else [])
    parts["fuzz"] = part_fuzz
    goals: list[dict[str, Any]] = []
    for name in todo:
        t = time.monotonic()
        try:
            res = parts[name]()
        except Exception as exc:   # one part that cannot run must not lose the others' figures
            say(f"{name}: cannot run: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}")
            res = {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(),
                   "goals": [goal(f"{name}.ran", False, "==", True, "", f"{type(exc).__name__}: {exc}")]}
        res["part_wall_s"] = round(time.monotonic() - t, 1)
        out[name] = res
        if "goals" in res:
            goals += res["goals"]
        else:
            goals += [g for case in res.values() if isinstance(case, dict) for g in case.get("goals", [])]
        say(f"{name} done in {res['part_wall_s']:.0f} s")
    out["goals"] = goals
    out["failed_goals"] = [g["name"] for g in goals if not g["passed"]]
    out["passed"] = not out["failed_goals"]
    out["wall_s"] = round(time.monotonic() - t0, 1)
    try:
        out["machine"]["load_avg_end"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        pass
    return out
