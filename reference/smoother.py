"""Offline Rauch-Tung-Striebel smoother over the error-state EKF (SPEC.md section 10).

    res = run(t, gyro, acc, ..., record=True)      # reference.pipeline: the forward pass keeps its record
    sm = smooth(res)                               # SmoothResult: p v q bg ba and the smoothed covariance diagonal

The forward pass (the causal filter, unchanged) records per navigating sample k the nominal state after the INS step
and before the updates x_k^-, the predicted covariance P_k^- of the transition F_k (rebuilt here from the recorded
f_n, R(q_k^-) and dt, SPEC 7), and the updated covariance P_k^+; the updated nominal x_k^+ is the pipeline's output.
The filter resets its error estimate after every update, so the filtered error mean at k is zero and the backward
pass (k = N-1 ... first navigating sample) is, in error coordinates relative to x_k^+,

    e_{k+1} = d_{k+1} + (x_{k+1}^+ - x_{k+1}^-)        the smoothed error relative to the prediction at k+1
    C_k     = P_k^+ F_{k+1}^T (P_{k+1}^-)^-1
    d_k     = C_k e_{k+1}                               d_N = 0: the last sample is the filter's
    P_k^s   = P_k^+ + C_k (P_{k+1}^s - P_{k+1}^-) C_k^T
    x_k^s   = x_k^+ (+) d_k                              (position, velocity, biases added; attitude exp(dth) (x) q)

States with no variance (bias states off) are left out of the inverse. The smoothed end sample equals the causal
one by construction (d_N = 0): a smoother improves the path between the aiding instants, not the end point.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from reference._jit import njit
from reference.ekf import IBA, IBG, IP, ITH, IV, NX
from reference.ins import quat_exp, quat_mul, quat_to_rot
from reference.pipeline import (NavResult, REC_BA, REC_BG, REC_DT, REC_FN, REC_P, REC_PPOST, REC_PPRED, REC_Q,
                                REC_V, REC_VALID)

if TYPE_CHECKING:
    from reference._jit import F64


@dataclass
class SmoothResult:
    t: np.ndarray          # (K,) s
    p: np.ndarray          # (K, 3)
    v: np.ndarray          # (K, 3)
    q: np.ndarray          # (K, 4)
    bg: np.ndarray         # (K, 3)
    ba: np.ndarray         # (K, 3)
    P_diag: np.ndarray     # (K, 15) smoothed covariance diagonal (the filter's where nothing was smoothed)
    stance: np.ndarray     # (K,) the causal filter's stance flags (the path points are the same instants)
    n_smoothed: int        # samples the backward pass visited


class SmootherError(ValueError):
    """A result without the forward record (run with record=True)."""


@njit
def transition(q: F64, f_n: F64, dt: float) -> F64:
    """F = I + A dt of the predict step (SPEC 7) at the recorded nominal attitude and specific force."""
    F = np.eye(NX)
    R = quat_to_rot(q)
    for i in range(3):
        F[IP + i, IV + i] = dt
        for j in range(3):
            F[IV + i, IBA + j] = -dt * R[i, j]
            F[ITH + i, IBG + j] = -dt * R[i, j]
    F[IV + 0, ITH + 1] = dt * f_n[2]
    F[IV + 0, ITH + 2] = -dt * f_n[1]
    F[IV + 1, ITH + 0] = -dt * f_n[2]
    F[IV + 1, ITH + 2] = dt * f_n[0]
    F[IV + 2, ITH + 0] = dt * f_n[1]
    F[IV + 2, ITH + 1] = -dt * f_n[0]
    return F


@njit
def quat_log(q: F64) -> F64:
    """Rotation vector of a unit quaternion (the shorter way round)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    s = np.sqrt(x * x + y * y + z * z)
    out = np.zeros(3)
    if s < 1e-12:
        out[0], out[1], out[2] = 2 * x, 2 * y, 2 * z
        return out
    a = 2.0 * np.arctan2(s, w) / s
    out[0], out[1], out[2] = a * x, a * y, a * z
    return out


