"""Error-state EKF: 15 states [dp dv dth dbg dba] (SPEC.md section 7).

Every measurement here observes one contiguous block of the state (ZUPT: dv, ARU: dbg, heading: dth_z), so an
update is described by (first index, size); K is formed, optionally constrained, applied with the Joseph form."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from reference._jit import njit
from reference.ins import quat_exp, quat_mul, quat_normalize

if TYPE_CHECKING:
    from reference._jit import F64

NX = 15
IP, IV, ITH, IBG, IBA = 0, 3, 6, 9, 12


@njit
def initial_covariance(p0_pos: float, p0_vel: float, p0_att: float, p0_yaw: float, p0_bg: float, p0_ba: float,
                       use_bg: bool, use_ba: bool) -> F64:
    P = np.zeros((NX, NX))
    for i in range(3):
        P[IP + i, IP + i] = p0_pos * p0_pos
        P[IV + i, IV + i] = p0_vel * p0_vel
        P[IBG + i, IBG + i] = p0_bg * p0_bg if use_bg else 0.0
        P[IBA + i, IBA + i] = p0_ba * p0_ba if use_ba else 0.0
    P[ITH, ITH] = p0_att * p0_att
    P[ITH + 1, ITH + 1] = p0_att * p0_att
    P[ITH + 2, ITH + 2] = p0_yaw * p0_yaw
    return P


@njit
def process_noise(dt: float, acc_psd: float, gyro_psd: float, bg_rw: float, ba_rw: float, use_bg: bool,
                  use_ba: bool) -> F64:
    """Diagonal of the discrete per-step Q."""
    q = np.zeros(NX)
    for i in range(3):
        q[IV + i] = acc_psd * acc_psd * dt
        q[ITH + i] = gyro_psd * gyro_psd * dt
        q[IBG + i] = bg_rw * bg_rw * dt if use_bg else 0.0
        q[IBA + i] = ba_rw * ba_rw * dt if use_ba else 0.0
    return q


@njit
def predict(P: F64, R: F64, f_n: F64, dt: float, qdiag: F64) -> None:
    """P = F P F^T + Q with F = I + A dt (SPEC 7), in place; exploits the block structure of A."""
    # F = I + dt*A ; compute FP = F P
    FP = P.copy()
    for c in range(NX):
        for i in range(3):
            # dp row: + dt * dv
            FP[IP + i, c] += dt * P[IV + i, c]
            # dv row: -dt [f_n x] dth  - dt R dba
            s = 0.0
            # [f x] rows: [0,-f2,f1],[f2,0,-f0],[-f1,f0,0]
            if i == 0:
                s = -f_n[2] * P[ITH + 1, c] + f_n[1] * P[ITH + 2, c]
            elif i == 1:
                s = f_n[2] * P[ITH, c] - f_n[0] * P[ITH + 2, c]
            else:
                s = -f_n[1] * P[ITH, c] + f_n[0] * P[ITH + 1, c]
            s2 = R[i, 0] * P[IBA, c] + R[i, 1] * P[IBA + 1, c] + R[i, 2] * P[IBA + 2, c]
            FP[IV + i, c] += dt * (-s - s2)
            s3 = R[i, 0] * P[IBG, c] + R[i, 1] * P[IBG + 1, c] + R[i, 2] * P[IBG + 2, c]
            FP[ITH + i, c] -= dt * s3
    # P = FP F^T: same row operations applied to the columns of FP
    Pn = FP.copy()
    for r in range(NX):
        for i in range(3):
            Pn[r, IP + i] += dt * FP[r, IV + i]
            if i == 0:
                s = -f_n[2] * FP[r, ITH + 1] + f_n[1] * FP[r, ITH + 2]
            elif i == 1:
                s = f_n[2] * FP[r, ITH] - f_n[0] * FP[r, ITH + 2]
            else:
                s = -f_n[1] * FP[r, ITH] + f_n[0] * FP[r, ITH + 1]
            s2 = R[i, 0] * FP[r, IBA] + R[i, 1] * FP[r, IBA + 1] + R[i, 2] * FP[r, IBA + 2]
            Pn[r, IV + i] += dt * (-s - s2)
            s3 = R[i, 0] * FP[r, IBG] + R[i, 1] * FP[r, IBG + 1] + R[i, 2] * FP[r, IBG + 2]
            Pn[r, ITH + i] -= dt * s3
    for r in range(NX):
        Pn[r, r] += qdiag[r]
    for r in range(NX):
        for c in range(r, NX):
            s = 0.5 * (Pn[r, c] + Pn[c, r])
            P[r, c] = s
            P[c, r] = s


@njit
def inv_small(S: F64) -> F64:
    """Inverse of a 1x1 or 3x3 (symmetric positive definite) matrix."""
    m = S.shape[0]
    out = np.empty((m, m))
    if m == 1:
        out[0, 0] = 1.0 / S[0, 0]
        return out
    a, b, c = S[0, 0], S[0, 1], S[0, 2]
    d, e, f = S[1, 0], S[1, 1], S[1, 2]
    g, h, i = S[2, 0], S[2, 1], S[2, 2]
    A = e * i - f * h
    B = -(d * i - f * g)
    C = d * h - e * g
    det = a * A + b * B + c * C
    out[0, 0] = A / det
    out[1, 0] = B / det
    out[2, 0] = C / det
    out[0, 1] = -(b * i - c * h) / det
    out[1, 1] = (a * i - c * g) / det
    out[2, 1] = -(a * h - b * g) / det
    out[0, 2] = (b * f - c * e) / det
    out[1, 2] = -(a * f - c * d) / det
    out[2, 2] = (a * e - b * d) / det
    return out


@njit
def gain(P: F64, i0: int, m: int, rvar: float) -> tuple[F64, F64]:
    """K = P H^T (H P H^T + R)^-1 for H selecting states i0..i0+m-1, R = rvar I. Returns (K (15 x m), S)."""
    S = np.empty((m, m))
    for a in range(m):
        for b in range(m):
            S[a, b] = P[i0 + a, i0 + b] + (rvar if a == b else 0.0)
    Si = inv_small(S)
    K = np.zeros((NX, m))
    for r in range(NX):
        for b in range(m):
            s = 0.0
            for a in range(m):
                s += P[r, i0 + a] * Si[a, b]
            K[r, b] = s
    return K, S


@njit
def joseph(P: F64, K: F64, i0: int, m: int, rvar: float) -> None:
    """P = (I - K H) P (I - K H)^T + K R K^T in place (valid for any K), then symmetrised."""
    # AP = P - K (H P),  H P = rows i0.. of P
    AP = P.copy()
    for r in range(NX):
        for c in range(NX):
            s = 0.0
            for a in range(m):
                s += K[r, a] * P[i0 + a, c]
            AP[r, c] -= s
    # Pn = AP A^T + K R K^T = AP - (AP H^T) K^T + rvar K K^T
    for r in range(NX):
        for c in range(NX):
            s = 0.0
            for a in range(m):
                s += (rvar * K[r, a] - AP[r, i0 + a]) * K[c, a]
            P[r, c] = AP[r, c] + s
    for r in range(NX):
        for c in range(r + 1, NX):
            s = 0.5 * (P[r, c] + P[c, r])
            P[r, c] = s
            P[c, r] = s


@njit
def lock_gains(K: F64, R: F64, mode: int) -> None:
    """ZUPT gain constraints (SPEC 7.1), mode bits: 1 = no gain on dth_z and on the yaw-rate component
    u = R^T e_z of dbg; 2 = no gain on dbg at all (the gyro bias is then observed by the ARU only)."""
    m = K.shape[1]
    u0, u1, u2 = R[2, 0], R[2, 1], R[2, 2]
    for a in range(m):
        if mode & 1:
            K[ITH + 2, a] = 0.0
            d = u0 * K[IBG, a] + u1 * K[IBG + 1, a] + u2 * K[IBG + 2, a]
            K[IBG, a] -= d * u0
            K[IBG + 1, a] -= d * u1
            K[IBG + 2, a] -= d * u2
        if mode & 2:
            K[IBG, a] = 0.0
            K[IBG + 1, a] = 0.0
            K[IBG + 2, a] = 0.0


@njit
def inject(dx: F64, q: F64, v: F64, p: F64, bg: F64, ba: F64) -> None:
    """Inject the error estimate into the nominal state (SPEC 7.4); the caller drops dx afterwards."""
    for i in range(3):
        p[i] += dx[IP + i]
        v[i] += dx[IV + i]
        bg[i] += dx[IBG + i]
        ba[i] += dx[IBA + i]
    dq = quat_exp(dx[ITH:ITH + 3].copy())
    qn = quat_mul(dq, q)
    quat_normalize(qn)
    for i in range(4):
        q[i] = qn[i]


@njit
def update_block(P: F64, i0: int, m: int, rvar: float, y: F64, q: F64, v: F64, p: F64, bg: F64, ba: F64,
                 lock_mode: int, R: F64) -> float:
    """One measurement update observing states i0..i0+m-1 with residual y; Joseph form; inject. Returns NIS."""
    K, S = gain(P, i0, m, rvar)
    if lock_mode != 0:
        lock_gains(K, R, lock_mode)
    Si = inv_small(S)
    nis = 0.0
    for a in range(m):
        for b in range(m):
            nis += y[a] * Si[a, b] * y[b]
    dx = np.zeros(NX)
    for r in range(NX):
        s = 0.0
        for a in range(m):
            s += K[r, a] * y[a]
        dx[r] = s
    joseph(P, K, i0, m, rvar)
    inject(dx, q, v, p, bg, ba)
    return nis
