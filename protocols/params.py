"""Parameter table (protocols/params.yaml): ids, types, defaults, bounds. Same table as firmware params_gen.c.

    from protocols import params
    params.defaults()                   # {"gravity": 9.81, ...}  (f32 values rounded to float32)
    params.BY_NAME["nav_output_divider"].id
    params.check("detector_gamma", 3e4) # -> 0 (ok) or spec.ERRORS["param_out_of_bounds"] / ["bad_param_id"]
    params.to_bits(id, value) / params.from_bits(id, bits)   # the u32 `value` of set_param / param_value
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
import yaml

from protocols import spec


@dataclass(frozen=True)
class Param:
    id: int
    name: str
    type: str          # "f32" or "u32"
    default: float | int
    min: float | int
    max: float | int
    unit: str
    doc: str


def _cast(typ: str, v: Any) -> float | int:
    return float(np.float32(v)) if typ == "f32" else int(v)


def _load() -> tuple[dict[int, Param], dict[str, Param]]:
    with open(spec.PARAMS_YAML) as fh:
        rows = yaml.safe_load(fh)["params"]
    by_id: dict[int, Param] = {}
    by_name: dict[str, Param] = {}
    for r in rows:
        pid, name, typ = int(r["id"]), str(r["name"]), str(r["type"])
        where = f"params.yaml: param {name!r} (id {pid})"
        if typ not in ("f32", "u32"):
            raise spec.SpecError(f"{where}: type must be f32 or u32, not {typ!r}")
        if pid in by_id or name in by_name or not 0 < pid < 0x10000:
            raise spec.SpecError(f"{where}: duplicate name/id or id outside 1..65535")
        if not name.isidentifier():
            raise spec.SpecError(f"{where}: name must be a C identifier")
        p = Param(pid, name, typ, _cast(typ, r["default"]), _cast(typ, r["min"]), _cast(typ, r["max"]),
                  str(r.get("unit", "")), str(r.get("doc", "")))
        if typ == "u32" and not 0 <= p.min <= p.max <= 0xFFFFFFFF:
            raise spec.SpecError(f"{where}: u32 bounds must satisfy 0 <= min <= max <= 2^32-1")
        if not p.min <= p.default <= p.max:
            raise spec.SpecError(f"{where}: default {p.default} outside [{p.min}, {p.max}]")
        by_id[pid], by_name[name] = p, p
    return dict(sorted(by_id.items())), by_name


BY_ID, BY_NAME = _load()


def get(key: int | str) -> Param:
    try:
        return BY_ID[key] if isinstance(key, int) else BY_NAME[key]
    except KeyError:
        raise KeyError(f"unknown parameter {key!r}; known: {sorted(BY_NAME)}") from None


def defaults() -> dict[str, float | int]:
    return {p.name: p.default for p in BY_ID.values()}


def bounds() -> dict[str, tuple[float | int, float | int]]:
    return {p.name: (p.min, p.max) for p in BY_ID.values()}


def check(key: int | str, value: Any) -> int:
    """Error code the firmware's params_set() returns for this value (0 = accepted)."""
    p = BY_ID.get(key) if isinstance(key, int) else BY_NAME.get(key)
    if p is None:
        return spec.ERRORS["bad_param_id"]
    v = _cast(p.type, value)
    if p.type == "f32" and not np.isfinite(v):
        return spec.ERRORS["param_out_of_bounds"]
    return 0 if p.min <= v <= p.max else spec.ERRORS["param_out_of_bounds"]


def to_bits(key: int | str, value: Any) -> int:
    """u32 wire value of set_param/param_value for this parameter (f32 -> IEEE bits)."""
    p = get(key)
    if p.type == "f32":
        return int(struct.unpack("<I", struct.pack("<f", float(value)))[0])
    return int(value) & 0xFFFFFFFF


def from_bits(key: int | str, bits: int) -> float | int:
    p = get(key)
    if p.type == "f32":
        return float(struct.unpack("<f", struct.pack("<I", int(bits)))[0])
    return int(bits)
