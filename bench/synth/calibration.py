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
from reference.sensors import PROFILES, apply_channel, draw_errors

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


def _turn_profile(angle: float, move_s: float, w_max: float, rate_hz: float):
    """Fraction s (0..1] of a turn of `angle` rad and its first and second time derivatives, sampled after each
    sample period. A raised-cosine speed over `move_s` (smooth start and stop, peak 2 angle / move_s); if that peak
    exceeds `w_max` (a gyro of small full scale) the speed rises over move_s / 2 to w_max, cruises, and falls again
    over move_s / 2, so the turn takes longer instead of saturating the gyro."""
    if angle <= 0 or 2 * angle / move_s <= w_max:
        n = int(round(move_s * rate_hz))
        tau = (np.arange(n) + 1) / n
        s = tau - np.sin(2 * math.pi * tau) / (2 * math.pi)
        sd = (1 - np.cos(2 * math.pi * tau)) / move_s
        sdd = 2 * math.pi * np.sin(2 * math.pi * tau) / move_s ** 2
        return s, sd, sdd
    tr = move_s / 2                                     # ramp time; each ramp turns w_max tr / 2
    tc = angle / w_max - tr                             # cruise time
    total = 2 * tr + tc
    t = (np.arange(int(round(total * rate_hz))) + 1) / rate_hz
    t[-1] = total
    up, down = t < tr, t > tr + tc
    w = np.where(up, 0.5 * w_max * (1 - np.cos(math.pi * t / tr)), w_max)
    td = t - tr - tc
    w = np.where(down, 0.5 * w_max * (1 + np.cos(math.pi * td / tr)), w)
    wd = np.where(up, 0.5 * w_max * math.pi / tr * np.sin(math.pi * t / tr), 0.0)
    wd = np.where(down, -0.5 * w_max * math.pi / tr * np.sin(math.pi * td / tr), wd)
    ang = np.where(up, 0.5 * w_max * (t - tr / math.pi * np.sin(math.pi * t / tr)), 0.5 * w_max * tr + w_max * (t - tr))
    ang = np.where(down, 0.5 * w_max * tr + w_max * tc + 0.5 * w_max * (td + tr / math.pi * np.sin(math.pi * td / tr)),
                   ang)
    return ang / angle, w / angle, wd / angle


def pose_attitudes(up: np.ndarray, rng: np.random.Generator) -> list[np.ndarray]:
    """R_nb per pose: body-frame up direction `up[k]`, then a random yaw about the vertical."""
    return [_attitude_for_up(d, rng.uniform(-math.pi, math.pi)) for d in up]


