"""A solved session against its truth: estimation errors per parameter class and their Cramer-Rao bounds.

truth_errors(res, truth, sensors_meta) compares a calibration.session.SolveResult with a truth in
bench.synth.calibration's format (meta["calibration_truth"]: the estimators' parameterisation per sensor, the
noise, gravity): accelerometer bias / scale / non-orthogonality against accel_crb (per sensor, attitudes unknown),
the mounting rotations against mounting_crb (below), the gyroscope and the magnetometer against truth.
`pyranav bench calibration` (calibration.benchmark) and the HIL calibration round trip (hil.roundtrip) use it.

mounting_crb: the bound of the array alignment. Per sensor i and pose k the mean raw reading is
    m_ik = C_i^-1 g R_i^T v_k + b_i + e_ik,   e_ik ~ N(0, diag(var_i) / n_k),
R_i = exp([eps_i]x) R_i0 the calibrated frame -> body (eps_i a small body-frame rotation), v_k the body-frame up
direction of pose k (two tangent angles each). Unknowns: every sensor's 9 accelerometer parameters (C_i through
calibration.accel's parameterisation, b_i) and eps_i, and every pose's attitude (shared by the sensors). One common
rotation of all sensors (with the poses) leaves every m_ik unchanged: only eps_i - mean(eps) is observable, which
is the solver's reference-frame convention (mean mounting error zero). The bound of eps_i - mean(eps) is
A F^+ A^T (F the Fisher information J^T W J with the analytic Jacobian, F^+ its pseudo-inverse; A the centring):
invariant to the unobservable direction.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from calibration.accel import G0, accel_crb, dmatrix, params_from_matrix


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _tangent(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e1 = np.cross(v, [1.0, 0, 0] if abs(v[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(v, e1)


def mounting_crb(C: np.ndarray, R: np.ndarray, up_body: np.ndarray, counts: np.ndarray, noise_v: np.ndarray,
                 model: str = "imutk", gravity: float = G0) -> np.ndarray:
    """(S, 3) 1-sigma bound of each sensor's mounting rotation (body-frame rotation vector, rad) relative to the
    array's mean, from C (S,3,3) the accelerometer matrices (a = C (r - b)), R (S,3,3) the calibrated frames ->
    body, up_body (n,3) the poses' body-frame up directions, counts (n,) samples per pose, noise_v (S,3) the
    per-sample raw variance (counts^2)."""
    S, n = len(C), len(up_body)
    npar = 12 * S + 2 * n
    J = np.zeros((3 * S * n, npar))
    w = np.zeros(3 * S * n)
    for i in range(S):
        p6 = params_from_matrix(model, C[i])
        dC = dmatrix(model, p6)
        Ci = np.linalg.inv(C[i])
        for k, v in enumerate(np.asarray(up_body, float)):
            v = v / np.linalg.norm(v)
            rows = slice(3 * (i * n + k), 3 * (i * n + k) + 3)
            a = gravity * R[i].T @ v
            J[rows, 12 * i:12 * i + 3] = np.eye(3)
            for j in range(6):
                J[rows, 12 * i + 3 + j] = -Ci @ dC[j] @ Ci @ a
            J[rows, 12 * i + 9:12 * i + 12] = gravity * Ci @ R[i].T @ _skew(v)
            e1, e2 = _tangent(v)
            J[rows, 12 * S + 2 * k] = gravity * Ci @ R[i].T @ e1
            J[rows, 12 * S + 2 * k + 1] = gravity * Ci @ R[i].T @ e2
            w[rows] = counts[k] / np.asarray(noise_v[i], float)
    F = J.T @ (J * w[:, None])
    cov = np.linalg.pinv(F, rcond=1e-12, hermitian=True)
    A = np.zeros((3 * S, npar))
    for i in range(S):
        for j in range(S):
            A[3 * i:3 * i + 3, 12 * j + 9:12 * j + 12] = np.eye(3) * ((1.0 if i == j else 0.0) - 1.0 / S)
    return np.sqrt(np.clip(np.diag(A @ cov @ A.T), 0.0, None)).reshape(S, 3)


def truth_frame(tr_sensors: list[dict], nominal: np.ndarray) -> np.ndarray:
    """The true calibrated frames -> body, turned by the common rotation that makes their mean mounting error
    zero (the solver's reference-frame convention): what a perfect solver would find."""
    Rt = np.array([s["est"]["mount_R"] for s in tr_sensors])
    et = Rotation.from_matrix(np.einsum("sij,skj->sik", Rt, nominal)).as_rotvec()
    G = Rotation.from_rotvec(-et.mean(axis=0)).as_matrix()
    return np.einsum("ij,sjk->sik", G, Rt)


def truth_errors(res, tr: dict, sensors_meta: list[dict]) -> dict:
    """Errors of a SolveResult against a truth (meta["calibration_truth"] format), per parameter, with the CRBs:
    lists over sensors x axes (bias_mg, scale_ppm, nonorth_mrad and crb_*; mount_mrad (angle per sensor),
    mount_err_mrad / crb_mount_mrad (per sensor and body axis); gyro and magnetometer errors)."""
    Rt = truth_frame(tr["sensors"], res.nominal)
    out = {k: [] for k in ("bias_mg", "scale_ppm", "nonorth_mrad", "crb_bias_mg", "crb_scale_ppm",
                           "crb_nonorth_mrad", "mount_mrad", "mount_err_mrad", "crb_mount_mrad", "gyro_bias_dph",
                           "gyro_scale_ppm", "gyro_misalign_mrad", "mag_hard_iron_uT")}
    counts = np.array([p.mask.sum() for p in res.poses], float)
    Cs, nvs = [], []
    for j, sr in enumerate(res.sensors):
        e = tr["sensors"][sr.index]["est"]
        cpa = 1.0 / tr["sensors"][sr.index]["accel_lsb_si"]       # true counts per m/s^2 (declared or not)
        cpg = 1.0 / tr["sensors"][sr.index]["gyro_lsb_si"]
        kt = np.array(e["accel_k"])
        bt = np.array(e["accel_bias_counts"])
        a = sr.accel
        out["bias_mg"] += ((a.bias - bt) * kt / G0 * 1e3).tolist()
        out["scale_ppm"] += ((a.params[3:6] / kt - 1) * 1e6).tolist()
        out["nonorth_mrad"] += ((a.params[6:9] - np.array(e["accel_t"])) * 1e3).tolist()
        # CRB at the truth with the true noise (counts^2 per sample)
        Ct = np.array(e["accel_C"])
        nv = np.full(3, (tr["accel_sigma_sample_mps2"] * cpa) ** 2)
        Ut = np.linalg.cholesky(Ct.T @ Ct).T     # = T K of the truth
        crb = np.sqrt(np.diag(accel_crb(Ut, bt, sr.dirs, counts, nv, "imutk", tr["gravity_mps2"])))
        out["crb_bias_mg"] += (crb[:3] * kt / G0 * 1e3).tolist()
        out["crb_scale_ppm"] += (crb[3:6] / kt * 1e6).tolist()
        out["crb_nonorth_mrad"] += (crb[6:9] * 1e3).tolist()
        Cs.append(Ut)
        nvs.append(nv)
        if res.alignment is not None:
            dR = res.alignment.rotations[j].T @ Rt[sr.index]
            out["mount_mrad"].append(float(np.linalg.norm(Rotation.from_matrix(dR).as_rotvec()) * 1e3))
            out["mount_err_mrad"] += (Rotation.from_matrix(Rt[sr.index] @ res.alignment.rotations[j].T)
                                      .as_rotvec() * 1e3).tolist()
        g = sr.gyro
        if g is not None:
            out["gyro_bias_dph"] += (((g.bias - np.array(e["gyro_bias_counts"])) / cpg)
                                     * 180 / math.pi * 3600).tolist()
            if g.matrix is not None:
                D = g.matrix @ np.linalg.inv(np.array(e["gyro_C"])) - np.eye(3)
                out["gyro_scale_ppm"] += (np.diag(D) * 1e6).tolist()
                out["gyro_misalign_mrad"] += (D[~np.eye(3, dtype=bool)] * 1e3).tolist()
        if sr.mag is not None:
            cm = sensors_meta[sr.index]["mag_counts_per_uT"]
            out["mag_hard_iron_uT"] += ((sr.mag.hard_iron - np.array(e["mag_hard_counts"])) / cm).tolist()
    if res.alignment is not None and len(res.sensors) > 1:
        crb_m = mounting_crb(np.array(Cs), Rt[[sr.index for sr in res.sensors]], res.pose_dirs_body, counts,
                             np.array(nvs), "imutk",
                             tr["gravity_mps2"])
        out["crb_mount_mrad"] = (crb_m * 1e3).ravel().tolist()
    return out


# (key in truth_errors, its CRB key, name, unit): the classes a solve is held to against its truth
CLASSES = (("bias_mg", "crb_bias_mg", "accel bias", "mg"), ("scale_ppm", "crb_scale_ppm", "accel scale", "ppm"),
           ("nonorth_mrad", "crb_nonorth_mrad", "misalignment (non-orthogonality)", "mrad"),
           ("mount_err_mrad", "crb_mount_mrad", "mounting", "mrad"))


def accuracy(res, tr: dict, sensors_meta: list[dict]) -> dict:
    """Per class (CLASSES): RMS error over sensors and axes, RMS CRB of this session, their ratio, max |error|;
    and the gyro scale / magnetometer hard-iron RMS errors (no CRB: reported, not bounded)."""
    err = truth_errors(res, tr, sensors_meta)
    out: dict = {}
    for key, crb, name, unit in CLASSES:
        e, b = np.asarray(err[key], float), np.asarray(err[crb], float)
        if e.size == 0 or b.size == 0:       # e.g. one sensor: no mounting to compare
            continue
        rms_e, rms_b = float(np.sqrt(np.mean(e ** 2))), float(np.sqrt(np.mean(b ** 2)))
        out[key] = {"name": name, "unit": unit, "rms_error": rms_e, "rms_crb": rms_b, "ratio": rms_e / rms_b,
                    "max_abs_error": float(np.max(np.abs(e)))}
    for k, src in (("gyro_scale_rms_ppm", "gyro_scale_ppm"), ("mag_hard_iron_rms_uT", "mag_hard_iron_uT")):
        v = np.asarray(err[src], float)
        out[k] = float(np.sqrt(np.mean(v ** 2))) if v.size else None
    return out
