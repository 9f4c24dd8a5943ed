"""Test helper: gapped streams made by deleting rows from a synthetic walk (what a lossy link or logger does)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np


def drop_rows(rec, t0_s: float, t1_s: float):
    """The recording with every IMU and magnetometer row in [t0, t1) s (from its start) deleted: a gap. The truth
    stays complete (what the walker really did)."""
    t = (rec.t_us - rec.t_us[0]) * 1e-6
    k = ~((t >= t0_s) & (t < t1_s))
    kw = dict(t_us=rec.t_us[k], seq=rec.seq[k], accel=rec.accel[k], gyro=rec.gyro[k], status=rec.status[k])
    if rec.mag is not None:
        tm = (rec.mag_t_us - rec.t_us[0]) * 1e-6
        km = ~((tm >= t0_s) & (tm < t1_s))
        kw.update(mag_t_us=rec.mag_t_us[km], mag=rec.mag[km], mag_status=rec.mag_status[km])
    return replace(rec, **kw)


def phase_middle(rec, stance: bool, after_s: float) -> tuple[float, float]:
    """(middle, duration) in s of the first truth stance (stance=True) or swing phase that starts after after_s."""
    tt = (rec.truth.t_us - rec.t_us[0]) * 1e-6
    s = np.asarray(rec.truth.stance, bool) == stance
    i = int(np.searchsorted(tt, after_s))
    while s[i]:
        i += 1
    while not s[i]:
        i += 1
    j = i
    while s[j]:
        j += 1
    return float(tt[(i + j) // 2]), float(tt[j] - tt[i])


def truth_displacement(rec, t0_s: float, t1_s: float) -> float:
    """Horizontal distance the truth moved from t0 to t1 (s from the start): what a held state cannot know."""
    tt = (rec.truth.t_us - rec.t_us[0]) * 1e-6
    p = np.stack([np.interp([t0_s, t1_s], tt, rec.truth.p[:, i]) for i in range(2)], axis=1)
    return float(np.hypot(*(p[1] - p[0])))
