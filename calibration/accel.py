"""Accelerometer intrinsic calibration from static poses with unknown attitudes.

Model `imutk` (Tedaldi, Pretto, Menegatti, ICRA 2014, "imu_tk"): a = T K (r - b), r the raw reading (counts or
m/s^2), b the bias (raw units), K = diag(k) the scales ((m/s^2) per raw unit), T upper-unitriangular
[[1, t01, t02], [0, 1, t12], [0, 0, 1]] the non-orthogonality (rad). The calibrated sensor frame is the one whose x
axis is the sensor's x sensitivity axis and whose y axis lies in the plane of the x and y axes (that is what the
triangular T fixes); the rotation from that frame to the array body frame is the mounting rotation (alignment.py).

Model `full`: a = S (r - b) with S symmetric positive definite: the general cross-coupling matrix up to a rotation.
Gravity magnitudes cannot see the antisymmetric (rotation) part of a full 3x3 matrix, so it is carried by the
mounting rotation; the product R_mount S is the full cross-coupling matrix in the body frame.

Cost: per pose, (|a(mean raw reading)| - g) / sigma_pose, solved with scipy.optimize.least_squares from the
algebraic ellipsoid fit (which, through its Cholesky / symmetric square root, gives both models exactly as a start).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from calibration.ellipsoid import fit_ellipsoid
from calibration.errors import CalibrationError

MODELS = ("imutk", "full")
G0 = 9.80665


def param_names(model: str) -> list[str]:
    if model == "imutk":
        return ["b_x", "b_y", "b_z", "k_x", "k_y", "k_z", "t_xy", "t_xz", "t_yz"]
    if model == "full":
        return ["b_x", "b_y", "b_z", "s_xx", "s_yy", "s_zz", "s_xy", "s_xz", "s_yz"]
    raise ValueError(f"unknown accelerometer model {model!r}; expected one of {MODELS}")


def matrix_from_params(model: str, p: np.ndarray) -> np.ndarray:
    """The 3x3 matrix C of a = C (r - b) from the 6 non-bias parameters."""
    if model == "imutk":
        k = p[0:3]
        T = np.array([[1.0, p[3], p[4]], [0.0, 1.0, p[5]], [0.0, 0.0, 1.0]])
        return T * k[None, :]
    return np.array([[p[0], p[3], p[4]], [p[3], p[1], p[5]], [p[4], p[5], p[2]]])


def params_from_matrix(model: str, C: np.ndarray) -> np.ndarray:
    if model == "imutk":
        k = np.diag(C).copy()
        T = C / k[None, :]
        return np.array([k[0], k[1], k[2], T[0, 1], T[0, 2], T[1, 2]])
    return np.array([C[0, 0], C[1, 1], C[2, 2], C[0, 1], C[0, 2], C[1, 2]])


def dmatrix(model: str, p: np.ndarray) -> list[np.ndarray]:
    """dC/dp_j for the 6 non-bias parameters (C is linear in them for both models, but imutk is bilinear)."""
    out = []
    h = 1e-7
    for j in range(6):
        d = np.zeros(6)
        d[j] = h * max(1.0, abs(p[j]))
        out.append((matrix_from_params(model, p + d) - matrix_from_params(model, p - d)) / (2 * d[j]))
    return out


@dataclass
class AccelFit:
    model: str
    bias: np.ndarray             # raw units
    matrix: np.ndarray           # C, (m/s^2) per raw unit
    params: np.ndarray           # 9: bias then the 6 matrix parameters (see param_names)
    cov: np.ndarray              # 9x9 covariance of params
    gravity: float
    pose_sigma: np.ndarray       # std of each pose's |a| from noise, m/s^2
    resid_before: np.ndarray     # |a_nominal| - g per pose (m/s^2), nominal = declared scale, no bias
    resid_after: np.ndarray      # |C (r - b)| - g per pose (m/s^2)
    chi2_dof: float
    nfev: int
    names: list[str] = field(default_factory=list)

    @property
    def sigma(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov))

    def apply(self, raw: np.ndarray) -> np.ndarray:
        return (np.asarray(raw, dtype=float) - self.bias) @ self.matrix.T

    def scale_factors(self) -> np.ndarray:
        """k (imutk) or the diagonal of S (full): (m/s^2) per raw unit."""
        return np.diag(self.matrix).copy() if self.model == "full" else self.params[3:6].copy()


def pooled_mean_cov(segments: list[np.ndarray], blocks: int = 8) -> np.ndarray:
    """Per-axis variance of one sample's contribution to a mean, pooled over poses from block means.

    Block means see correlated noise (low-pass filters) and quantisation as they are, unlike the plain sample
    variance. Returns v (3,) such that var(mean of n samples) = v / n.
    """
    acc = np.zeros(3)
    dof = 0
    for seg in segments:
        n = len(seg) // blocks * blocks
        if n < blocks * 4:
            continue
        bl = seg[:n].reshape(blocks, n // blocks, 3).mean(axis=1)
        acc += bl.var(axis=0, ddof=1) * (n // blocks) * (blocks - 1)
        dof += blocks - 1
    if dof == 0:
        raise CalibrationError("poses are too short to estimate the noise (need >= 32 samples per pose)")
    v = acc / dof
    return np.maximum(v, 1e-30)


def fit_accel(means: np.ndarray, counts: np.ndarray, noise_v: np.ndarray, *, model: str = "imutk",
              gravity: float = G0, nominal_scale: float | np.ndarray | None = 1.0,
              what: str = "accelerometer") -> AccelFit:
    """Fit the model to pose means (n,3) in raw units; counts (n,) samples per pose; noise_v from pooled_mean_cov.
    nominal_scale: the declared scale for the 'before' residuals; None (raw counts of unknown scale): the best
    common scale without bias."""
    names = param_names(model)
    means = np.asarray(means, dtype=float)
    counts = np.asarray(counts, dtype=float)
    n = len(means)
    ell = fit_ellipsoid(means, what=f"{what} pose means")
    R = ell.upper_factor() if model == "imutk" else ell.sym_factor()
    C0 = gravity * R
    p0 = np.concatenate([ell.centre, params_from_matrix(model, C0)])
    # work in relative coordinates so counts (1e4) and scales (1e-3) are equally conditioned
    bscale = 1.0 / np.abs(np.diag(C0))          # one m/s^2 in raw units, per axis
    mscale = np.abs(params_from_matrix(model, C0))
    floor = 1e-3 if model == "imutk" else 1e-3 * np.abs(np.diag(C0)).mean()
    mscale[3:] = np.maximum(mscale[3:], floor)
    xs = np.concatenate([bscale, mscale])

    def unpack(x):
        return p0 + x * xs

    def sig_pose(C, a):
        u = a / np.linalg.norm(a, axis=1, keepdims=True)
        Cu = u @ C            # rows: u^T C
        return np.sqrt(((Cu ** 2) * noise_v[None, :]).sum(axis=1) / counts)

    a_init = (means - p0[:3]) @ C0.T
    sig = sig_pose(C0, a_init)

    def resid(x):
        p = unpack(x)
        C = matrix_from_params(model, p[3:])
        a = (means - p[:3]) @ C.T
        return (np.linalg.norm(a, axis=1) - gravity) / sig

    sol = least_squares(resid, np.zeros(9), method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=2000)
    p = unpack(sol.x)
    C = matrix_from_params(model, p[3:])
    # refresh the pose weights at the solution and polish once
    a = (means - p[:3]) @ C.T
    sig = sig_pose(C, a)
    sol = least_squares(resid, sol.x, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
    p = unpack(sol.x)
    C = matrix_from_params(model, p[3:])
    if not np.all(np.isfinite(p)) or np.linalg.det(C) <= 0:
        raise CalibrationError(f"{what}: the least-squares fit diverged")
    J = sol.jac / xs[None, :]
    JTJ = J.T @ J
    if np.linalg.cond(sol.jac.T @ sol.jac) > 1e12:       # on the scaled parameters: units do not matter
        raise CalibrationError(f"{what}: the pose set does not determine all 9 parameters (degenerate)")
    cov = np.linalg.inv(JTJ)
    a = (means - p[:3]) @ C.T
    after = np.linalg.norm(a, axis=1) - gravity
    norms = np.linalg.norm(means, axis=1)
    before = (norms * np.asarray(nominal_scale, dtype=float) if nominal_scale is not None
              else norms * gravity / norms.mean()) - gravity
    dof = max(n - 9, 1)
    chi2 = float(np.sum((after / sig) ** 2) / dof)
    return AccelFit(model, p[:3].copy(), C, p, cov, gravity, sig, before, after, chi2, int(sol.nfev), names)


def accel_crb(C: np.ndarray, bias: np.ndarray, dirs: np.ndarray, counts: np.ndarray, noise_v: np.ndarray,
              model: str = "imutk", gravity: float = G0) -> np.ndarray:
    """Cramer-Rao bound (covariance, 9x9) of the model parameters with unknown attitudes.

    Measurements: each pose's mean raw reading m_k = C^-1 g u_k + b + e_k, e_k ~ N(0, diag(noise_v) / n_k).
    Unknowns: the 9 model parameters and two attitude angles per pose (u_k on the unit sphere; rotation about
    gravity does not enter). Fisher information F = J^T W J, CRB = the 9x9 block of F^-1.
    """
    p6 = params_from_matrix(model, C)
    dC = dmatrix(model, p6)
    Ci = np.linalg.inv(C)
    n = len(dirs)
    J = np.zeros((3 * n, 9 + 2 * n))
    w = np.zeros(3 * n)
    for k, u in enumerate(np.asarray(dirs, dtype=float)):
        u = u / np.linalg.norm(u)
        rows = slice(3 * k, 3 * k + 3)
        J[rows, 0:3] = np.eye(3)
        for j in range(6):
            J[rows, 3 + j] = -Ci @ dC[j] @ Ci @ (gravity * u)
        e1 = np.cross(u, [1.0, 0, 0] if abs(u[0]) < 0.9 else [0, 1.0, 0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(u, e1)
        J[rows, 9 + 2 * k] = Ci @ (gravity * e1)
        J[rows, 10 + 2 * k] = Ci @ (gravity * e2)
        w[rows] = counts[k] / noise_v
    F = J.T @ (J * w[:, None])
    return np.linalg.inv(F)[:9, :9]
