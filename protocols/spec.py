"""Loaded protocol definition (protocols/messages.yaml): messages, fields, error codes, enums, CAN mapping.

    from protocols import spec
    spec.MESSAGES["imu_sample"].type_id       # 1
    spec.BY_ID[0x05].name                    # "nav_solution"
    spec.MESSAGES["imu_sample"].payload_len  # 52
    spec.ERRORS["bad_crc"]                   # 1  (ERROR_NAMES[1] == "bad_crc")
    spec.ENUMS["mode"]["replay"]             # 2
    spec.FLAGS["sensor_status"]["missing"]   # 1

Everything here is derived from the YAML at import; nothing is hand-copied.
"""

from __future__ import annotations

from common.errors import UserError

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np
import yaml

HERE = Path(__file__).resolve().parent
MESSAGES_YAML = HERE / "messages.yaml"
PARAMS_YAML = HERE / "params.yaml"

# type name -> (struct code, size, numpy dtype, C type)
TYPES = {
    "u8": ("B", 1, "<u1", "uint8_t"),
    "i8": ("b", 1, "<i1", "int8_t"),
    "u16": ("H", 2, "<u2", "uint16_t"),
    "i16": ("h", 2, "<i2", "int16_t"),
    "u32": ("I", 4, "<u4", "uint32_t"),
    "i32": ("i", 4, "<i4", "int32_t"),
    "f32": ("f", 4, "<f4", "float"),
    "char": ("s", 1, "S1", "char"),
}
# CAN signal types (byte aligned, little endian): name -> (bits, signed, is_float)
CAN_TYPES = {
    "u8": (8, False, False), "i8": (8, True, False), "u16": (16, False, False), "i16": (16, True, False),
    "u24": (24, False, False), "i24": (24, True, False), "u32": (32, False, False), "i32": (32, True, False),
    "f32": (32, True, True),
}


class SpecError(UserError, ValueError):
    """The definition file is inconsistent (names the message/field and what is wrong)."""


@dataclass(frozen=True)
class Field:
    name: str
    type: str
    shape: tuple[int, ...]
    offset: int          # byte offset inside the payload
    units: str = ""
    scale: float = 1.0
    doc: str = ""
    range: Any = field(default=None, compare=False)  # [min, max] or {param: NAME, scale: S} (protocols.bounds)
    allow_zero: bool = False  # with range: 0 is accepted too (absent / default)
    per_sensor: bool = False  # with range: only entries < n_sensors are checked
    default: Any = field(default=None, compare=False)  # the Python encoder's value when not given (else zeros)

    @property
    def count(self) -> int:
        return math.prod(self.shape) if self.shape else 1

    @property
    def size(self) -> int:
        return TYPES[self.type][1] * self.count

    @property
    def is_array(self) -> bool:
        return bool(self.shape)

    @property
    def struct_code(self) -> str:
        code = TYPES[self.type][0]
        if self.type == "char":
            return f"{self.count}s"
        return f"{self.count}{code}" if self.shape else code


@dataclass(frozen=True)
class Message:
    type_id: int
    name: str
    doc: str
    fields: tuple[Field, ...]
    payload_len: int
    struct: struct.Struct = field(repr=False, compare=False)

    def field(self, name: str) -> Field:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(f"message {self.name!r} has no field {name!r} (fields: {[f.name for f in self.fields]})")

    @property
    def dtype(self) -> np.dtype:
        """numpy structured dtype of the payload (packed, little-endian)."""
        return np.dtype([(f.name, TYPES[f.type][2] if f.type != "char" else f"S{f.count}",
                          f.shape if (f.shape and f.type != "char") else ()) for f in self.fields])


def _layout(fields_yaml: list[Any], where: str) -> tuple[tuple[Field, ...], int]:
    out, off, seen = [], 0, set()
    for fy in fields_yaml or []:
        name, typ = fy.get("name"), fy.get("type")
        if not name or typ not in TYPES:
            raise SpecError(f"{where}: field {fy!r}: needs a name and a type in {sorted(TYPES)}")
        if name in seen:
            raise SpecError(f"{where}: duplicate field {name!r}")
        extra = set(fy) - {"name", "type", "shape", "units", "scale", "doc", "range", "allow_zero", "per_sensor",
                           "default"}
        if extra:
            raise SpecError(f"{where}: field {name!r} has unknown keys {sorted(map(str, extra))} "
                            "(unquoted comma in a doc?)")
        seen.add(name)
        shape = tuple(int(n) for n in fy.get("shape", ()))
        f = Field(name, typ, shape, off, str(fy.get("units", "")), float(fy.get("scale", 1.0)), str(fy.get("doc", "")),
                  fy.get("range"), bool(fy.get("allow_zero", False)), bool(fy.get("per_sensor", False)),
                  fy.get("default"))
        out.append(f)
        off += f.size
    return tuple(out), off


