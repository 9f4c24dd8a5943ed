"""Algebraic ellipsoid fit, shared by the accelerometer initial guess and the magnetometer hard/soft-iron fit.

Fits the quadric x^T A x + 2 b^T x + c = 0 by total least squares (smallest right singular vector of the design
matrix, on centred and scaled points for conditioning) and returns the centre and the shape matrix M with
(x - centre)^T M (x - centre) = 1. Refuses quadrics that are not ellipsoids (M not positive definite).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.errors import CalibrationError


@dataclass
class Ellipsoid:
    centre: np.ndarray      # (3,)
    shape: np.ndarray       # (3,3) symmetric positive definite M: (x-c)^T M (x-c) = 1
    rms_rel: float          # rms of (|L (x - c)| - 1) over the points, L^T L = M

    @property
    def radii(self) -> np.ndarray:
        return 1.0 / np.sqrt(np.linalg.eigvalsh(self.shape))

    def upper_factor(self) -> np.ndarray:
        """Upper-triangular R with positive diagonal and R^T R = M."""
        return np.linalg.cholesky(self.shape).T

    def sym_factor(self) -> np.ndarray:
        """Symmetric positive definite S with S S = M."""
        w, v = np.linalg.eigh(self.shape)
        return (v * np.sqrt(w)) @ v.T


def fit_ellipsoid(points: np.ndarray, what: str = "points") -> Ellipsoid:
    x = np.asarray(points, dtype=float)
    if x.ndim != 2 or x.shape[1] != 3:
        raise CalibrationError(f"{what}: expected an (n, 3) array, got shape {x.shape}")
    if len(x) < 9:
        raise CalibrationError(f"{what}: an ellipsoid fit needs at least 9 distinct orientations, got {len(x)}")
    mu = x.mean(axis=0)
    s = np.sqrt(((x - mu) ** 2).sum(axis=1).mean())
    if not s > 0:
        raise CalibrationError(f"{what}: all points are identical")
    y = (x - mu) / s
    X, Y, Z = y.T
    D = np.column_stack([X * X, Y * Y, Z * Z, 2 * X * Y, 2 * X * Z, 2 * Y * Z, 2 * X, 2 * Y, 2 * Z, np.ones_like(X)])
    _, sv, vt = np.linalg.svd(D, full_matrices=False)
    v = vt[-1]
    A = np.array([[v[0], v[3], v[4]], [v[3], v[1], v[5]], [v[4], v[5], v[2]]])
    bvec = v[6:9]
    c = v[9]
    try:
        centre_y = -np.linalg.solve(A, bvec)
    except np.linalg.LinAlgError as exc:
        raise CalibrationError(f"{what}: the points do not determine an ellipsoid (singular quadric)") from exc
    k = centre_y @ A @ centre_y - c
    M = A / k
    w = np.linalg.eigvalsh(M)
    if not np.all(w > 0):
        raise CalibrationError(
            f"{what}: the best-fitting quadric is not an ellipsoid (shape eigenvalues {np.round(w, 4).tolist()}); "
            "the orientations do not cover enough of the sphere or the data are disturbed")
    # back to the original coordinates: y = (x - mu)/s
    centre = mu + s * centre_y
    shape = M / s ** 2
    L = np.linalg.cholesky(shape).T
    r = np.linalg.norm((x - centre) @ L.T, axis=1) - 1.0
    return Ellipsoid(centre, shape, float(np.sqrt(np.mean(r ** 2))))
