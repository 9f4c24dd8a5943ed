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

import numba
import numpy as np
import numpy.typing as npt

from common.errors import UserError
from reference import geometry as geo
from reference import timing
from reference._jit import njit
from reference.config import NavConfig
from reference.detectors import detector_step
from reference.ekf import (IBG, IV, ITH, NX, initial_covariance, predict, process_noise, update_block)
from reference.fusion import channel_step, lever_arm_correct
from reference.ins import align, ins_step, level_heading, quat_to_rot, rot_to_euler
from reference.params_gen import (
    NAMES, P_DETECTOR_ADAPT, P_DETECTOR_GAMMA, P_DETECTOR_GAMMA_MAX, P_DETECTOR_SIGMA_A, P_DETECTOR_SIGMA_G,
    P_DETECTOR_TYPE, P_EKF_ARU, P_EKF_ARU_MIN_STILL_S, P_EKF_BIAS_STATES, P_EKF_INIT_SIGMA_ACC_BIAS,
    P_EKF_INIT_SIGMA_ATT, P_EKF_INIT_SIGMA_GYRO_BIAS, P_EKF_INIT_SIGMA_POS, P_EKF_INIT_SIGMA_VEL,
    P_EKF_INIT_SIGMA_YAW, P_EKF_SIGMA_ACC, P_EKF_SIGMA_ACC_BIAS, P_EKF_SIGMA_ARU, P_EKF_SIGMA_GYRO,
    P_EKF_SIGMA_GYRO_BIAS, P_EKF_SIGMA_ZUPT, P_EKF_ZUPT_YAW_LOCK, P_FDI_ENABLE, P_FDI_PERSIST, P_FDI_REL_ACC,
    P_FDI_REL_GYRO, P_FDI_REL_MAG, P_FDI_THRESHOLD, P_GAP_MAX_PERIODS, P_GRAVITY, P_INIT_GYRO_BIAS, P_INIT_MAX_S,
    P_INIT_ROW_OFFSETS, P_INIT_TIME_S, P_INIT_USE_MAG, P_INS_ORDER, P_LEVER_ARM_COMP, P_MAG_ENABLE,
    P_MAG_FIELD_NORM, P_MAG_GATE, P_MAG_REJECT_DIP, P_MAG_REJECT_NORM, P_MAG_SIGMA_HEADING, P_MAG_STANCE_DELAY,
    P_MEASUREMENT_MODE)
from protocols import params as _params
from protocols.spec import FLAGS

F64 = npt.NDArray[np.float64]   # array annotations of the numba-compiled blocks (numba ignores them)
I64 = npt.NDArray[np.int64]
U8 = npt.NDArray[np.uint8]
Sigmas = dict[str, npt.ArrayLike | None]   # optional per-sensor noise sigmas per channel (WLS)

# per-sensor stream status bits (protocols/messages.yaml flags.sensor_status, as on the wire; SPEC 3 status)
_SS = FLAGS["sensor_status"]
SS_MISSING, SS_ACCEL_SAT, SS_GYRO_SAT = _SS["missing"], _SS["accel_sat"], _SS["gyro_sat"]
SS_STALE, SS_BUS_ERROR, SS_MAG_OVERFLOW = _SS["stale"], _SS["bus_error"], _SS["mag_overflow"]
SS_INVALID = SS_MISSING | SS_BUS_ERROR                      # no reading: its rows are NaN
SS_FLAG_IMU = SS_INVALID | SS_ACCEL_SAT | SS_GYRO_SAT | SS_STALE
SS_FLAG_MAG = SS_MAG_OVERFLOW | SS_STALE
FB_STATUS = 16     # fault-mask bit 16 + i: sensor i's stream status says its reading is missing or suspect

# output status bits (per sample)
ST_STANCE = 1
ST_ALIGNING = 2
ST_ZUPT = 4
ST_MAG_USED = 8
ST_MAG_REJECTED = 16
ST_GAP = 32        # the interval before this sample was a gap (SPEC 8.1): nothing integrated through it
ST_RELEVEL = 64    # ... and the foot moved across it: roll/pitch re-opened (GAP_SIGMA_ATT), the next stance re-levels
GAP_SIGMA_ATT = 0.5   # rad: roll/pitch sigma after a gap in motion (SPEC 8.1: unknown tilt; 0.3-1 rad give the same)

# ---- the optional forward-pass record for the offline smoother (reference.smoother, SPEC 10), one row per sample:
# valid flag, the nominal state after the INS step and before the updates (q v p bg ba), the nav-frame specific force
# and step of the transition F, the predicted and the updated covariance (full 15 x 15 each). Off by default (a
# zero-row array); on, it costs REC_WIDTH * 8 = 3.8 kB per sample, so it is for walks that fit in memory.
REC_VALID, REC_Q, REC_V, REC_P, REC_BG, REC_BA, REC_FN, REC_DT, REC_PPRED = 0, 1, 5, 8, 11, 14, 17, 20, 21
REC_PPOST = REC_PPRED + NX * NX
REC_WIDTH = REC_PPOST + NX * NX

# ---- the state the sample loop carries (KernelState.sc: scalars by name)
(S_K, S_T_PREV, S_ALIGNING, S_JUST_ALIGNED, S_TA_END, S_N_ALIGN, S_NF, S_NM, S_MAG_REF_NORM, S_MAG_REF_DIP,
 S_STANCE_RUN, S_MAG_DONE, S_IN_LOW, S_RUN_MIN, S_PREV_MIN, S_N_GAPS) = range(16)
N_SCALARS = 16


