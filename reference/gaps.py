"""Time gaps in a sample stream: the one definition every consumer uses (importers, inspect, nav, replay, hil).

A gap is an interval between consecutive samples longer than `max_periods` nominal sample periods. The samples on
either side are real; what lies between was never measured, so it must not be integrated through silently.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from protocols import params as _params

# parameter gap_max_periods (protocols/params.yaml, default 5): real loggers jitter by < 2 periods, a lost sample or
# two is 2-3 periods; more than 5 periods without a sample is a gap
DEFAULT_MAX_PERIODS = float(_params.get("gap_max_periods").default)


@dataclass(frozen=True)
class Gap:
    index: int          # the first sample after the gap (t[index] - t[index - 1] is the gap's interval)
    t_start_s: float    # time of the last sample before the gap (same time base as the input)
    duration_s: float   # t[index] - t[index - 1]
    missing: int        # nominal samples that are missing: round(duration * rate) - 1

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def find_gaps(t_s: np.ndarray, rate_hz: float, max_periods: float = DEFAULT_MAX_PERIODS) -> list[Gap]:
    """Gaps in sample times t_s (s, increasing) of a stream at nominal rate_hz."""
    t = np.asarray(t_s, float)
    if t.ndim != 1:
        raise ValueError(f"sample times must be 1-D, got shape {t.shape}")
    if not rate_hz > 0:
        raise ValueError(f"rate must be > 0 Hz, got {rate_hz}")
    if not max_periods > 1:
        raise ValueError(f"max_periods must be > 1 nominal period, got {max_periods}")
    if t.size < 2:
        return []
    d = np.diff(t)
    idx = np.flatnonzero(d > max_periods / rate_hz) + 1
    return [Gap(int(i), float(t[i - 1]), float(d[i - 1]), max(0, int(round(d[i - 1] * rate_hz)) - 1)) for i in idx]


def gap_summary(gaps: list[Gap]) -> dict[str, Any]:
    """The JSON block every result carries: count, total and longest gap, and the gaps themselves (first 100)."""
    dur = [g.duration_s for g in gaps]
    return {"count": len(gaps), "total_s": float(sum(dur)), "longest_s": float(max(dur)) if dur else 0.0,
            "missing_samples": int(sum(g.missing for g in gaps)), "gaps": [g.as_dict() for g in gaps[:100]]}
