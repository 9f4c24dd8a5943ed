"""Serial framing: COBS(header | payload | CRC-16/CCITT-FALSE) + 0x00, as defined in protocols/messages.yaml.

    from protocols import serial
    frame_bytes = serial.encode("imu_sample", seq=7, t_us=7000, accel=acc4x3, gyro=gyr4x3, status=[0]*4)
    dec = serial.Decoder()
    for item in dec.feed(chunk):                 # streaming: any split of the byte stream
        if isinstance(item, serial.Frame): item.name, item.seq, item.t_us, item.fields["accel"]
        else: item.code, item.name, item.detail  # FrameError (codes = spec.ERRORS)

    blob = serial.encode_batch("imu_sample", seq, t_us, accel=A, gyro=G, status=S)  # numpy, N frames at once

Fields missing from encode() are zero; unknown fields or values that do not fit raise EncodeError. Decoded
array fields are numpy arrays with the field's shape and dtype, char fields are str (trailing NULs removed),
scalars are int or float.
"""

from __future__ import annotations

from typing import Any, TypeAlias

from common.errors import InternalError, UserError

import struct
from dataclasses import dataclass, field

import crcmod
import numpy as np
import numpy.typing as npt
from cobs import cobs

from protocols import spec
from protocols.spec import TYPES

crc16 = crcmod.mkCrcFun(0x11021, initCrc=0xFFFF, rev=False, xorOut=0x0000)
_CRC = struct.Struct("<H")


class EncodeError(UserError, ValueError):
    """A value given to encode() does not fit the definition (names message, field and the problem)."""


@dataclass
class Frame:
    name: str
    type_id: int
    seq: int
    t_us: int
    fields: dict[str, Any] = field(default_factory=dict)


@dataclass
class FrameError:
    code: int                 # spec.ERRORS value
    name: str                 # spec.ERROR_NAMES[code]
    detail: str
    raw: bytes = b""          # the bytes between delimiters (COBS-encoded, without the 0x00)


_LIMITS = {"u8": (0, 0xFF), "i8": (-0x80, 0x7F), "u16": (0, 0xFFFF), "i16": (-0x8000, 0x7FFF),
           "u32": (0, 0xFFFFFFFF), "i32": (-0x80000000, 0x7FFFFFFF)}


def _values(msg: spec.Message, fields: dict[str, Any]) -> list[Any]:
    unknown = set(fields) - {f.name for f in msg.fields}
    if unknown:
        raise EncodeError(f"{msg.name}: unknown field(s) {sorted(unknown)}; fields are {[f.name for f in msg.fields]}")
    vals: list[bytes | float | int] = []
    for f in msg.fields:
        v = fields.get(f.name, f.default)
        if f.type == "char":
            b = b"" if v is None else (v.encode() if isinstance(v, str) else bytes(v))
            if len(b) > f.count:
                raise EncodeError(f"{msg.name}.{f.name}: text of {len(b)} bytes > {f.count}")
            vals.append(b)
            continue
        if v is None:
            arr = np.zeros(f.count)
        else:
            arr = np.asarray(v).reshape(-1) if f.is_array else np.asarray([v]).reshape(-1)
        if arr.size != f.count:
            raise EncodeError(f"{msg.name}.{f.name}: expected {f.count} values (shape {f.shape}), got {arr.size}")
        if f.type == "f32":
            vals.extend(float(x) for x in arr)
        else:
            lo, hi = _LIMITS[f.type]
            if arr.dtype.kind == "f" and not np.all(np.mod(arr, 1) == 0):
                raise EncodeError(f"{msg.name}.{f.name}: integer field {f.type} got non-integer {arr.tolist()}")
            ints = [int(x) for x in arr]
            bad = [x for x in ints if not lo <= x <= hi]
            if bad:
                raise EncodeError(f"{msg.name}.{f.name}: {bad} outside {f.type} range [{lo}, {hi}]")
            vals.extend(ints)
    return vals