class KernelState(NamedTuple):
    """Everything the sample loop carries from one sample to the next, as named arrays (in place), the Python side
    of the C core's nav_state_t: sc (scalars S_*); the nominal state q v p bg ba, f_n and the previous sample's
    rates (w^_prev of the INS step, w_prev of the fusion); P (15x15); the alignment sums of f, w, m; per design
    row the still-start sums (szg, sza, szm and snm, the count of valid magnetometer rows) and the row offsets
    (SPEC 4); the detector ring and counters; the FDI exclusion flags and persistence counters per channel and
    sensor. One array per quantity: the numba-compiled sub-blocks index them without making views."""
    sc: F64
    q: F64
    v: F64
    p: F64
    bg: F64
    ba: F64
    f_n: F64
    what_prev: F64
    w_prev: F64
    P: F64
    sf: F64
    sw: F64
    sm: F64
    szg: F64
    sza: F64
    szm: F64
    snm: F64
    off_g: F64
    off_a: F64
    off_m: F64
    ring_f: F64
    ring_w: F64
    dcnt: I64
    excl: npt.NDArray[np.bool_]
    cnt: I64


def new_state(m: int, nsens: int, window: int) -> KernelState:
    """The state before the first sample: aligning, q = [1,0,0,0], everything else zero (SPEC 4)."""
    sc = np.zeros(N_SCALARS)
    sc[S_ALIGNING] = 1.0
    sc[S_TA_END] = math.nan
    sc[S_MAG_REF_NORM] = math.nan
    sc[S_MAG_REF_DIP] = math.nan
    sc[S_RUN_MIN] = math.inf
    sc[S_PREV_MIN] = math.nan
    def z(n: int) -> F64:
        return np.zeros(n)
    return KernelState(sc, q=np.array([1.0, 0.0, 0.0, 0.0]), v=z(3), p=z(3), bg=z(3), ba=z(3), f_n=z(3),
                       what_prev=np.full(3, math.nan), w_prev=np.full(3, math.nan), P=np.zeros((NX, NX)), sf=z(3),
                       sw=z(3), sm=z(3), szg=z(m), sza=z(m), szm=z(m), snm=z(m), off_g=z(m), off_a=z(m), off_m=z(m),
                       ring_f=np.zeros((window, 3)), ring_w=np.zeros((window, 3)), dcnt=np.zeros(2, dtype=np.int64),
                       excl=np.zeros((3, nsens), dtype=np.bool_), cnt=np.zeros((3, nsens), dtype=np.int64))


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
    record: np.ndarray | None = None   # (K, REC_WIDTH) forward record for the smoother (Navigator(record=True))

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
        rec = None if last.record is None else np.concatenate([p.record for p in parts])
        return cls(**kw, n_align=last.n_align, aligned=last.aligned, record=rec)


_ARRAY_FIELDS = ("t", "p", "v", "q", "bg", "ba", "stance", "status", "det_T", "det_gamma", "P_diag", "w", "f",
                 "fdi_T", "fault")