def _load_messages(doc: dict[str, Any]) -> tuple[dict[str, Message], dict[int, Message]]:
    by_name, by_id = {}, {}
    maxp = int(doc["frame"]["max_payload"])
    for my in doc["messages"]:
        tid, name = int(my["id"]), str(my["name"])
        if not 0 < tid < 256:
            raise SpecError(f"message {name}: id {tid} not in 1..255")
        if name in by_name or tid in by_id:
            raise SpecError(f"message {name} (id {tid:#x}): duplicate name or id")
        fields, plen = _layout(my.get("fields"), f"message {name}")
        clash = {f.name for f in fields} & {"type", "seq", "t_us", "frame_index"}
        if clash:
            raise SpecError(f"message {name}: field name(s) {sorted(clash)} are reserved for the frame header")
        if plen > maxp:
            raise SpecError(f"message {name}: payload {plen} bytes > max_payload {maxp}")
        st = struct.Struct("<" + "".join(f.struct_code for f in fields))
        m = Message(tid, name, str(my.get("doc", "")), fields, plen, st)
        by_name[name], by_id[tid] = m, m
    return by_name, by_id


with open(MESSAGES_YAML) as _fh:
    RAW = yaml.safe_load(_fh)

PROTOCOL_VERSION: int = int(RAW["protocol_version"])
MAX_SENSORS: int = int(RAW["max_sensors"])
CALIB_CHUNK_MAX: int = int(RAW["calib_chunk_max"])
HEADER = struct.Struct("<BII")
HEADER_LEN = HEADER.size            # 9
CRC_LEN = 2
MAX_PAYLOAD: int = int(RAW["frame"]["max_payload"])
MAX_RAW_FRAME = HEADER_LEN + MAX_PAYLOAD + CRC_LEN
# COBS adds one byte per started 254-byte block; frames longer than this before a 0x00 are `oversize`.
MAX_ENCODED_FRAME = MAX_RAW_FRAME + (MAX_RAW_FRAME + 253) // 254
MESSAGES, BY_ID = _load_messages(RAW)
ERRORS: dict[str, int] = {e["name"]: int(e["code"]) for e in RAW["errors"]}
ERROR_NAMES: dict[int, str] = {v: k for k, v in ERRORS.items()}
ERROR_DOCS: dict[int, str] = {int(e["code"]): str(e.get("doc", "")) for e in RAW["errors"]}
ENUMS: dict[str, dict[str, int]] = {k: {n: int(v) for n, v in d.items()} for k, d in RAW["enums"].items()}
FLAGS: dict[str, dict[str, int]] = {k: {n: int(v) for n, v in d.items()} for k, d in RAW["flags"].items()}
CAN: dict[str, Any] = RAW["can"]
CALIB_BLOB: dict[str, Any] = RAW["calib_blob"]
if MESSAGES["calib_chunk"].field("data").count != CALIB_CHUNK_MAX:
    raise SpecError("calib_chunk.data length must equal calib_chunk_max")

# Names the type checker can hold code to (the values are the spec's; checked here so the two cannot drift):
# the two links a board is reached over, and the stream_config geometries (enum geometry of messages.yaml).
LinkKind = Literal["serial", "can"]
GeometryName = Literal["paper", "triad"]
LINK_KINDS: tuple[LinkKind, ...] = get_args(LinkKind)
GEOMETRY_NAMES: tuple[GeometryName, ...] = get_args(GeometryName)
if set(GEOMETRY_NAMES) != set(ENUMS["geometry"]):
    raise SpecError(f"GeometryName {GEOMETRY_NAMES} differs from messages.yaml enum geometry {sorted(ENUMS['geometry'])}")


def message(name_or_id: str | int) -> Message:
    """Message by name or numeric type id; KeyError names the valid choices."""
    try:
        return BY_ID[name_or_id] if isinstance(name_or_id, int) else MESSAGES[name_or_id]
    except KeyError:
        raise KeyError(f"unknown message {name_or_id!r}; known: {sorted(MESSAGES)}") from None
