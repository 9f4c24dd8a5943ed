"""Synthetic static multi-pose calibration sessions with truth (for calibration/ tests and benchmarks).

The unit is put down still in `n_poses` orientations (gravity directions spread on the sphere by a Fibonacci
lattice with a random yaw each), held `hold_s` seconds each, and turned between poses along the geodesic with a
raised-cosine speed profile over `move_s` seconds (about the array centre: each sensor also sees the centripetal and
tangential accelerations at its lever arm). The session starts with an extra `init_s` still seconds.

Per sensor, the MPU9250/AK8963 error model of reference.sensors (apply_channel) on the true sensor-frame signals
    a = M_a R_i^T f_b(+lever arm terms) + b_a + n_a,   w = M_g R_i^T w_b + b_g + n_g,   m = M_m R_i^T m_b + h + n_m
with R_i = C_nom_i dR_i (sensor -> body; dR_i a random mounting error). White noise densities are datasheet-style
(sigma = n sqrt(fs / 2)). Counts are int16 at the given full scales (saturating, STATUS_SATURATED set). Optional
temperature drift of the biases (the profile's temperature coefficients over a warm-up of +8 K).

Truth (meta["calibration_truth"], JSON): per sensor the SI error model AND the same truth expressed as the
calibration/ estimators parameterise it (raw-count bias, imu_tk T K, mounting rotation of the calibrated frame).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from bench.recording import (G0, STATUS_SATURATED, Recording, Truth, make_meta, mpu9250_sensor_meta)
from reference.geometry import pyramid
from reference.sensors import apply_channel, draw_errors

ACCEL_DENSITY_G = 300e-6          # MPU9250: 300 ug/sqrt(Hz)
GYRO_DENSITY_DPS = 0.01           # MPU9250: 0.01 deg/s/sqrt(Hz)


def fibonacci_dirs(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    phi = np.arccos(1.0 - 2.0 * i / n)
    th = math.pi * (1.0 + 5 ** 0.5) * i
    return np.column_stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)])


def _rotvec_to_matrix(v: np.ndarray) -> np.ndarray:
    """Rodrigues, vectorised: (..., 3) -> (..., 3, 3)."""
    th = np.linalg.norm(v, axis=-1)[..., None, None]
    safe = np.where(th > 1e-15, th, 1.0)
    k = v / safe[..., 0]
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    I = np.broadcast_to(np.eye(3), K.shape)
    return I + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def _matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    c = np.clip((np.trace(R) - 1) / 2, -1, 1)
    th = math.acos(c)
    if th < 1e-12:
        return np.zeros(3)
    if th > math.pi - 1e-6:
        w, V = np.linalg.eigh((R + R.T) / 2)
        return V[:, -1] * th
    return th / (2 * math.sin(th)) * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


def _attitude_for_up(d: np.ndarray, yaw: float) -> np.ndarray:
    """R_nb with R_nb^T e_z = d (body-frame 'up' direction d), then a yaw about the vertical."""
    d = d / np.linalg.norm(d)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(d, z)
    s, c = np.linalg.norm(v), float(d @ z)
    if s < 1e-12:
        R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        R = _rotvec_to_matrix(v / s * math.atan2(s, c))
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]]) @ R


def _qr_pos(C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """C = Q U, Q a rotation, U upper triangular with positive diagonal."""
    Q, U = np.linalg.qr(C)
    D = np.diag(np.sign(np.diag(U)))
    Q, U = Q @ D, D @ U
    if np.linalg.det(Q) < 0:
        raise ValueError("calibration matrix with negative determinant")
    return Q, U


def calibration_session(n_poses: int = 12, *, hold_s: float = 4.0, move_s: float = 2.0, init_s: float = 2.0,
                        rate_hz: float = 1000.0, mag_rate_hz: float | None = 100.0, n_sensors: int = 4,
                        seed: int = 0, accel_density_g: float = ACCEL_DENSITY_G,
                        gyro_density_dps: float = GYRO_DENSITY_DPS, accel_fs_g: int = 4, gyro_fs_dps: int = 500,
                        profile: str = "datasheet", mount_err_deg: float = 1.0, bias_noise: bool = False,
                        field_uT: float = 50.0, inclination_deg: float = 60.0,
                        temp_drift: bool = False, dirs: np.ndarray | None = None,
                        gravity: float = G0, unit_id: str = "synth-unit", unit_seed: int | None = None) -> Recording:
    """A Recording (int16 counts at MPU9250 scales) with meta["calibration_truth"]. `dirs` overrides the body-frame
    up directions of the poses (e.g. a degenerate set). The sensor errors are reference.sensors' `profile`
    (datasheet: +-60 mg, +-5 deg/s, +-3 % scale, +-2 % cross-axis, magnetometer +-20 uT / 5 %), the mounting errors
    `mount_err_deg` per axis (1-sigma); noise is white only unless `bias_noise` (then bias instability and random
    walk too, which a static calibration cannot separate from the bias: the CRB assumes white noise)."""
    rng = np.random.default_rng(seed)
    urng = np.random.default_rng([seed if unit_seed is None else unit_seed, 7])  # independent of the noise
    geom = pyramid(present=tuple(range(n_sensors))) if n_sensors <= 4 else None
    if geom is None:
        raise ValueError("n_sensors must be 1..4 (pyramid faces)")
    up = fibonacci_dirs(n_poses) if dirs is None else np.asarray(dirs, float)
    if dirs is None:
        # random overall orientation of the lattice so each seed sees a different pose set
        up = up @ Rotation.random(random_state=rng).as_matrix().T
    att = [_attitude_for_up(d, rng.uniform(-math.pi, math.pi)) for d in up]
    dt = 1.0 / rate_hz
    # time line: init + hold, then (move, hold) per further pose
    n_hold0 = int(round((init_s + hold_s) * rate_hz))
    n_hold = int(round(hold_s * rate_hz))
    n_move = int(round(move_s * rate_hz))
    R_list, w_list, al_list, still = [], [], [], []

    def hold(R, n):
        R_list.append(np.broadcast_to(R, (n, 3, 3)))
        w_list.append(np.zeros((n, 3)))
        al_list.append(np.zeros((n, 3)))
        still.append(np.ones(n, bool))

    hold(att[0], n_hold0)
    for k in range(1, len(att)):
        Ra, Rb = att[k - 1], att[k]
        phi = _matrix_to_rotvec(Ra.T @ Rb)               # body-frame rotation vector
        tau = (np.arange(n_move) + 1) / n_move            # 0..1
        s = tau - np.sin(2 * math.pi * tau) / (2 * math.pi)   # smooth start and stop
        sd = (1 - np.cos(2 * math.pi * tau)) / move_s
        sdd = 2 * math.pi * np.sin(2 * math.pi * tau) / move_s ** 2
        R_list.append(Ra[None] @ _rotvec_to_matrix(s[:, None] * phi[None]))
        w_list.append(sd[:, None] * phi[None])
        al_list.append(sdd[:, None] * phi[None])
        still.append(np.zeros(n_move, bool))
        hold(Rb, n_hold)
    R_nb = np.concatenate(R_list)
    w_b = np.concatenate(w_list)
    al_b = np.concatenate(al_list)
    stance = np.concatenate(still)
    n = len(R_nb)
    t = np.arange(n) * dt
    f_n = np.array([0.0, 0.0, gravity])                 # specific force at rest, ENU
    f_b = np.einsum("nji,j->ni", R_nb, f_n)
    m_n = field_uT * np.array([0.0, math.cos(math.radians(inclination_deg)), -math.sin(math.radians(inclination_deg))])
    m_b = np.einsum("nji,j->ni", R_nb, m_n)
    temp = 25.0 + (8.0 * (1 - np.exp(-t / 120.0)) if temp_drift else 0.0 * t)

    sens_meta, truth_sensors = [], []
    acc = np.zeros((n, n_sensors, 3))
    gyr = np.zeros((n, n_sensors, 3))
    sa = np.sqrt(rate_hz / 2.0) * accel_density_g * G0            # reference.sensors: sigma = white sqrt(fs/2)
    sg = np.sqrt(rate_hz / 2.0) * math.radians(gyro_density_dps)
    mag_step = max(1, int(round(rate_hz / mag_rate_hz))) if mag_rate_hz else 0
    mag_rate_hz = rate_hz / mag_step if mag_step else None      # at most the IMU rate
    mag_idx = np.arange(0, n, mag_step) if mag_step else np.zeros(0, int)
    mag = np.zeros((len(mag_idx), n_sensors, 3))
    for i in range(n_sensors):
        sid = f"s{i}"
        err = draw_errors(urng, profile, noise=True)
        dR = _rotvec_to_matrix(urng.normal(size=3) * math.radians(mount_err_deg))
        R_i = geom.C[i] @ dR
        err.accel.white = accel_density_g * G0
        err.gyro.white = math.radians(gyro_density_dps)
        if not bias_noise:
            for ch in (err.accel, err.gyro, err.mag):
                ch.bias_instability = 0.0
                ch.random_walk = 0.0
        if not temp_drift:
            err.accel.temp_coeff = np.zeros(3)
            err.gyro.temp_coeff = np.zeros(3)
        Ma, Mg, Mm = err.accel.M, err.gyro.M, err.mag.M
        ba, bg, hard = err.accel.bias, err.gyro.bias, err.mag.bias
        ka, kg = err.accel.temp_coeff, err.gyro.temp_coeff
        r = geom.r[i]
        lever = np.cross(al_b, r) + np.cross(w_b, np.cross(w_b, r))
        dT = temp - 25.0
        acc[:, i] = apply_channel((f_b + lever) @ R_i, err.accel, rate_hz, rng, temp_delta=dT)   # R_i^T (.)
        gyr[:, i] = apply_channel(w_b @ R_i, err.gyro, rate_hz, rng, temp_delta=dT)
        if len(mag_idx):
            mag[:, i] = apply_channel(m_b[mag_idx] @ R_i, err.mag, mag_rate_hz, rng)
        meta_i = mpu9250_sensor_meta(sid, accel_fs_g=accel_fs_g, gyro_fs_dps=gyro_fs_dps)
        meta_i["mag_axes"] = "sensor"
        sens_meta.append(meta_i)
        cpa, cpg, cpm = meta_i["accel_counts_per_mps2"], meta_i["gyro_counts_per_radps"], meta_i["mag_counts_per_uT"]
        # truth in the estimators' parameterisation (raw counts -> calibrated frame -> body)
        Ca = np.linalg.inv(Ma) / cpa
        Q, U = _qr_pos(Ca)
        K = np.diag(U).copy()
        T = U / K[None, :]
        truth_sensors.append({
            "id": sid,
            "accel_M": Ma.tolist(), "accel_bias_mps2": ba.tolist(), "gyro_M": Mg.tolist(),
            "gyro_bias_radps": bg.tolist(), "mount_R": R_i.tolist(), "nominal_R": geom.C[i].tolist(),
            "accel_tempco_mps2_per_C": ka.tolist(), "gyro_tempco_radps_per_C": kg.tolist(),
            "mag_hard_uT": hard.tolist(), "mag_M": Mm.tolist(),
            "est": {
                "accel_bias_counts": (ba * cpa).tolist(),
                "accel_k": K.tolist(), "accel_t": [T[0, 1], T[0, 2], T[1, 2]],
                "accel_C": Ca.tolist(),
                "mount_R": (R_i @ Q).tolist(),
                "gyro_bias_counts": (bg * cpg).tolist(),
                "gyro_C": (Q.T @ np.linalg.inv(Mg) / cpg).tolist(),
                "mag_hard_counts": (hard * cpm).tolist(),
            },
        })
    a_c, sat_a = _quantise(acc * np.array([s["accel_counts_per_mps2"] for s in sens_meta])[None, :, None])
    g_c, sat_g = _quantise(gyr * np.array([s["gyro_counts_per_radps"] for s in sens_meta])[None, :, None])
    status = (STATUS_SATURATED * (sat_a | sat_g)).astype(np.uint8)
    mq, msat = _quantise(mag * np.array([s["mag_counts_per_uT"] for s in sens_meta])[None, :, None])
    geometry = {"mode": "array", "alpha_deg": geom.alpha_deg, "azimuths_deg": list(geom.azimuth_deg),
                "lever_arms_m": geom.r.tolist(), "rotations": "nominal"}
    poses = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], stance.astype(int), [0]])))
    for a, b in zip(edges[0::2], edges[1::2]):
        poses.append([float(t[a]), float(t[b - 1])])
    meta = make_meta(source=f"synth calibration_session(n_poses={n_poses}, seed={seed})", sensors=sens_meta,
                     rate_hz=rate_hz, mag_rate_hz=mag_rate_hz, geometry=geometry, count_dtype="int16",
                     unit_id=unit_id, calibration_truth={
                         "gravity_mps2": gravity, "field_uT": field_uT, "sensors": truth_sensors,
                         "poses_s": poses, "up_dirs_body": up.tolist(),
                         "accel_sigma_sample_mps2": sa, "gyro_sigma_sample_radps": sg,
                         "temperature_C": [float(temp.min()), float(temp.max())]},
                     temperature_C=float(np.mean(temp)))
    t_us = np.rint(t * 1e6).astype(np.int64)
    q = np.array([_quat(R) for R in R_nb[:: max(1, int(rate_hz // 100))]])
    tt = t_us[:: max(1, int(rate_hz // 100))]
    truth = Truth(tt, np.zeros((len(tt), 3)), np.zeros((len(tt), 3)), q, stance[:: max(1, int(rate_hz // 100))])
    rec = Recording(t_us, np.arange(n, dtype=np.int64), a_c, g_c, status, meta,
                    mag_t_us=t_us[mag_idx] if len(mag_idx) else np.zeros(0, np.int64),
                    mag=mq if len(mag_idx) else None,
                    mag_status=(STATUS_SATURATED * msat).astype(np.uint8) if len(mag_idx) else None, truth=truth)
    return rec


def _quantise(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r = np.rint(x)
    sat = np.any((r > 32767) | (r < -32768), axis=-1)
    return np.clip(r, -32768, 32767).astype(np.int16), sat


def _quat(R: np.ndarray) -> np.ndarray:
    w = math.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2, R[2, 1] - R[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - R[0, 0] + R[1, 1] - R[2, 2])) / 2, R[0, 2] - R[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - R[0, 0] - R[1, 1] + R[2, 2])) / 2, R[1, 0] - R[0, 1])
    return np.array([w, x, y, z])