def pack_payload(name: str, **fields: Any) -> bytes:
    """Payload bytes of one message (no header/CRC/COBS)."""
    msg = spec.message(name)
    return msg.struct.pack(*_values(msg, fields))


# one unpack step: (name, kind, start, count, dtype, shape)
_Step: TypeAlias = "tuple[str, str, int, int, np.dtype[Any] | None, tuple[int, ...]]"


def _plan(msg: spec.Message) -> tuple[_Step, ...]:
    """Per-field unpack steps, computed once per message: (name, kind, start, count, dtype, shape)."""
    plan = _PLANS.get(msg.type_id)
    if plan is None:
        steps: list[_Step] = []
        i = 0
        for f in msg.fields:
            kind = "char" if f.type == "char" else ("array" if f.is_array else "scalar")
            n = 1 if kind != "array" else f.count
            steps.append((f.name, kind, i, n, np.dtype(TYPES[f.type][2]) if kind == "array" else None, f.shape))
            i += n
        plan = _PLANS[msg.type_id] = tuple(steps)
    return plan


_PLANS: dict[int, tuple[_Step, ...]] = {}


def unpack_payload(msg: spec.Message, payload: bytes) -> dict[str, Any]:
    """Field dict of one payload (arrays as numpy arrays of the field's dtype and shape)."""
    flat = msg.struct.unpack(payload)
    out = {}
    for name, kind, i, n, dt, shape in _plan(msg):
        if kind == "scalar":
            out[name] = flat[i]
        elif kind == "array":
            out[name] = np.array(flat[i:i + n], dtype=dt).reshape(shape)
        else:
            out[name] = flat[i].rstrip(b"\0").decode("utf-8", "replace")
    return out


def _check_header(seq: int, t_us: int) -> None:
    if not 0 <= int(seq) <= 0xFFFFFFFF or not 0 <= int(t_us) <= 0xFFFFFFFF:
        raise EncodeError(f"seq {seq} / t_us {t_us} must fit u32")


def frame_raw(type_id: int, seq: int, t_us: int, payload: bytes) -> bytes:
    """header + payload + CRC, before COBS (what the CRC and budget see)."""
    body = spec.HEADER.pack(type_id, seq, t_us) + payload
    return body + _CRC.pack(crc16(body))


def encode(name: str, seq: int, t_us: int, **fields: Any) -> bytes:
    """One complete frame: COBS-encoded and terminated by 0x00."""
    msg = spec.message(name)
    _check_header(seq, t_us)
    stuffed: bytes = cobs.encode(frame_raw(msg.type_id, int(seq), int(t_us), msg.struct.pack(*_values(msg, fields))))
    return stuffed + b"\0"


def decode_one(raw: bytes) -> Frame | FrameError:
    """Decode the bytes between two delimiters (without the 0x00). Checks in the same order as the C parser."""
    if len(raw) > spec.MAX_ENCODED_FRAME:
        return FrameError(spec.ERRORS["oversize"], "oversize", f"{len(raw)} bytes > {spec.MAX_ENCODED_FRAME}", raw)
    try:
        body = cobs.decode(raw)
    except cobs.DecodeError as exc:
        return FrameError(spec.ERRORS["cobs"], "cobs", str(exc), raw)
    if len(body) < spec.HEADER_LEN + spec.CRC_LEN:
        return FrameError(spec.ERRORS["truncated"], "truncated", f"{len(body)} bytes < header+crc "
                          f"{spec.HEADER_LEN + spec.CRC_LEN}", raw)
    want = _CRC.unpack_from(body, len(body) - 2)[0]
    got = crc16(body[:-2])
    if want != got:
        return FrameError(spec.ERRORS["bad_crc"], "bad_crc", f"crc {got:#06x} != frame {want:#06x}", raw)
    type_id, seq, t_us = spec.HEADER.unpack_from(body)
    msg = spec.BY_ID.get(type_id)
    if msg is None:
        return FrameError(spec.ERRORS["unknown_type"], "unknown_type", f"type {type_id:#04x}", raw)
    payload = body[spec.HEADER_LEN:-2]
    if len(payload) != msg.payload_len:
        return FrameError(spec.ERRORS["bad_length"], "bad_length",
                          f"{msg.name}: payload {len(payload)} bytes, expected {msg.payload_len}", raw)
    return Frame(msg.name, type_id, seq, t_us, unpack_payload(msg, payload))


