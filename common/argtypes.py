"""argparse value types that check what they read, so a bad option value is a usage error (exit 2) naming the
option, before any work starts. Use as ``p.add_argument("--poses", type=int_range(1, 1000))``."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def int_range(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """A whole number in [lo, hi] (either end open when None)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"expected {_span(lo, hi)}, got {v}")
        return v
    parse.__name__ = "integer"
    return parse


def float_range(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False) -> Callable[[str], float]:
    """A finite number in [lo, hi] ((lo, hi] with lo_open)."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(v) or (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"expected a finite number {_span(lo, hi, lo_open)}, got {text}")
        return v
    parse.__name__ = "number"
    return parse


def int_list(lo: int | None = None, hi: int | None = None, *, unique: bool = False) -> Callable[[str], list[int]]:
    """Comma-separated whole numbers, each in [lo, hi]; with unique, no repeats."""
    one = int_range(lo, hi)

    def parse(text: str) -> list[int]:
        parts = [p.strip() for p in text.split(",")]
        if not text.strip() or any(not p for p in parts):
            raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers, got {text!r}")
        vals = [one(p) for p in parts]
        if unique and len(set(vals)) != len(vals):
            raise argparse.ArgumentTypeError(f"each value may appear once, got {text!r}")
        return vals
    parse.__name__ = "list"
    return parse


def scale_or_unknown(text: str) -> str:
    """A positive scale (counts per SI unit) or the word 'unknown'; returned as text for the loader."""
    if text == "unknown":
        return text
    float_range(0.0, lo_open=True)(text)
    return text


def _span(lo: float | None, hi: float | None, lo_open: bool = False) -> str:
    if lo is not None and hi is not None:
        return f"{'>' if lo_open else '>='} {lo} and <= {hi}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo}"
    return f"<= {hi}" if hi is not None else "a value"
