"""Per-channel fusion of redundant sensors: LS/WLS, accelerometer lever-arm compensation, parity-space FDI.

SPEC.md sections 2 and 3. A channel is (H (m x 3), row -> sensor map, row variances); a measurement z is the stack of
the sensor readings in the row order of H (reference.geometry.design_matrix). `channel_step` is the per-sample block;
`fuse` loops it over a whole record (the same function)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from reference._jit import njit

if TYPE_CHECKING:
    from reference._jit import F64, I64, Bool

CH_GYRO, CH_ACC, CH_MAG = 0, 1, 2


@njit
def wls(H: F64, z: F64, wts: F64, use: Bool) -> tuple[bool, F64, float, int]:
    """Weighted LS over the rows with use[j] and finite z[j]. Returns (ok, x, T = sum w_j (z_j - h_j x)^2, rows)."""
    N = np.zeros((3, 3))
    b = np.zeros(3)
    rows = 0
    for j in range(H.shape[0]):
        if use[j] and math.isfinite(z[j]):
            rows += 1
            for a in range(3):
                b[a] += wts[j] * H[j, a] * z[j]
                for c in range(3):
                    N[a, c] += wts[j] * H[j, a] * H[j, c]
    x = np.full(3, math.nan)
    if rows < 3:
        return False, x, math.nan, rows
    A = N[1, 1] * N[2, 2] - N[1, 2] * N[2, 1]
    B = N[1, 2] * N[2, 0] - N[1, 0] * N[2, 2]
    C = N[1, 0] * N[2, 1] - N[1, 1] * N[2, 0]
    det = N[0, 0] * A + N[0, 1] * B + N[0, 2] * C
    tr = N[0, 0] + N[1, 1] + N[2, 2]
    if not (det > 1e-9 * (tr / 3.0) ** 3):  # rank < 3 (e.g. paper mode with < 3 sensors)
        return False, x, math.nan, rows
    Ni = np.empty((3, 3))
    Ni[0, 0] = A
    Ni[1, 0] = B
    Ni[2, 0] = C
    Ni[0, 1] = N[0, 2] * N[2, 1] - N[0, 1] * N[2, 2]
    Ni[1, 1] = N[0, 0] * N[2, 2] - N[0, 2] * N[2, 0]
    Ni[2, 1] = N[0, 1] * N[2, 0] - N[0, 0] * N[2, 1]
    Ni[0, 2] = N[0, 1] * N[1, 2] - N[0, 2] * N[1, 1]
    Ni[1, 2] = N[0, 2] * N[1, 0] - N[0, 0] * N[1, 2]
    Ni[2, 2] = N[0, 0] * N[1, 1] - N[0, 1] * N[1, 0]
    for a in range(3):
        x[a] = (Ni[a, 0] * b[0] + Ni[a, 1] * b[1] + Ni[a, 2] * b[2]) / det
    T = 0.0
    for j in range(H.shape[0]):
        if use[j] and math.isfinite(z[j]):
            r = z[j] - (H[j, 0] * x[0] + H[j, 1] * x[1] + H[j, 2] * x[2])
            T += wts[j] * r * r
    return True, x, T, rows


@njit
def chi2_threshold(d: int, zq: float) -> float:
    """Wilson-Hilferty chi-square quantile with d dof at the normal quantile zq (SPEC 3)."""
    c = 2.0 / (9.0 * d)
    t = 1.0 - c + zq * math.sqrt(c)
    return d * t * t * t


@njit
def lever_arm_correct(H: F64, row_r: F64, z: F64, w: F64, dw: F64) -> F64:
    """z_j - h_j . (dw x r + w x (w x r)) for the accelerometer rows (SPEC 2), returns a new array."""
    out = z.copy()
    for j in range(H.shape[0]):
        r0, r1, r2 = row_r[j, 0], row_r[j, 1], row_r[j, 2]
        # w x r
        c0 = w[1] * r2 - w[2] * r1
        c1 = w[2] * r0 - w[0] * r2
        c2 = w[0] * r1 - w[1] * r0
        # w x (w x r) + dw x r
        a0 = w[1] * c2 - w[2] * c1 + dw[1] * r2 - dw[2] * r1
        a1 = w[2] * c0 - w[0] * c2 + dw[2] * r0 - dw[0] * r2
        a2 = w[0] * c1 - w[1] * c0 + dw[0] * r1 - dw[1] * r0
        out[j] = z[j] - (H[j, 0] * a0 + H[j, 1] * a1 + H[j, 2] * a2)
    return out


@njit
def channel_step(H: F64, row_sensor: I64, sig2: F64, z: F64, drop: int, excluded: Bool, counter: I64, fdi_on: bool,
                 triad: bool, rel: float, zq: float, persist: int, x_out: F64) -> tuple[float, bool, int, int]:
    """Fuse one sample of one channel with FDI (SPEC 2-3), in place on excluded/counter (per sensor) and x_out.
    drop: bit j = row j is suspect by its sensor's stream status (SPEC 3, status_drop): left out unless the
    channel has no output without it.

    Returns (T, detected, isolated sensor or -1, number of active rows)."""
    m = H.shape[0]
    ns = excluded.shape[0]
    use = np.empty(m, dtype=np.bool_)
    for j in range(m):
        use[j] = (not excluded[row_sensor[j]]) and ((drop >> j) & 1) == 0
    w1 = 1.0 / sig2
    ok, x, T0, rows = wls(H, z, w1, use)
    if not ok and drop != 0:   # the suspect rows are all the channel has: use them
        for j in range(m):
            use[j] = not excluded[row_sensor[j]]
        ok, x, T0, rows = wls(H, z, w1, use)
    if not ok:
        for a in range(3):
            x_out[a] = math.nan
        return math.nan, False, -1, rows
    # statistic with the signal-proportional term: R'_j = R_j + (rel |x|)^2
    s2 = rel * rel * (x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    w2 = 1.0 / (sig2 + s2)
    ok2, x2, T, rows2 = wls(H, z, w2, use)
    d = rows - 3
    detected = False
    isolated = -1
    if d >= 1 and T > chi2_threshold(d, zq):
        detected = True
        if fdi_on and triad:
            nact = 0
            for i in range(ns):
                if not excluded[i]:
                    nact += 1
            if nact >= 3:
                best = math.inf
                bi = -1
                bd = 0
                use2 = np.empty(m, dtype=np.bool_)
                for i in range(ns):
                    if excluded[i]:
                        continue
                    for j in range(m):
                        use2[j] = use[j] and row_sensor[j] != i
                    oki, xi, Ti, ri = wls(H, z, w2, use2)
                    if oki and ri - 3 >= 1 and Ti < best:
                        best = Ti
                        bi = i
                        bd = ri - 3
                if bi >= 0 and best <= chi2_threshold(bd, zq):
                    isolated = bi
    if fdi_on:
        for i in range(ns):
            if i == isolated:
                counter[i] += 1
            else:
                counter[i] = 0
        if isolated >= 0:
            if counter[isolated] >= persist:
                excluded[isolated] = True
            for j in range(m):
                use[j] = use[j] and row_sensor[j] != isolated
            ok, x, T0, rows = wls(H, z, w1, use)
    for a in range(3):
        x_out[a] = x[a]
    return T, detected, isolated, rows


@njit
def _fuse_loop(H: F64, row_sensor: I64, sig2: F64, Z: F64, nsens: int, fdi_on: bool, triad: bool, rel: float,
               zq: float, persist: int, X: F64, T: F64, flags: I64) -> None:
    excluded = np.zeros(nsens, dtype=np.bool_)
    counter = np.zeros(nsens, dtype=np.int64)
    x = np.empty(3)
    for k in range(Z.shape[0]):
        t, det, iso, rows = channel_step(H, row_sensor, sig2, Z[k], 0, excluded, counter, fdi_on, triad, rel, zq,
                                         persist, x)
        X[k] = x
        T[k] = t
        f = 0
        for i in range(nsens):
            if excluded[i] or i == iso:
                f |= 1 << i
        if det:
            f |= 1 << 4
        flags[k] = f


def fuse(H: npt.ArrayLike, row_sensor: npt.ArrayLike, sigma: npt.ArrayLike, Z: npt.ArrayLike, *, fdi: bool = True,
         triad: bool = True, rel: float = 0.0, zq: float = 4.75, persist: int = 5) -> tuple[F64, F64, I64]:
    """Fuse a whole record of one channel (no lever arm). Z (K x m), sigma per row or scalar.

    Returns (X (K x 3), T (K,), flags (K,): bit i = sensor i excluded/isolated, bit 4 = fault detected)."""
    H = np.ascontiguousarray(H, dtype=float)
    Z = np.ascontiguousarray(Z, dtype=float)
    row_sensor = np.ascontiguousarray(row_sensor, dtype=np.int64)
    sig2 = np.broadcast_to(np.asarray(sigma, dtype=float) ** 2, (H.shape[0],)).copy()
    nsens = int(row_sensor.max()) + 1
    X = np.empty((Z.shape[0], 3))
    T = np.empty(Z.shape[0])
    flags = np.empty(Z.shape[0], dtype=np.int64)
    _fuse_loop(H, row_sensor, sig2, Z, nsens, bool(fdi), bool(triad), float(rel), float(zq), int(persist), X, T,
               flags)
    return X, T, flags


def parity_matrix(H: np.ndarray) -> np.ndarray:
    """V ((m-3) x m), orthonormal rows spanning the left null space of H (V H = 0), for analysis and tests."""
    u, s, vt = np.linalg.svd(H)
    return u[:, 3:].T.copy()


def parity_statistic(H: np.ndarray, R: np.ndarray, z: np.ndarray) -> float:
    """p^T (V R V^T)^-1 p with p = V z: the textbook parity test (channel_step uses the equal residual form)."""
    V = parity_matrix(H)
    p = V @ z
    return float(p @ np.linalg.solve(V @ R @ V.T, p))
