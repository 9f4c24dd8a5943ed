"""CAN side of the protocol: the DBC (protocols/pyranav.dbc, generated from messages.yaml) via cantools,
message -> frames, and the reassembler. Same message names and fields as protocols.serial.

    from protocols import can as pcan
    db = pcan.database()                                      # cantools.database.Database
    frames = pcan.encode("nav_solution", seq, t_us, **fields) # list[can.Message] (python-can), commit frame last
    frames = pcan.imu_sample_to_frames(seq, t_us, accel, gyro, status)
    asm = pcan.FrameAssembler()
    for msg in bus: for item in asm.feed(msg): ...            # serial.Frame or serial.FrameError

Mapping (see messages.yaml `can:`): groups of 8-byte frames tagged with seq8, completed by a commit frame
(highest id of the group); optional per-sensor frames are skipped for sensors flagged `missing` and reassembled
as status |= missing with zero data. Scaled signals (nav solution) quantise f32 to integers with power-of-two
scales, in float32 exactly like the C side (firmware/core/proto_can.c). Tunnel ids carry short commands and
replies as [type][seq8][payload]; over CAN their seq is 8 bits and t_us is 0. Groups keyed by a field
(nav_solution by sample_seq) report that key as Frame.seq.
"""

from __future__ import annotations

from typing import Any

import functools
import struct
from collections.abc import Mapping

import can
import cantools
import numpy as np
import numpy.typing as npt
from cantools.database.namedsignalvalue import NamedSignalValue
from cantools.typechecking import SignalValueType

from common.errors import InternalError

from protocols import canmap, serial, spec
from protocols.serial import EncodeError, Frame, FrameError

DBC_PATH = spec.HERE / "pyranav.dbc"
_FT_FMT = {"u8": "<B", "i8": "<b", "u16": "<H", "i16": "<h", "u32": "<I", "i32": "<i", "f32": "<f", "char": "<B"}
_F32 = np.float32


@functools.lru_cache(maxsize=1)
def database() -> cantools.database.Database:
    """The cantools database loaded from protocols/pyranav.dbc."""
    db = cantools.database.load_file(str(DBC_PATH))
    if not isinstance(db, cantools.database.Database):   # load_file also returns diagnostics (.cdd) databases
        raise InternalError(f"{DBC_PATH}: loaded as {type(db).__name__}, expected a CAN database")
    return db


def _limits(ctype: str) -> tuple[int, int]:
    bits, signed, _ = spec.CAN_TYPES[ctype]
    return (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)


def quantise(value: float, scale: float, ctype: str) -> int:
    """f32 value -> integer signal, bit-identical to the C quantise(): float32 divide, saturate, round half away."""
    lo, hi = _limits(ctype)
    q = _F32(value) / _F32(scale)
    if np.isnan(q):
        return 0
    if q >= _F32(hi):
        return hi
    if q <= _F32(lo):
        return lo
    r = int(_F32(q + _F32(0.5))) if q >= 0 else -int(_F32(-q + _F32(0.5)))
    return min(max(r, lo), hi)


def dequantise(raw: int, scale: float) -> float:
    return float(_F32(_F32(raw) * _F32(scale)))


def _key(group: canmap.Group, seq: int, payload: bytes) -> int:
    if group.key == "seq":
        return seq
    fld = spec.message(group.message).field(group.key)
    key: int = struct.unpack_from("<I", payload, fld.offset)[0]
    return key


