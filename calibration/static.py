"""Static (still) interval detection for multi-pose sessions.

Windows, hold times and bump lengths are in seconds. The threshold is derived from an initial still period (the
operator puts the unit down and leaves it for `init_s` seconds before the first turn), so it works on raw counts and
on SI data alike: a window is still when the per-axis variances of the accelerometer (and the gyroscope when
present) stay within `k` times their initial-still variance.

Short bumps (shorter than `bump_s`) inside one pose do not split it: two still runs separated by a short gap with
the same gravity direction are one pose, with the bump samples left out. Slow motion (a unit that creeps) is caught
by comparing the gravity direction of the first and the second half of each pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import uniform_filter1d

from calibration.errors import CalibrationError


@dataclass
class StaticInterval:
    """One candidate pose. `mask` selects the still samples in [start, stop) (bump samples excluded)."""

    start: int
    stop: int
    t0: float
    t1: float
    mask: np.ndarray = field(repr=False)
    accepted: bool = True
    reason: str = ""

    @property
    def duration(self) -> float:
        return self.t1 - self.t0

    def as_dict(self) -> dict:
        return {"t0_s": round(self.t0, 4), "t1_s": round(self.t1, 4), "duration_s": round(self.duration, 4),
                "samples": int(self.mask.sum()), "accepted": self.accepted, "reason": self.reason}


@dataclass
class StaticParams:
    """Detection settings (all times in seconds)."""

    init_s: float = 2.0          # initial still period used to derive the threshold
    window_s: float = 0.5        # moving-variance window
    k: float = 6.0               # still when windowed variance < k * initial variance (per axis)
    hold_s: float = 3.0          # a pose needs at least this much still time
    bump_s: float = 0.3          # disturbances shorter than this inside one pose are bumps, not turns
    trim_s: float = 0.1          # drop this much at each end of a still run (settling)
    same_pose_deg: float = 2.0   # runs across a bump with gravity closer than this are one pose
    creep_deg: float = 0.1       # first-half vs second-half gravity direction change that counts as motion


def _moving_var(x: np.ndarray, w: int) -> np.ndarray:
    """Centered moving variance along axis 0 over w samples (same length; edges use the nearest value).

    Long windows are evaluated on block sums (w/25 samples per block): the same variance to a 4 % time resolution of
    the window, at a fraction of the cost at 1 kHz."""
    n = len(x)
    w = max(2, min(w, n))
    xc = x - x.mean(axis=0)                    # centred: keeps E[x^2] - E[x]^2 well conditioned
    blk = max(1, w // 25)
    if blk == 1:
        m1 = uniform_filter1d(xc, w, axis=0, mode="nearest")
        m2 = uniform_filter1d(xc * xc, w, axis=0, mode="nearest")
        return np.maximum(m2 - m1 * m1, 0.0)
    nb = -(-n // blk)
    pad = nb * blk - n
    xp = np.concatenate([xc, np.repeat(xc[-1:], pad, axis=0)]) if pad else xc
    b1 = xp.reshape(nb, blk, -1).mean(axis=1)
    b2 = (xp * xp).reshape(nb, blk, -1).mean(axis=1)
    wb = max(2, int(round(w / blk)))
    m1 = uniform_filter1d(b1, wb, axis=0, mode="nearest")
    m2 = uniform_filter1d(b2, wb, axis=0, mode="nearest")
    return np.repeat(np.maximum(m2 - m1 * m1, 0.0), blk, axis=0)[:n]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _direction(acc: np.ndarray) -> np.ndarray:
    """Mean direction of each triad: acc (n, 3*S) -> (S, 3) unit vectors."""
    m = acc.mean(axis=0).reshape(-1, 3)
    return m / np.linalg.norm(m, axis=1, keepdims=True)


def _angle_deg(u: np.ndarray, v: np.ndarray) -> float:
    """Largest angle between corresponding rows (the sensor that moved most)."""
    c = np.clip(np.sum(u * v, axis=1), -1.0, 1.0)
    return float(np.degrees(np.arccos(c)).max())


def still_baseline(t: np.ndarray, acc: np.ndarray, gyro: np.ndarray | None = None,
                   params: StaticParams | None = None) -> list[np.ndarray]:
    """Per-column variances of the initial still period (accel, then gyro when given): the detector's reference."""
    p = params or StaticParams()
    t = np.asarray(t, dtype=float)
    dt = float(np.median(np.diff(t)))
    if not dt > 0:
        raise CalibrationError("timestamps are not increasing")
    fs = 1.0 / dt
    n_init = int(round(p.init_s * fs))
    if n_init < 20 or n_init > len(t):
        raise CalibrationError(f"session shorter than the initial still period ({p.init_s} s at {fs:.0f} Hz)")
    w = max(3, int(round(p.window_s * fs)))
    out = []
    for x in [np.asarray(acc, float)] + ([np.asarray(gyro, float)] if gyro is not None else []):
        base = x[:n_init].var(axis=0)
        # quantised data can have (almost) zero variance on an axis: floor at a quarter LSB^2
        base = np.maximum(base, 0.25)  if np.all(np.abs(x[:n_init] - np.rint(x[:n_init])) < 1e-9) \
            else np.maximum(base, 1e-18)
        mv = _moving_var(x[:n_init], min(w, n_init // 2))
        # still: the whole period varies no more than its windows do (a turn or drift raises the total variance)
        if np.any(base > p.k * np.maximum(np.median(mv, axis=0), 0.25 * base.min())) or \
                np.any(mv.max(axis=0) > 4 * p.k * base):
            raise CalibrationError(
                f"the first {p.init_s:g} s are not still: start the session with the unit at rest "
                f"(the still threshold is derived from that period)")
        out.append(base)
    return out


def detect_static(t: np.ndarray, acc: np.ndarray, gyro: np.ndarray | None = None,
                  params: StaticParams | None = None, baseline: list[np.ndarray] | None = None
                  ) -> list[StaticInterval]:
    """Find still intervals. `acc` (n, 3*S): the accelerometer triads of all S sensors side by side, in any unit
    (counts or m/s^2); `gyro` optional (n, 3*S). A sample is still only when every sensor is still.

    Returns every candidate pose, accepted or not; rejected ones carry the reason (too short, creeping).
    Raises CalibrationError when the initial still period is missing or not still.
    """
    p = params or StaticParams()
    t = np.asarray(t, dtype=float)
    acc = np.asarray(acc, dtype=float)
    if len(t) < 10:
        raise CalibrationError(f"session has only {len(t)} samples")
    dt = float(np.median(np.diff(t)))
    if not dt > 0:
        raise CalibrationError("timestamps are not increasing")
    fs = 1.0 / dt
    chans = [acc] + ([np.asarray(gyro, dtype=float)] if gyro is not None else [])
    if baseline is None:
        baseline = still_baseline(t, acc, gyro, p)
    w = max(3, int(round(p.window_s * fs)))
    still = np.ones(len(t), dtype=bool)
    for x, base in zip(chans, baseline):
        still &= np.all(_moving_var(x, w) < p.k * base, axis=1)

    # merge runs across short bumps when gravity is unchanged
    runs = [(a, b) for a, b in _runs(still)]
    merged: list[list[tuple[int, int]]] = []
    bump_n = int(round(p.bump_s * fs))
    for a, b in runs:
        if merged:
            pa, pb = merged[-1][-1]
            if a - pb <= bump_n + w and (b - a) > 2 and (pb - merged[-1][0][0]) > 2 and _angle_deg(
                    _direction(acc[merged[-1][0][0]:pb]), _direction(acc[a:b])) < p.same_pose_deg:
                merged[-1].append((a, b))
                continue
        merged.append([(a, b)])

    trim = int(round(p.trim_s * fs))
    out: list[StaticInterval] = []
    for group in merged:
        start, stop = group[0][0], group[-1][1]
        mask = np.zeros(stop - start, dtype=bool)
        for a, b in group:
            a2, b2 = a + trim, b - trim
            if b2 > a2:
                mask[a2 - start:b2 - start] = True
        n_still = int(mask.sum())
        if n_still < 3:
            continue
        iv = StaticInterval(start, stop, float(t[start]), float(t[stop - 1]), mask)
        # the hold time counts the pose's span plus what the window and the trim cut off at its ends (the unit was
        # still there too); a bridged bump does not reset it (its samples are left out)
        edges = (w + 2 * trim) * dt
        still_s = min(iv.duration + dt, n_still * dt + (len(group) - 1) * (bump_n + w) * dt) + edges
        if still_s < p.hold_s:
            iv.accepted = False
            iv.reason = f"still for {still_s:.2f} s of the {p.hold_s:g} s hold time (motion during the pose)"
        else:
            seg = acc[start:stop][mask]
            h = len(seg) // 2
            creep = _angle_deg(_direction(seg[:h]), _direction(seg[h:]))
            if creep > p.creep_deg:
                iv.accepted = False
                iv.reason = (f"gravity direction changed by {creep:.2f} deg within the pose "
                             f"(limit {p.creep_deg:g} deg): the unit moved during the pose")
        out.append(iv)
    return out