class Decoder:
    """Streaming decoder: feed() any chunk, get the frames and errors completed by it.

    Resynchronises at every 0x00; empty frames (consecutive delimiters) are ignored. A run longer than
    spec.MAX_ENCODED_FRAME is reported once as `oversize` when its delimiter arrives (its bytes are not kept).
    Counters: n_frames, n_errors (dict code -> count).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._overflow = 0
        self.n_frames = 0
        self.n_errors: dict[int, int] = {}

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame | FrameError]:
        if not isinstance(data, (bytes, bytearray)):
            data = bytes(data)
        out: list[Frame | FrameError] = []
        start = 0
        n = len(data)
        while start < n:
            z = data.find(b"\0", start)
            end = n if z < 0 else z
            chunk = data[start:end]
            if self._overflow or len(self._buf) + len(chunk) > spec.MAX_ENCODED_FRAME:
                self._overflow += len(self._buf) + len(chunk)
                self._buf.clear()
            else:
                self._buf += chunk
            if z < 0:
                break
            if self._overflow:
                err = FrameError(spec.ERRORS["oversize"], "oversize",
                                 f"{self._overflow} bytes before delimiter > {spec.MAX_ENCODED_FRAME}")
                self._overflow = 0
                out.append(err)
            elif self._buf:
                out.append(decode_one(bytes(self._buf)))
                self._buf.clear()
            start = z + 1
        for item in out:
            if isinstance(item, Frame):
                self.n_frames += 1
            else:
                self.n_errors[item.code] = self.n_errors.get(item.code, 0) + 1
        return out


# ---------------------------------------------------------------- fast batch encoding (numpy, vectorised)
def _crc_table() -> np.ndarray:
    t = np.zeros(256, dtype=np.uint16)
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else (c << 1)
        t[i] = c & 0xFFFF
    return t


_TABLE = _crc_table()


def crc16_rows(rows: np.ndarray) -> np.ndarray:
    """CRC-16/CCITT-FALSE of every row of a (N, L) uint8 array (column-wise table walk)."""
    crc = np.full(rows.shape[0], 0xFFFF, dtype=np.uint16)
    cols = np.ascontiguousarray(rows.T)         # column walk on contiguous memory
    for j in range(cols.shape[0]):
        crc = (crc << np.uint16(8)) ^ _TABLE[(crc >> np.uint16(8)) ^ cols[j]]
    return crc


def cobs_rows(rows: np.ndarray) -> np.ndarray:
    """COBS-encode every row of a (N, L) uint8 array, L <= 253, and append the 0x00: returns (N, L + 2)."""
    n, length = rows.shape
    if length > 253:
        raise ValueError("cobs_rows handles single-block frames only (L <= 253)")
    # Position of the next zero at or after each index (a virtual zero sits at index L).
    ext = np.concatenate([rows, np.zeros((n, 1), np.uint8)], axis=1)
    idx = np.where(ext == 0, np.arange(length + 1, dtype=np.int32), length + 1)
    nxt = np.minimum.accumulate(idx[:, ::-1], axis=1)[:, ::-1]      # nxt[:, j] = first zero index >= j
    out = np.zeros((n, length + 2), np.uint8)
    out[:, 0] = nxt[:, 0] + 1                                       # code byte: distance to first zero + 1
    after = nxt[:, 1:length + 1]                                    # next zero strictly after j
    zero = rows == 0
    out[:, 1:length + 1] = np.where(zero, (after - np.arange(length)).astype(np.uint8), rows)
    return out


def _batch_rows(name: str, seq: npt.ArrayLike, t_us: npt.ArrayLike, arrays: dict[str, Any]) -> tuple[spec.Message, np.ndarray, np.ndarray, np.ndarray]:
    """(message, seq[N], t_us[N], rows (N, header + payload) uint8) for N frames of one type, validated."""
    msg = spec.message(name)
    t_us = np.asarray(t_us, dtype=np.int64).reshape(-1)
    n = t_us.size
    seq = np.asarray(seq, dtype=np.int64)
    seq = seq + np.arange(n) if seq.ndim == 0 else seq.reshape(-1)
    if seq.size != n:
        raise EncodeError(f"{name}: seq has {seq.size} entries, t_us {n}")
    if n and (seq.min() < 0 or seq.max() > 0xFFFFFFFF or t_us.min() < 0 or t_us.max() > 0xFFFFFFFF):
        raise EncodeError(f"{name}: seq/t_us must fit u32")
    unknown = set(arrays) - {f.name for f in msg.fields}
    if unknown:
        raise EncodeError(f"{name}: unknown field(s) {sorted(unknown)}")
    dt = _record_dtype(msg)
    rec = np.zeros(n, dtype=dt)
    rec["type"], rec["seq"], rec["t_us"] = msg.type_id, seq, t_us
    for f in msg.fields:
        if f.name not in arrays:
            continue
        a = np.asarray(arrays[f.name])
        want = (n,) + f.shape
        if a.shape != want:
            raise EncodeError(f"{name}.{f.name}: shape {a.shape}, expected {want}")
        if f.type != "f32" and f.type != "char":
            lo, hi = _LIMITS[f.type]
            if a.size and (a.min() < lo or a.max() > hi):
                raise EncodeError(f"{name}.{f.name}: values outside {f.type} range [{lo}, {hi}]")
        rec[f.name] = a
    return msg, seq, t_us, rec.view(np.uint8).reshape(n, dt.itemsize)


def encode_batch(name: str, seq: npt.ArrayLike, t_us: npt.ArrayLike, **arrays: Any) -> bytes:
    """Encode N frames of one message type at once; fields are arrays with a leading N axis.

    seq and t_us are length-N arrays (or a scalar seq start: seq, seq+1, ...). Returns the concatenated
    delimited frames, byte-identical to b"".join(encode(...) for each row)."""
    _, _, _, body = _batch_rows(name, seq, t_us, arrays)
    n = body.shape[0]
    if not n:
        return b""
    raw = np.empty((n, body.shape[1] + 2), np.uint8)
    raw[:, :-2] = body
    crc = crc16_rows(body)
    raw[:, -2] = (crc & 0xFF).astype(np.uint8)
    raw[:, -1] = (crc >> 8).astype(np.uint8)
    return cobs_rows(raw).tobytes()


def frame_bytes(name: str) -> int:
    """Encoded size on the wire (COBS + delimiter) of one frame of this type."""
    raw = spec.HEADER_LEN + spec.message(name).payload_len + spec.CRC_LEN
    return raw + (raw + 253) // 254 + 1


# ---------------------------------------------------------------- fast batch decoding (numpy, vectorised)
@dataclass
class Batch:
    """decode_batch() result. arrays[name]: numpy structured array with fields seq, t_us, <payload fields>, frame_index
    (index of the frame in the input, to merge message types back into arrival order); errors: FrameErrors in
    input order; rest: bytes after the last delimiter (prepend to the next chunk)."""
    arrays: dict[str, np.ndarray]
    errors: list[FrameError]
    rest: bytes
    n_frames: int


def _record_dtype(msg: spec.Message) -> np.dtype:
    """Header + payload of one frame as a packed numpy record (field names as in the definition)."""
    return np.dtype([("type", "u1"), ("seq", "<u4"), ("t_us", "<u4")] + msg.dtype.descr)


def _cobs_decode_rows(enc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Decode single-block COBS rows (N, M), M <= 254: returns (decoded (N, M-1), ok mask).
    Walks the columns (not the code chain), so the cost is M vector steps whatever the zeros."""
    n, m = enc.shape
    cols = np.ascontiguousarray(enc.T)          # column j contiguous
    out = cols[1:].copy()
    nxt = cols[0].astype(np.int32)              # position of the next code byte
    bad = nxt == 0
    for j in range(1, m):
        is_code = nxt == j
        c = cols[j].astype(np.int32)
        out[j - 1][is_code] = 0
        bad |= is_code & (c == 0)
        nxt = np.where(is_code, j + c, nxt)
    ok = ~bad & (nxt == m)                      # the last code points exactly to the end
    return np.ascontiguousarray(out.T), ok