def encode_payload(type_id: int, seq: int, t_us: int, payload: bytes) -> list[can.Message]:
    """Frames for one message given its serial payload bytes (what proto_can_encode does in C)."""
    db = database()
    msg = spec.message(type_id)
    if len(payload) != msg.payload_len:
        raise EncodeError(f"{msg.name}: payload {len(payload)} bytes, expected {msg.payload_len}")
    tun = canmap.TUNNEL_BY_TYPE.get(type_id)
    if tun is not None:
        data = bytes([type_id, seq & 0xFF]) + payload
        dbm = db.get_message_by_frame_id(tun.id)
        sigs = {"msg_type": type_id, "seq8": seq & 0xFF}
        sigs.update({f"{msg.name}_{f.name}": v for f, v in zip(msg.fields, msg.struct.unpack(payload))})
        if not msg.fields:
            sigs[f"{msg.name}_pad"] = 0
        enc = dbm.encode(sigs, scaling=False, strict=False, padding=False)
        out = bytes(enc)
        if out[:len(data)] != data:   # the DBC and the mapping disagree: a generator bug, never data
            raise AssertionError(f"DBC tunnel layout of {msg.name} differs from the mapping")
        return [can.Message(arbitration_id=tun.id, data=out, is_extended_id=False)]
    group = canmap.GROUP_BY_MESSAGE.get(msg.name)
    if group is None:
        raise EncodeError(f"{msg.name} has no CAN mapping (serial only)")
    key = _key(group, seq, payload)
    frames = []
    for fr in group.frames:
        for inst in range(fr.n_inst):
            if fr.optional and payload[fr.missing_off + fr.missing_stride * inst] & fr.missing_value:
                continue
            sigs = {}
            for s in fr.sigs:
                if s.src == "seq":
                    raw = seq
                elif s.src == "seq8":
                    raw = key & 0xFF
                elif s.src == "t_us":
                    raw = t_us
                else:
                    v = struct.unpack_from(_FT_FMT[s.fld_type], payload, s.fld_off + s.stride * inst)[0]
                    raw = quantise(v, s.scale, s.can_type) if s.scale else v
                sigs[s.name] = raw
            cid = fr.id + inst
            data = database().get_message_by_frame_id(cid).encode(sigs, scaling=False, strict=False)
            frames.append(can.Message(arbitration_id=cid, data=bytes(data), is_extended_id=False))
    return frames


def encode(name: str, seq: int, t_us: int, **fields: Any) -> list[can.Message]:
    """Frames (python-can Messages, standard ids) for one message; commit frame last."""
    msg = spec.message(name)
    return encode_payload(msg.type_id, int(seq), int(t_us), serial.pack_payload(name, **fields))


def imu_sample_to_frames(seq: int, t_us: int, accel: npt.ArrayLike, gyro: npt.ArrayLike,
                         status: npt.ArrayLike | None = None) -> list[can.Message]:
    """IMU sample: per sensor an accel and a gyro frame (3 x int16, seq8, status), then IMU_SYNC(seq, t_us)."""
    return encode("imu_sample", seq, t_us, accel=accel, gyro=gyro,
                  status=np.zeros(spec.MAX_SENSORS, int) if status is None else status)


def _quantise_rows(v: np.ndarray, scale: float, ctype: str) -> np.ndarray:
    """Vectorised quantise() (same float32 operations)."""
    lo, hi = _limits(ctype)
    q = v.astype(np.float32) / _F32(scale)
    nan = np.isnan(q)
    q = np.where(nan, _F32(0), q)
    r = np.where(q >= 0, np.trunc(q + _F32(0.5)), -np.trunc(-q + _F32(0.5))).astype(np.int64)
    r = np.where(q >= _F32(hi), hi, np.where(q <= _F32(lo), lo, r))
    return np.clip(r, lo, hi)


