"""Golden fixtures for the C core's navigation blocks, produced by the reference pipeline's per-block functions.

    python firmware/tests/golden/gen.py [--out firmware/tests/golden/fixtures.h]   (make -C firmware golden)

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
                vals.append("NAN")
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
    args = ap.parse_args(argv)
    text = generate()
    out = Path(args.out)
    atomic_write(out, text)
    print(f"golden: wrote {out} ({len(text)} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
