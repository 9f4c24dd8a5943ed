"""The reference pipeline: per-sample blocks of SPEC.md section 8 looped over a record.

    from reference.pipeline import run
    res = run(t, gyro, acc, mag, geometry, cfg)        # arrays in SI, per sensor in its own frame (K, N, 3)

    nav = Navigator(setup(cfg, geometry, N, rate, mode))   # the same loop, chunk by chunk (bounded memory):
    for t, Zg, Za, Zm in chunks: part = nav.step(t, Zg, Za, Zm)   # state carried between calls (KernelState)

`bench.navigation.run_recording(rec, cfg)` does the same for a bench.recording.Recording and
`bench.navigation.navigate(...)` streams a recording from disk (reference/ itself does no I/O). The loop
(`_kernel`) is numba-compiled and calls the block functions of fusion, ins, detectors and ekf; everything it carries
from one sample to the next lives in a KernelState (named arrays), so a run cut into chunks gives the same numbers
as one call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from common.errors import UserError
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
           "fdi_rel_mag", "measurement_mode", "init_max_s", "init_row_offsets", "detector_adapt", "detector_gamma_max",
           "ins_order", "ekf_aru_min_still_s", "gap_max_periods")
(P_G, P_INIT_T, P_INIT_BG, P_INIT_MAG, P_DTYPE, P_DWIN, P_GAMMA, P_DSA, P_DSG, P_QA, P_QG, P_ZUPT, P_P0P, P_P0V,
 P_P0A, P_P0Y, P_BIAS, P_QBA, P_QBG, P_P0BG, P_P0BA, P_YAWLOCK, P_ARU, P_SARU, P_MAG, P_SMAG, P_MNORM, P_MRN,
 P_MRD, P_MGATE, P_MDELAY, P_LEVER, P_FDI, P_ZQ, P_PERSIST, P_RELG, P_RELA, P_RELM, P_MODE, P_INIT_MAX, P_INIT_OFF,
 P_ADAPT, P_GMAX, P_INS_ORDER, P_ARU_MIN, P_GAP) = range(len(_PNAMES))

# output status bits (per sample)
ST_STANCE = 1
ST_ALIGNING = 2
ST_ZUPT = 4
ST_MAG_USED = 8
ST_MAG_REJECTED = 16
ST_GAP = 32        # the interval before this sample was a gap (SPEC 8.1): nothing integrated through it
ST_RELEVEL = 64    # ... and the foot moved across it: roll/pitch re-opened (GAP_SIGMA_ATT), the next stance re-levels
GAP_SIGMA_ATT = 0.5   # rad: roll/pitch sigma after a gap in motion (SPEC 8.1: unknown tilt; 0.3-1 rad give the same)

# ---- the state the sample loop carries (KernelState.sc: scalars by name)
(S_K, S_T_PREV, S_ALIGNING, S_JUST_ALIGNED, S_TA_END, S_N_ALIGN, S_NF, S_NM, S_MAG_REF_NORM, S_MAG_REF_DIP,
 S_STANCE_RUN, S_MAG_DONE, S_IN_LOW, S_RUN_MIN, S_PREV_MIN, S_N_GAPS) = range(16)
N_SCALARS = 16
# KernelState.nav: the nominal navigation state and the previous sample's rates
NAV_Q, NAV_V, NAV_P, NAV_BG, NAV_BA, NAV_FN, NAV_WHAT_PREV, NAV_W_PREV, N_NAV = 0, 4, 7, 10, 13, 16, 19, 22, 25
# KernelState.rows: per design row, the still-start sums and the row offsets (SPEC 4)
R_SZG, R_SZA, R_SZM, R_SNM, R_OFF_G, R_OFF_A, R_OFF_M, N_ROWSTATE = 0, 1, 2, 3, 4, 5, 6, 7


class KernelState(NamedTuple):
    """Everything the sample loop carries from one sample to the next, as named arrays (in place).

    Grouped by the block that owns it, so the kernel can later be split into the same named sub-blocks as the C core
    (alignment, detector, EKF, aiding): sc (scalars S_*), nav (q v p bg ba f_n w^_prev w_prev, NAV_*), P (15x15),
    sums (alignment sums of f, w, m), rows (per-row still-start sums and offsets, R_*), the detector ring and
    counters, and the FDI exclusion flags and persistence counters per channel and sensor."""
    sc: np.ndarray
    nav: np.ndarray
    P: np.ndarray
    sums: np.ndarray
    rows: np.ndarray
    ring_f: np.ndarray
    ring_w: np.ndarray
    dcnt: np.ndarray
    excl: np.ndarray
    cnt: np.ndarray


def new_state(m: int, nsens: int, window: int) -> KernelState:
    """The state before the first sample: aligning, q = [1,0,0,0], everything else zero (SPEC 4)."""
    sc = np.zeros(N_SCALARS)
    sc[S_ALIGNING] = 1.0
    sc[S_TA_END] = math.nan
    sc[S_MAG_REF_NORM] = math.nan
    sc[S_MAG_REF_DIP] = math.nan
    sc[S_RUN_MIN] = math.inf
    sc[S_PREV_MIN] = math.nan
    nav = np.zeros(N_NAV)
    nav[NAV_Q] = 1.0
    nav[NAV_WHAT_PREV:NAV_WHAT_PREV + 3] = math.nan
    nav[NAV_W_PREV:NAV_W_PREV + 3] = math.nan
    return KernelState(sc, nav, np.zeros((NX, NX)), np.zeros(9), np.zeros((N_ROWSTATE, m)), np.zeros((window, 3)),
                       np.zeros((window, 3)), np.zeros(2, dtype=np.int64), np.zeros((3, nsens), dtype=np.bool_),
                       np.zeros((3, nsens), dtype=np.int64))


class InputError(UserError, ValueError):
    """Inputs the pipeline cannot navigate (shapes, too short to align); the message says what was expected."""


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
    n_align: int           # sample index (from the start of the run) where the alignment ended; 0 if it did not
    aligned: bool = True   # False: the record ended during the still-start alignment (nothing was navigated)

    def euler(self) -> np.ndarray:
        """(K,3) roll, pitch, yaw (rad)."""
        out = np.empty((len(self.t), 3))
        _euler_all(self.q, out)
        return out

    @classmethod
    def concat(cls, parts: list["NavResult"]) -> "NavResult":
        """One result from the results of consecutive chunks (n_align / aligned from the last chunk)."""
        last = parts[-1]
        if len(parts) == 1:
            return last
        kw = {name: np.concatenate([getattr(p, name) for p in parts]) for name in _ARRAY_FIELDS}
        return cls(**kw, n_align=last.n_align, aligned=last.aligned)


_ARRAY_FIELDS = ("t", "p", "v", "q", "bg", "ba", "stance", "status", "det_T", "det_gamma", "P_diag", "w", "f",
                 "fdi_T", "fault")


@njit
def _euler_all(q, out):
    for k in range(q.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = rot_to_euler(quat_to_rot(q[k]))


@njit
def gap_release_tilt(P):
    """After a gap in motion (SPEC 8.1): roll and pitch are unknown; their covariance rows and columns become
    GAP_SIGMA_ATT^2 on the diagonal and zero elsewhere (yaw, unobservable from ZUPTs, keeps its covariance)."""
    for i in range(NX):
        P[ITH, i] = 0.0
        P[i, ITH] = 0.0
        P[ITH + 1, i] = 0.0
        P[i, ITH + 1] = 0.0
    P[ITH, ITH] = GAP_SIGMA_ATT * GAP_SIGMA_ATT
    P[ITH + 1, ITH + 1] = GAP_SIGMA_ATT * GAP_SIGMA_ATT


@njit
def _kernel(t, Zg, Za, Zm, H, row_sensor, row_r, sg2, sa2, sm2, nsens, prm, rate, st,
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
    dt_nom = 1.0 / rate
    gap_dt = prm[P_GAP] / rate
    # ---- carried state: views into the KernelState arrays (written in place) and scalars (written back at the end)
    sc = st.sc
    q = st.nav[NAV_Q:NAV_Q + 4]
    v = st.nav[NAV_V:NAV_V + 3]
    p = st.nav[NAV_P:NAV_P + 3]
    bg = st.nav[NAV_BG:NAV_BG + 3]
    ba = st.nav[NAV_BA:NAV_BA + 3]
    f_n = st.nav[NAV_FN:NAV_FN + 3]
    what_prev = st.nav[NAV_WHAT_PREV:NAV_WHAT_PREV + 3]
    w_prev = st.nav[NAV_W_PREV:NAV_W_PREV + 3]
    P = st.P
    sf = st.sums[0:3]
    sw = st.sums[3:6]
    sm = st.sums[6:9]
    szg = st.rows[R_SZG]
    sza = st.rows[R_SZA]
    szm = st.rows[R_SZM]
    snm = st.rows[R_SNM]
    off_g = st.rows[R_OFF_G]
    off_a = st.rows[R_OFF_A]
    off_m = st.rows[R_OFF_M]
    ring_f = st.ring_f
    ring_w = st.ring_w
    dcnt = st.dcnt
    excl = st.excl
    cnt = st.cnt
    k0 = int(sc[S_K])
    t_prev = sc[S_T_PREV]
    aligning = sc[S_ALIGNING] != 0
    just_aligned = sc[S_JUST_ALIGNED] != 0
    Ta_ = sc[S_TA_END]
    n_align = int(sc[S_N_ALIGN])
    nf = int(sc[S_NF])
    nm = int(sc[S_NM])
    mag_ref_norm = sc[S_MAG_REF_NORM]
    mag_ref_dip = sc[S_MAG_REF_DIP]
    stance_run = int(sc[S_STANCE_RUN])
    mag_done = sc[S_MAG_DONE] != 0
    in_low = sc[S_IN_LOW] != 0
    run_min = sc[S_RUN_MIN]
    prev_min = sc[S_PREV_MIN]
    n_gaps = int(sc[S_N_GAPS])
    use_off = prm[P_INIT_OFF] != 0
    # per-call scratch
    w = np.empty(3)
    dw = np.zeros(3)
    f = np.empty(3)
    m = np.empty(3)
    what = np.zeros(3)
    fhat = np.zeros(3)
    qd = process_noise(dt_nom, prm[P_QA], prm[P_QG], prm[P_QBG], prm[P_QBA], use_bg, use_ba)
    y3 = np.zeros(3)
    y1 = np.zeros(1)
    still_before = False
    for kk in range(K):
        kg = k0 + kk   # sample index from the start of the run
        dt = (t[kk] - t_prev) if kg > 0 else dt_nom
        t_prev = t[kk]
        # ---- 0. gap (SPEC 8.1): more than gap_max_periods nominal periods since the previous sample
        gap = kg > 0 and dt > gap_dt
        if gap:
            n_gaps += 1
            for i in range(3):
                w_prev[i] = math.nan   # no rate derivative across the gap
        # ---- 1. fusion
        fault = 0
        zg = Zg[kk]
        zar = Za[kk]
        zm = Zm[kk]
        if use_off and not aligning:
            zg = Zg[kk] - off_g
            zar = Za[kk] - off_a
            zm = Zm[kk] - off_m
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
        o_fdiT[kk, 0] = Tg
        o_fdiT[kk, 1] = Ta
        o_fdiT[kk, 2] = Tm
        o_fault[kk] = fault
        for i in range(3):
            o_w[kk, i] = w[i]
            o_f[kk, i] = f[i]
        status = 0
        if aligning:
            # ---- 2. alignment: lasts at least na samples, then until the detector sees motion (or na_max)
            Ta_ = math.nan
            if math.isfinite(w[0]) and math.isfinite(f[0]):
                Ta_ = detector_step(ring_f, ring_w, dcnt, f, w, int(prm[P_DTYPE]), prm[P_DSA], prm[P_DSG], g)
            moving = math.isfinite(Ta_) and Ta_ >= prm[P_GAMMA]
            if (kg >= na and moving) or kg >= na_max:
                aligning = False
                just_aligned = True
                n_align = kg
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
                        szg[j] += Zg[kk, j] if math.isfinite(Zg[kk, j]) else 0.0
                        sza[j] += Za[kk, j] if math.isfinite(Za[kk, j]) else 0.0
                    nf += 1
                if math.isfinite(m[0]):
                    for i in range(3):
                        sm[i] += m[i]
                    nm += 1
                    for j in range(H.shape[0]):
                        if math.isfinite(Zm[kk, j]):
                            szm[j] += Zm[kk, j]
                            snm[j] += 1
                status = ST_STANCE | ST_ALIGNING
                o_detT[kk] = Ta_
        dt_step = dt
        if gap and not aligning:
            # SPEC 8.1: the state is held across the gap (nothing integrated through it); the covariance grows by
            # the process noise of the missing interval (F = I: no mechanisation ran over it)
            qg = process_noise(dt - dt_nom, prm[P_QA], prm[P_QG], prm[P_QBG], prm[P_QBA], use_bg, use_ba)
            for i in range(NX):
                P[i, i] += qg[i]
            dt_step = dt_nom
            for i in range(3):
                what_prev[i] = math.nan
            still_before = stance_run > 0
            stance_run = 0
            mag_done = False
        if aligning:
            pass
        elif not (math.isfinite(w[0]) and math.isfinite(f[0])):
            # no usable inertial sample: hold the state (the timestamps carry the gap)
            status = 0
            o_detT[kk] = math.nan
        else:
            # ---- 3. INS
            for i in range(3):
                what[i] = w[i] - bg[i]
                fhat[i] = f[i] - ba[i]
            ins_step(q, v, p, what, fhat, dt_step, g, f_n, what_prev, int(prm[P_INS_ORDER]))
            for i in range(3):
                what_prev[i] = what[i]
            # ---- 4. detector
            if just_aligned:
                # this sample was pushed (raw) by the alignment and ended it: its statistic stands
                T = Ta_
                just_aligned = False
            else:
                T = detector_step(ring_f, ring_w, dcnt, fhat, what, int(prm[P_DTYPE]), prm[P_DSA], prm[P_DSG], g)
            o_detT[kk] = T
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
            o_gamma[kk] = gam
            stance = (not math.isfinite(T)) or T < gam
            if gap and not (still_before and stance):
                # the foot moved across the gap: its tilt is unknown; the ZUPTs of the next stance re-level it
                gap_release_tilt(P)
                status |= ST_RELEVEL
            # ---- 5. predict
            R = quat_to_rot(q)
            qdk = qd if dt_step == dt_nom else process_noise(dt_step, prm[P_QA], prm[P_QG], prm[P_QBG], prm[P_QBA],
                                                             use_bg, use_ba)
            predict(P, R, f_n, dt_step, qdk)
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
        if gap:
            status |= ST_GAP
        o_status[kk] = status
        for i in range(3):
            o_p[kk, i] = p[i]
            o_v[kk, i] = v[i]
            o_bg[kk, i] = bg[i]
            o_ba[kk, i] = ba[i]
        for i in range(4):
            o_q[kk, i] = q[i]
        for i in range(NX):
            o_P[kk, i] = P[i, i]
    # ---- write the scalars back (the arrays were updated in place)
    sc[S_K] = k0 + K
    sc[S_T_PREV] = t_prev
    sc[S_ALIGNING] = 1.0 if aligning else 0.0
    sc[S_JUST_ALIGNED] = 1.0 if just_aligned else 0.0
    sc[S_TA_END] = Ta_
    sc[S_N_ALIGN] = n_align
    sc[S_NF] = nf
    sc[S_NM] = nm
    sc[S_MAG_REF_NORM] = mag_ref_norm
    sc[S_MAG_REF_DIP] = mag_ref_dip
    sc[S_STANCE_RUN] = stance_run
    sc[S_MAG_DONE] = 1.0 if mag_done else 0.0
    sc[S_IN_LOW] = 1.0 if in_low else 0.0
    sc[S_RUN_MIN] = run_min
    sc[S_PREV_MIN] = prev_min
    sc[S_N_GAPS] = n_gaps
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
class Setup:
    """What the sample loop needs besides the samples: config, geometry, design matrix, noise, parameters."""
    cfg: NavConfig
    geometry: geo.ArrayGeometry
    H: np.ndarray
    rs: np.ndarray          # row -> sensor index
    ra: np.ndarray          # row -> sensor axis
    row_r: np.ndarray       # row -> lever arm of its sensor
    sigma: dict             # per-sensor noise sigmas {"gyro", "acc", "mag"}: (N,)
    sig2: tuple             # per-row variances (gyro, acc, mag)
    prm: np.ndarray         # the parameter vector (_PNAMES)
    rate: float
    mode: str
    N: int

    @property
    def n_align_min(self) -> int:
        """Samples the still-start alignment needs at least (SPEC 4: round(init_time_s * rate))."""
        return max(1, int(round(self.cfg.init_time_s * self.rate)))

    def rows(self, gyro: np.ndarray, acc: np.ndarray, mag: np.ndarray | None) -> tuple:
        """(Zg, Za, Zm) measurement rows of per-sensor readings (K, N, 3); mag None: invalid (NaN)."""
        M = np.full(gyro.shape, np.nan) if mag is None else mag
        return (stack_rows(gyro, self.rs, self.ra), stack_rows(acc, self.rs, self.ra), stack_rows(M, self.rs, self.ra))


def setup(cfg: NavConfig | None, geometry: geo.ArrayGeometry | None, n_sensors: int, rate: float,
          mode: str | None = None, sigma: dict | None = None) -> Setup:
    """Derive everything but the samples; refuses (GeometryError) a geometry and mode that cannot observe 3 axes."""
    from reference.config import defaults
    cfg = cfg or defaults()
    N = int(n_sensors)
    if geometry is None:
        geometry = geo.single() if N == 1 else geometry_from_config(cfg, tuple(range(N)))
    if geometry.n != N:
        raise InputError(f"geometry has {geometry.n} sensors but the data has {N}")
    if not (rate > 0 and math.isfinite(rate)):
        raise InputError(f"sample rate must be a positive number of Hz, got {rate}")
    if mode is None:
        mode = "paper" if cfg.measurement_mode == 1 else "triad"
    if mode not in geo.MODES:
        raise InputError(f"measurement mode must be one of {geo.MODES}, got {mode!r}")
    cfg = cfg.replace(measurement_mode=1 if mode == "paper" else 0)
    geo.check_observable(geometry, mode)
    H, rs, ra = geo.design_matrix(geometry, mode)
    base = {"gyro": cfg.fusion_sigma_gyro, "acc": cfg.fusion_sigma_acc, "mag": cfg.fusion_sigma_mag}
    sigma_n = {}
    for ch, s0 in base.items():
        s = np.full(N, s0)
        if cfg.fusion_mode == 1 and sigma and sigma.get(ch) is not None:
            s = np.broadcast_to(np.asarray(sigma[ch], float), (N,)).copy()
        sigma_n[ch] = s
    sig2 = tuple(np.ascontiguousarray(sigma_n[ch][rs] ** 2) for ch in ("gyro", "acc", "mag"))
    return Setup(cfg, geometry, np.ascontiguousarray(H), rs, ra, np.ascontiguousarray(geometry.r[rs]), sigma_n, sig2,
                 _param_vector(cfg), float(rate), mode, N)


class Navigator:
    """The sample loop over consecutive chunks of one record: `step` continues exactly where the previous call
    stopped (the KernelState carries everything), so the chunk size never changes a number."""

    def __init__(self, s: Setup):
        self.setup = s
        self.state = new_state(s.H.shape[0], s.N, int(s.cfg.detector_window))

    @property
    def n_samples(self) -> int:
        return int(self.state.sc[S_K])

    @property
    def aligned(self) -> bool:
        return self.state.sc[S_ALIGNING] == 0

    @property
    def n_align(self) -> int:
        return int(self.state.sc[S_N_ALIGN])

    @property
    def n_gaps(self) -> int:
        return int(self.state.sc[S_N_GAPS])

    def step(self, t, Zg, Za, Zm) -> NavResult:
        """Run the loop over one chunk: t (K,) s (the run's time base), measurement rows (K, m) per channel."""
        s = self.setup
        t = np.ascontiguousarray(t, float)
        K = t.shape[0]
        out = {k: np.empty((K, 3)) for k in ("p", "v", "bg", "ba", "w", "f", "fdiT")}
        o_q = np.empty((K, 4))
        o_status = np.empty(K, np.int64)
        o_detT = np.empty(K)
        o_P = np.empty((K, NX))
        o_fault = np.empty(K, np.int64)
        o_gamma = np.full(K, np.nan)
        if K:
            _kernel(t, np.ascontiguousarray(Zg, float), np.ascontiguousarray(Za, float),
                    np.ascontiguousarray(Zm, float), s.H, s.rs, s.row_r, s.sig2[0], s.sig2[1], s.sig2[2], s.N, s.prm,
                    s.rate, self.state, out["p"], out["v"], o_q, out["bg"], out["ba"], o_status, o_detT, o_P,
                    out["w"], out["f"], out["fdiT"], o_fault, o_gamma)
        return NavResult(t, out["p"], out["v"], o_q, out["bg"], out["ba"], (o_status & ST_STANCE) != 0, o_status,
                         o_detT, o_gamma, o_P, out["w"], out["f"], out["fdiT"], o_fault, self.n_align, self.aligned)


def check_alignable(n_samples: int, s: Setup, what: str = "the record") -> None:
    """InputError unless there are more samples than the still-start alignment needs (SPEC 4)."""
    na = s.n_align_min
    if n_samples <= na:
        raise InputError(f"{what} is too short to align: {n_samples} sample(s) at {s.rate:g} Hz; the still-start "
                         f"alignment needs at least init_time_s = {s.cfg.init_time_s:g} s ({na} samples) plus one "
                         "sample to navigate")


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
    setup: Setup | None = None


def prepare_inputs(t, gyro, acc, mag=None, geometry=None, cfg=None, *, rate=None, mode=None, sigma=None,
                   mag_t=None) -> PreparedInputs:
    """Validate run()'s arguments and derive geometry, design matrix, measurement rows and noise sigmas."""
    from reference.config import defaults
    cfg = cfg or defaults()
    t = np.asarray(t, float)
    gyro = np.asarray(gyro, float)
    acc = np.asarray(acc, float)
    if gyro.ndim != 3 or gyro.shape[2] != 3 or acc.shape != gyro.shape or gyro.shape[0] != t.shape[0]:
        raise InputError(f"gyro/acc must be (K, N, 3) with K = len(t); got t {t.shape}, gyro {gyro.shape}, "
                         f"acc {acc.shape}")
    K, N, _ = gyro.shape
    if K < 2:
        raise InputError(f"need at least 2 samples, got {K}")
    if rate is None:
        rate = float((K - 1) / (t[-1] - t[0]))
    s = setup(cfg, geometry, N, float(rate), mode, sigma)
    if mag is None:
        M = None
    else:
        mag = np.asarray(mag, float)
        if mag_t is not None:
            M = hold_mag(t, np.asarray(mag_t, float), mag, s.cfg.mag_max_age_s)
        elif mag.shape == gyro.shape:
            M = mag
        else:
            raise InputError(f"mag must be (K, N, 3) like gyro or come with mag_t; got {mag.shape}")
    return PreparedInputs(t, s.cfg, s.geometry, s.H, s.rs, s.ra, s.rows(gyro, acc, M), s.sigma, s.rate, s.mode, K, N,
                          s)


def run(t, gyro, acc, mag=None, geometry: geo.ArrayGeometry | None = None, cfg: NavConfig | None = None, *,
        rate: float | None = None, mode: str | None = None, sigma: dict | None = None,
        mag_t=None, chunk: int | None = None) -> NavResult:
    """Run the pipeline on arrays: t (K,) s; gyro rad/s, acc m/s^2, mag uT (K, N, 3) in each sensor's frame.

    mag may be None, or (M, N, 3) with its own times mag_t (held per SPEC 2), or (K, N, 3) aligned to t.
    sigma: optional per-sensor noise sigmas {"gyro": (N,), "acc": (N,), "mag": (N,)} for WLS (fusion_mode 1).
    chunk: run the loop over chunks of this many samples (the same result; for tests of the chunked state)."""
    pi = prepare_inputs(t, gyro, acc, mag, geometry, cfg, rate=rate, mode=mode, sigma=sigma, mag_t=mag_t)
    check_alignable(pi.K, pi.setup)
    nav = Navigator(pi.setup)
    Zg, Za, Zm = pi.rows
    step = pi.K if not chunk else max(1, int(chunk))
    parts = [nav.step(pi.t[a:a + step], Zg[a:a + step], Za[a:a + step], Zm[a:a + step]) for a in range(0, pi.K, step)]
    return NavResult.concat(parts)
