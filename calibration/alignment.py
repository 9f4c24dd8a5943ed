"""Array alignment: each sensor's mounting rotation (calibrated sensor frame -> array body frame).

Data: the calibrated gravity direction u_ik of sensor i in pose k. All sensors see the same gravity in each pose, so
with v_k the (unknown) body-frame gravity direction of pose k, v_k = R_i u_ik for every i. Alternating solution:
v_k = normalised weighted mean of R_i u_ik over sensors; R_i = argmin sum_k |v_k - R_i u_ik|^2 (Wahba's problem,
solved by SVD). Gravity alone fixes the rotation about gravity only because the poses differ: the set of directions
must span 3-D (a degenerate pose set is refused upstream).

Reference frame convention: with unknown attitudes one common rotation of all sensors is unobservable. The array body
frame is therefore DEFINED as the nominal pyramid frame (reference.geometry / the nominal rotations given) turned by
the small rotation that makes the mean of the sensors' mounting errors zero: sum_i log(R_i R_nom_i^T) = 0. So the
fused array (the mean sensor) is the reference, with Z along the pyramid's axis and X forward as nominal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


def wahba(v: np.ndarray, u: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Rotation R minimising sum w_k |v_k - R u_k|^2 (SVD solution)."""
    w = np.ones(len(v)) if w is None else w
    B = (v * w[:, None]).T @ u
    U, _, Vt = np.linalg.svd(B)
    d = np.sign(np.linalg.det(U @ Vt))
    return U @ np.diag([1.0, 1.0, d]) @ Vt


@dataclass
class Alignment:
    rotations: np.ndarray      # (S,3,3) sensor -> body
    errors_mrad: np.ndarray    # (S,3) rotation vector of R_i R_nom_i^T (body axes), mrad
    sigma_mrad: np.ndarray     # (S,3) standard uncertainty of the mounting rotation per body axis, mrad
    resid_mrad: np.ndarray     # (S, n_pose) angle between R_i u_ik and v_k
    body_dirs: np.ndarray      # (n_pose,3) v_k
    iterations: int


def align(dirs: np.ndarray, nominal: np.ndarray, sigma_dir: np.ndarray | None = None,
          max_iter: int = 100, tol: float = 1e-12) -> Alignment:
    """dirs (S, n_pose, 3) calibrated unit gravity directions per sensor; nominal (S,3,3) sensor->body rotations;
    sigma_dir (S,) angular noise of each sensor's directions (rad), for weights."""
    S, n, _ = dirs.shape
    R = np.array(nominal, float).copy()
    w = np.ones(S) if sigma_dir is None else 1.0 / np.maximum(np.asarray(sigma_dir, float), 1e-12) ** 2
    it = 0
    v = None
    for it in range(1, max_iter + 1):
        pv = np.einsum("sij,skj->ski", R, dirs)
        v = (pv * w[:, None, None]).sum(axis=0)
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        Rn = np.array([wahba(v, dirs[i]) for i in range(S)])
        # gauge: mean mounting error zero
        for _ in range(3):
            e = Rotation.from_matrix(np.einsum("sij,skj->sik", Rn, nominal)).as_rotvec()
            G = Rotation.from_rotvec(-e.mean(axis=0)).as_matrix()
            Rn = np.einsum("ij,sjk->sik", G, Rn)
        change = np.abs(Rn - R).max()
        R = Rn
        if change < tol:
            break
    pv = np.einsum("sij,skj->ski", R, dirs)
    v = (pv * w[:, None, None]).sum(axis=0)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    resid = np.arccos(np.clip(np.sum(pv * v[None], axis=2), -1, 1))
    err = Rotation.from_matrix(np.einsum("sij,skj->sik", R, nominal)).as_rotvec()
    # uncertainty: each pose constrains the two rotation components perpendicular to v_k
    sig = np.zeros((S, 3))
    for i in range(S):
        s2 = np.mean(resid[i] ** 2) / max(1.0 - 3.0 / max(n, 4), 0.25) / 2.0  # per-component variance
        if sigma_dir is not None:
            s2 = max(s2, float(sigma_dir[i]) ** 2)
        s2 = max(s2, 1e-24)
        F = sum(np.eye(3) - np.outer(vk, vk) for vk in v) / s2
        # the common rotation is fixed by the gauge, which adds the mean sensor's uncertainty: scale (1 - 1/S)
        sig[i] = np.sqrt(np.diag(np.linalg.inv(F)) * (1.0 - 1.0 / S if S > 1 else 1.0))
    return Alignment(R, err * 1e3, sig * 1e3, resid * 1e3, v, it)
