"""Stance (zero-velocity) detectors on a causal trailing window (SPEC.md section 6).

The detector state is a ring buffer of the last W bias-corrected samples (f^, w^) plus a fill count; `detector_step`
pushes one sample and returns the statistic T of the window k-W+1..k (NaN while the window is not full)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from reference._jit import njit

if TYPE_CHECKING:
    from reference._jit import F64, I64

GLRT, MV, MAG, ARE = 0, 1, 2, 3
TYPES = {"glrt": GLRT, "mv": MV, "mag": MAG, "are": ARE}


def new_state(window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ring_f (W,3), ring_w (W,3), counters [n_pushed, head])."""
    if window < 1:
        raise ValueError(f"det.window must be >= 1, got {window}")
    return np.zeros((window, 3)), np.zeros((window, 3)), np.zeros(2, dtype=np.int64)


@njit
def detector_step(ring_f: F64, ring_w: F64, cnt: I64, f_hat: F64, w_hat: F64, dtype: int, sigma_a: float,
                  sigma_w: float, g: float) -> float:
    """Push (f^, w^) and return the test statistic of the trailing window (NaN until W samples were pushed)."""
    W: int = ring_f.shape[0]
    h = cnt[1]
    for i in range(3):
        ring_f[h, i] = f_hat[i]
        ring_w[h, i] = w_hat[i]
    cnt[1] = (h + 1) % W
    cnt[0] += 1
    if cnt[0] < W:
        return math.nan
    fm0 = 0.0
    fm1 = 0.0
    fm2 = 0.0
    for j in range(W):
        fm0 += ring_f[j, 0]
        fm1 += ring_f[j, 1]
        fm2 += ring_f[j, 2]
    fm0 /= W
    fm1 /= W
    fm2 /= W
    ia = 1.0 / (sigma_a * sigma_a)
    iw = 1.0 / (sigma_w * sigma_w)
    T: float = 0.0
    if dtype == GLRT:
        n = math.sqrt(fm0 * fm0 + fm1 * fm1 + fm2 * fm2)
        u0, u1, u2 = g * fm0 / n, g * fm1 / n, g * fm2 / n
        for j in range(W):
            d0 = ring_f[j, 0] - u0
            d1 = ring_f[j, 1] - u1
            d2 = ring_f[j, 2] - u2
            T += (d0 * d0 + d1 * d1 + d2 * d2) * ia
            T += (ring_w[j, 0] ** 2 + ring_w[j, 1] ** 2 + ring_w[j, 2] ** 2) * iw
    elif dtype == ARE:
        for j in range(W):
            T += (ring_w[j, 0] ** 2 + ring_w[j, 1] ** 2 + ring_w[j, 2] ** 2) * iw
    elif dtype == MV:
        for j in range(W):
            d0 = ring_f[j, 0] - fm0
            d1 = ring_f[j, 1] - fm1
            d2 = ring_f[j, 2] - fm2
            T += (d0 * d0 + d1 * d1 + d2 * d2) * ia
    elif dtype == MAG:
        for j in range(W):
            d = math.sqrt(ring_f[j, 0] ** 2 + ring_f[j, 1] ** 2 + ring_f[j, 2] ** 2) - g
            T += d * d * ia
    return T / W