def _timeline(att: list[np.ndarray], *, hold_s: float, move_s: float, init_s: float, rate_hz: float,
              w_max: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """init + hold, then (turn, hold) per further pose: R_nb (n,3,3), body rate w_b and angular acceleration al_b
    (n,3), still flags (n,). Turns follow the geodesic between the attitudes (_turn_profile)."""
    R_list, w_list, al_list, still = [], [], [], []

    def hold(R, n):
        R_list.append(np.broadcast_to(R, (n, 3, 3)))
        w_list.append(np.zeros((n, 3)))
        al_list.append(np.zeros((n, 3)))
        still.append(np.ones(n, bool))

    hold(att[0], int(round((init_s + hold_s) * rate_hz)))
    for k in range(1, len(att)):
        Ra, Rb = att[k - 1], att[k]
        phi = _matrix_to_rotvec(Ra.T @ Rb)               # body-frame rotation vector
        s, sd, sdd = _turn_profile(float(np.linalg.norm(phi)), move_s, w_max, rate_hz)
        R_list.append(Ra[None] @ _rotvec_to_matrix(s[:, None] * phi[None]))
        w_list.append(sd[:, None] * phi[None])
        al_list.append(sdd[:, None] * phi[None])
        still.append(np.zeros(len(s), bool))
        hold(Rb, int(round(hold_s * rate_hz)))
    return np.concatenate(R_list), np.concatenate(w_list), np.concatenate(al_list), np.concatenate(still)


def _sensor_meta(sid: str, accel_fs_g: int, gyro_fs_dps: int, accel_lsb: float | None,
                 gyro_lsb: float | None) -> dict:
    """MPU9250 scales at the given full scales, or a 16-bit device of the given LSB sizes (SI units per count)."""
    m = mpu9250_sensor_meta(sid, accel_fs_g=accel_fs_g, gyro_fs_dps=gyro_fs_dps)
    m["mag_axes"] = "sensor"
    if accel_lsb is not None:
        m.update(model="16-bit IMU", accel_counts_per_mps2=1.0 / accel_lsb, accel_fs_mps2=32767 * accel_lsb)
    if gyro_lsb is not None:
        m.update(model="16-bit IMU", gyro_counts_per_radps=1.0 / gyro_lsb, gyro_fs_radps=32767 * gyro_lsb)
    return m


def _truth_sensor(sid: str, err, R_i: np.ndarray, C_nom: np.ndarray, meta_i: dict) -> dict:
    """One sensor's truth: the SI error model and the same truth as the estimators parameterise it (raw-count
    bias, imu_tk T K, mounting rotation of the calibrated frame)."""
    cpa, cpg, cpm = meta_i["accel_counts_per_mps2"], meta_i["gyro_counts_per_radps"], meta_i["mag_counts_per_uT"]
    Ma, Mg = err.accel.M, err.gyro.M
    Ca = np.linalg.inv(Ma) / cpa
    Q, U = _qr_pos(Ca)
    K = np.diag(U).copy()
    T = U / K[None, :]
    return {
        "id": sid,
        "accel_M": Ma.tolist(), "accel_bias_mps2": err.accel.bias.tolist(), "gyro_M": Mg.tolist(),
        "gyro_bias_radps": err.gyro.bias.tolist(), "mount_R": R_i.tolist(), "nominal_R": C_nom.tolist(),
        "accel_tempco_mps2_per_C": err.accel.temp_coeff.tolist(),
        "gyro_tempco_radps_per_C": err.gyro.temp_coeff.tolist(),
        "mag_hard_uT": err.mag.bias.tolist(), "mag_M": err.mag.M.tolist(),
        "accel_lsb_si": 1.0 / cpa, "gyro_lsb_si": 1.0 / cpg,
        "est": {
            "accel_bias_counts": (err.accel.bias * cpa).tolist(),
            "accel_k": K.tolist(), "accel_t": [T[0, 1], T[0, 2], T[1, 2]],
            "accel_C": Ca.tolist(),
            "mount_R": (R_i @ Q).tolist(),
            "gyro_bias_counts": (err.gyro.bias * cpg).tolist(),
            "gyro_C": (Q.T @ np.linalg.inv(Mg) / cpg).tolist(),
            "mag_hard_counts": (err.mag.bias * cpm).tolist(),
        },
    }


def _draw_sensor(urng: np.random.Generator, profile: str, mount_err_deg: float, accel_density_g: float,
                 gyro_density_dps: float, bias_noise: bool, temp_drift: bool):
    """One sensor's error model and its mounting error rotation."""
    err = draw_errors(urng, profile, noise=True)
    dR = _rotvec_to_matrix(urng.normal(size=3) * math.radians(mount_err_deg))
    err.accel.white = accel_density_g * G0
    err.gyro.white = math.radians(gyro_density_dps)
    if not bias_noise:
        for ch in (err.accel, err.gyro, err.mag):
            ch.bias_instability = 0.0
            ch.random_walk = 0.0
    if not temp_drift:
        err.accel.temp_coeff = np.zeros(3)
        err.gyro.temp_coeff = np.zeros(3)
    return err, dR


def calibration_session(n_poses: int = 12, *, hold_s: float = 4.0, move_s: float = 2.0, init_s: float = 2.0,
                        rate_hz: float = 1000.0, mag_rate_hz: float | None = 100.0, n_sensors: int = 4,
                        seed: int = 0, accel_density_g: float = ACCEL_DENSITY_G,
                        gyro_density_dps: float = GYRO_DENSITY_DPS, accel_fs_g: int = 4, gyro_fs_dps: int = 500,
                        profile: str = "datasheet", mount_err_deg: float = 1.0, bias_noise: bool = False,
                        field_uT: float = 50.0, inclination_deg: float = 60.0,
                        temp_drift: bool = False, dirs: np.ndarray | None = None,
                        attitudes: list[np.ndarray] | None = None,
                        accel_lsb: float | None = None, gyro_lsb: float | None = None, declare_scales: bool = True,
                        gravity: float = G0, unit_id: str = "synth-unit", unit_seed: int | None = None) -> Recording:
    """A Recording (int16 counts) with meta["calibration_truth"].

    Scales: an MPU9250 at accel_fs_g / gyro_fs_dps, or any 16-bit device with `accel_lsb` (m/s^2 per count) /
    `gyro_lsb` (rad/s per count); turns are slowed so the gyro does not saturate.
    `declare_scales=False` writes raw counts of undeclared scale (the meta says 1 count per SI unit, like a raw
    ADC CSV; the true LSB sizes are in the truth as accel_lsb_si / gyro_lsb_si).
    Poses: `dirs` overrides the body-frame up directions (e.g. a degenerate set), `attitudes` the whole R_nb of
    each pose (e.g. turns about chosen axes only). The sensor errors are reference.sensors' `profile` (datasheet:
    +-60 mg, +-5 deg/s, +-3 % scale, +-2 % cross-axis, magnetometer +-20 uT / 5 %), the mounting errors
    `mount_err_deg` per axis (1-sigma); noise is white only unless `bias_noise` (then bias instability and random
    walk too, which a static calibration cannot separate from the bias: the CRB assumes white noise)."""
    rng = np.random.default_rng(seed)
    urng = np.random.default_rng([seed if unit_seed is None else unit_seed, 7])  # independent of the noise
    if not 1 <= n_sensors <= 4:
        raise ValueError("n_sensors must be 1..4 (pyramid faces)")
    geom = pyramid(present=tuple(range(n_sensors)))
    if attitudes is not None:
        att = [np.asarray(R, float) for R in attitudes]
        up = np.array([R[2] for R in att])                 # R_nb^T e_z
    else:
        up = fibonacci_dirs(n_poses) if dirs is None else np.asarray(dirs, float)
        if dirs is None:
            # random overall orientation of the lattice so each seed sees a different pose set
            up = up @ Rotation.random(random_state=rng).as_matrix().T
        att = pose_attitudes(up, rng)
    metas = [_sensor_meta(f"s{i}", accel_fs_g, gyro_fs_dps, accel_lsb, gyro_lsb) for i in range(n_sensors)]
    # turn rates the gyro can measure: full scale less the profile's largest bias and 5 sigma noise, through
    # scale and cross-axis errors
    sg = np.sqrt(rate_hz / 2.0) * math.radians(gyro_density_dps)
    fs_g = metas[0]["gyro_fs_radps"]
    b_max, sc, cr = PROFILES[profile]["gyro"][:3] if profile in PROFILES else (0.0, 0.0, 0.0)
    w_max = max((fs_g - b_max - 5 * sg) / (1 + sc + 2 * cr + 0.01), 0.1 * fs_g)
    R_nb, w_b, al_b, stance = _timeline(att, hold_s=hold_s, move_s=move_s, init_s=init_s, rate_hz=rate_hz,
                                        w_max=w_max)
    n = len(R_nb)
    t = np.arange(n) / rate_hz
    f_b = np.einsum("nji,j->ni", R_nb, np.array([0.0, 0.0, gravity]))     # specific force at rest, ENU
    m_n = field_uT * np.array([0.0, math.cos(math.radians(inclination_deg)), -math.sin(math.radians(inclination_deg))])
    m_b = np.einsum("nji,j->ni", R_nb, m_n)
    temp = 25.0 + (8.0 * (1 - np.exp(-t / 120.0)) if temp_drift else 0.0 * t)
    mag_step = max(1, int(round(rate_hz / mag_rate_hz))) if mag_rate_hz else 0
    mag_rate_hz = rate_hz / mag_step if mag_step else None      # at most the IMU rate
    mag_idx = np.arange(0, n, mag_step) if mag_step else np.zeros(0, int)
    acc, gyr = np.zeros((n, n_sensors, 3)), np.zeros((n, n_sensors, 3))
    mag = np.zeros((len(mag_idx), n_sensors, 3))
    truth_sensors = []
    for i in range(n_sensors):
        err, dR = _draw_sensor(urng, profile, mount_err_deg, accel_density_g, gyro_density_dps, bias_noise,
                               temp_drift)
        R_i = geom.C[i] @ dR
        r = geom.r[i]
        lever = np.cross(al_b, r) + np.cross(w_b, np.cross(w_b, r))
        acc[:, i] = apply_channel((f_b + lever) @ R_i, err.accel, rate_hz, rng, temp_delta=temp - 25.0)  # R_i^T
        gyr[:, i] = apply_channel(w_b @ R_i, err.gyro, rate_hz, rng, temp_delta=temp - 25.0)
        if len(mag_idx):
            mag[:, i] = apply_channel(m_b[mag_idx] @ R_i, err.mag, mag_rate_hz, rng)
        truth_sensors.append(_truth_sensor(f"s{i}", err, R_i, geom.C[i], metas[i]))
    scale = {k: np.array([s[k] for s in metas])[None, :, None]
             for k in ("accel_counts_per_mps2", "gyro_counts_per_radps", "mag_counts_per_uT")}
    a_c, sat_a = _quantise(acc * scale["accel_counts_per_mps2"])
    g_c, sat_g = _quantise(gyr * scale["gyro_counts_per_radps"])
    mq, msat = _quantise(mag * scale["mag_counts_per_uT"])
    if not declare_scales:
        for s in metas:
            s.update(model="raw ADC (scale undeclared)", accel_counts_per_mps2=1.0, gyro_counts_per_radps=1.0,
                     accel_fs_mps2=None, gyro_fs_radps=None)
    geometry = {"mode": "array", "alpha_deg": geom.alpha_deg, "azimuths_deg": list(geom.azimuth_deg),
                "lever_arms_m": geom.r.tolist(), "rotations": "nominal"}
    edges = np.flatnonzero(np.diff(np.concatenate([[0], stance.astype(int), [0]])))
    poses = [[float(t[a]), float(t[b - 1])] for a, b in zip(edges[0::2], edges[1::2])]
    meta = make_meta(source=f"synth calibration_session(n_poses={n_poses if attitudes is None else len(att)}, seed={seed})", sensors=metas,
                     rate_hz=rate_hz, mag_rate_hz=mag_rate_hz, geometry=geometry, count_dtype="int16",
                     unit_id=unit_id, calibration_truth={
                         "gravity_mps2": gravity, "field_uT": field_uT, "sensors": truth_sensors,
                         "poses_s": poses, "up_dirs_body": up.tolist(), "scales_declared": bool(declare_scales),
                         "accel_sigma_sample_mps2": np.sqrt(rate_hz / 2.0) * accel_density_g * G0,
                         "gyro_sigma_sample_radps": sg,
                         "temperature_C": [float(temp.min()), float(temp.max())]},
                     temperature_C=float(np.mean(temp)))
    t_us = np.rint(t * 1e6).astype(np.int64)
    dec = max(1, int(rate_hz // 100))
    truth = Truth(t_us[::dec], np.zeros((len(t_us[::dec]), 3)), np.zeros((len(t_us[::dec]), 3)),
                  np.array([_quat(R) for R in R_nb[::dec]]), stance[::dec])
    return Recording(t_us, np.arange(n, dtype=np.int64), a_c, g_c,
                     (STATUS_SATURATED * (sat_a | sat_g)).astype(np.uint8), meta,
                     mag_t_us=t_us[mag_idx] if len(mag_idx) else np.zeros(0, np.int64),
                     mag=mq if len(mag_idx) else None,
                     mag_status=(STATUS_SATURATED * msat).astype(np.uint8) if len(mag_idx) else None, truth=truth)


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