def decode_batch(data: bytes) -> Batch:
    """Decode a whole byte log at once. Frames whose encoded length fits one COBS block are decoded vectorised
    per length; anything unusual goes through decode_one(), so results and error codes equal Decoder's
    (except that an oversize run is reported with its raw bytes)."""
    buf = np.frombuffer(bytes(data), np.uint8)
    zeros = np.flatnonzero(buf == 0)
    rest = bytes(buf[zeros[-1] + 1:]) if zeros.size else bytes(buf)
    starts = np.concatenate([[0], zeros[:-1] + 1]) if zeros.size else np.zeros(0, np.int64)
    lens = zeros - starts if zeros.size else np.zeros(0, np.int64)
    keep = lens > 0
    starts, lens = starts[keep], lens[keep]
    order = np.arange(starts.size)
    fixed = {spec.HEADER_LEN + m.payload_len + spec.CRC_LEN + 1: m for m in spec.MESSAGES.values()}
    recs: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    slow = []
    for L in np.unique(lens):
        idx = np.flatnonzero(lens == L)
        if int(L) > 254 or int(L) not in {k for k in fixed}:
            slow.extend(idx.tolist())
            continue
        enc = buf[starts[idx][:, None] + np.arange(int(L))]
        body, ok = _cobs_decode_rows(enc)
        crc_ok = np.zeros(idx.size, bool)
        if ok.any():
            b = body[ok]
            crc = crc16_rows(b[:, :-2])
            crc_ok[ok] = crc == (b[:, -2].astype(np.uint16) | (b[:, -1].astype(np.uint16) << np.uint16(8)))
        msg = fixed[int(L)]
        good = crc_ok & (body[:, 0] == msg.type_id)
        slow.extend(idx[~good].tolist())
        if good.any():
            dt = _record_dtype(msg)
            r = np.ascontiguousarray(body[good, :-2]).view(dt).reshape(-1)
            recs.setdefault(msg.name, []).append((order[idx[good]], r))
    errors = []
    for i in sorted(slow):
        raw = bytes(buf[starts[i]:starts[i] + lens[i]])
        item = decode_one(raw)
        if isinstance(item, Frame):
            msg = spec.message(item.type_id)
            r = np.frombuffer(spec.HEADER.pack(item.type_id, item.seq, item.t_us) + pack_payload(msg.name, **item.fields),
                              dtype=_record_dtype(msg))
            recs.setdefault(msg.name, []).append((np.array([i]), r))
        else:
            item.raw = raw
            errors.append((i, item))
    arrays = {}
    n_frames = 0
    for name, parts in recs.items():
        pos = np.concatenate([p for p, _ in parts])
        r = np.concatenate([x for _, x in parts])
        srt = np.argsort(pos, kind="stable")
        r, pos = r[srt], pos[srt]
        out = np.empty(r.size, dtype=np.dtype(r.dtype.descr + [("frame_index", "<i8")]))
        names = r.dtype.names
        if names is None:   # r is a view through _record_dtype(), always a record
            raise InternalError(f"{name}: decoded rows are not a record array")
        for k in names:
            out[k] = r[k]
        out["frame_index"] = pos
        arrays[name] = out
        n_frames += r.size
    return Batch(arrays, [e for _, e in sorted(errors, key=lambda t: t[0])], rest, n_frames)
