"""Replay a recording into a board and capture what it answers.

    from bench.replay import Session, replay
    with board:                                            # bench.boards.* (started)
        sess = Session.open(board, "serial")               # or "can"
        sess.ping(); print(sess.get_version())
        result = replay(sess, recording, geometry="triad", params={"nav_output_divider": 10})
        result.capture.nav_log(), result.stats

Lockstep mode (default): the board announces how far it has consumed the stream with flow_credit
(last_seq, window); the driver keeps at most `window` samples in flight, so nothing overflows however slow the
board is, and nothing is lost or reordered (frames are written in seq order; the device's seq_gaps counter and the
bench's count of missing nav outputs are reported). Firmware time comes from the samples' t_us (relative to the
first sample), so the same recording gives the same output bytes. Samples are pre-encoded with the protocol's batch
encoder and written in large chunks; only the board's (decimated) output is decoded.
Real-time mode: samples are written at their timestamps (for physical boards); the latency of every nav output
(arrival - send time of its sample) is measured.

A stall (no credit / no answer for `stall_s` seconds) raises BoardTimeout, a dead process BoardCrashed; both carry
the board's last output.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from bench.boards.base import Board, BoardCrashed, BoardError, BoardTimeout
from bench.capture import Capture
from bench.transport import CanLink, LinkError, LinkTimeout, SerialLink
from bench.recording import wire_status
from common.errors import UserError
from protocols import bounds as pbounds
from protocols import params as pparams
from protocols import serial as pserial
from protocols import spec
from protocols.spec import GeometryName, LinkKind

MODE = {"idle": 0, "live": 1, "replay": 2}
GEOMETRY = {"paper": 0, "triad": 1}
SAMPLE_FORMAT = {"full": 0, "compact": 1}
STREAM = {"imu": 0x01, "mag": 0x02, "nav": 0x04, "status": 0x08}
U32 = 1 << 32


class ReplayError(BoardError):
    """The board refused something (NACK) or the stream cannot be sent."""


class FlowConfigError(UserError, ValueError):
    """Flow-control settings that cannot work: the bench would wait for a credit the device never sends."""


def imu_window(window: int, mag_ratio: float) -> int:
    """Samples the bench may keep in flight in a device window of `window` input frames, when `mag_ratio`
    magnetometer frames accompany each sample (they share the window; one is kept spare for a mag frame)."""
    return max(0, int(window / (1.0 + mag_ratio)) - (1 if mag_ratio else 0))


def flow_plan(window: int, credit_every: int, mag_ratio: float = 0.0) -> int:
    """Check flow_window / flow_credit_every for a stream; return the samples in flight.

    The device sends flow_credit after every `credit_every` consumed samples (app.c after_sample) and the bench
    stops at the window. If the credit interval does not fit in the window's samples, the bench waits for a credit
    that only the device's idle-time credits (which depend on pacing) would send: a deadlock, blamed on the board.
    So: credit_every <= imu_window(window) (for any stream, credit_every < window)."""
    inflight = imu_window(window, mag_ratio)
    if inflight < 1:
        raise FlowConfigError(f"flow_window {window} frames cannot hold one sample plus its magnetometer frames "
                              f"({mag_ratio:.3g} per sample)")
    if credit_every > inflight:
        mag = " with their magnetometer frames" if mag_ratio else ""
        raise FlowConfigError(f"flow_credit_every {credit_every} does not fit flow_window {window}: the window "
                              f"holds {inflight} sample(s){mag} but the device credits only every {credit_every} "
                              f"samples, so the replay would deadlock (need flow_credit_every <= {inflight})")
    return inflight


# ------------------------------------------------------------------------------------------------ channels

class SerialChannel:
    """Protocol over a SerialLink."""

    kind = "serial"

    def __init__(self, link: SerialLink, capture: Capture):
        self.link = link
        self.capture = capture

    def send_frame(self, name: str, seq: int, t_us: int = 0, **fields: Any) -> None:
        self.link.write(pserial.encode(name, seq, t_us, **fields))

    def write_raw(self, data: bytes | memoryview) -> None:
        self.link.write(data)

    def poll(self, timeout: float) -> int:
        data = self.link.read(timeout=timeout)
        if data:
            return self.capture.feed_bytes(data)
        return 0

    def close(self) -> None:
        self.link.close()


class CanChannel:
    """Protocol over a CanLink. Samples go as frame groups; every other message (commands, stream_config, the
    calibration transfer) as one ISO-TP message [type][seq8][payload] (IsoTpLink), which the board answers over
    ISO-TP: a CAN-only board is complete. tunnel=True sends commands through the single-frame tunnel ids instead
    (short commands only; replies without a frame mapping are NACKed not_supported)."""

    kind = "can"

    def __init__(self, link: CanLink, capture: Capture, *, tunnel: bool = False):
        from protocols import can as pcan  # imported here: the serial path must not need the CAN codec
        from protocols import canmap
        from bench.transport import IsoTpLink
        self.pcan = pcan
        self.link = link
        self.capture = capture
        self.assembler = pcan.FrameAssembler()
        self.iso = None if tunnel else IsoTpLink(link)
        self._frames = set(canmap.GROUP_BY_MESSAGE)   # messages with their own frames (the streams)

    def send_frame(self, name: str, seq: int, t_us: int = 0, **fields: Any) -> None:
        if self.iso is not None and name not in self._frames:
            self.iso.send(self.pcan.isotp_encode(name, seq, **fields))
        else:
            self.link.send_many(self.pcan.encode(name, seq, t_us, **fields))

    def send_frames(self, frames: list[Any]) -> None:
        self.link.send_many(frames)

    def _item(self, item: Any, t: float) -> int:
        if isinstance(item, pserial.FrameError):
            self.capture.errors[item.name] = self.capture.errors.get(item.name, 0) + 1
            return 0
        self.capture.feed_frame(item.name, item.seq, item.t_us, item.fields, t)
        return 1

    def poll(self, timeout: float) -> int:
        n = 0
        if self.iso is not None and self.iso.transmitting:
            timeout = min(timeout, 0.002)   # consecutive frames due once the board's flow control is in
        msg = self.link.recv(timeout)
        while msg is not None:
            t = time.monotonic()
            if self.iso is None or not self.iso.feed(msg):
                for item in self.assembler.feed(msg):
                    n += self._item(item, t)
            msg = self.link.recv(0.0)
        if self.iso is not None:
            t = time.monotonic()
            for data in self.iso.process():
                n += self._item(self.pcan.isotp_decode(data), t)
        return n

    @property
    def isotp_errors(self) -> dict[str, int]:
        return dict(self.iso.errors) if self.iso is not None else {}

    def close(self) -> None:
        self.link.close()


# ------------------------------------------------------------------------------------------------ session

class Session:
    """Commands and streams to one board over one link; everything it receives lands in `capture`."""

    def __init__(self, channel: SerialChannel | CanChannel, board: Board | None = None, reply_timeout: float = 2.0):
        self.ch = channel
        self.capture = channel.capture
        self.board = board
        self.reply_timeout = reply_timeout
        self._cmd_seq = 0

    @classmethod
    def open(cls, board: Board, link: LinkKind, *, raw_log=None, keep_raw: bool = False, **kw: Any) -> "Session":
        cap = Capture(raw_log=raw_log, keep_raw=keep_raw)
        lk = board.open_link(link)
        ch = SerialChannel(lk, cap) if link == "serial" else CanChannel(lk, cap)  # type: ignore[arg-type]
        return cls(ch, board, **kw)

    @classmethod
    def open_pair(cls, board: Board, link: LinkKind, **kw: Any) -> tuple["Session", "Session | None"]:
        """(stream session, control session). The control session is None: over CAN the commands, version,
        stream_config and status travel over ISO-TP on the same bus (CanChannel), so no serial link is needed."""
        return cls.open(board, link, **kw), None

    @property
    def link_kind(self) -> str:
        return self.ch.kind

    def close(self) -> None:
        self.ch.close()

    def _last_output(self) -> str:
        return self.board.last_output() if self.board is not None else ""

    def _check_board(self) -> None:
        if self.board is not None and not self.board.is_alive():
            raise BoardCrashed(f"{self.board.name}: board died (exit code {self.board.exit_code()})",
                               self._last_output())

    def poll(self, timeout: float = 0.0) -> int:
        try:
            return self.ch.poll(timeout)
        except LinkError as exc:
            self._check_board()
            raise BoardCrashed(str(exc), self._last_output()) from exc

    def send(self, name: str, seq: int | None = None, t_us: int = 0, **fields: Any) -> int:
        if seq is None:
            self._cmd_seq = (self._cmd_seq + 1) & 0xFFFFFFFF
            seq = self._cmd_seq
            if self.link_kind == "can":
                seq &= 0xFF
        try:
            self.ch.send_frame(name, seq, t_us, **fields)
        except LinkTimeout as exc:
            self._check_board()
            raise BoardTimeout(str(exc), self._last_output()) from exc
        except LinkError as exc:
            self._check_board()
            raise BoardCrashed(str(exc), self._last_output()) from exc
        return seq

    def command(self, name: str, timeout: float | None = None, **fields: Any) -> None:
        """Send a command and wait for its ACK (matched by type and seq); NACK -> ReplyError naming the code."""
        type_id = spec.message(name).type_id
        n_ack, n_nack = len(self.capture.acks), len(self.capture.nacks)
        seq = self.send(name, **fields)
        deadline = time.monotonic() + (timeout or self.reply_timeout)
        while True:
            for t, s in self.capture.acks[n_ack:]:
                if t == type_id and s == seq:
                    return
            for t, s, code in self.capture.nacks[n_nack:]:
                if t == type_id and s == seq:
                    raise ReplayError(f"{name} refused by the board: NACK {spec.ERROR_NAMES.get(code, code)} "
                                      f"(code {code}) for {fields}")
            left = deadline - time.monotonic()
            if left <= 0:
                self._check_board()
                raise BoardTimeout(f"no ACK to {name} within {timeout or self.reply_timeout} s over "
                                   f"{self.link_kind}", self._last_output())
            self.poll(min(left, 0.05))

    def ping(self, attempts: int = 3) -> None:
        for i in range(attempts):
            try:
                self.command("ping", timeout=self.reply_timeout if i == attempts - 1 else 0.5)
                return
            except BoardTimeout:
                if i == attempts - 1:
                    raise

    def get_version(self) -> dict[str, Any]:
        self.capture.version = None
        self.command("get_version")
        if self.capture.version is None:
            raise ReplayError("get_version acknowledged without a version reply", self._last_output())
        return dict(self.capture.version)

    def get_status(self) -> dict[str, Any]:
        n = len(self.capture.status)
        self.command("get_status")
        if len(self.capture.status) <= n:
            raise ReplayError("get_status acknowledged without a status reply", self._last_output())
        return dict(self.capture.status[-1])

    def set_param(self, name: str, value: float | int) -> None:
        p = pparams.get(name)
        code = pparams.check(name, value)
        if code:
            raise ReplayError(f"parameter {name} = {value}: {spec.ERROR_NAMES.get(code, code)} "
                              f"(bounds [{p.min}, {p.max}])")
        self.command("set_param", param_id=p.id, value=pparams.to_bits(name, value))

    def get_param(self, name: str) -> float | int:
        p = pparams.get(name)
        self.capture.params.pop(p.id, None)
        self.command("get_param", param_id=p.id)
        if p.id not in self.capture.params:
            raise ReplayError(f"get_param {name}: no param_value reply")
        return pparams.from_bits(name, self.capture.params[p.id])

    def set_mode(self, mode: str) -> None:
        self.command("set_mode", mode=MODE[mode])


# ------------------------------------------------------------------------------------------------ stream prep

@dataclass
class Stream:
    """A recording prepared for the wire (int16 counts, relative u32 time)."""

    n: int
    rate_hz: float
    t_us: np.ndarray         # (N,) relative to the first sample (u32 on the wire)
    accel: np.ndarray        # (N, 4, 3) int16
    gyro: np.ndarray
    status: np.ndarray       # (N, 4) uint8
    n_sensors: int
    accel_lsb: np.ndarray    # (4,) counts per m/s^2
    gyro_lsb: np.ndarray
    mag_lsb: np.ndarray
    mag_t_us: np.ndarray     # (M,)
    mag: np.ndarray | None   # (M, 4, 3) int16
    mag_status: np.ndarray | None
    mag_rate_hz: float
    t0_us: int

    @property
    def duration_s(self) -> float:
        return self.n / self.rate_hz


def prepare_stream(rec: Any, with_mag: bool = True) -> Stream:
    """bench.recording.Recording -> Stream. Non-int16 counts or AK8963-axis magnetometers are requantised to
    MPU9250 scales (the wire carries int16 counts in sensor axes)."""
    meta = rec.meta
    needs = meta.get("count_dtype") != "int16" or (
        rec.mag is not None and any(s.get("mag_axes") == "ak8963" for s in meta["sensors"]))
    if needs:
        rec = rec.requantise()
        meta = rec.meta
    s = rec.n_sensors
    if s > 4:
        raise ReplayError(f"recording has {s} sensors; the protocol carries at most 4")
    n = rec.n_samples
    t0 = int(rec.t_us[0])
    t_rel = (rec.t_us.astype(np.int64) - t0)
    if t_rel.size and t_rel[-1] >= U32:
        raise ReplayError(f"recording is {t_rel[-1] / 1e6:.0f} s long; the wire's u32 microsecond clock wraps "
                          "at 4295 s: cut it (stream.max_duration_s)")
    acc = np.zeros((n, 4, 3), np.int16)
    gyr = np.zeros((n, 4, 3), np.int16)
    st = np.full((n, 4), 0x01, np.uint8)  # absent sensors: missing
    acc[:, :s] = rec.accel
    gyr[:, :s] = rec.gyro
    st[:, :s] = wire_status(rec.status)   # recording status bits -> the wire's sensor_status bits
    sens = meta["sensors"]
    a_lsb = np.zeros(4, np.float32)
    g_lsb = np.zeros(4, np.float32)
    m_lsb = np.zeros(4, np.float32)
    for i in range(s):
        a_lsb[i] = sens[i]["accel_counts_per_mps2"]
        g_lsb[i] = sens[i]["gyro_counts_per_radps"]
        m_lsb[i] = sens[i].get("mag_counts_per_uT") or 0.0
    mag = mst = None
    mt = np.zeros(0, np.int64)
    mrate = 0.0
    if with_mag and rec.mag is not None and rec.mag.shape[0]:
        mt = rec.mag_t_us.astype(np.int64) - t0
        keep = (mt >= 0) & (mt < U32)
        mt = mt[keep]
        mag = np.zeros((mt.size, 4, 3), np.int16)
        mag[:, :s] = rec.mag[keep]
        mst = np.full((mt.size, 4), 0x01, np.uint8)
        mst[:, :s] = wire_status(rec.mag_status[keep], mag=True)
        mrate = float(meta.get("mag_rate_hz") or 0.0)
    return Stream(n, float(meta["rate_hz"]), t_rel, acc, gyr, st, s, a_lsb, g_lsb, m_lsb, mt, mag, mst, mrate, t0)


def stream_config_fields(st: Stream, geometry: GeometryName, alpha_rad: float | None = None,
                         calib_id: int = 0, sample_format: str = "full") -> dict[str, Any]:
    """The stream_config of a prepared stream; raises protocols.bounds.BoundsError (a UserError) naming the field
    when a value is outside the bounds of protocols/*.yaml (the board would NACK bad_config)."""
    fields = {"n_sensors": st.n_sensors, "geometry": GEOMETRY[geometry],
              "sample_format": SAMPLE_FORMAT[sample_format], "reserved": 0,
              "sample_rate": st.rate_hz, "mag_rate": st.mag_rate_hz,
              "alpha": math.atan(1 / math.sqrt(2)) if alpha_rad is None else alpha_rad,
              "accel_lsb": st.accel_lsb, "gyro_lsb": st.gyro_lsb, "mag_lsb": st.mag_lsb, "calib_id": calib_id}
    pbounds.check("stream_config", fields)
    return fields


def encode_serial_stream(st: Stream, corrupt: int = 0, seed: int = 0,
                         sample_format: str = "full") -> tuple[bytes, np.ndarray, np.ndarray]:
    """All imu (+ mag) frames in time order as one byte string, the end offset of every imu frame and the list of
    corrupted sample indices. `corrupt` frames get one payload byte flipped (CRC-error injection).
    sample_format "compact": imu_compact frames (face-normal = sensor z axis only, paper geometry; for links that
    carry only ~10-20 kB/s such as QEMU's emulated USART)."""
    blob, ends, bad = serial_stream_buffer(st, corrupt, seed, sample_format)
    return blob.tobytes(), ends, bad


_ENCODE_FRAMES = 1 << 16   # frames encoded and placed per step: bounds the codec's and the index arrays' memory


def serial_stream_buffer(st: Stream, corrupt: int = 0, seed: int = 0,
                         sample_format: str = "full") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """encode_serial_stream as one uint8 array (no bytes copy: replay writes memoryview slices of it), encoded in
    steps of _ENCODE_FRAMES frames so that memory is the encoded stream plus one step (the batch codec needs ~1 kB
    of temporaries per frame)."""
    if sample_format == "compact":
        name = "imu_compact"
    elif sample_format == "full":
        name = "imu_sample"
    else:
        raise ReplayError(f"sample_format {sample_format!r}: expected 'full' or 'compact'")
    fsz = pserial.frame_bytes(name)
    bad = np.zeros(0, np.int64)
    if corrupt:
        rng = np.random.default_rng(seed)
        # spread over the stream, never the first second (alignment) nor the last frame
        lo = min(st.n - 2, int(st.rate_hz))
        bad = np.sort(rng.choice(np.arange(lo, st.n - 1), size=min(corrupt, st.n - 1 - lo), replace=False))
    has_mag = st.mag is not None and st.mag.shape[0] > 0
    m = st.mag.shape[0] if has_mag else 0
    msz = pserial.frame_bytes("mag_sample")
    if has_mag:
        k = np.searchsorted(st.mag_t_us, st.t_us, side="right")        # mags sent before imu sample i
        imu_start = np.arange(st.n, dtype=np.int64) * fsz + k * msz
        del k
    else:
        imu_start = np.arange(st.n, dtype=np.int64) * fsz
    out = np.empty(st.n * fsz + m * msz, np.uint8)
    for a in range(0, st.n, _ENCODE_FRAMES):
        b = min(st.n, a + _ENCODE_FRAMES)
        t = (st.t_us[a:b] & 0xFFFFFFFF).astype(np.int64)
        if name == "imu_compact":
            raw = pserial.encode_batch(name, np.arange(a, b), t, accel=st.accel[a:b, :, 2], gyro=st.gyro[a:b, :, 2],
                                       status=st.status[a:b])
        else:
            raw = pserial.encode_batch(name, np.arange(a, b), t, accel=st.accel[a:b], gyro=st.gyro[a:b],
                                       status=st.status[a:b])
        imu = np.frombuffer(raw, np.uint8).reshape(b - a, fsz)
        sel = bad[(bad >= a) & (bad < b)] - a
        if sel.size:
            imu = imu.copy()
            col = 10  # a payload byte (after COBS code + header); flipping a non-zero bit keeps it non-zero
            imu[sel, col] = np.where(imu[sel, col] == 0x01, 0x03, imu[sel, col] ^ 0x01)
            imu[sel, col] = np.where(imu[sel, col] == 0, 0x02, imu[sel, col])
        out[imu_start[a:b, None] + np.arange(fsz)] = imu
    if has_mag:
        i_of_mag = np.searchsorted(st.t_us, st.mag_t_us, side="left")
        for a in range(0, m, _ENCODE_FRAMES):
            b = min(m, a + _ENCODE_FRAMES)
            raw = pserial.encode_batch("mag_sample", np.arange(a, b), st.mag_t_us[a:b], mag=st.mag[a:b],
                                       status=st.mag_status[a:b])
            start = i_of_mag[a:b] * fsz + np.arange(a, b, dtype=np.int64) * msz
            out[start[:, None] + np.arange(msz)] = np.frombuffer(raw, np.uint8).reshape(b - a, msz)
    return out, imu_start + fsz, bad


class CanStream:
    """Per imu sample its CAN frames (python-can Messages), preceded by the magnetometer samples due before it;
    made on demand (a Message per frame costs ~300 bytes: a whole long stream at once would not fit)."""

    def __init__(self, st: Stream, pcan: Any):
        self.st = st
        self.pcan = pcan
        self.n = st.n
        has_mag = st.mag is not None and st.mag.shape[0] > 0
        self.i_of_mag = np.searchsorted(st.t_us, st.mag_t_us, side="left") if has_mag else np.zeros(0, np.int64)

    def frames(self, i: int) -> list[Any]:
        st, pcan = self.st, self.pcan
        out: list[Any] = []
        lo = int(np.searchsorted(self.i_of_mag, i, side="left"))
        hi = int(np.searchsorted(self.i_of_mag, i, side="right"))
        for j in range(lo, hi):
            out += pcan.encode("mag_sample", j & 0xFFFFFFFF, int(st.mag_t_us[j]), mag=st.mag[j],
                               status=st.mag_status[j])
        out += pcan.imu_sample_to_frames(i, int(st.t_us[i] & 0xFFFFFFFF), st.accel[i], st.gyro[i], st.status[i])
        if i == self.n - 1:   # magnetometer samples after the last imu sample go with it
            for j in range(hi, len(self.i_of_mag)):
                out += pcan.encode("mag_sample", j & 0xFFFFFFFF, int(st.mag_t_us[j]), mag=st.mag[j],
                                   status=st.mag_status[j])
        return out


def encode_can_stream(st: Stream, pcan: Any) -> list[list[Any]]:
    """Every sample's CAN frames at once (short streams; replay uses CanStream on demand)."""
    cs = CanStream(st, pcan)
    return [cs.frames(i) for i in range(st.n)]


# ------------------------------------------------------------------------------------------------ replay

@dataclass
class ReplayResult:
    capture: Capture
    n_samples: int
    mode: str
    link: str
    wall_s: float
    stream_s: float
    version: dict[str, Any] | None
    status_before: dict[str, Any] | None
    status_after: dict[str, Any] | None
    latency_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    corrupted: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    divider: int = 1
    encode_s: float = 0.0      # pre-encoding of the stream (before the timed replay)

    @property
    def samples_per_s(self) -> float:
        return self.n_samples / self.wall_s if self.wall_s > 0 else float("inf")

    @property
    def x_realtime(self) -> float:
        return self.stream_s / self.wall_s if self.wall_s > 0 else float("inf")

    def link_counters(self) -> dict[str, Any]:
        """Device counters as deltas over the replay, plus the bench's own."""
        a = self.status_after or {}
        b = self.status_before or {}
        keys = ("frames_ok", "crc_errors", "frame_errors", "seq_gaps", "overruns", "dropped")
        d = {k: int(a.get(k, 0)) - int(b.get(k, 0)) for k in keys if k in a}
        d["host_decode_errors"] = self.capture.host_decode_errors
        d["nav_outputs"] = self.capture.n_nav
        d["expected_outputs"] = self.n_samples // max(1, self.divider)
        d["injected_crc_errors"] = int(self.corrupted.size)
        return d

    def stats(self) -> dict[str, Any]:
        out = {"samples": self.n_samples, "mode": self.mode, "link": self.link, "wall_s": round(self.wall_s, 4),
               "stream_s": round(self.stream_s, 4), "samples_per_s": round(self.samples_per_s, 1),
               "x_realtime": round(self.x_realtime, 2), "encode_s": round(self.encode_s, 4),
               "x_realtime_incl_encode": round(self.stream_s / (self.wall_s + self.encode_s), 2)
               if self.wall_s + self.encode_s > 0 else None, "counters": self.link_counters()}
        if self.latency_s.size:
            lat = self.latency_s * 1e3
            out["latency_ms"] = {"mean": float(lat.mean()), "p50": float(np.percentile(lat, 50)),
                                 "p95": float(np.percentile(lat, 95)), "max": float(lat.max()), "n": int(lat.size)}
        return out


Progress = Callable[[int, int], None]


def configure(sess: Session, st: Stream, geometry: GeometryName, params: dict[str, Any], flow_window: int | None,
              credit_every: int | None, sample_format: str = "full") -> dict[str, Any]:
    sess.ping()
    sess.set_mode("idle")
    allp = dict(params)
    if flow_window is not None:
        allp.setdefault("flow_window", flow_window)
    if credit_every is not None:
        allp.setdefault("flow_credit_every", credit_every)
    for k, v in allp.items():
        sess.set_param(k, v)
    sess.set_mode("replay")
    n_nack = len(sess.capture.nacks)
    cfg_seq = sess.send("stream_config", **stream_config_fields(st, geometry, sample_format=sample_format))
    status = sess.get_status()   # also orders: config consumed (or refused) before the first sample
    for t, s, code in sess.capture.nacks[n_nack:]:
        if t == spec.message("stream_config").type_id and s == cfg_seq:
            raise ReplayError(f"stream_config refused by the board: NACK {spec.ERROR_NAMES.get(code, code)} "
                              f"(code {code})", sess._last_output())
    streams = STREAM["nav"]
    sess.command("stream_start", streams=streams)
    return status


def _flow_settings(params: dict[str, Any], flow_window: int | None, credit_every: int | None,
                   mag_ratio: float) -> tuple[int, int]:
    """The flow window and credit interval the device will use: its parameters win over the arguments (configure
    sets them), so the bench plans with what the device does."""
    if params.get("flow_window") is not None:
        flow_window = int(params["flow_window"])
    if params.get("flow_credit_every") is not None:
        credit_every = int(params["flow_credit_every"])
    window = flow_window if flow_window is not None else int(pparams.get("flow_window").max)
    every = credit_every if credit_every is not None else max(1, imu_window(window, mag_ratio) // 4)
    flow_plan(window, every, mag_ratio)
    return window, every


class _Sender:
    """The encoded stream (one serial byte buffer, or CAN frames per sample) and how much of it is on the wire."""

    def __init__(self, sess: Session, st: Stream, corrupt: int, sample_format: str, chunk_bytes: int):
        self.sess = sess
        self.n = st.n
        self.chunk_bytes = chunk_bytes
        self.sent_bytes = 0
        self.can_frames: CanStream | None = None
        if sess.link_kind == "serial":
            self.blob, self.ends, self.bad = serial_stream_buffer(st, corrupt, sample_format=sample_format)
            self.view = memoryview(self.blob)
        else:
            if corrupt:
                raise ReplayError("CRC-error injection is a serial-link feature (CAN frames carry no CRC of ours)")
            self.can_frames = CanStream(st, sess.ch.pcan)
            self.bad = np.zeros(0, np.int64)

    def send(self, sent: int, allowed: int) -> None:
        """Samples sent..allowed-1 onto the link, polling the board's output between chunks."""
        sess, n = self.sess, self.n
        try:
            if self.can_frames is None:
                end = int(self.ends[allowed - 1]) if allowed < n else len(self.blob)
                while self.sent_bytes < end:
                    step = min(end, self.sent_bytes + self.chunk_bytes)
                    sess.ch.write_raw(self.view[self.sent_bytes:step])
                    self.sent_bytes = step
                    if step < end:
                        sess.poll(0.0)
            else:
                for i in range(sent, allowed):
                    sess.ch.send_frames(self.can_frames.frames(i))
                    if i & 7 == 7:
                        sess.poll(0.0)
        except LinkTimeout as exc:
            sess._check_board()
            raise BoardTimeout(f"stream write stalled at sample {sent}/{n}: {exc}", sess._last_output()) from exc
        except LinkError as exc:
            sess._check_board()
            raise BoardCrashed(f"stream write failed at sample {sent}/{n}: {exc}", sess._last_output()) from exc


def _stream(sess: Session, st: Stream, sender: _Sender, *, mode: str, flow_window: int, mag_ratio: float,
            stall_s: float, timeout_s: float | None, progress: Progress | None) -> tuple[np.ndarray, float]:
    """Send the whole stream, lockstep (as the board's flow credits allow) or paced in real time; returns the send
    time of every sample and the wall time taken."""
    cap = sess.capture
    n = st.n
    send_time = np.zeros(n)
    deadline = time.monotonic() + timeout_s if timeout_s else None
    sent = 0
    t_start = time.monotonic()
    last_progress_t = t_start
    last_credit = -1
    next_report = 0
    while True:
        now = time.monotonic()
        if mode == "lockstep":
            if cap.credit_seq >= 0:
                allowed = cap.credit_seq + 1 + imu_window(cap.credit_window, mag_ratio)
            else:
                allowed = imu_window(flow_window, mag_ratio)
            allowed = min(n, allowed)
        else:
            allowed = min(n, int(np.searchsorted(st.t_us, (now - t_start) * 1e6, side="right")))
        if allowed > sent:
            sender.send(sent, allowed)
            send_time[sent:allowed] = time.monotonic()
            sent = allowed
        done = cap.credit_seq >= n - 1 if mode == "lockstep" else sent >= n
        if done:
            break
        if mode == "lockstep":
            wait = 0.05 if allowed <= sent else 0.0
        else:
            nxt = st.t_us[sent] * 1e-6 - (time.monotonic() - t_start) if sent < n else 0.05
            wait = max(0.0, min(0.05, nxt))
        sess.poll(wait)
        if cap.credit_seq != last_credit:
            last_credit = cap.credit_seq
            last_progress_t = time.monotonic()
        elif mode == "lockstep" and time.monotonic() - last_progress_t > stall_s:
            sess._check_board()
            raise BoardTimeout(f"board stopped consuming the stream: no flow credit for {stall_s} s "
                               f"(last consumed sample {cap.credit_seq}, sent {sent} of {n})", sess._last_output())
        if deadline and time.monotonic() > deadline:
            raise BoardTimeout(f"replay exceeded the scenario timeout ({timeout_s} s) at sample {sent}/{n}",
                               sess._last_output())
        if progress and sent >= next_report:
            progress(sent, n)
            next_report = sent + max(1, n // 20)
    return send_time, time.monotonic() - t_start


def replay(sess: Session, rec: Any, *, geometry: GeometryName = "triad", params: dict[str, Any] | None = None,
           mode: str = "lockstep", stall_s: float = 10.0, timeout_s: float | None = None,
           corrupt: int = 0, progress: Progress | None = None, stream: Stream | None = None,
           flow_window: int | None = None, credit_every: int | None = None, chunk_bytes: int = 1 << 16,
           ctrl: Session | None = None, sample_format: str = "full") -> ReplayResult:
    """Stream `rec` (a Recording, or a prepared `stream`) into the board behind `sess`; see the module docstring.

    ctrl: a second session (e.g. serial next to a CAN stream) for what the stream link cannot carry: version,
    stream_config and status do not fit the CAN tunnel. Default: everything over `sess`."""
    ctrl = ctrl or sess
    st = stream if stream is not None else prepare_stream(rec)
    params = dict(params or {})
    # The device's window counts input frames; magnetometer frames share it with the imu samples.
    mag_ratio = st.mag.shape[0] / st.n if st.mag is not None and st.n else 0.0
    window, every = _flow_settings(params, flow_window, credit_every, mag_ratio)
    divider = int(params.get("nav_output_divider", pparams.defaults()["nav_output_divider"]))
    version = ctrl.get_version()
    if sample_format == "compact" and (geometry != "paper" or sess.link_kind != "serial"):
        raise ReplayError("compact samples carry the face-normal axis only: paper geometry over serial")
    status_before = configure(ctrl, st, geometry, params, window, every, sample_format)
    if ctrl is not sess:
        sess.ping()
    cap = sess.capture
    cap.credit_seq = -1
    cap.credit_window = 0
    n = st.n

    t_enc = time.monotonic()
    sender = _Sender(sess, st, corrupt, sample_format, chunk_bytes)
    encode_s = time.monotonic() - t_enc
    send_time, wall = _stream(sess, st, sender, mode=mode, flow_window=window, mag_ratio=mag_ratio,
                              stall_s=stall_s, timeout_s=timeout_s, progress=progress)
    # Everything the board produced for the stream precedes the reply to get_status (one ordered output queue).
    if mode == "realtime":
        end_wait = time.monotonic() + stall_s
        while cap.credit_seq < n - 1 and time.monotonic() < end_wait:
            sess.poll(0.05)
    if ctrl is not sess:
        sess.ping()      # ordered behind every output of the stream link
        sess.poll(0.05)
    status_after = ctrl.get_status()
    ctrl.command("stream_stop")
    ctrl.set_mode("idle")
    if progress:
        progress(n, n)
    nav = cap.nav_log(n)
    lat = np.zeros(0)
    if mode == "realtime" and nav.n_outputs:
        ok = (nav.sample_seq >= 0) & (nav.sample_seq < n)
        lat = nav.rx_time[ok] - send_time[nav.sample_seq[ok]]
    return ReplayResult(cap, n, mode, sess.link_kind, wall, st.duration_s, version, status_before, status_after,
                        lat, sender.bad, divider, encode_s)
