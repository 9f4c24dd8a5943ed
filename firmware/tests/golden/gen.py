"""Golden fixtures for the C core's navigation blocks, produced by the reference pipeline's per-block functions.

    python firmware/tests/golden/gen.py [--out firmware/tests/golden/fixtures.h] [--out-nav .../fixtures_nav.h]

fixtures.h holds the blocks' fixtures (firmware/tests/test_golden.c), fixtures_nav.h the fixtures of the sub-blocks
of one navigation sample (reference/SPEC.md 8.2: reference.pipeline._X against firmware/core/nav.c nav_X, checked by
firmware/tests/test_nav.c).

Every input is drawn from a seeded generator and rounded to float32 first, so the reference (float64) and the C
core (float32) start from the same numbers; the expected outputs are the reference's float64 results written with
17 significant digits. firmware/tests/test_golden.c compares the C blocks against them within the tolerances
documented there; tests/test_golden_fixtures.py regenerates this file and fails if the committed one is stale.
Output is deterministic (no timestamps), written atomically.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))

from common.files import atomic_write  # noqa: E402
from reference import detectors, ekf, fusion, geometry as geo, ins  # noqa: E402

F32 = np.float32


def f32(a):
    return np.asarray(a, dtype=np.float64).astype(F32).astype(np.float64)


def c_arr(name: str, a, ctype: str = "float") -> str:
    flat = np.asarray(a).reshape(-1)
    if ctype in ("float", "double"):
        suffix = "f" if ctype == "float" else ""
        vals = []
        for v in flat:
            v = float(v)
            if not math.isfinite(v):
                vals.append("NAN" if math.isnan(v) else ("INFINITY" if v > 0 else "-INFINITY"))
                continue
            t = f"{v:.17g}"
            if "." not in t and "e" not in t:
                t += ".0"
            vals.append(t + suffix)
    else:
        vals = [str(int(v)) for v in flat]
    body = ",\n    ".join(", ".join(vals[i:i + 6]) for i in range(0, len(vals), 6))
    return f"static const {ctype} {name}[{len(flat)}] = {{\n    {body}}};\n"


def gen_fusion(rng, out):
    """channel_step: triad (isolation of a faulty sensor) and paper (detection only) designs, several samples."""
    cases = []
    g = geo.pyramid()
    for mode in ("triad", "paper"):
        H, rs, ra = geo.design_matrix(g, mode)
        H32 = f32(H)   # the C core builds H in float32 from the same geometry; use the rounded one on both sides
        m = H.shape[0]
        sig2 = f32(np.full(m, 0.05 ** 2))
        for case in range(6):
            x = f32(rng.normal(0, 3.0, 3))
            z = H32 @ x + rng.normal(0, 0.05, m)
            if case >= 2:                     # a fault on one sensor
                bad = case % 4
                z[rs == bad] += rng.choice([-1, 1]) * (1.0 + case)
            if case == 5:
                z[0] = np.nan                  # an invalid row
            z = f32(z)
            excl = np.zeros(4, bool)
            cnt = np.zeros(4, np.int64)
            xo = np.empty(3)
            T, det, iso, rows = fusion.channel_step(H32, rs.astype(np.int64), sig2, z, 0, excl, cnt, True,
                                                    mode == "triad", 0.02, 4.75, 5, xo)
            cases.append((mode, z, sig2, xo.copy(), T, int(det), int(iso), int(rows)))
    n = len(cases)
    out.append(f"#define G_FU_N {n}\n")
    out.append(c_arr("g_fu_mode", [0 if c[0] == "paper" else 1 for c in cases], "int"))
    out.append(c_arr("g_fu_z", np.stack([np.pad(c[1], (0, 12 - c[1].size), constant_values=0.0) for c in cases])))
    out.append(c_arr("g_fu_sig2", np.stack([np.pad(c[2], (0, 12 - c[2].size), constant_values=1.0) for c in cases])))
    out.append(c_arr("g_fu_x", np.stack([c[3] for c in cases]), "double"))
    out.append(c_arr("g_fu_T", [c[4] for c in cases], "double"))
    out.append(c_arr("g_fu_det", [c[5] for c in cases], "int"))
    out.append(c_arr("g_fu_iso", [c[6] for c in cases], "int"))
    out.append(c_arr("g_fu_rows", [c[7] for c in cases], "int"))
    # lever arm on the triad design
    H, rs, ra = geo.design_matrix(g, "triad")
    H32 = f32(H)
    rr = f32(g.r[rs])
    z = f32(rng.normal(0, 9.0, 12))
    w = f32(rng.normal(0, 3.0, 3))
    dw = f32(rng.normal(0, 50.0, 3))
    zl = fusion.lever_arm_correct(H32, rr, z, w, dw)
    out.append(c_arr("g_la_z", z) + c_arr("g_la_w", w) + c_arr("g_la_dw", dw) + c_arr("g_la_out", zl, "double"))


def gen_ins(rng, out):
    n = 8
    q0, v0, p0, wh, fh, qo, vo, po, fno, wp = [], [], [], [], [], [], [], [], [], []
    for k in range(n):
        order = k % 2                       # even cases rectangular, odd cases trapezoid + coning (ins_order 1)
        q = rng.normal(size=4)
        q = f32(q / np.linalg.norm(q))
        v = f32(rng.normal(0, 2, 3))
        p = f32(rng.normal(0, 30, 3))
        w = f32(rng.normal(0, 4, 3))
        f = f32(rng.normal(0, 15, 3))
        w_prev = f32(w + rng.normal(0, 0.5, 3)) if k != 7 else np.full(3, np.nan)  # NaN: first step, order 0
        qq, vv, pp, fn = q.copy(), v.copy(), p.copy(), np.empty(3)
        ins.ins_step(qq, vv, pp, w, f, 0.001, 9.81, fn, w_prev, order)
        for lst, val in zip((q0, v0, p0, wh, fh, qo, vo, po, fno, wp), (q, v, p, w, f, qq, vv, pp, fn, w_prev)):
            lst.append(val)
    out.append(f"#define G_INS_N {n}\n")
    for name, lst in zip(("q0", "v0", "p0", "w", "f", "wp"), (q0, v0, p0, wh, fh, wp)):
        out.append(c_arr(f"g_ins_{name}", np.stack(lst)))
    for name, lst in zip(("q", "v", "p", "fn"), (qo, vo, po, fno)):
        out.append(c_arr(f"g_ins_{name}", np.stack(lst), "double"))
    # alignment from window means
    fb = f32([0.8, -0.5, 9.7])
    wb = f32([0.01, -0.02, 0.005])
    mb = f32([20.0, 5.0, -40.0])
    q, bg = np.empty(4), np.empty(3)
    norm, dip = ins.align(fb, wb, mb, True, True, q, bg)
    out.append(c_arr("g_al_in", np.concatenate([fb, wb, mb])) + c_arr("g_al_q", q, "double") + c_arr("g_al_bg", bg, "double")
               + c_arr("g_al_ref", [norm, dip], "double"))


def gen_detector(rng, out):
    W, K = 5, 12
    f = f32(np.array([0, 0, 9.81]) + rng.normal(0, 0.3, (K, 3)))
    w = f32(rng.normal(0, 0.05, (K, 3)))
    Ts = []
    for dtype in (detectors.GLRT, detectors.MV, detectors.MAG, detectors.ARE):
        rf, rw, cnt = detectors.new_state(W)
        Ts.append([detectors.detector_step(rf, rw, cnt, f[k], w[k], dtype, 0.01, 0.0017453292, 9.81)
                   for k in range(K)])
    out.append(f"#define G_DET_W {W}\n#define G_DET_K {K}\n")
    out.append(c_arr("g_det_f", f) + c_arr("g_det_w", w) + c_arr("g_det_T", np.array(Ts), "double"))


def gen_ekf(rng, out):
    P = ekf.initial_covariance(1e-3, 1e-2, 1e-2, 2e-2, 1e-3, 5e-2, True, True)
    A = rng.normal(0, 1e-3, (15, 15))
    P = f32(P + A @ A.T)                    # a full SPD covariance, float32-representable
    q = rng.normal(size=4)
    q = f32(q / np.linalg.norm(q))
    R = f32(ins.quat_to_rot(q))
    fn = f32([0.3, -0.2, 9.9])
    qd = f32(ekf.process_noise(0.001, 0.1, 1e-4, 1e-5, 1e-4, True, True))
    Pp = P.copy()
    ekf.predict(Pp, R, fn, 0.001, qd)
    out.append(c_arr("g_ekf_P0", P) + c_arr("g_ekf_q", q) + c_arr("g_ekf_fn", fn) + c_arr("g_ekf_qd", qd)
               + c_arr("g_ekf_Ppred", Pp, "double"))
    # updates from the predicted P (rounded to float32, as the C side holds it)
    P1 = f32(Pp)
    cases = [("zupt", ekf.IV, 3, 0.01 ** 2, 3), ("aru", ekf.IBG, 3, 0.0087 ** 2, 0), ("mag", ekf.ITH + 2, 1, 0.1 ** 2, 0)]
    v = f32(rng.normal(0, 0.05, 3))
    p = f32(rng.normal(0, 10, 3))
    bg = f32(rng.normal(0, 1e-3, 3))
    ba = f32(rng.normal(0, 1e-2, 3))
    out.append(c_arr("g_upd_P", P1) + c_arr("g_upd_v", v) + c_arr("g_upd_p", p) + c_arr("g_upd_bg", bg)
               + c_arr("g_upd_ba", ba))
    for name, i0, m, rv, lock in cases:
        y = f32(-v if name == "zupt" else (rng.normal(0, 2e-3, 3) if name == "aru" else [0.05]))
        PP, qq, vv, pp, gg, aa = P1.copy(), q.copy(), v.copy(), p.copy(), bg.copy(), ba.copy()
        nis = ekf.update_block(PP, i0, m, rv, np.asarray(y, float), qq, vv, pp, gg, aa, lock, R)
        d = "double"
        out.append(c_arr(f"g_upd_{name}_y", y) + c_arr(f"g_upd_{name}_P", PP, d) + c_arr(f"g_upd_{name}_q", qq, d)
                   + c_arr(f"g_upd_{name}_v", vv, d) + c_arr(f"g_upd_{name}_p", pp, d)
                   + c_arr(f"g_upd_{name}_bg", gg, d) + c_arr(f"g_upd_{name}_ba", aa, d)
                   + c_arr(f"g_upd_{name}_nis", [nis], d))
        out.append(f"#define G_UPD_{name.upper()}_I0 {i0}\n#define G_UPD_{name.upper()}_M {m}\n"
                   f"#define G_UPD_{name.upper()}_LOCK {lock}\n"
                   f"static const float g_upd_{name}_rvar = {float(np.float32(rv)):.17g}f;\n")


# ---- sub-blocks of one navigation sample (SPEC 8.2): reference.pipeline._X -> nav.c nav_X
NAV_RATE = 1000.0
# parameters the sub-block fixtures set (the rest are the params.yaml defaults on both sides); float32 values
NAV_OVERRIDES = {"detector_adapt": 3.0, "ekf_aru_min_still_s": 0.0045, "mag_enable": 1, "mag_stance_delay": 2,
                 "mag_reject_norm": 4.0}


def _nav_cfg():
    from reference.config import defaults
    return defaults().replace(**{k: (float(np.float32(v)) if isinstance(v, float) else v)
                                 for k, v in NAV_OVERRIDES.items()})


def _nav_state(pl, m):
    return pl.new_state(m, 4, 3)


def _spd(rng, scale=1e-3):
    from reference import ekf as _ekf
    P = _ekf.initial_covariance(1e-3, 1e-2, 1e-2, 2e-2, 1e-3, 5e-2, True, True)
    A = rng.normal(0, scale, (15, 15))
    return f32(P + A @ A.T)


def _unit_q(rng, tilt=0.1):
    q = np.array([1.0, *rng.normal(0, tilt, 3)])
    return f32(q / np.linalg.norm(q))


def gen_nav_threshold(pl, prm, rng, out):
    """_detector_threshold: adaptive threshold over a statistic sequence with low regions, a NaN and peaks."""
    T = []
    for region in range(4):
        T += list(f32(rng.uniform(2e3, 2e5, 5)))
        T += [float(f32(rng.uniform(4e5, 2e6)))] * 2
    T[9] = math.nan
    st = _nav_state(pl, 12)
    gam = [pl._detector_threshold(st, t, prm) for t in T]
    out.append(f"#define G_NTH_K {len(T)}\n" + c_arr("g_nth_T", T) + c_arr("g_nth_gam", gam, "double")
               + c_arr("g_nth_end", [st.sc[pl.S_IN_LOW], st.sc[pl.S_RUN_MIN], st.sc[pl.S_PREV_MIN]], "double"))


def gen_nav_align(pl, prm, rng, out):
    """_align_accumulate over a still start (some magnetometer samples and rows invalid), then _align_finish."""
    H, rs, ra = geo.design_matrix(geo.pyramid(), "triad")
    H = f32(H)
    m = H.shape[0]
    st = _nav_state(pl, m)
    n = 30
    bias_g, bias_a, bias_m = rng.normal(0, 0.01, m), rng.normal(0, 0.05, m), rng.normal(0, 2.0, m)
    ins = {k: [] for k in ("w", "f", "m", "zg", "za", "zm")}
    for k in range(n):
        w = f32(rng.normal(0.01, 0.002, 3))
        f = f32(np.array([0.3, -0.2, 9.8]) + rng.normal(0, 0.02, 3))
        mm = f32(np.array([20.0, 5.0, -40.0]) + rng.normal(0, 0.3, 3)) if k % 7 else np.full(3, np.nan)
        zg, za, zm = f32(H @ w + bias_g), f32(H @ f + bias_a), f32(H @ mm + bias_m)
        if k == 4:
            zg[2] = za[5] = np.nan
        if k % 5 == 3:
            zm[7] = np.nan
        pl._align_accumulate(st, w, f, mm, zg, za, zm, H)
        for key, val in zip(ins, (w, f, mm, zg, za, zm)):
            ins[key].append(val)
    pl._align_finish(st, n, H, prm)
    out.append(f"#define G_NAL_N {n}\n#define G_NAL_M {m}\n" + c_arr("g_nal_H", H))
    for key, val in ins.items():
        out.append(c_arr(f"g_nal_{key}", np.stack(val)))
    out.append(c_arr("g_nal_off", np.stack([st.off_g, st.off_a, st.off_m]), "double")
               + c_arr("g_nal_q", st.q, "double")
               + c_arr("g_nal_bg", st.bg, "double")
               + c_arr("g_nal_ref", [st.sc[pl.S_MAG_REF_NORM], st.sc[pl.S_MAG_REF_DIP]], "double")
               + c_arr("g_nal_Pdiag", np.diag(st.P), "double")
               + c_arr("g_nal_counts", [st.sc[pl.S_NF], st.sc[pl.S_NM], st.sc[pl.S_N_ALIGN]], "int"))


def _set_nominal(pl, st, q, v, p, bg, ba, P):
    st.q[:] = q
    st.v[:] = v
    st.p[:] = p
    st.bg[:] = bg
    st.ba[:] = ba
    st.P[:, :] = P


def gen_nav_aiding(pl, prm, rng, out):
    """_aiding (the scheduler) over stances and swings: ZUPTs, ARUs in the long stance, one heading per stance
    (used, or rejected by the field norm), the run counters; R is R(q) before the sample's updates (as the predict
    hands it on)."""
    q, v, p = _unit_q(rng), f32(rng.normal(0, 0.05, 3)), f32(rng.normal(0, 5, 3))
    bg, ba, P = f32(rng.normal(0, 1e-3, 3)), f32(rng.normal(0, 1e-2, 3)), _spd(rng)
    m_n = np.array([0.0, 20.0, -40.0])
    st = _nav_state(pl, 12)
    _set_nominal(pl, st, q, v, p, bg, ba, P)
    st.sc[pl.S_MAG_REF_NORM] = float(f32(np.linalg.norm(m_n)))
    st.sc[pl.S_MAG_REF_DIP] = float(f32(math.atan2(40.0, 20.0)))
    pattern = [1] * 8 + [0] * 2 + [1] * 6 + [0] * 1 + [1] * 4
    ws, ms, status = [], [], []
    y3 = np.zeros(3)
    R0 = ins.quat_to_rot(q)
    for k, stance in enumerate(pattern):
        w = f32(rng.normal(0, 2e-3, 3))
        mb = R0.T @ m_n * (1.3 if 10 <= k < 17 else 1.0) + rng.normal(0, 0.2, 3)   # second stance: norm off
        mb = f32(mb)
        R = ins.quat_to_rot(st.q)
        status.append(pl._aiding(st, bool(stance), w, mb, R, prm, NAV_RATE, y3))
        ws.append(w)
        ms.append(mb)
    out.append(f"#define G_NAI_K {len(pattern)}\n" + c_arr("g_nai_stance", pattern, "int")
               + c_arr("g_nai_q0", q) + c_arr("g_nai_v0", v) + c_arr("g_nai_p0", p) + c_arr("g_nai_bg0", bg)
               + c_arr("g_nai_ba0", ba) + c_arr("g_nai_P0", P)
               + c_arr("g_nai_ref", [st.sc[pl.S_MAG_REF_NORM], st.sc[pl.S_MAG_REF_DIP]])
               + c_arr("g_nai_w", np.stack(ws)) + c_arr("g_nai_m", np.stack(ms)) + c_arr("g_nai_status", status, "int")
               + c_arr("g_nai_q", st.q, "double")
               + c_arr("g_nai_v", st.v, "double")
               + c_arr("g_nai_p", st.p, "double")
               + c_arr("g_nai_bg", st.bg, "double")
               + c_arr("g_nai_ba", st.ba, "double")
               + c_arr("g_nai_P", st.P, "double")
               + c_arr("g_nai_end", [st.sc[pl.S_STANCE_RUN], st.sc[pl.S_MAG_DONE]], "int"))


def gen_nav_propagate_predict(pl, prm, rng, out):
    """_propagate (strapdown, order 1 with the previous rate) then _predict with an irregular dt (its own Q)."""
    q, v, p = _unit_q(rng, 0.5), f32(rng.normal(0, 1, 3)), f32(rng.normal(0, 10, 3))
    bg, ba, P = f32(rng.normal(0, 1e-3, 3)), f32(rng.normal(0, 1e-2, 3)), _spd(rng)
    what_prev = f32(rng.normal(0, 2, 3))
    w, f = f32(rng.normal(0, 2, 3)), f32(np.array([0, 0, 9.8]) + rng.normal(0, 3, 3))
    dt = float(np.float32(0.0023))
    st = _nav_state(pl, 12)
    _set_nominal(pl, st, q, v, p, bg, ba, P)
    st.what_prev[:] = what_prev
    what, fhat = np.zeros(3), np.zeros(3)
    pl._propagate(st, w, f, dt, prm, what, fhat)
    qd = pl._process_noise(1.0 / NAV_RATE, prm)
    R = pl._predict(st, dt, prm, NAV_RATE, qd, np.zeros((0, pl.REC_WIDTH)), 0)
    out.append(c_arr("g_npp_q0", q) + c_arr("g_npp_v0", v) + c_arr("g_npp_p0", p) + c_arr("g_npp_bg0", bg)
               + c_arr("g_npp_ba0", ba) + c_arr("g_npp_P0", P) + c_arr("g_npp_wp", what_prev) + c_arr("g_npp_w", w)
               + c_arr("g_npp_f", f) + f"static const float g_npp_dt = {dt:.17g}f;\n"
               + c_arr("g_npp_q", st.q, "double")
               + c_arr("g_npp_v", st.v, "double")
               + c_arr("g_npp_p", st.p, "double")
               + c_arr("g_npp_fn", st.f_n, "double")
               + c_arr("g_npp_R", R, "double") + c_arr("g_npp_P", st.P, "double"))


def gen_nav_gap(pl, prm, rng, out):
    """_gap_hold after a 0.25 s gap in a stance (P grows by Q of the missing time) and _gap_release_tilt."""
    P = _spd(rng)
    dt = float(np.float32(0.25))
    st = _nav_state(pl, 12)
    st.P[:, :] = P
    st.sc[pl.S_STANCE_RUN] = 3.0
    still = pl._gap_hold(st, dt, prm, NAV_RATE)
    P_hold = st.P.copy()
    pl._gap_release_tilt(st.P)
    out.append(c_arr("g_ngp_P0", P) + f"static const float g_ngp_dt = {dt:.17g}f;\n"
               + f"#define G_NGP_STILL {int(still)}\n" + c_arr("g_ngp_Phold", P_hold, "double")
               + c_arr("g_ngp_Prel", st.P, "double"))


TIMING_CASE = {"gyro_delay_s": 5.9e-3, "accel_delay_s": 4.88e-3, "offsets_s": (0.0, 1.5e-4, 3.0e-4, 4.5e-4),
               "rate": 1000.0, "gap_max_periods": 5.0}


def gen_timing(out):
    """reference.timing (SPEC 2.1) over 14 samples of a 4-sensor triad design (rows sensor-major): a NaN row value,
    a whole invalid sample of one sensor and a gap (its history restarts); the per-row delays and the outputs."""
    from reference import timing
    rng = np.random.default_rng(20261219)
    c = {k: (tuple(float(f32(x)) for x in v) if isinstance(v, tuple) else float(f32(v)))
         for k, v in TIMING_CASE.items()}
    rs = np.repeat(np.arange(4), 3)
    K, m = 14, len(rs)
    t = np.arange(K) / c["rate"]
    t[9:] += 0.02   # a 20 ms gap before sample 9
    Zg, Za = f32(rng.normal(0, 1.0, (K, m))), f32(9.81 + rng.normal(0, 1.0, (K, m)))
    Zg[3, 4] = math.nan
    Za[5, 6:9] = math.nan
    al = timing.Aligner(rs, c["gyro_delay_s"], c["accel_delay_s"], c["offsets_s"], c["rate"], c["gap_max_periods"])
    og, oa = al.step(t, Zg, Za)
    out.append(f"\n/* SPEC 2.1 timing alignment (reference/timing.py) */\n#define G_TIM_K {K}\n#define G_TIM_M {m}\n"
               f"#define G_TIM_GYRO_DELAY {c['gyro_delay_s']!r}f\n#define G_TIM_ACCEL_DELAY {c['accel_delay_s']!r}f\n"
               f"#define G_TIM_RATE {c['rate']!r}f\n"
               + c_arr("g_tim_offsets", c["offsets_s"]) + c_arr("g_tim_t_us", np.rint(t * 1e6), "int")
               + c_arr("g_tim_zg", Zg) + c_arr("g_tim_za", Za) + c_arr("g_tim_eg", al.eg, "double")
               + c_arr("g_tim_ea", al.ea, "double") + c_arr("g_tim_og", og, "double")
               + c_arr("g_tim_oa", oa, "double"))


def generate_nav() -> str:
    from reference import pipeline as pl
    rng = np.random.default_rng(20261218)
    prm = pl._param_vector(_nav_cfg())
    out = ["/* GENERATED by firmware/tests/golden/gen.py from the sub-blocks of reference/pipeline.py (SPEC 8.2). "
           "Do not edit:\n * `make -C firmware golden` regenerates it; tests/test_golden_fixtures.py checks it is "
           "not stale. */\n",
           "#ifndef PYRANAV_GOLDEN_FIXTURES_NAV_H\n#define PYRANAV_GOLDEN_FIXTURES_NAV_H\n#include <math.h>\n\n",
           f"#define G_NAV_RATE {NAV_RATE:.1f}f\n"]
    for k, v in NAV_OVERRIDES.items():
        out.append(f"#define G_NAV_{k.upper()} {v!r}{'f' if isinstance(v, float) else 'u'}\n")
    gen_nav_threshold(pl, prm, rng, out)
    gen_nav_align(pl, prm, rng, out)
    gen_nav_aiding(pl, prm, rng, out)
    gen_nav_propagate_predict(pl, prm, rng, out)
    gen_nav_gap(pl, prm, rng, out)
    gen_timing(out)
    out.append("\n#endif\n")
    return "".join(out)


def generate() -> str:
    rng = np.random.default_rng(20261212)
    out = ["/* GENERATED by firmware/tests/golden/gen.py from the reference pipeline (reference/ (fusion, ins, detectors, ekf)). Do not edit:\n"
           " * `make -C firmware golden` regenerates it; tests/test_golden_fixtures.py checks it is not stale. */\n",
           "#ifndef PYRANAV_GOLDEN_FIXTURES_H\n#define PYRANAV_GOLDEN_FIXTURES_H\n#include <math.h>\n\n"]
    gen_fusion(rng, out)
    gen_ins(rng, out)
    gen_detector(rng, out)
    gen_ekf(rng, out)
    out.append("\n#endif\n")
    return "".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Write the golden fixtures of the C navigation blocks (C header).")
    ap.add_argument("--out", default=str(HERE / "fixtures.h"), help="output header (default: %(default)s)")
    ap.add_argument("--out-nav", default=str(HERE / "fixtures_nav.h"),
                    help="output header of the navigation sub-blocks' fixtures (default: %(default)s)")
    args = ap.parse_args(argv)
    for path, text in ((Path(args.out), generate()), (Path(args.out_nav), generate_nav())):
        atomic_write(path, text)
        print(f"golden: wrote {path} ({len(text)} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