def encode_batch(name: str, seq: npt.ArrayLike, t_us: npt.ArrayLike, **arrays: Any) -> list[list[can.Message]]:
    """Frames of N messages of one grouped type (imu_sample, mag_sample, nav_solution), vectorised over N.

    Same arguments as serial.encode_batch; returns one list of python-can Messages per message, identical to
    [encode(name, seq[i], t_us[i], **row i) for i in range(N)]."""
    msg, seqs, tus, rows = serial._batch_rows(name, seq, t_us, arrays)
    group = canmap.GROUP_BY_MESSAGE.get(msg.name)
    if group is None:
        raise EncodeError(f"{msg.name}: encode_batch handles grouped CAN messages "
                          f"({sorted(canmap.GROUP_BY_MESSAGE)}); use encode() for tunnelled ones")
    n = rows.shape[0]
    pl = rows[:, spec.HEADER_LEN:]
    if group.key == "seq":
        key = seqs
    else:
        off = msg.field(group.key).offset
        key = pl[:, off:off + 4].copy().view("<u4").reshape(-1).astype(np.int64)
    per_frame = []                        # (id, data (n, 8), send mask (n,))
    for fr in group.frames:
        for inst in range(fr.n_inst):
            data = np.zeros((n, 8), np.uint8)
            for s in fr.sigs:
                nb = spec.CAN_TYPES[s.can_type][0] // 8
                if s.src in ("seq", "seq8", "t_us"):
                    v = {"seq": seqs, "t_us": tus, "seq8": key & 0xFF}[s.src].astype("<u4")
                    data[:, s.can_off:s.can_off + nb] = v.view(np.uint8).reshape(n, 4)[:, :nb]
                elif s.scale:
                    o = s.fld_off + s.stride * inst
                    f = pl[:, o:o + 4].copy().view("<f4").reshape(-1)
                    r = _quantise_rows(f, s.scale, s.can_type).astype("<i8")
                    data[:, s.can_off:s.can_off + nb] = r.view(np.uint8).reshape(n, 8)[:, :nb]
                else:
                    o = s.fld_off + s.stride * inst
                    data[:, s.can_off:s.can_off + nb] = pl[:, o:o + nb]
            send = np.ones(n, bool)
            if fr.optional:
                send = (pl[:, fr.missing_off + fr.missing_stride * inst] & fr.missing_value) == 0
            per_frame.append((fr.id + inst, data, send))
    out: list[list[can.Message]] = [[] for _ in range(n)]
    blobs = [(cid, data.tobytes(), send) for cid, data, send in per_frame]
    for i in range(n):
        lst = out[i]
        for cid, blob, send in blobs:
            if send[i]:
                lst.append(can.Message(arbitration_id=cid, data=blob[8 * i:8 * i + 8], is_extended_id=False,
                                       check=False))
    return out


_FRAME_BY_ID: dict[int, tuple[canmap.Group, canmap.CanFrame, int]] = {
    fr.id + i: (g, fr, i) for g in canmap.GROUPS for fr in g.frames for i in range(fr.n_inst)}
_TUNNEL_BY_ID = {t.id: t for t in canmap.TUNNELS}


def _raw_int(raw: Mapping[str, SignalValueType], name: str) -> int:
    """A signal decoded with scaling=False, decode_choices=False: its raw integer."""
    v = raw[name]
    if isinstance(v, NamedSignalValue):   # only returned with decode_choices=True
        raise InternalError(f"CAN signal {name}: choice {v!r}, expected a raw value")
    return int(v)


