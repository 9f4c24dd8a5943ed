"""The reference pipeline: per-sample blocks of SPEC.md section 8 looped over a record.

    from reference.pipeline import run
    res = run(t, gyro, acc, mag, geometry, cfg)        # arrays in SI, per sensor in its own frame (K, N, 3)

`run_recording(rec, cfg)` does the same for a bench.recording.Recording (done by bench.nav_cli; reference/ itself
does no I/O). The loop (`_kernel`) is numba-compiled and calls the block functions of fusion, ins, detectors and ekf.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from reference import geometry as geo
from reference._jit import njit
from reference.config import NavConfig
from reference.detectors import detector_step
from reference.ekf import (IBG, IV, ITH, NX, initial_covariance, predict, process_noise, update_block)
from reference.fusion import channel_step, lever_arm_correct
from reference.ins import align, ins_step, level_heading, quat_to_rot, rot_to_euler

# indices into the kernel's parameter vector (from NavConfig, see _param_vector)
_PNAMES = ("gravity", "init_time_s", "init_gyro_bias", "init_use_mag", "detector_type", "detector_window",
           "detector_gamma", "detector_sigma_a", "detector_sigma_g", "ekf_sigma_acc", "ekf_sigma_gyro",
           "ekf_sigma_zupt", "ekf_init_sigma_pos", "ekf_init_sigma_vel", "ekf_init_sigma_att", "ekf_init_sigma_yaw",
           "ekf_bias_states", "ekf_sigma_acc_bias", "ekf_sigma_gyro_bias", "ekf_init_sigma_gyro_bias",
           "ekf_init_sigma_acc_bias", "ekf_zupt_yaw_lock", "ekf_aru", "ekf_sigma_aru", "mag_enable",
           "mag_sigma_heading", "mag_field_norm", "mag_reject_norm", "mag_reject_dip", "mag_gate", "mag_stance_delay",
           "lever_arm_comp", "fdi_enable", "fdi_threshold", "fdi_persist", "fdi_rel_gyro", "fdi_rel_acc",
           "fdi_rel_mag", "measurement_mode", "init_max_s", "init_row_offsets", "detector_adapt", "detector_gamma_max", "ins_order", "ekf_aru_min_still_s")
(P_G, P_INIT_T, P_INIT_BG, P_INIT_MAG, P_DTYPE, P_DWIN, P_GAMMA, P_DSA, P_DSG, P_QA, P_QG, P_ZUPT, P_P0P, P_P0V,
 P_P0A, P_P0Y, P_BIAS, P_QBA, P_QBG, P_P0BG, P_P0BA, P_YAWLOCK, P_ARU, P_SARU, P_MAG, P_SMAG, P_MNORM, P_MRN,
 P_MRD, P_MGATE, P_MDELAY, P_LEVER, P_FDI, P_ZQ, P_PERSIST, P_RELG, P_RELA, P_RELM, P_MODE, P_INIT_MAX, P_INIT_OFF, P_ADAPT, P_GMAX, P_INS_ORDER, P_ARU_MIN) = range(len(_PNAMES))

# output status bits (per sample)
ST_STANCE = 1
ST_ALIGNING = 2
ST_ZUPT = 4
ST_MAG_USED = 8
ST_MAG_REJECTED = 16


@dataclass
class NavResult:
    t: np.ndarray          # (K,) s
    p: np.ndarray          # (K,3) m, ENU
    v: np.ndarray          # (K,3) m/s
    q: np.ndarray          # (K,4) q_nb
    bg: np.ndarray         # (K,3) rad/s
    ba: np.ndarray         # (K,3) m/s^2
    stance: np.ndarray     # (K,) bool
    status: np.ndarray     # (K,) int ST_* bits
    det_T: np.ndarray      # (K,) detector statistic
    det_gamma: np.ndarray  # (K,) the threshold in force (NaN while aligning)
    P_diag: np.ndarray     # (K,15)
    w: np.ndarray          # (K,3) fused angular rate (body)
    f: np.ndarray          # (K,3) fused specific force (body)
    fdi_T: np.ndarray      # (K,3) parity statistic per channel (gyro, acc, mag)
    fault: np.ndarray      # (K,) fault mask (SPEC 3)
    n_align: int

    def euler(self) -> np.ndarray:
        """(K,3) roll, pitch, yaw (rad)."""
        out = np.empty((len(self.t), 3))
        _euler_all(self.q, out)
        return out


@njit
def _euler_all(q, out):
    for k in range(q.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = rot_to_euler(quat_to_rot(q[k]))


@njit
def _kernel(t, Zg, Za, Zm, H, row_sensor, row_r, sg2, sa2, sm2, nsens, prm, rate,
            o_p, o_v, o_q, o_bg, o_ba, o_status, o_detT, o_P, o_w, o_f, o_fdiT, o_fault, o_gamma):
    K = t.shape[0]
    triad = prm[P_MODE] == 0
    fdi_on = prm[P_FDI] != 0
    zq = prm[P_ZQ]
    persist = int(prm[P_PERSIST])
    g = prm[P_G]
    use_bg = (int(prm[P_BIAS]) & 1) != 0
    use_ba = (int(prm[P_BIAS]) & 2) != 0
    na = max(1, int(round(prm[P_INIT_T] * rate)))
    na_max = max(na, int(round(prm[P_INIT_MAX] * rate)))
    aligning = True
    just_aligned = False
    Ta_ = math.nan
    n_align = 0
    use_off = prm[P_INIT_OFF] != 0
    off_g = np.zeros(H.shape[0])
    off_a = np.zeros(H.shape[0])
    szg = np.zeros(H.shape[0])
    sza = np.zeros(H.shape[0])
    off_m = np.zeros(H.shape[0])
    szm = np.zeros(H.shape[0])
    snm = np.zeros(H.shape[0])
    W = int(prm[P_DWIN])
    # fusion state
    excl = np.zeros((3, nsens), dtype=np.bool_)
    cnt = np.zeros((3, nsens), dtype=np.int64)
    w = np.empty(3)
    w_prev = np.full(3, math.nan)
    dw = np.zeros(3)
    f = np.empty(3)
    m = np.empty(3)
    # nav state
    q = np.array([1.0, 0.0, 0.0, 0.0])
    v = np.zeros(3)
    p = np.zeros(3)
    bg = np.zeros(3)
    ba = np.zeros(3)
    f_n = np.zeros(3)
    what = np.zeros(3)
    what_prev = np.full(3, math.nan)
    fhat = np.zeros(3)
    P = np.zeros((NX, NX))
    qd = process_noise(1.0 / rate, prm[P_QA], prm[P_QG], prm[P_QBG], prm[P_QBA], use_bg, use_ba)
    # alignment accumulators
    sf = np.zeros(3)
    sw = np.zeros(3)
    sm = np.zeros(3)
    nf = 0
    nm = 0
    mag_ref_norm = math.nan
    mag_ref_dip = math.nan
    # detector ring
    ring_f = np.zeros((W, 3))
    ring_w = np.zeros((W, 3))
    dcnt = np.zeros(2, dtype=np.int64)
    stance_run = 0
    mag_done = False
    in_low = False
    run_min = math.inf
    prev_min = math.nan
    y3 = np.zeros(3)
    y1 = np.zeros(1)
    for k in range(K):
        dt = (t[k] - t[k - 1]) if k > 0 else 1.0 / rate
        # ---- 1. fusion
        fault = 0
        zg = Zg[k]
        zar = Za[k]
        zm = Zm[k]
        if use_off and not aligning:
            zg = Zg[k] - off_g
            zar = Za[k] - off_a
            zm = Zm[k] - off_m
        fdi_k = fdi_on and not aligning
        Tg, detg, isog, rg = channel_step(H, row_sensor, sg2, zg, excl[0], cnt[0], fdi_k, triad, prm[P_RELG],
                                          zq, persist, w)
        if math.isfinite(w[0]) and math.isfinite(w_prev[0]):
            for i in range(3):
                dw[i] = (w[i] - w_prev[i]) / dt
        else:
            for i in range(3):
                dw[i] = 0.0
        za = zar
        if prm[P_LEVER] != 0 and math.isfinite(w[0]):
            za = lever_arm_correct(H, row_r, zar, w, dw)
        Ta, deta, isoa, ra = channel_step(H, row_sensor, sa2, za, excl[1], cnt[1], fdi_k, triad, prm[P_RELA],
                                          zq, persist, f)
        Tm, detm, isom, rm = channel_step(H, row_sensor, sm2, zm, excl[2], cnt[2], fdi_k, triad, prm[P_RELM],
                                          zq, persist, m)
        for i in range(3):
            w_prev[i] = w[i]
        isos = (isog, isoa, isom)
        dets = (detg, deta, detm)
        for c in range(3):
            for i in range(nsens):
                if excl[c, i] or isos[c] == i:
                    fault |= 1 << (4 * c + i)
            if dets[c]:
                fault |= 1 << (12 + c)
        o_fdiT[k, 0] = Tg
        o_fdiT[k, 1] = Ta
        o_fdiT[k, 2] = Tm
        o_fault[k] = fault
        for i in range(3):
            o_w[k, i] = w[i]
            o_f[k, i] = f[i]
        status = 0
        if aligning:
            # ---- 2. alignment: lasts at least na samples, then until the detector sees motion (or na_max)
            Ta_ = math.nan
            if math.isfinite(w[0]) and math.isfinite(f[0]):
                Ta_ = detector_step(ring_f, ring_w, dcnt, f, w, int(prm[P_DTYPE]), prm[P_DSA], prm[P_DSG], g)
            moving = math.isfinite(Ta_) and Ta_ >= prm[P_GAMMA]
            if (k >= na and moving) or k >= na_max:
                aligning = False
                just_aligned = True
                n_align = k
                fb = sf / max(nf, 1)
                wb = sw / max(nf, 1)
                mb = sm / nm if nm > 0 else np.full(3, math.nan)
                if use_off and nf > 0:
                    # still-start row offsets (SPEC 4): gyro rows' whole mean (the rate is zero), accel rows' mean
                    # WLS residual (the part of the biases the parity space sees; gravity lies in the range of H)
                    for j in range(H.shape[0]):
                        off_g[j] = szg[j] / nf
                        off_a[j] = sza[j] / nf - (H[j, 0] * fb[0] + H[j, 1] * fb[1] + H[j, 2] * fb[2])
                    for i in range(3):
                        wb[i] = 0.0
                if use_off and nm > 0:
                    # magnetometer rows: the mean residual (sensor-to-sensor hard-iron differences)
                    for j in range(H.shape[0]):
                        if snm[j] > 0:
                            off_m[j] = szm[j] / snm[j] - (H[j, 0] * mb[0] + H[j, 1] * mb[1] + H[j, 2] * mb[2])
                mag_ref_norm, mag_ref_dip = align(fb, wb, mb, prm[P_INIT_MAG] != 0, prm[P_INIT_BG] != 0, q, bg)
                if prm[P_MNORM] > 0:
                    mag_ref_norm = prm[P_MNORM]
                P[:, :] = initial_covariance(prm[P_P0P], prm[P_P0V], prm[P_P0A], prm[P_P0Y], prm[P_P0BG],
                                             prm[P_P0BA], use_bg, use_ba)
            else:
                if math.isfinite(w[0]) and math.isfinite(f[0]):
                    for i in range(3):
                        sf[i] += f[i]
                        sw[i] += w[i]
                    for j in range(H.shape[0]):
                        szg[j] += Zg[k, j] if math.isfinite(Zg[k, j]) else 0.0
                        sza[j] += Za[k, j] if math.isfinite(Za[k, j]) else 0.0
                    nf += 1
                if math.isfinite(m[0]):
                    for i in range(3):
                        sm[i] += m[i]
                    nm += 1
                    for j in range(H.shape[0]):
                        if math.isfinite(Zm[k, j]):
                            szm[j] += Zm[k, j]
                            snm[j] += 1
                status = ST_STANCE | ST_ALIGNING
                o_detT[k] = Ta_
        if aligning:
            pass
        elif not (math.isfinite(w[0]) and math.isfinite(f[0])):
            # no usable inertial sample: hold the state (the timestamps carry the gap)
            status = 0
            o_detT[k] = math.nan
        else:
            # ---- 3. INS
            for i in range(3):
                what[i] = w[i] - bg[i]
                fhat[i] = f[i] - ba[i]
            ins_step(q, v, p, what, fhat, dt, g, f_n, what_prev, int(prm[P_INS_ORDER]))
            for i in range(3):
                what_prev[i] = what[i]
            # ---- 4. detector
            if just_aligned:
                # this sample was pushed (raw) by the alignment and ended it: its statistic stands
                T = Ta_
                just_aligned = False
            else:
                T = detector_step(ring_f, ring_w, dcnt, fhat, what, int(prm[P_DTYPE]), prm[P_DSA], prm[P_DSG], g)
            o_detT[k] = T
            gam = prm[P_GAMMA]
            if prm[P_ADAPT] > 0:
                # adaptive threshold (SPEC 6): c x the minimum statistic of the previous low region, clamped
                if math.isfinite(prev_min):
                    gam = min(prm[P_GMAX], max(prm[P_GAMMA], prm[P_ADAPT] * prev_min))
                if math.isfinite(T) and T < prm[P_GMAX]:
                    in_low = True
                    run_min = min(run_min, T)
                elif in_low:
                    in_low = False
                    prev_min = run_min
                    run_min = math.inf
            o_gamma[k] = gam
            stance = (not math.isfinite(T)) or T < gam
            # ---- 5. predict
            R = quat_to_rot(q)
            qdk = qd if dt == 1.0 / rate else process_noise(dt, prm[P_QA], prm[P_QG], prm[P_QBG], prm[P_QBA],
                                                            use_bg, use_ba)
            predict(P, R, f_n, dt, qdk)
            # ---- 6. updates
            if stance:
                status |= ST_STANCE | ST_ZUPT
                stance_run += 1
                for i in range(3):
                    y3[i] = -v[i]
                update_block(P, IV, 3, prm[P_ZUPT] ** 2, y3, q, v, p, bg, ba, int(prm[P_YAWLOCK]),
                             quat_to_rot(q))
                if prm[P_ARU] != 0 and use_bg and stance_run > prm[P_ARU_MIN] * rate:
                    for i in range(3):
                        y3[i] = w[i] - bg[i]
                    update_block(P, IBG, 3, prm[P_SARU] ** 2, y3, q, v, p, bg, ba, 0, R)
                if (prm[P_MAG] != 0 and not mag_done and stance_run > prm[P_MDELAY] and math.isfinite(m[0])
                        and math.isfinite(mag_ref_norm)):
                    mag_done = True
                    R = quat_to_rot(q)
                    roll, pitch, yaw = rot_to_euler(R)
                    mn = R @ m
                    nrm = math.sqrt(mn[0] ** 2 + mn[1] ** 2 + mn[2] ** 2)
                    dip = math.atan2(-mn[2], math.sqrt(mn[0] ** 2 + mn[1] ** 2))
                    ym = level_heading(m, roll, pitch)
                    y = ym - yaw
                    while y > math.pi:
                        y -= 2 * math.pi
                    while y <= -math.pi:
                        y += 2 * math.pi
                    S = P[ITH + 2, ITH + 2] + prm[P_SMAG] ** 2
                    if (abs(nrm - mag_ref_norm) > prm[P_MRN] or abs(dip - mag_ref_dip) > prm[P_MRD]
                            or y * y / S > prm[P_MGATE]):
                        status |= ST_MAG_REJECTED
                    else:
                        y1[0] = y
                        update_block(P, ITH + 2, 1, prm[P_SMAG] ** 2, y1, q, v, p, bg, ba, 0, R)
                        status |= ST_MAG_USED
            else:
                stance_run = 0
                mag_done = False
        # ---- 7. output
        o_status[k] = status
        for i in range(3):
            o_p[k, i] = p[i]
            o_v[k, i] = v[i]
            o_bg[k, i] = bg[i]
            o_ba[k, i] = ba[i]
        for i in range(4):
            o_q[k, i] = q[i]
        for i in range(NX):
            o_P[k, i] = P[i, i]
    return n_align


def _param_vector(cfg: NavConfig) -> np.ndarray:
    d = cfg.as_dict()
    return np.array([float(d[n]) for n in _PNAMES])


def geometry_from_config(cfg: NavConfig, present=(0, 1, 2, 3)) -> geo.ArrayGeometry:
    return geo.pyramid(cfg.geom_alpha_deg, cfg.geom_azimuth0_deg, cfg.geom_radius_m, cfg.geom_height_m, present)


def hold_mag(t: np.ndarray, mag_t: np.ndarray, mag: np.ndarray, max_age: float) -> np.ndarray:
    """Magnetometer per IMU sample (SPEC 2): the newest mag sample at or before t_k, NaN if none or older than
    max_age. mag (M, N, 3) -> (K, N, 3)."""
    K, N = len(t), mag.shape[1] if mag.ndim == 3 else 0
    out = np.full((K, max(N, 1), 3), np.nan)
    if len(mag_t) == 0:
        return out
    idx = np.searchsorted(mag_t, t + 1e-9, side="right") - 1
    ok = (idx >= 0)
    age = np.where(ok, t - mag_t[np.clip(idx, 0, None)], np.inf)
    ok &= age <= max_age
    out[ok] = mag[idx[ok]]
    return out


def stack_rows(S: np.ndarray, row_sensor: np.ndarray, row_axis: np.ndarray) -> np.ndarray:
    """Per-sensor readings (K, N, 3) -> measurement rows z (K, m) in the row order of H."""
    return np.ascontiguousarray(S[:, row_sensor, row_axis])


@dataclass(frozen=True)
class PreparedInputs:
    """What run() (and the C-core comparison shim) derive from its arguments, so both step the same inputs."""
    t: np.ndarray
    cfg: object
    geometry: object
    H: np.ndarray
    rs: np.ndarray
    ra: np.ndarray
    rows: tuple            # (Zg, Za, Zm): stacked measurement rows per channel
    sigma: dict            # per-sensor noise sigmas {"gyro", "acc", "mag"}: (N,)
    rate: float
    mode: str
    K: int
    N: int


def prepare_inputs(t, gyro, acc, mag=None, geometry=None, cfg=None, *, rate=None, mode=None, sigma=None,
                   mag_t=None) -> PreparedInputs:
    """Validate run()'s arguments and derive geometry, design matrix, measurement rows and noise sigmas."""
    from reference.config import defaults
    cfg = cfg or defaults()
    t = np.asarray(t, float)
    gyro = np.asarray(gyro, float)
    acc = np.asarray(acc, float)
    if gyro.ndim != 3 or gyro.shape[2] != 3 or acc.shape != gyro.shape or gyro.shape[0] != t.shape[0]:
        raise ValueError(f"gyro/acc must be (K, N, 3) with K = len(t); got t {t.shape}, gyro {gyro.shape}, "
                         f"acc {acc.shape}")
    K, N, _ = gyro.shape
    if K < 2:
        raise ValueError("need at least 2 samples")
    if geometry is None:
        geometry = geo.single() if N == 1 else geometry_from_config(cfg, tuple(range(N)))
    if geometry.n != N:
        raise ValueError(f"geometry has {geometry.n} sensors but the data has {N}")
    if rate is None:
        rate = float((K - 1) / (t[-1] - t[0]))
    if mode is None:
        mode = "paper" if cfg.measurement_mode == 1 else "triad"
    cfg = cfg.replace(measurement_mode=1 if mode == "paper" else 0)
    H, rs, ra = geo.design_matrix(geometry, mode)
    if mag is None:
        M = np.full((K, N, 3), np.nan)
    else:
        mag = np.asarray(mag, float)
        if mag_t is not None:
            M = hold_mag(t, np.asarray(mag_t, float), mag, cfg.mag_max_age_s)
        elif mag.shape == gyro.shape:
            M = mag
        else:
            raise ValueError(f"mag must be (K, N, 3) like gyro or come with mag_t; got {mag.shape}")
    base = {"gyro": cfg.fusion_sigma_gyro, "acc": cfg.fusion_sigma_acc, "mag": cfg.fusion_sigma_mag}
    sigma_n = {}
    for ch, s0 in base.items():
        s = np.full(N, s0)
        if cfg.fusion_mode == 1 and sigma and sigma.get(ch) is not None:
            s = np.broadcast_to(np.asarray(sigma[ch], float), (N,)).copy()
        sigma_n[ch] = s
    rows = (stack_rows(gyro, rs, ra), stack_rows(acc, rs, ra), stack_rows(M, rs, ra))
    return PreparedInputs(t, cfg, geometry, H, rs, ra, rows, sigma_n, float(rate), mode, K, N)


