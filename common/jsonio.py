"""The one JSON policy for every result file: numpy scalars and arrays become plain numbers and lists, paths become
strings, and non-finite floats (NaN, +-inf) become null, so every file is strict JSON that any parser reads."""

from __future__ import annotations

import json
import math
from pathlib import PurePath
from typing import Any


def to_jsonable(obj: Any) -> Any:
    """A copy of `obj` made of dict / list / str / int / float / bool / None only (NaN and inf -> None)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (str, int, bool)) or obj is None:
        return obj
    if isinstance(obj, PurePath):
        return str(obj)
    if isinstance(obj, (bytes, bytearray)):
        return bytes(obj).hex()
    tolist = getattr(obj, "tolist", None)       # numpy arrays and scalars, without importing numpy here
    if callable(tolist):
        return to_jsonable(tolist())
    item = getattr(obj, "item", None)
    if callable(item):
        return to_jsonable(item())
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def dumps(obj: Any, indent: int | None = 1) -> str:
    """Strict JSON text of `obj` under the policy above (no trailing newline)."""
    return json.dumps(to_jsonable(obj), indent=indent, allow_nan=False)