@njit
def _euler_all(q: F64, out: F64) -> None:
    for k in range(q.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = rot_to_euler(quat_to_rot(q[k]))


@njit
def _status_rows(row_sensor: I64, st: U8, mst: U8, nsens: int) -> tuple[int, int, int, int]:
    """One sample's per-sensor stream status (IMU st, held magnetometer mst; SPEC 3 status) -> (drop_gyro,
    drop_acc, drop_mag, fault bits): bit j of a drop mask = row j is suspect (saturated on that channel or stale)."""
    dg = 0
    da = 0
    dm = 0
    for j in range(row_sensor.shape[0]):
        i = row_sensor[j]
        if st[i] & (SS_GYRO_SAT | SS_STALE):
            dg |= 1 << j
        if st[i] & (SS_ACCEL_SAT | SS_STALE):
            da |= 1 << j
        if mst[i] & SS_FLAG_MAG:
            dm |= 1 << j
    bits = 0
    for i in range(nsens):
        if (st[i] & SS_FLAG_IMU) or (mst[i] & SS_FLAG_MAG):
            bits |= 1 << (FB_STATUS + i)
    return dg, da, dm, bits


@njit
def _gap_release_tilt(P: F64) -> None:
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
def record_predicted(row: F64, q: F64, v: F64, p: F64, bg: F64, ba: F64, f_n: F64, dt: float, P: F64) -> None:
    """The smoother's record of one navigating sample up to the prediction (REC_* layout)."""
    row[REC_VALID] = 1.0
    row[REC_Q:REC_Q + 4] = q
    row[REC_V:REC_V + 3] = v
    row[REC_P:REC_P + 3] = p
    row[REC_BG:REC_BG + 3] = bg
    row[REC_BA:REC_BA + 3] = ba
    row[REC_FN:REC_FN + 3] = f_n
    row[REC_DT] = dt
    row[REC_PPRED:REC_PPRED + NX * NX] = P.reshape(NX * NX)


# ---- the sample loop's sub-blocks (SPEC 8.2 lists them with their sections; firmware/core/nav.c has the same
# blocks under the same names with the prefix nav_ in place of _). Each reads and writes the KernelState in place.
# They are inlined into _kernel at numba IR level: as separate calls the loop ran ~40 % slower than the one-piece
# kernel, inlined ~30 %. What is left is numba's atomic reference counting of the KernelState's arrays at every
# sub-block call (perf: ~25 % of the loop's time); passing each sub-block only the arrays it uses would remove it.
njit_inline = numba.njit(cache=True, fastmath=False, nogil=True, inline="always")


@njit_inline
def _gap_test(st: KernelState, t_k: float, prm: F64, rate: float) -> tuple[float, bool]:
    """SPEC 8 step 0, 8.1: the interval since the previous sample and whether it is a gap (more than
    gap_max_periods nominal periods); across a gap the previous rate is invalid (no rate derivative)."""
    sc = st.sc
    first = sc[S_K] == 0
    dt = 1.0 / rate if first else t_k - sc[S_T_PREV]
    sc[S_T_PREV] = t_k
    gap = (not first) and dt > prm[P_GAP_MAX_PERIODS] / rate
    if gap:
        sc[S_N_GAPS] += 1.0
        for i in range(3):
            st.w_prev[i] = math.nan
    return dt, gap


@njit_inline
def _fuse(st: KernelState, zg_k: F64, za_k: F64, zm_k: F64, st_k: U8, sm_k: U8, H: F64, row_sensor: I64,
          row_r: F64, sg2: F64, sa2: F64, sm2: F64, nsens: int, prm: F64, dt: float, w: F64, dw: F64, f: F64,
          m: F64, fdi_T: F64) -> int:
    """SPEC 8 step 1 (sections 2, 3): the sample's rows, less the still-start row offsets once aligned (SPEC 4),
    fused per channel with FDI (none while aligning) -> w, f, m in place, the parity statistics into fdi_T;
    the rate derivative and lever arm between gyro and accel. Returns the fault mask (SPEC 3)."""
    aligning = st.sc[S_ALIGNING] != 0
    zg, zar, zm = zg_k, za_k, zm_k
    if prm[P_INIT_ROW_OFFSETS] != 0 and not aligning:
        zg = zg_k - st.off_g
        zar = za_k - st.off_a
        zm = zm_k - st.off_m
    fdi_k = prm[P_FDI_ENABLE] != 0 and not aligning
    triad = prm[P_MEASUREMENT_MODE] == 0
    zq = prm[P_FDI_THRESHOLD]
    persist = int(prm[P_FDI_PERSIST])
    excl, cnt = st.excl, st.cnt
    w_prev = st.w_prev
    fault: int
    dropg, dropa, dropm, fault = _status_rows(row_sensor, st_k, sm_k, nsens)
    Tg, detg, isog, rg = channel_step(H, row_sensor, sg2, zg, dropg, excl[0], cnt[0], fdi_k, triad,
                                      prm[P_FDI_REL_GYRO], zq, persist, w)
    if math.isfinite(w[0]) and math.isfinite(w_prev[0]):
        for i in range(3):
            dw[i] = (w[i] - w_prev[i]) / dt
    else:
        for i in range(3):
            dw[i] = 0.0
    za = zar
    if prm[P_LEVER_ARM_COMP] != 0 and math.isfinite(w[0]):
        za = lever_arm_correct(H, row_r, zar, w, dw)
    Ta, deta, isoa, ra = channel_step(H, row_sensor, sa2, za, dropa, excl[1], cnt[1], fdi_k, triad,
                                      prm[P_FDI_REL_ACC], zq, persist, f)
    Tm, detm, isom, rm = channel_step(H, row_sensor, sm2, zm, dropm, excl[2], cnt[2], fdi_k, triad,
                                      prm[P_FDI_REL_MAG], zq, persist, m)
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
    fdi_T[0] = Tg
    fdi_T[1] = Ta
    fdi_T[2] = Tm
    return fault


@njit_inline
def _align_step(st: KernelState, kg: int, w: F64, f: F64, m: F64, zg_k: F64, za_k: F64, zm_k: F64, H: F64,
                prm: F64, rate: float) -> int:
    """SPEC 4, SPEC 8 step 2: one still-start sample: pushed raw into the detector (its statistic kept in
    S_TA_END); the alignment lasts at least init_time_s, then until the detector sees motion (or init_max_s).
    Returns the sample's status: stance + aligning while it goes on, 0 at the sample that ends it."""
    sc = st.sc
    na = max(1, int(round(prm[P_INIT_TIME_S] * rate)))
    na_max = max(na, int(round(prm[P_INIT_MAX_S] * rate)))
    Ta = math.nan
    if math.isfinite(w[0]) and math.isfinite(f[0]):
        Ta = detector_step(st.ring_f, st.ring_w, st.dcnt, f, w, int(prm[P_DETECTOR_TYPE]), prm[P_DETECTOR_SIGMA_A],
                           prm[P_DETECTOR_SIGMA_G], prm[P_GRAVITY])
    sc[S_TA_END] = Ta
    moving = math.isfinite(Ta) and Ta >= prm[P_DETECTOR_GAMMA]
    if (kg >= na and moving) or kg >= na_max:
        _align_finish(st, kg, H, prm)
        return 0
    _align_accumulate(st, w, f, m, zg_k, za_k, zm_k, H)
    return ST_STANCE | ST_ALIGNING


@njit_inline
def _align_accumulate(st: KernelState, w: F64, f: F64, m: F64, zg_k: F64, za_k: F64, zm_k: F64, H: F64) -> None:
    """SPEC 4: add one still-start sample to the sums of f, w (valid inertial sample), m (valid mag) and to the
    per-row sums the row offsets come from."""
    sc = st.sc
    if math.isfinite(w[0]) and math.isfinite(f[0]):
        for i in range(3):
            st.sf[i] += f[i]
            st.sw[i] += w[i]
        for j in range(H.shape[0]):
            st.szg[j] += zg_k[j] if math.isfinite(zg_k[j]) else 0.0
            st.sza[j] += za_k[j] if math.isfinite(za_k[j]) else 0.0
        sc[S_NF] += 1.0
    if math.isfinite(m[0]):
        for i in range(3):
            st.sm[i] += m[i]
        sc[S_NM] += 1.0
        for j in range(H.shape[0]):
            if math.isfinite(zm_k[j]):
                st.szm[j] += zm_k[j]
                st.snm[j] += 1.0


@njit
def _align_finish(st: KernelState, kg: int, H: F64, prm: F64) -> None:
    """SPEC 4: end the alignment at sample kg: the row offsets, attitude, gyro bias and magnetic reference from
    the means, and the initial covariance P0."""
    sc = st.sc
    sc[S_ALIGNING] = 0.0
    sc[S_JUST_ALIGNED] = 1.0
    sc[S_N_ALIGN] = kg
    nf, nm = sc[S_NF], sc[S_NM]
    use_off = prm[P_INIT_ROW_OFFSETS] != 0
    fb = st.sf / max(nf, 1.0)
    wb = st.sw / max(nf, 1.0)
    mb = st.sm / nm if nm > 0 else np.full(3, math.nan)
    if use_off and nf > 0:
        # still-start row offsets (SPEC 4): gyro rows' whole mean (the rate is zero), accel rows' mean WLS
        # residual (the part of the biases the parity space sees; gravity lies in the range of H)
        for j in range(H.shape[0]):
            st.off_g[j] = st.szg[j] / nf
            st.off_a[j] = st.sza[j] / nf - (H[j, 0] * fb[0] + H[j, 1] * fb[1] + H[j, 2] * fb[2])
        for i in range(3):
            wb[i] = 0.0
    if use_off and nm > 0:
        # magnetometer rows: the mean residual (sensor-to-sensor hard-iron differences)
        for j in range(H.shape[0]):
            if st.snm[j] > 0:
                st.off_m[j] = (st.szm[j] / st.snm[j]
                                    - (H[j, 0] * mb[0] + H[j, 1] * mb[1] + H[j, 2] * mb[2]))
    q = st.q
    bg = st.bg
    ref_norm, ref_dip = align(fb, wb, mb, prm[P_INIT_USE_MAG] != 0, prm[P_INIT_GYRO_BIAS] != 0, q, bg)
    sc[S_MAG_REF_NORM] = prm[P_MAG_FIELD_NORM] if prm[P_MAG_FIELD_NORM] > 0 else ref_norm
    sc[S_MAG_REF_DIP] = ref_dip
    use_bg, use_ba = _bias_blocks(prm)
    st.P[:, :] = initial_covariance(prm[P_EKF_INIT_SIGMA_POS], prm[P_EKF_INIT_SIGMA_VEL],
                                    prm[P_EKF_INIT_SIGMA_ATT], prm[P_EKF_INIT_SIGMA_YAW],
                                    prm[P_EKF_INIT_SIGMA_GYRO_BIAS], prm[P_EKF_INIT_SIGMA_ACC_BIAS], use_bg, use_ba)


@njit_inline
def _bias_blocks(prm: F64) -> tuple[bool, bool]:
    """SPEC 7: which bias blocks the filter estimates (ekf_bias_states bit0 gyro, bit1 accel)."""
    b = int(prm[P_EKF_BIAS_STATES])
    return (b & 1) != 0, (b & 2) != 0


@njit_inline
def _process_noise(dt: float, prm: F64) -> F64:
    """SPEC 7: the diagonal process noise Q of a step of dt seconds."""
    use_bg, use_ba = _bias_blocks(prm)
    qd: F64 = process_noise(dt, prm[P_EKF_SIGMA_ACC], prm[P_EKF_SIGMA_GYRO], prm[P_EKF_SIGMA_GYRO_BIAS],
                            prm[P_EKF_SIGMA_ACC_BIAS], use_bg, use_ba)
    return qd


@njit_inline
def _gap_hold(st: KernelState, dt: float, prm: F64, rate: float) -> bool:
    """SPEC 8.1 hold, after the alignment: the state is held across the gap (nothing integrated through it); the
    covariance grows by the process noise of the missing interval (F = I: no mechanisation ran over it); the
    stance run restarts. Returns whether the foot was in stance before the gap."""
    sc = st.sc
    qg = _process_noise(dt - 1.0 / rate, prm)
    for i in range(NX):
        st.P[i, i] += qg[i]
    for i in range(3):
        st.what_prev[i] = math.nan
    still_before: bool = sc[S_STANCE_RUN] > 0
    sc[S_STANCE_RUN] = 0.0
    sc[S_MAG_DONE] = 0.0
    return still_before


@njit_inline
def _propagate(st: KernelState, w: F64, f: F64, dt: float, prm: F64, what: F64, fhat: F64) -> None:
    """SPEC 5, SPEC 8 step 3: the strapdown step with the bias-corrected rate and specific force (what, fhat,
    written in place for the detector)."""
    for i in range(3):
        what[i] = w[i] - st.bg[i]
        fhat[i] = f[i] - st.ba[i]
    what_prev = st.what_prev
    ins_step(st.q, st.v, st.p, what, fhat, dt, prm[P_GRAVITY], st.f_n, what_prev, int(prm[P_INS_ORDER]))
    for i in range(3):
        what_prev[i] = what[i]


@njit_inline
def _detect(st: KernelState, what: F64, fhat: F64, prm: F64) -> float:
    """SPEC 6, SPEC 8 step 4: the detector statistic of a navigating sample. The sample that ended the alignment
    was pushed (raw) by it already: its statistic stands."""
    sc = st.sc
    T: float
    if sc[S_JUST_ALIGNED] != 0:
        sc[S_JUST_ALIGNED] = 0.0
        T = sc[S_TA_END]
    else:
        T = detector_step(st.ring_f, st.ring_w, st.dcnt, fhat, what, int(prm[P_DETECTOR_TYPE]),
                          prm[P_DETECTOR_SIGMA_A], prm[P_DETECTOR_SIGMA_G], prm[P_GRAVITY])
    return T


@njit_inline
def _detector_threshold(st: KernelState, T: float, prm: F64) -> float:
    """SPEC 6: the threshold in force at this sample. Adaptive (detector_adapt = c > 0): c x the minimum statistic
    of the previous low region, clamped to [detector_gamma, detector_gamma_max], computed before this sample
    updates the region tracking; else detector_gamma."""
    sc = st.sc
    gam: float = prm[P_DETECTOR_GAMMA]
    if prm[P_DETECTOR_ADAPT] > 0:
        if math.isfinite(sc[S_PREV_MIN]):
            gam = min(prm[P_DETECTOR_GAMMA_MAX], max(prm[P_DETECTOR_GAMMA], prm[P_DETECTOR_ADAPT] * sc[S_PREV_MIN]))
        if math.isfinite(T) and T < prm[P_DETECTOR_GAMMA_MAX]:
            sc[S_IN_LOW] = 1.0
            sc[S_RUN_MIN] = min(sc[S_RUN_MIN], T)
        elif sc[S_IN_LOW] != 0:
            sc[S_IN_LOW] = 0.0
            sc[S_PREV_MIN] = sc[S_RUN_MIN]
            sc[S_RUN_MIN] = math.inf
    return gam


@njit_inline
def _predict(st: KernelState, dt: float, prm: F64, rate: float, qd: F64, o_rec: F64, kk: int) -> F64:
    """SPEC 7 predict, SPEC 8 step 5 (qd: the nominal step's Q; an irregular step gets its own). Returns R(q) of
    the predict, which the ARU uses; keeps the smoother's record of the sample when it is on (SPEC 10)."""
    q = st.q
    R: F64 = quat_to_rot(q)
    qdk = qd if dt == 1.0 / rate else _process_noise(dt, prm)
    predict(st.P, R, st.f_n, dt, qdk)
    if o_rec.shape[0] > 0:
        record_predicted(o_rec[kk], q, st.v, st.p, st.bg, st.ba, st.f_n, dt, st.P)
    return R


@njit_inline
def _aiding(st: KernelState, stance: bool, w: F64, m: F64, R: F64, prm: F64, rate: float, y3: F64) -> int:
    """SPEC 8 step 6, the aiding scheduler (the role of PX4 ECL's control.cpp): in stance the ZUPT (7.1), then the
    ARU once the stance has lasted ekf_aru_min_still_s (7.2), then one magnetometer heading per stance after
    mag_stance_delay samples (7.3); out of stance the stance run and the heading's once-per-stance flag reset.
    Returns the status bits of the updates."""
    sc = st.sc
    if not stance:
        sc[S_STANCE_RUN] = 0.0
        sc[S_MAG_DONE] = 0.0
        return 0
    status = ST_STANCE | ST_ZUPT
    sc[S_STANCE_RUN] += 1.0
    _zupt_update(st, prm, y3)
    use_bg, _ = _bias_blocks(prm)
    if prm[P_EKF_ARU] != 0 and use_bg and sc[S_STANCE_RUN] > prm[P_EKF_ARU_MIN_STILL_S] * rate:
        _aru_update(st, w, R, prm, y3)
    if (prm[P_MAG_ENABLE] != 0 and sc[S_MAG_DONE] == 0 and sc[S_STANCE_RUN] > prm[P_MAG_STANCE_DELAY]
            and math.isfinite(m[0]) and math.isfinite(sc[S_MAG_REF_NORM])):
        sc[S_MAG_DONE] = 1.0   # the attempt counts: no second try in this stance
        status |= _mag_update(st, m, prm)
    return status


@njit_inline
def _zupt_update(st: KernelState, prm: F64, y3: F64) -> None:
    """SPEC 7.1: the zero-velocity update (y = -v), with the ekf_zupt_yaw_lock gain constraints."""
    q, v = st.q, st.v
    for i in range(3):
        y3[i] = -v[i]
    update_block(st.P, IV, 3, prm[P_EKF_SIGMA_ZUPT] ** 2, y3, q, v, st.p, st.bg, st.ba, int(prm[P_EKF_ZUPT_YAW_LOCK]),
                 quat_to_rot(q))


@njit_inline
def _aru_update(st: KernelState, w: F64, R: F64, prm: F64, y3: F64) -> None:
    """SPEC 7.2: the angular-rate update (y = w - b_g, b_g after the ZUPT), R the predict's rotation."""
    bg = st.bg
    for i in range(3):
        y3[i] = w[i] - bg[i]
    update_block(st.P, IBG, 3, prm[P_EKF_SIGMA_ARU] ** 2, y3, st.q, st.v, st.p, bg, st.ba, 0, R)


@njit_inline
def _mag_update(st: KernelState, m: F64, prm: F64) -> int:
    """SPEC 7.3: one magnetometer heading update, unless the field's norm or dip or the innovation gate rejects
    it. Returns ST_MAG_USED or ST_MAG_REJECTED."""
    sc, P = st.sc, st.P
    q = st.q
    R = quat_to_rot(q)
    roll, pitch, yaw = rot_to_euler(R)
    mn = R @ m
    nrm = math.sqrt(mn[0] ** 2 + mn[1] ** 2 + mn[2] ** 2)
    dip = math.atan2(-mn[2], math.sqrt(mn[0] ** 2 + mn[1] ** 2))
    y = level_heading(m, roll, pitch) - yaw
    while y > math.pi:
        y -= 2 * math.pi
    while y <= -math.pi:
        y += 2 * math.pi
    S = P[ITH + 2, ITH + 2] + prm[P_MAG_SIGMA_HEADING] ** 2
    if (abs(nrm - sc[S_MAG_REF_NORM]) > prm[P_MAG_REJECT_NORM] or abs(dip - sc[S_MAG_REF_DIP]) > prm[P_MAG_REJECT_DIP]
            or y * y / S > prm[P_MAG_GATE]):
        return ST_MAG_REJECTED
    y1 = np.full(1, y)
    update_block(P, ITH + 2, 1, prm[P_MAG_SIGMA_HEADING] ** 2, y1, q, st.v, st.p, st.bg, st.ba, 0, R)
    return ST_MAG_USED


@njit_inline
def _navigate(st: KernelState, w: F64, f: F64, m: F64, dt: float, gap: bool, still_before: bool, prm: F64,
              rate: float, qd: F64, o_rec: F64, kk: int, scratch: F64) -> tuple[int, float, float]:
    """SPEC 8 steps 3-6 of a sample after the alignment with a valid inertial sample: propagate, detect (and the
    tilt release after a gap in motion, 8.1), predict, aiding. Returns (status, T, threshold)."""
    what, fhat, y3 = scratch[0], scratch[1], scratch[2]
    _propagate(st, w, f, dt, prm, what, fhat)
    T = _detect(st, what, fhat, prm)
    gam = _detector_threshold(st, T, prm)
    stance = (not math.isfinite(T)) or T < gam
    status = 0
    if gap and not (still_before and stance):
        # the foot moved across the gap: its tilt is unknown; the ZUPTs of the next stance re-level it
        _gap_release_tilt(st.P)
        status |= ST_RELEVEL
    R = _predict(st, dt, prm, rate, qd, o_rec, kk)
    status |= _aiding(st, stance, w, m, R, prm, rate, y3)
    return status, T, gam


@njit_inline
def _output(st: KernelState, kk: int, status: int, gap: bool, w: F64, f: F64, o_p: F64, o_v: F64, o_q: F64,
            o_bg: F64, o_ba: F64, o_status: I64, o_P: F64, o_w: F64, o_f: F64, o_rec: F64) -> None:
    """SPEC 8 step 7: the sample's outputs (and the updated covariance into the smoother's record)."""
    P = st.P
    if o_rec.shape[0] > 0 and o_rec[kk, REC_VALID] != 0:
        o_rec[kk, REC_PPOST:REC_PPOST + NX * NX] = P.reshape(NX * NX)
    o_status[kk] = status | ST_GAP if gap else status
    for i in range(3):
        o_p[kk, i] = st.p[i]
        o_v[kk, i] = st.v[i]
        o_bg[kk, i] = st.bg[i]
        o_ba[kk, i] = st.ba[i]
        o_w[kk, i] = w[i]
        o_f[kk, i] = f[i]
    for i in range(4):
        o_q[kk, i] = st.q[i]
    for i in range(NX):
        o_P[kk, i] = P[i, i]


@njit
def _kernel(t: F64, Zg: F64, Za: F64, Zm: F64, St: U8, Sm: U8, H: F64, row_sensor: I64, row_r: F64, sg2: F64,
            sa2: F64, sm2: F64, nsens: int, prm: F64, rate: float, st: KernelState, o_p: F64, o_v: F64, o_q: F64,
            o_bg: F64, o_ba: F64, o_status: I64, o_detT: F64, o_P: F64, o_w: F64, o_f: F64, o_fdiT: F64,
            o_fault: I64, o_gamma: F64, o_rec: F64) -> int:
    """The sample loop (SPEC 8, the C core's nav_step per sample): gap test, fusion, then the alignment or the
    navigation blocks, then the outputs. o_rec with no rows: no smoother record. Returns n_align."""
    sc = st.sc
    w, f, m, dw = np.empty(3), np.empty(3), np.empty(3), np.zeros(3)
    scratch = np.zeros((3, 3))
    qd = _process_noise(1.0 / rate, prm)
    for kk in range(t.shape[0]):
        kg = int(sc[S_K])   # sample index from the start of the run
        dt, gap = _gap_test(st, t[kk], prm, rate)
        o_fault[kk] = _fuse(st, Zg[kk], Za[kk], Zm[kk], St[kk], Sm[kk], H, row_sensor, row_r, sg2, sa2, sm2, nsens,
                            prm, dt, w, dw, f, m, o_fdiT[kk])
        status = 0
        if sc[S_ALIGNING] != 0:
            status = _align_step(st, kg, w, f, m, Zg[kk], Za[kk], Zm[kk], H, prm, rate)
            if sc[S_ALIGNING] != 0:
                o_detT[kk] = sc[S_TA_END]
        if sc[S_ALIGNING] == 0:
            dt_step = dt
            still_before = False
            if gap:
                still_before = _gap_hold(st, dt, prm, rate)
                dt_step = 1.0 / rate
            if not (math.isfinite(w[0]) and math.isfinite(f[0])):
                o_detT[kk] = math.nan   # no usable inertial sample: hold the state (the timestamps carry the gap)
            else:
                status, T, gam = _navigate(st, w, f, m, dt_step, gap, still_before, prm, rate, qd, o_rec, kk,
                                           scratch)
                o_detT[kk] = T
                o_gamma[kk] = gam
        _output(st, kk, status, gap, w, f, o_p, o_v, o_q, o_bg, o_ba, o_status, o_P, o_w, o_f, o_rec)
        sc[S_K] = kg + 1
    return int(sc[S_N_ALIGN])


def _param_vector(cfg: NavConfig) -> F64:
    """The kernel's parameter vector, indexed by reference.params_gen (generated from protocols/params.yaml): the
    config's value of each parameter; the device-only rows (link, output and flow settings, which no NavConfig
    field carries and the kernel never reads) keep their table defaults."""
    d = cfg.as_dict()
    return np.array([float(d[n]) if n in d else float(_params.BY_NAME[n].default) for n in NAMES])


def geometry_from_config(cfg: NavConfig, present: tuple[int, ...] = (0, 1, 2, 3)) -> geo.ArrayGeometry:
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
    sigma: dict[str, F64]   # per-sensor noise sigmas {"gyro", "acc", "mag"}: (N,)
    sig2: tuple[F64, F64, F64]   # per-row variances (gyro, acc, mag)
    prm: F64                # the parameter vector (indexed by reference.params_gen)
    rate: float
    mode: str
    N: int

    @property
    def n_align_min(self) -> int:
        """Samples the still-start alignment needs at least (SPEC 4: round(init_time_s * rate))."""
        return max(1, int(round(self.cfg.init_time_s * self.rate)))

    def rows(self, gyro: F64, acc: F64, mag: F64 | None) -> tuple[F64, F64, F64]:
        """(Zg, Za, Zm) measurement rows of per-sensor readings (K, N, 3); mag None: invalid (NaN)."""
        M = np.full(gyro.shape, np.nan) if mag is None else mag
        return (stack_rows(gyro, self.rs, self.ra), stack_rows(acc, self.rs, self.ra), stack_rows(M, self.rs, self.ra))


def setup(cfg: NavConfig | None, geometry: geo.ArrayGeometry | None, n_sensors: int, rate: float,
          mode: str | None = None, sigma: Sigmas | None = None) -> Setup:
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
    sg2, sa2, sm2 = (np.ascontiguousarray(sigma_n[ch][rs] ** 2, dtype=np.float64) for ch in ("gyro", "acc", "mag"))
    sig2 = (sg2, sa2, sm2)
    return Setup(cfg, geometry, np.ascontiguousarray(H), rs, ra, np.ascontiguousarray(geometry.r[rs]), sigma_n, sig2,
                 _param_vector(cfg), float(rate), mode, N)


class Navigator:
    """The sample loop over consecutive chunks of one record: `step` continues exactly where the previous call
    stopped (the KernelState carries everything), so the chunk size never changes a number."""

    def __init__(self, s: Setup, record: bool = False):
        self.setup = s
        self.record = bool(record)   # keep the smoother's forward record (REC_WIDTH floats per sample)
        self.state = new_state(s.H.shape[0], s.N, int(s.cfg.detector_window))
        self.timing = timing.Aligner.from_setup(s)   # SPEC 2.1: None unless timing_align

    @property
    def n_samples(self) -> int:
        return int(self.state.sc[S_K])

    @property
    def aligned(self) -> bool:
        return bool(self.state.sc[S_ALIGNING] == 0)

    @property
    def n_align(self) -> int:
        return int(self.state.sc[S_N_ALIGN])

    @property
    def n_gaps(self) -> int:
        return int(self.state.sc[S_N_GAPS])

    def step(self, t: npt.ArrayLike, Zg: npt.ArrayLike, Za: npt.ArrayLike, Zm: npt.ArrayLike,
             St: npt.ArrayLike | None = None, Sm: npt.ArrayLike | None = None) -> NavResult:
        """Run the loop over one chunk: t (K,) s (the run's time base), measurement rows (K, m) per channel;
        St, Sm (K, N) the sensors' stream status of each sample and of its held magnetometer sample (SPEC 3 status;
        None: all 0)."""
        s = self.setup
        t = np.ascontiguousarray(t, float)
        K = t.shape[0]
        St = _status_array(St, K, s.N, "status")
        Sm = _status_array(Sm, K, s.N, "mag status")
        out = {k: np.empty((K, 3)) for k in ("p", "v", "bg", "ba", "w", "f", "fdiT")}
        o_q = np.empty((K, 4))
        o_status = np.empty(K, np.int64)
        o_detT = np.empty(K)
        o_P = np.empty((K, NX))
        o_fault = np.empty(K, np.int64)
        o_gamma = np.full(K, np.nan)
        o_rec = np.zeros((K if self.record else 0, REC_WIDTH))
        if K and self.timing is not None:   # the fusion input at one common instant (SPEC 2.1)
            Zg, Za = self.timing.step(t, Zg, Za)
        if K:
            _kernel(t, np.ascontiguousarray(Zg, float), np.ascontiguousarray(Za, float),
                    np.ascontiguousarray(Zm, float), St, Sm, s.H, s.rs, s.row_r, s.sig2[0], s.sig2[1], s.sig2[2], s.N,
                    s.prm, s.rate, self.state, out["p"], out["v"], o_q, out["bg"], out["ba"], o_status, o_detT, o_P,
                    out["w"], out["f"], out["fdiT"], o_fault, o_gamma, o_rec)
        return NavResult(t, out["p"], out["v"], o_q, out["bg"], out["ba"], (o_status & ST_STANCE) != 0, o_status,
                         o_detT, o_gamma, o_P, out["w"], out["f"], out["fdiT"], o_fault, self.n_align, self.aligned,
                         o_rec if self.record else None)


def sensor_mask(fault: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """Per sample, bit i = sensor i flagged on any channel (FDI, bits 4c + i) or by its stream status (bit 16 + i):
    the nav_solution frame's fault_mask bits 0-3 (SPEC 3)."""
    f = np.asarray(fault, np.int64)
    out = np.zeros(f.shape, np.uint8)
    for sh in (0, 4, 8, FB_STATUS):
        out |= ((f >> sh) & 0xF).astype(np.uint8)
    return out


def _status_array(S: npt.ArrayLike | None, K: int, N: int, what: str) -> U8:
    if S is None:
        return np.zeros((K, N), np.uint8)
    S = np.asarray(S)
    if S.shape != (K, N):
        raise InputError(f"{what} must be (K, N) = {(K, N)}, got {S.shape}")
    return np.ascontiguousarray(S, np.uint8)


def hold_status(t: np.ndarray, mag_t: np.ndarray, mag_status: np.ndarray, max_age: float) -> np.ndarray:
    """The magnetometer status per IMU sample, held like the magnetometer sample itself (SPEC 2 hold): (M, N) ->
    (K, N), 0 where no magnetometer sample is valid."""
    K, N = len(t), mag_status.shape[1]
    out = np.zeros((K, N), np.uint8)
    if len(mag_t) == 0:
        return out
    idx = np.searchsorted(mag_t, t + 1e-9, side="right") - 1
    ok = idx >= 0
    age = np.where(ok, t - mag_t[np.clip(idx, 0, None)], np.inf)
    ok &= age <= max_age
    out[ok] = mag_status[idx[ok]]
    return out


def invalid_to_nan(S: np.ndarray, status: np.ndarray) -> np.ndarray:
    """Readings (K, N, 3) of sensors whose status says missing / bus error -> NaN (no reading; SPEC 3 status)."""
    bad = (np.asarray(status) & SS_INVALID) != 0
    return np.where(bad[:, :, None], np.nan, S) if bad.any() else S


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
    rows: tuple[F64, F64, F64]   # (Zg, Za, Zm): stacked measurement rows per channel
    sigma: dict[str, F64]  # per-sensor noise sigmas {"gyro", "acc", "mag"}: (N,)
    status: tuple[U8, U8]  # (St, Sm) (K, N) uint8: each sample's stream status and its held magnetometer's
    rate: float
    mode: str
    K: int
    N: int
    setup: Setup | None = None


def prepare_inputs(t: npt.ArrayLike, gyro: npt.ArrayLike, acc: npt.ArrayLike, mag: npt.ArrayLike | None = None,
                   geometry: geo.ArrayGeometry | None = None, cfg: NavConfig | None = None, *,
                   rate: float | None = None, mode: str | None = None, sigma: Sigmas | None = None,
                   mag_t: npt.ArrayLike | None = None, status: npt.ArrayLike | None = None,
                   mag_status: npt.ArrayLike | None = None) -> PreparedInputs:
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
    St = _status_array(status, K, N, "status")
    Sm = np.zeros((K, N), np.uint8)
    if mag is None:
        M = None
    else:
        mag = np.asarray(mag, float)
        if mag_t is not None:
            mt = np.asarray(mag_t, float)
            M = hold_mag(t, mt, mag, s.cfg.mag_max_age_s)
            if mag_status is not None:
                ms = np.asarray(mag_status)
                if ms.shape != (len(mt), N):
                    raise InputError(f"mag_status must be (M, N) = {(len(mt), N)} like mag, got {ms.shape}")
                Sm = hold_status(t, mt, ms.astype(np.uint8), s.cfg.mag_max_age_s)
        elif mag.shape == gyro.shape:
            M = mag
            if mag_status is not None:
                Sm = _status_array(mag_status, K, N, "mag_status")
        else:
            raise InputError(f"mag must be (K, N, 3) like gyro or come with mag_t; got {mag.shape}")
        M = invalid_to_nan(M, Sm)
    gyro, acc = invalid_to_nan(gyro, St), invalid_to_nan(acc, St)
    return PreparedInputs(t, s.cfg, s.geometry, s.H, s.rs, s.ra, s.rows(gyro, acc, M), s.sigma, (St, Sm), s.rate,
                          s.mode, K, N, s)


def run(t: npt.ArrayLike, gyro: npt.ArrayLike, acc: npt.ArrayLike, mag: npt.ArrayLike | None = None,
        geometry: geo.ArrayGeometry | None = None, cfg: NavConfig | None = None, *,
        rate: float | None = None, mode: str | None = None, sigma: Sigmas | None = None,
        mag_t: npt.ArrayLike | None = None, chunk: int | None = None, status: npt.ArrayLike | None = None,
        mag_status: npt.ArrayLike | None = None, record: bool = False) -> NavResult:
    """Run the pipeline on arrays: t (K,) s; gyro rad/s, acc m/s^2, mag uT (K, N, 3) in each sensor's frame.

    mag may be None, or (M, N, 3) with its own times mag_t (held per SPEC 2), or (K, N, 3) aligned to t.
    sigma: optional per-sensor noise sigmas {"gyro": (N,), "acc": (N,), "mag": (N,)} for WLS (fusion_mode 1).
    chunk: run the loop over chunks of this many samples (the same result; for tests of the chunked state).
    status: per-sensor stream status (K, N) (protocols sensor_status bits, as on the wire); mag_status the
    magnetometer samples' ((M, N) with mag_t, else (K, N)): SPEC 3 status.
    record: keep the forward record the offline smoother needs (reference.smoother.smooth; ~3.8 kB per sample)."""
    pi = prepare_inputs(t, gyro, acc, mag, geometry, cfg, rate=rate, mode=mode, sigma=sigma, mag_t=mag_t,
                        status=status, mag_status=mag_status)
    assert pi.setup is not None   # prepare_inputs always sets it
    check_alignable(pi.K, pi.setup)
    nav = Navigator(pi.setup, record)
    Zg, Za, Zm = pi.rows
    step = pi.K if not chunk else max(1, int(chunk))
    St, Sm = pi.status
    parts = [nav.step(pi.t[a:a + step], Zg[a:a + step], Za[a:a + step], Zm[a:a + step], St[a:a + step],
                      Sm[a:a + step]) for a in range(0, pi.K, step)]
    return NavResult.concat(parts)