def run(t, gyro, acc, mag=None, geometry: geo.ArrayGeometry | None = None, cfg: NavConfig | None = None, *,
        rate: float | None = None, mode: str | None = None, sigma: dict | None = None,
        mag_t=None) -> NavResult:
    """Run the pipeline on arrays: t (K,) s; gyro rad/s, acc m/s^2, mag uT (K, N, 3) in each sensor's frame.

    mag may be None, or (M, N, 3) with its own times mag_t (held per SPEC 2), or (K, N, 3) aligned to t.
    sigma: optional per-sensor noise sigmas {"gyro": (N,), "acc": (N,), "mag": (N,)} for WLS (fusion_mode 1)."""
    pi = prepare_inputs(t, gyro, acc, mag, geometry, cfg, rate=rate, mode=mode, sigma=sigma, mag_t=mag_t)
    t, cfg, H, rs, rate, geometry = pi.t, pi.cfg, pi.H, pi.rs, pi.rate, pi.geometry
    K, N = pi.K, pi.N
    row_r = np.ascontiguousarray(geometry.r[rs])
    sig2 = {ch: np.ascontiguousarray(s[rs] ** 2) for ch, s in pi.sigma.items()}
    Zg, Za, Zm = pi.rows
    out = {k: np.empty((K, 3)) for k in ("p", "v", "bg", "ba", "w", "f", "fdiT")}
    o_q = np.empty((K, 4))
    o_status = np.empty(K, np.int64)
    o_detT = np.empty(K)
    o_P = np.empty((K, NX))
    o_fault = np.empty(K, np.int64)
    o_gamma = np.full(K, np.nan)
    n_align = _kernel(t, Zg, Za, Zm, np.ascontiguousarray(H), rs, row_r, sig2["gyro"], sig2["acc"], sig2["mag"], N,
            _param_vector(cfg), float(rate), out["p"], out["v"], o_q, out["bg"], out["ba"], o_status, o_detT, o_P,
            out["w"], out["f"], out["fdiT"], o_fault, o_gamma)
    return NavResult(t, out["p"], out["v"], o_q, out["bg"], out["ba"], (o_status & ST_STANCE) != 0, o_status, o_detT, o_gamma,
                     o_P, out["w"], out["f"], out["fdiT"], o_fault, int(n_align))