class FrameAssembler:
    """Regroups received CAN frames into messages (mirror of proto_can_asm_feed in C).

    feed() returns [] while a group is incomplete, [Frame] when a commit frame completes one, or [FrameError]
    (codes can_unknown_id, can_bad_dlc, unknown_type, can_incomplete)."""

    def __init__(self) -> None:
        self._slots: dict[str, dict[str, Any]] = {}
        self.n_frames = 0
        self.n_errors: dict[int, int] = {}

    def _err(self, name: str, detail: str, data: bytes) -> list[Any]:
        code = spec.ERRORS[name]
        self.n_errors[code] = self.n_errors.get(code, 0) + 1
        return [FrameError(code, name, detail, data)]

    def _ok(self, msg: spec.Message, seq: int, t_us: int, payload: bytes) -> list[Any]:
        self.n_frames += 1
        return [Frame(msg.name, msg.type_id, seq, t_us, serial.unpack_payload(msg, payload))]

    def feed(self, m: can.Message) -> list[Frame | FrameError]:
        cid, data = int(m.arbitration_id), bytes(m.data)
        if m.is_extended_id:
            return self._err("can_unknown_id", f"extended id {cid:#x}", data)
        tun = _TUNNEL_BY_ID.get(cid)
        if tun is not None:
            if not 2 <= len(data) <= 8:
                return self._err("can_bad_dlc", f"{tun.name}: dlc {len(data)}", data)
            if data[0] not in tun.types:
                return self._err("unknown_type", f"{tun.name}: type {data[0]:#04x} not tunnelled here", data)
            msg = spec.message(data[0])
            if len(data) < 2 + msg.payload_len:
                return self._err("can_bad_dlc", f"{tun.name}/{msg.name}: dlc {len(data)}", data)
            dec = database().get_message_by_frame_id(cid).decode_simple(data.ljust(8, b"\0"), scaling=False,
                                                                        decode_choices=False)
            if dec["msg_type"] != data[0]:
                raise AssertionError("DBC tunnel multiplexer mismatch")
            return self._ok(msg, data[1], 0, data[2:2 + msg.payload_len])
        hit = _FRAME_BY_ID.get(cid)
        if hit is None:
            return self._err("can_unknown_id", f"id {cid:#05x}", data)
        group, fr, inst = hit
        if not fr.dlc <= len(data) <= 8:
            return self._err("can_bad_dlc", f"{canmap.frame_name(fr, inst)}: dlc {len(data)} < {fr.dlc}", data)
        msg = spec.message(group.message)
        raw = database().get_message_by_frame_id(cid).decode_simple(data.ljust(8, b"\0"), scaling=False,
                                                                    decode_choices=False)
        slot = self._slots.get(group.message)
        out: list[Any] = []
        if not fr.commit:
            seq8 = next(_raw_int(raw, s.name) for s in fr.sigs if s.src == "seq8")
            if slot is None or slot["seq8"] != seq8:
                if slot is not None and slot["have"]:
                    out = self._err("can_incomplete", f"{group.message}: group seq8 {slot['seq8']} abandoned "
                                    f"for {seq8}", data)
                slot = self._slots[group.message] = {"seq8": seq8, "have": 0, "payload": bytearray(msg.payload_len)}
            for s in fr.sigs:
                if s.src != "field":
                    continue
                r = _raw_int(raw, s.name)
                off = s.fld_off + s.stride * inst
                if s.scale:
                    struct.pack_into("<f", slot["payload"], off, dequantise(r, s.scale))
                else:
                    struct.pack_into(_FT_FMT[s.fld_type], slot["payload"], off, r)
            slot["have"] |= 1 << (fr.bit_base + inst)
            return out
        # commit frame
        seq, t_us = 0, 0
        key = None
        for s in fr.sigs:
            r = _raw_int(raw, s.name)
            if s.src == "seq":
                seq = r
            elif s.src == "t_us":
                t_us = r
            elif s.src == "field":
                key = r
        if key is not None:
            seq = key
        if slot is None or slot["seq8"] != (seq & 0xFF):
            slot = {"seq8": seq & 0xFF, "have": 0, "payload": bytearray(msg.payload_len)}
        if key is not None:
            struct.pack_into("<I", slot["payload"], msg.field(group.key).offset, key)
        self._slots.pop(group.message, None)
        have = slot["have"]
        if have & group.required_mask != group.required_mask:
            return self._err("can_incomplete", f"{group.message} seq {seq}: required frames missing "
                             f"(have {have:#x}, need {group.required_mask:#x})", data)
        pl = slot["payload"]
        for d in group.frames:
            if d.optional:
                for k in range(d.n_inst):
                    if not have & (1 << (d.bit_base + k)):
                        pl[d.missing_off + d.missing_stride * k] |= d.missing_value
        return self._ok(msg, seq, t_us, bytes(pl))


# ------------------------------------------------------------------------------------------------ ISO-TP messages
# The ISO-TP connection (canmap.ISOTP, ISO 15765-2) carries one protocol message per ISO-TP message, laid out like the
# tunnel without its length limit: [type u8][seq8 u8][payload]. The transport itself (segmentation, flow control,
# timeouts) is can-isotp's on the host (bench.transport.IsoTpLink) and firmware/core/isotp.c on the board.

def isotp_encode(name: str, seq: int, **fields: Any) -> bytes:
    """One ISO-TP message: [type][seq & 0xff][payload]."""
    msg = spec.message(name)
    return bytes([msg.type_id, seq & 0xFF]) + serial.pack_payload(name, **fields)


def isotp_decode(data: bytes) -> Frame | FrameError:
    """A received ISO-TP message as a Frame (t_us 0, seq 8 bits), or a FrameError (unknown_type, bad_length)."""
    data = bytes(data)
    if len(data) < 2:
        return FrameError(spec.ERRORS["bad_length"], "bad_length", f"ISO-TP message of {len(data)} byte(s)", data)
    try:
        msg = spec.message(data[0])
    except (KeyError, spec.SpecError):
        return FrameError(spec.ERRORS["unknown_type"], "unknown_type", f"ISO-TP type {data[0]:#04x}", data)
    if len(data) != 2 + msg.payload_len:
        return FrameError(spec.ERRORS["bad_length"], "bad_length",
                          f"ISO-TP {msg.name}: {len(data) - 2} payload bytes, expected {msg.payload_len}", data)
    return Frame(msg.name, msg.type_id, data[1], 0, serial.unpack_payload(msg, data[2:]))
