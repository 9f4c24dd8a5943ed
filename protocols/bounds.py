"""Bounds of message fields (messages.yaml `range`, `allow_zero`, `per_sensor`): the one place a range given as
{param: NAME, scale: S} is resolved against params.yaml, used by the C generator (proto_check_<message>) and by
the Python encoder side (check before sending), so both apply the same numbers.

    from protocols import bounds
    bounds.ranges("stream_config")["sample_rate"]      # Bound(lo=1.0, hi=2000.0, allow_zero=False, ...)
    bounds.violation("stream_config", fields)          # None, or (field name, index, value, "why")
    bounds.check("stream_config", fields)              # raises BoundsError(UserError) naming the field

Comparisons are made in the field's own type (float32 for f32), like the C check, so both sides agree on every
value. NaN and infinities are outside every range.
"""

from __future__ import annotations

from typing import Any

from dataclasses import dataclass

import numpy as np

from common.errors import UserError
from protocols import params, spec


class BoundsError(UserError, ValueError):
    def __init__(self, msg: str, field: str, code: int):
        super().__init__(msg)
        self.field = field
        self.code = code


@dataclass(frozen=True)
class Bound:
    field: str
    lo: float
    hi: float
    allow_zero: bool
    per_sensor: bool
    source: str          # "messages.yaml" or "params.yaml <name>"


def _resolve(msg: spec.Message, f: spec.Field) -> Bound:
    r = f.range
    where = f"messages.yaml {msg.name}.{f.name}: range"
    if isinstance(r, dict):
        name = r.get("param")
        if name not in params.BY_NAME:
            raise spec.SpecError(f"{where}: param {name!r} is not in params.yaml")
        p = params.BY_NAME[name]
        scale = float(r.get("scale", 1.0))
        lo, hi, src = float(p.min) * scale, float(p.max) * scale, f"params.yaml {name}"
    elif isinstance(r, (list, tuple)) and len(r) == 2:
        lo, hi, src = float(r[0]), float(r[1]), "messages.yaml"
    else:
        raise spec.SpecError(f"{where}: expected [min, max] or {{param: NAME, scale: S}}, got {r!r}")
    if f.type == "f32":
        lo, hi = float(np.float32(lo)), float(np.float32(hi))
    if not lo <= hi:
        raise spec.SpecError(f"{where}: min {lo} > max {hi}")
    if f.per_sensor and (not f.shape or f.shape[0] != spec.MAX_SENSORS):
        raise spec.SpecError(f"{where}: per_sensor needs shape [{spec.MAX_SENSORS}, ...]")
    return Bound(f.name, lo, hi, f.allow_zero, f.per_sensor, src)


def ranges(name: str) -> dict[str, Bound]:
    """Bounds of the fields of a message that have a range (in field order)."""
    msg = spec.message(name)
    return {f.name: _resolve(msg, f) for f in msg.fields if f.range is not None}


def _n_used(msg: spec.Message, fields: dict[str, Any]) -> int:
    n = fields.get("n_sensors", spec.MAX_SENSORS) if "n_sensors" in {f.name for f in msg.fields} else spec.MAX_SENSORS
    try:
        return max(0, min(int(n), spec.MAX_SENSORS))
    except (TypeError, ValueError):
        return 0


def violation(name: str, fields: dict[str, Any]) -> tuple[str, int | None, float, str] | None:
    """The first field (in field order) outside its bounds: (field, element index or None, value, why)."""
    msg = spec.message(name)
    n = _n_used(msg, fields)
    for b in ranges(name).values():
        f = msg.field(b.field)
        v = fields.get(f.name, f.default)
        a = np.zeros(f.count) if v is None else np.asarray(v, dtype=float).reshape(-1)
        if f.per_sensor:
            a = a.reshape(spec.MAX_SENSORS, -1)[:n].reshape(-1)
        t = np.float32 if f.type == "f32" else float
        lo, hi = t(b.lo), t(b.hi)
        for i, x in enumerate(a):
            x = t(x)
            if b.allow_zero and x == 0:
                continue
            if not lo <= x <= hi:      # NaN fails too
                why = f"outside [{b.lo:g}, {b.hi:g}]" + (" (or 0)" if b.allow_zero else "") + f" ({b.source})"
                return f.name, (i if f.is_array else None), float(x), why
    return None


def check(name: str, fields: dict[str, Any]) -> None:
    """Raise BoundsError naming the first field outside its bounds (the device would NACK bad_config)."""
    bad = violation(name, fields)
    if bad:
        fld, i, x, why = bad
        at = f"[{i}]" if i is not None else ""
        raise BoundsError(f"{name}.{fld}{at} = {x:g}: {why}", fld, spec.ERRORS["bad_config"])
