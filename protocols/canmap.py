"""CAN mapping tables derived from messages.yaml `can:` (shared by the C generator, the DBC writer and protocols.can).

A group sends one serial message as several 8-byte frames; every data frame carries seq8 (key & 0xff) and the
commit frame (last, highest id) the full key and t_us. Tunnel ids carry short messages as [type][seq8][payload].
ISOTP: the ISO 15765-2 connection (request / response ids, the board's flow-control parameters and timeouts) that
carries any message as [type][seq8][payload].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocols import spec
from protocols.spec import CAN_TYPES, TYPES, SpecError


@dataclass(frozen=True)
class Sig:
    name: str
    can_off: int          # byte offset in the CAN data
    can_type: str         # CAN_TYPES key
    src: str              # "field" | "seq" | "seq8" | "t_us"
    field: str            # serial field name (src == "field")
    fld_type: str
    fld_off: int          # payload byte offset of the element for sensor 0
    stride: int           # payload bytes between sensors (per-sensor frames)
    scale: float          # 0 -> integer copy; else raw = round(value / scale)


@dataclass(frozen=True)
class CanFrame:
    name: str
    id: int
    n_inst: int
    commit: bool
    optional: bool
    dlc: int
    sigs: tuple[Sig, ...]
    missing_off: int      # payload offset of the missing-status byte of sensor 0 (optional frames), else -1
    missing_stride: int
    missing_value: int
    bit_base: int         # first bit of this frame's instances in the group's `have` mask


@dataclass(frozen=True)
class Group:
    message: str
    type_id: int
    key: str              # "seq" (header seq) or a u32 field name carried in the commit frame (nav: sample_seq)
    frames: tuple[CanFrame, ...]

    @property
    def required_mask(self) -> int:
        m = 0
        for f in self.frames:
            if not f.optional and not f.commit:
                m |= ((1 << f.n_inst) - 1) << f.bit_base
        return m


@dataclass(frozen=True)
class Tunnel:
    name: str
    id: int
    types: tuple[int, ...]


@dataclass(frozen=True)
class IsoTp:
    request_name: str
    request_id: int       # host -> board (and the board's flow control frames go the other way on response_id)
    response_name: str
    response_id: int
    block_size: int       # the board's flow control: CFs per block (0 = no further FC)
    st_min: int           # the board's flow control STmin byte
    padding: int
    wft_max: int
    n_as_ms: int
    n_bs_ms: int
    n_cr_ms: int

    @property
    def max_message(self) -> int:
        """Longest ISO-TP message of the protocol: [type][seq8] + the largest payload."""
        return 2 + max(m.payload_len for m in spec.MESSAGES.values())


def _sensor_stride(fld: spec.Field) -> int:
    if not fld.shape:
        return 0
    return (fld.count // fld.shape[0]) * TYPES[fld.type][1]


def _build() -> tuple[tuple[Group, ...], tuple[Tunnel, ...], IsoTp]:
    groups, tunnels, ids = [], [], {}
    for g in spec.CAN["groups"]:
        msg = spec.message(g["message"])
        frames, bit = [], 0
        key = "seq"
        for fy in g["frames"]:
            n_inst = int(fy.get("per_sensor", 1))
            commit, optional = bool(fy.get("commit", False)), bool(fy.get("optional", False))
            where = f"can group {msg.name} frame {fy['name']}"
            sigs, off = [], 0
            for sy in fy["signals"]:
                src = sy["field"] if sy["field"] in ("seq", "seq8", "t_us") else "field"
                if src == "field":
                    fld = msg.field(sy["field"])
                    elem = int(sy.get("elem", 0))
                    per = fld.count // fld.shape[0] if (n_inst > 1 and fld.shape) else fld.count
                    if elem >= per:
                        raise SpecError(f"{where}: {sy['name']} elem {elem} >= {per}")
                    ftype, foff = fld.type, fld.offset + elem * TYPES[fld.type][1]
                    stride = _sensor_stride(fld) if n_inst > 1 else 0
                    if commit and fld.type == "u32":
                        key = fld.name if fld.name != "t_us" else key
                else:
                    ftype, foff, stride = ("u8" if src == "seq8" else "u32"), 0, 0
                ctype = sy.get("type", ftype)
                scale = float(sy.get("scale", 0.0))
                if ctype not in CAN_TYPES:
                    raise SpecError(f"{where}: signal {sy['name']} type {ctype!r} not in {sorted(CAN_TYPES)}")
                if scale:
                    if ftype != "f32" or CAN_TYPES[ctype][2]:
                        raise SpecError(f"{where}: scaled signal {sy['name']} must map an f32 field to an int")
                    if CAN_TYPES[ctype][0] > 24:
                        raise SpecError(f"{where}: scaled signal {sy['name']} must be <= 24 bits")
                    if commit:
                        raise SpecError(f"{where}: commit frames carry no scaled signals")
                    if math.frexp(scale)[0] != 0.5:
                        raise SpecError(f"{where}: scale {scale} of {sy['name']} must be a power of two")
                elif ctype != ftype:
                    raise SpecError(f"{where}: unscaled signal {sy['name']} must have the field's type {ftype}")
                sigs.append(Sig(sy["name"], off, ctype, src, sy["field"] if src == "field" else "", ftype, foff,
                                stride, scale))
                off += CAN_TYPES[ctype][0] // 8
            if off > 8:
                raise SpecError(f"{where}: {off} bytes > 8")
            if not commit and not any(s.src == "seq8" for s in sigs):
                raise SpecError(f"{where}: data frames need a seq8 signal")
            mo, ms, mv = -1, 0, 0
            if optional:
                mf = msg.field(fy["missing"]["field"])
                mo, ms, mv = mf.offset, _sensor_stride(mf), int(fy["missing"]["value"])
            for i in range(n_inst):
                cid = int(fy["id"]) + i
                if cid in ids or not 0 <= cid < 0x800:
                    raise SpecError(f"{where}: CAN id {cid:#x} duplicate or not 11-bit")
                ids[cid] = where
            frames.append(CanFrame(fy["name"], int(fy["id"]), n_inst, commit, optional, off, tuple(sigs),
                                   mo, ms, mv, bit))
            bit += n_inst
        if bit > 32 or not frames[-1].commit or sum(f.commit for f in frames) != 1:
            raise SpecError(f"can group {msg.name}: needs <= 32 frames and exactly one commit frame, last")
        if frames[-1].id <= max(f.id + f.n_inst - 1 for f in frames[:-1]):
            raise SpecError(f"can group {msg.name}: commit frame must have the highest id")
        groups.append(Group(msg.name, msg.type_id, key, tuple(frames)))
    for ty in spec.CAN["tunnel"]:
        types = []
        for name in ty["messages"]:
            m = spec.message(name)
            if m.payload_len > 6:
                raise SpecError(f"can tunnel {ty['name']}: {name} payload {m.payload_len} > 6 bytes")
            types.append(m.type_id)
        cid = int(ty["id"])
        if cid in ids:
            raise SpecError(f"can tunnel {ty['name']}: id {cid:#x} duplicate")
        ids[cid] = ty["name"]
        tunnels.append(Tunnel(ty["name"], cid, tuple(types)))
    return tuple(groups), tuple(tunnels), _isotp(ids)


def _isotp(ids: dict[int, str]) -> IsoTp:
    y = spec.CAN.get("isotp")
    if not isinstance(y, dict):
        raise SpecError("can: isotp: missing (request / response ids and flow-control parameters)")
    req, rsp = y.get("request") or {}, y.get("response") or {}
    for what, d in (("request", req), ("response", rsp)):
        cid = d.get("id")
        if not isinstance(cid, int) or not 0 <= cid < 0x800 or cid in ids:
            raise SpecError(f"can isotp {what}: id {cid!r} not an unused 11-bit id")
        ids[cid] = f"isotp {what}"
    st = int(y.get("st_min", 0))
    if not (0 <= st <= 0x7F or 0xF1 <= st <= 0xF9):
        raise SpecError(f"can isotp: st_min {st:#x} is reserved (0x00-0x7F ms, 0xF1-0xF9 100-900 us)")
    vals = {k: int(y.get(k, d)) for k, d in (("block_size", 0), ("padding", 0xCC), ("wft_max", 0),
                                             ("n_as_ms", 1000), ("n_bs_ms", 1000), ("n_cr_ms", 1000))}
    for k in ("block_size", "padding", "wft_max"):
        if not 0 <= vals[k] <= 255:
            raise SpecError(f"can isotp: {k} {vals[k]} not a byte")
    for k in ("n_as_ms", "n_bs_ms", "n_cr_ms"):
        if not 1 <= vals[k] <= 60000:
            raise SpecError(f"can isotp: {k} {vals[k]} not in 1..60000 ms")
    return IsoTp(str(req.get("name", "ISOTP_REQ")), int(req["id"]), str(rsp.get("name", "ISOTP_RSP")), int(rsp["id"]),
                 st_min=st, **vals)


GROUPS, TUNNELS, ISOTP = _build()
GROUP_BY_MESSAGE = {g.message: g for g in GROUPS}
TUNNEL_BY_TYPE = {t: tun for tun in TUNNELS for t in tun.types}


def frame_name(fr: CanFrame, inst: int) -> str:
    """DBC message name of one instance (per-sensor frames get a _<sensor> suffix)."""
    return f"{fr.name}_{inst}" if fr.n_inst > 1 else fr.name
