"""SPEC 2.1 timing alignment: the gyro and accelerometer rows of every sensor brought to one common instant before
fusion, from known latencies (the MPU9250 DLPF group delays per channel, each sensor's sampling offset).

A row of sensor s on channel c reads the signal of L = d_c - o_s seconds before its timestamp (d_c the channel's DLPF
group delay timing_gyro_delay_s / timing_accel_delay_s, o_s the sensor's sampling offset timing_offset{s}_s). Every
row is delayed by the fraction of samples that makes its latency the largest one D = max L: e = (D - L) rate samples
(clamped to [0, MAX_LAG]), n = floor(e), u = e - n, z'_k = (1 - u) z_{k-n} + u z_{k-n-1} (linear interpolation
between the row's own past samples). Delaying, not extrapolating: no noise gain; the cost is D of extra latency.
At the start and after a gap (SPEC 8.1) the missing past is the oldest sample since (clamped index); a NaN
(invalid) older sample leaves the newer one alone. Magnetometer rows are untouched (the AK8963 has no DLPF).

    al = Aligner.from_setup(setup)        # None when timing_align = 0
    Zg, Za = al.step(t, Zg, Za)           # per chunk; the history is carried, so chunking changes nothing

firmware/core/timing.c is the same block (timing_cfg_init, timing_step).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from reference._jit import njit

if TYPE_CHECKING:
    from reference.pipeline import Setup

F64 = npt.NDArray[np.float64]
MAX_LAG = 4          # samples of history a row may be delayed by (4 ms at 1 kHz: the DLPF mismatches are ~1 ms)
N_HIST = MAX_LAG + 2  # samples kept: the current one and MAX_LAG + 1 before it (the interpolation's older end)


def lags(row_sensor: npt.ArrayLike, gyro_delay_s: float, accel_delay_s: float, offsets_s: npt.ArrayLike,
         rate: float) -> tuple[F64, F64]:
    """(e_gyro, e_accel): the delay (samples, >= 0, <= MAX_LAG) added to each row of each channel."""
    rs = np.asarray(row_sensor, int)
    off = np.asarray(offsets_s, float)[rs]
    Lg, La = gyro_delay_s - off, accel_delay_s - off
    D = max(float(Lg.max()), float(La.max()))
    return np.clip((D - Lg) * rate, 0.0, MAX_LAG), np.clip((D - La) * rate, 0.0, MAX_LAG)


@njit
def align_row(hist: F64, h: int, j: int, e: float) -> float:
    """One row's delayed value from its history (hist[0] the current sample, h samples valid)."""
    n = int(math.floor(e))
    u = e - n
    i0 = min(n, h - 1)
    i1 = min(n + 1, h - 1)
    z0: float = hist[i0, j]
    if u == 0.0 or i1 == i0:
        return z0
    z1: float = hist[i1, j]
    if not math.isfinite(z1):
        return z0
    out: float = (1.0 - u) * z0 + u * z1
    return out


@njit
def timing_step(hist: F64, h: int, z: F64, e: F64, gap: bool, out: F64) -> int:
    """One sample of one channel: push z (m,) into the history (restarted by a gap), the aligned rows into out.
    Returns the new count of valid history samples."""
    if gap:
        h = 0
    for i in range(N_HIST - 1, 0, -1):
        for j in range(z.shape[0]):
            hist[i, j] = hist[i - 1, j]
    for j in range(z.shape[0]):
        hist[0, j] = z[j]
    h = min(h + 1, N_HIST)
    for j in range(z.shape[0]):
        out[j] = align_row(hist, h, j, e[j])
    return h


@njit
def _align_chunk(t: F64, Zg: F64, Za: F64, eg: F64, ea: F64, hg: F64, ha: F64, sc: F64, gap_dt: float,
                 og: F64, oa: F64) -> None:
    """sc: [samples seen, previous t, valid history count]. The gap rule is SPEC 8.1's (as pipeline._gap_test)."""
    for k in range(t.shape[0]):
        gap = sc[0] > 0 and t[k] - sc[1] > gap_dt
        sc[1] = t[k]
        sc[0] += 1.0
        h = timing_step(hg, int(sc[2]), Zg[k], eg, gap, og[k])
        timing_step(ha, int(sc[2]), Za[k], ea, gap, oa[k])
        sc[2] = h


class Aligner:
    """The block over consecutive chunks of one run (history carried between calls)."""

    def __init__(self, row_sensor: npt.ArrayLike, gyro_delay_s: float, accel_delay_s: float, offsets_s: npt.ArrayLike,
                 rate: float, gap_max_periods: float):
        self.eg, self.ea = lags(row_sensor, gyro_delay_s, accel_delay_s, offsets_s, rate)
        m = len(self.eg)
        self.hg, self.ha = np.zeros((N_HIST, m)), np.zeros((N_HIST, m))
        self.sc = np.zeros(3)
        self.gap_dt = gap_max_periods / rate

    @classmethod
    def from_setup(cls, s: "Setup") -> "Aligner | None":
        """From a reference.pipeline.Setup (its config's timing_* parameters); None when timing_align is 0."""
        c = s.cfg
        if not c.timing_align:
            return None
        off = [c.timing_offset0_s, c.timing_offset1_s, c.timing_offset2_s, c.timing_offset3_s]
        return cls(s.rs, c.timing_gyro_delay_s, c.timing_accel_delay_s, off[:s.N] + [0.0] * max(0, s.N - 4), s.rate,
                   c.gap_max_periods)

    def step(self, t: npt.ArrayLike, Zg: npt.ArrayLike, Za: npt.ArrayLike) -> tuple[F64, F64]:
        t = np.ascontiguousarray(t, float)
        Zg, Za = np.ascontiguousarray(Zg, float), np.ascontiguousarray(Za, float)
        og, oa = np.empty_like(Zg), np.empty_like(Za)
        _align_chunk(t, Zg, Za, self.eg, self.ea, self.hg, self.ha, self.sc, self.gap_dt, og, oa)
        return og, oa