@njit
def _gain(Ppost: F64, F: F64, Ppred: F64) -> F64:
    """C = P^+ F^T (P^-)^-1 over the states with variance (scaled to unit diagonal for conditioning)."""
    d = np.zeros(NX)
    idx = np.zeros(NX, np.int64)
    m = 0
    for i in range(NX):
        if Ppred[i, i] > 1e-30:
            idx[m] = i
            d[m] = np.sqrt(Ppred[i, i])
            m += 1
    A = np.empty((m, m))
    for a in range(m):
        for b in range(m):
            A[a, b] = Ppred[idx[a], idx[b]] / (d[a] * d[b])
    FP = F @ Ppost                       # (P^+ F^T)^T
    B = np.empty((m, NX))
    for a in range(m):
        for c in range(NX):
            B[a, c] = FP[idx[a], c] / d[a]
    X = np.linalg.solve(A, B)            # = D (P^-)^-1 F P^+ restricted
    C = np.zeros((NX, NX))
    for a in range(m):
        for c in range(NX):
            C[c, idx[a]] = X[a, c] / d[a]
    return C


@njit
def _backward(rec: F64, pf: F64, vf: F64, qf: F64, bgf: F64, baf: F64, p: F64, v: F64, q: F64, bg: F64, ba: F64,
              Pd_out: F64, n_first: int) -> int:
    """The backward pass: pf..baf the filtered track (read), p..ba its copy smoothed in place."""
    K = rec.shape[0]
    dlt = np.zeros(NX)
    Ps = rec[K - 1, REC_PPOST:REC_PPOST + NX * NX].copy().reshape((NX, NX))
    e = np.zeros(NX)
    visited = 0
    for k in range(K - 2, n_first - 1, -1):
        if rec[k + 1, REC_VALID] == 0 or rec[k, REC_VALID] == 0:
            continue   # held sample (no INS step, no update): the smoothed error carries over unchanged
        r1 = rec[k + 1]
        # the correction the updates at k+1 injected: x_{k+1}^+ - x_{k+1}^-
        dq = quat_mul(qf[k + 1], np.array([r1[REC_Q], -r1[REC_Q + 1], -r1[REC_Q + 2], -r1[REC_Q + 3]]))
        th = quat_log(dq)
        for i in range(3):
            e[IP + i] = dlt[IP + i] + pf[k + 1, i] - r1[REC_P + i]
            e[IV + i] = dlt[IV + i] + vf[k + 1, i] - r1[REC_V + i]
            e[ITH + i] = dlt[ITH + i] + th[i]
            e[IBG + i] = dlt[IBG + i] + bgf[k + 1, i] - r1[REC_BG + i]
            e[IBA + i] = dlt[IBA + i] + baf[k + 1, i] - r1[REC_BA + i]
        F = transition(r1[REC_Q:REC_Q + 4].copy(), r1[REC_FN:REC_FN + 3].copy(), r1[REC_DT])
        Ppost = rec[k, REC_PPOST:REC_PPOST + NX * NX].copy().reshape((NX, NX))
        Ppred = r1[REC_PPRED:REC_PPRED + NX * NX].copy().reshape((NX, NX))
        C = _gain(Ppost, F, Ppred)
        dlt = C @ e
        Ps = Ppost + C @ (Ps - Ppred) @ C.T
        # apply to sample k
        for i in range(3):
            p[k, i] += dlt[IP + i]
            v[k, i] += dlt[IV + i]
            bg[k, i] += dlt[IBG + i]
            ba[k, i] += dlt[IBA + i]
        qn = quat_mul(quat_exp(dlt[ITH:ITH + 3].copy()), q[k])
        nrm = np.sqrt(np.sum(qn * qn))
        for i in range(4):
            q[k, i] = qn[i] / nrm
        for i in range(NX):
            Pd_out[k, i] = Ps[i, i]
        visited += 1
    return visited


def smooth(res: NavResult) -> SmoothResult:
    """The RTS-smoothed track of a whole-run result that kept its forward record (record=True)."""
    if res.record is None or res.record.shape[0] != len(res.t):
        raise SmootherError("smooth() needs the forward record: run the pipeline with record=True")
    p, v, q = res.p.copy(), res.v.copy(), res.q.copy()
    bg, ba = res.bg.copy(), res.ba.copy()
    Pd = res.P_diag.copy()
    valid = np.flatnonzero(res.record[:, REC_VALID] != 0)
    n = 0
    if res.aligned and valid.size > 1:
        n = int(_backward(np.ascontiguousarray(res.record), res.p, res.v, res.q, res.bg, res.ba, p, v, q, bg, ba, Pd,
                          int(valid[0])))
    return SmoothResult(res.t, p, v, q, bg, ba, Pd, res.stance, n)


def as_result(res: NavResult, sm: SmoothResult) -> NavResult:
    """The causal result with the smoothed navigation state in place of the filtered one (same stance, status)."""
    import dataclasses
    return dataclasses.replace(res, p=sm.p, v=sm.v, q=sm.q, bg=sm.bg, ba=sm.ba, P_diag=sm.P_diag, record=None)
