"""Gyroscope calibration: bias from the still poses; scale and misalignment from the rotations between poses.

Model: w = T_g K_g (r - b_g(t)), r the raw reading, K_g = diag(k) ((rad/s) per raw unit), T_g with unit diagonal
and six free off-diagonal terms (imu_tk): it maps the gyro axes into the accelerometer's calibrated frame, so one
mounting rotation (alignment.py) serves both. b_g(t) is each still pose's mean reading, linearly interpolated in
time across the motion between two poses (tracks slow thermal drift).

Between consecutive poses k and k+1 the calibrated rate is integrated (quaternion, body-frame increments) and the
predicted gravity direction R_k^T u_k is compared with the measured u_{k+1} (both from the calibrated
accelerometer). scipy.optimize.least_squares solves for the 9 parameters.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares


NAMES = ["k_x", "k_y", "k_z", "t_xy", "t_xz", "t_yx", "t_yz", "t_zx", "t_zy"]


def gyro_matrix(p: np.ndarray) -> np.ndarray:
    k = p[0:3]
    T = np.array([[1.0, p[3], p[4]], [p[5], 1.0, p[6]], [p[7], p[8], 1.0]])
    return T * k[None, :]


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def _qexp(theta: np.ndarray) -> np.ndarray:
    ang = np.linalg.norm(theta, axis=-1, keepdims=True)
    half = 0.5 * ang
    sinc = np.where(ang > 1e-12, np.sin(half) / np.where(ang > 1e-12, ang, 1.0), 0.5)
    return np.concatenate([np.cos(half), theta * sinc], axis=-1)


def integrate_segments(incr: np.ndarray) -> np.ndarray:
    """incr (n_seg, L, 3) rotation-vector increments (zero-padded) -> (n_seg, 3, 3) total rotations R (sensor at
    the end expressed in the sensor at the start: v_start = R v_end)."""
    q = _qexp(incr)
    while q.shape[1] > 1:
        if q.shape[1] % 2:
            pad = np.zeros((q.shape[0], 1, 4))
            pad[..., 0] = 1.0
            q = np.concatenate([q, pad], axis=1)
        q = _qmul(q[:, 0::2], q[:, 1::2])
    w, x, y, z = np.moveaxis(q[:, 0], -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], axis=1)


@dataclass
class GyroFit:
    bias: np.ndarray                 # raw units, mean over poses
    bias_per_pose: np.ndarray        # (n_pose, 3) raw units
    matrix: np.ndarray | None        # 3x3 (rad/s per raw unit) into the accel frame, None if not solved
    params: np.ndarray | None        # 9 (NAMES)
    cov: np.ndarray | None
    resid_before: np.ndarray | None  # per transition: angle (rad) between predicted and measured gravity
    resid_after: np.ndarray | None
    rotations_deg: np.ndarray | None  # rotation angle of each transition
    note: str = ""
    names: list[str] = field(default_factory=lambda: list(NAMES))

    @property
    def sigma(self) -> np.ndarray | None:
        return None if self.cov is None else np.sqrt(np.diag(self.cov))


def fit_gyro(t: np.ndarray, raw: np.ndarray, poses: list, dirs: np.ndarray, nominal_scale: float | np.ndarray,
             *, min_rotation_deg: float = 20.0, scale_search: bool = False, what: str = "gyroscope") -> GyroFit:
    """poses: accepted StaticInterval list in time order; dirs: (n_pose, 3) calibrated gravity directions.
    scale_search: the nominal scale is unknown (raw counts): search a common factor over 1e-3..1e3 first."""
    raw = np.asarray(raw, dtype=float)
    t = np.asarray(t, dtype=float)
    bpp = np.array([raw[p.start:p.stop][p.mask].mean(axis=0) for p in poses])
    cnt = np.array([p.mask.sum() for p in poses], float)
    bias = (bpp * cnt[:, None]).sum(axis=0) / cnt.sum()
    nom = np.broadcast_to(np.asarray(nominal_scale, dtype=float), (3,)).copy()
    res = GyroFit(bias, bpp, None, None, None, None, None, None)

    dt = float(np.median(np.diff(t)))
    fs = 1.0 / dt
    block = max(1, int(fs // 100))      # 100 Hz increments: coning inside 10 ms is negligible for hand turns
    segs = []
    for k in range(len(poses) - 1):
        a, b = poses[k].stop, poses[k + 1].start
        if b - a < 2:
            continue
        # bias interpolated in time between the two poses' means (raw units)
        tt = t[a:b]
        w = (tt - tt[0]) / max(tt[-1] - tt[0], 1e-9)
        bseg = bpp[k][None, :] * (1 - w[:, None]) + bpp[k + 1][None, :] * w[:, None]
        dts = np.diff(t[a:b + 1])
        inc = (raw[a:b] - bseg) * dts[:, None]           # raw units x s
        n = len(inc) // block * block
        tail = inc[n:].sum(axis=0)
        inc = inc[:n].reshape(-1, block, 3).sum(axis=1)
        if len(inc) == 0:
            inc = tail[None, :]
        else:
            inc[-1] += tail
        segs.append((k, inc))
    if not segs:
        res.note = "no motion between poses: gyro scale and misalignment not estimated (bias only)"
        return res
    L = max(len(s[1]) for s in segs)
    INC = np.zeros((len(segs), L, 3))
    for i, (_, inc) in enumerate(segs):
        INC[i, :len(inc)] = inc
    u0 = np.array([dirs[k] for k, _ in segs])
    u1 = np.array([dirs[k + 1] for k, _ in segs])
    p0 = np.concatenate([nom, np.zeros(6)])
    xs = np.concatenate([np.abs(nom), np.full(6, 1.0)])

    def predict(p):
        A = gyro_matrix(p)
        R = integrate_segments(INC @ A.T)
        return np.einsum("nji,nj->ni", R, u0)          # R^T u0

    def resid(x):
        return (predict(p0 + x * xs) - u1).ravel()

    ang_before = np.arccos(np.clip(np.sum(predict(p0) * u1, axis=1), -1, 1))
    rot = np.degrees(np.arccos(np.clip(np.sum(u0 * u1, axis=1), -1, 1)))
    if np.count_nonzero(rot > min_rotation_deg) < 3:
        res.note = (f"fewer than 3 rotations larger than {min_rotation_deg:g} deg between poses: "
                    "gyro scale and misalignment not estimated (bias only)")
        return res
    # the declared scale may be unknown (raw ADC counts): a coarse 1-D search of a common scale factor first
    if scale_search:
        facs = np.exp(np.linspace(np.log(1e-3), np.log(1e3), 61))
        costs = [np.sum((predict(np.concatenate([nom * f, np.zeros(6)])) - u1) ** 2) for f in facs]
        f0 = facs[int(np.argmin(costs))]
        fine = f0 * np.exp(np.linspace(-0.12, 0.12, 25))
        costs = [np.sum((predict(np.concatenate([nom * f, np.zeros(6)])) - u1) ** 2) for f in fine]
        nom = nom * fine[int(np.argmin(costs))]
        p0 = np.concatenate([nom, np.zeros(6)])
        xs = np.concatenate([np.abs(nom), np.full(6, 1.0)])
        ang_before = np.arccos(np.clip(np.sum(predict(p0) * u1, axis=1), -1, 1))
    sol = least_squares(resid, np.zeros(9), method="lm", x_scale=1.0, xtol=1e-10, ftol=1e-10, max_nfev=400)
    p = p0 + sol.x * xs
    J = sol.jac / xs[None, :]
    r = sol.fun
    dof = max(len(r) - len(segs) - 9, 1)  # each residual vector has 2 informative components
    s2 = float(r @ r) / dof
    JTJ = J.T @ J
    if np.linalg.cond(JTJ) > 1e12:
        res.note = ("rotations between poses do not excite all gyro axes: scale and misalignment not estimated "
                    "(bias only)")
        return res
    cov = np.linalg.inv(JTJ) * s2
    ang_after = np.arccos(np.clip(np.sum(predict(p) * u1, axis=1), -1, 1))
    res.matrix = gyro_matrix(p)
    res.params = p
    res.cov = cov
    res.resid_before = ang_before
    res.resid_after = ang_after
    res.rotations_deg = rot
    return res
