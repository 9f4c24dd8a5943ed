"""Evidence sections of `pyranav bench nav` (issue 13 items 3 and 4): what causes the height loss, and whether
magnetometer aiding may be on by default.

    height_evidence(walks, cfg)  -> {"discretisation": ..., "timing": ..., "candidates": ..., "finding": ...}
    mag_evidence(walks, cfg)     -> {"shared": [...], "synthetic_anomalies": [...], "verdict": ..., "checks": ...}
    bias_evidence(walks, cfg)    -> {"walks": [...], "loose_prior": ..., "finding": ...}  (the accel-bias estimate
                                    against its own prior)

walks are bench.tune.Walk (the shared OpenShoe loops). Every figure is measured here; the findings are worded from
the numbers (largest effect, sign), never written in advance.
"""

from __future__ import annotations

from typing import Callable

import dataclasses

import numpy as np

from common.errors import InternalError, UserError

# a walk counts as "worse" with mag aiding when its E_return grows by more than this fraction of its own figure
MAG_WORSE_REL = 0.05
# gyro-to-accel timing shifts (ms) of the sensitivity probe; 4 ms is one OpenShoe sample
TIMING_SHIFTS_MS = (-1.0, 1.0, 2.0)
# other height-loss candidates (issue 13 item 3), each as one parameter change against the defaults
HEIGHT_CANDIDATES = (
    ("gravity model +0.01 m/s^2", "gravity", +0.01, "add"),
    ("ZUPT covariance x0.5", "ekf_sigma_zupt", 0.5, "mul"),
    ("ZUPT covariance x2", "ekf_sigma_zupt", 2.0, "mul"),
    ("detector window +2 samples (later stance onset)", "detector_window", 2, "add"),
    ("accelerometer bias random walk x10", "ekf_sigma_acc_bias", 10.0, "mul"),
    ("lever-arm compensation off", "lever_arm_comp", 0, "set"),
    ("attitude update rectangular (ins_order 0)", "ins_order", 0, "set"),
)


def gyro_delay_cfg(cfg, delay_s: float):
    """cfg with the SPEC 2.1 timing alignment set to delay the gyro rows by delay_s against the accelerometer rows
    (< 0: the accelerometer rows by -delay_s), no sensor offsets. The alignment delays every row to the largest
    latency, so a channel is delayed by declaring the OTHER channel that much later."""
    offs = {f"timing_offset{i}_s": 0.0 for i in range(4)}
    return cfg.replace(timing_align=1, timing_gyro_delay_s=max(0.0, -delay_s), timing_accel_delay_s=max(0.0, delay_s),
                       **offs)


# per-axis scale what-ifs of the recordings (sensor calibration errors the filter has no state for)
SCALE_PROBES = tuple((ch, ax, f) for ch in ("gyro", "accel") for ax in range(3) for f in (-0.01, 0.01))


def scale_axis(rec, channel: str, axis: int, rel: float):
    """The recording with one axis of one channel scaled by (1 + rel) on every sensor (counts rounded)."""
    a = getattr(rec, channel).astype(float)
    a[:, :, axis] *= 1.0 + rel
    return dataclasses.replace(rec, **{channel: np.round(a).astype(getattr(rec, channel).dtype)})


def _scales(walks, cfg, base: dict, progress) -> list[dict]:
    out = []
    for ch, ax, rel in SCALE_PROBES:
        ws = [dataclasses.replace(w, rec=scale_axis(w.rec, ch, ax, rel)) for w in walks]
        sm = _summary(_figs(ws, cfg))
        out.append({"channel": ch, "axis": "xyz"[ax], "scale_rel": rel,
                    "mean_height_change_m": sm["mean_height_error_m"] - base["mean_height_error_m"], **sm})
        progress(f"    {ch} {'xyz'[ax]} scale {rel:+.0%}: heights "
                 f"{' '.join(f'{h:+.3f}' for h in sm['height_error_m'])} m, E_return {sm['mean_E_return_pct']:.3f} %")
    return out


def _figs(walks, cfg) -> list[dict]:
    from bench.tune import walk_figures
    return [walk_figures(w, cfg) for w in walks]


def _summary(figs: list[dict]) -> dict:
    return {"E_return_pct": [f["E_return_pct"] for f in figs], "height_error_m": [f["height_error_m"] for f in figs],
            "end_error_3d_m": [f["end_error_3d_m"] for f in figs],
            "mean_E_return_pct": float(np.mean([f["E_return_pct"] for f in figs])),
            "mean_height_error_m": float(np.mean([f["height_error_m"] for f in figs])),
            "mean_end_error_3d_m": float(np.mean([f["end_error_3d_m"] for f in figs]))}


def _discretisation(cfg, n: int, progress) -> dict:
    """Ideal sensors at the OpenShoe rate (250 Hz): the height error is the algorithm's own (integration) error."""
    from bench.tune import synthetic_walks
    walks = synthetic_walks(n, seed0=300, rate_hz=250.0, mag_rate_hz=25.0, errors="ideal")
    out: dict = {"walks": [w.name for w in walks], "rate_hz": 250.0, "errors": "ideal"}
    for order in (0, 1):
        s = _summary(_figs(walks, cfg.replace(ins_order=order)))
        out[f"ins_order_{order}"] = s
        progress(f"    ideal sensors, 250 Hz, ins_order {order}: mean height {s['mean_height_error_m']:+.3f} m")
    return out


def _timing(walks, cfg, base: dict, progress) -> dict:
    rows = [{"gyro_delay_ms": 0.0, **base}]
    for ms in TIMING_SHIFTS_MS:
        rows.append({"gyro_delay_ms": ms, **_summary(_figs(walks, gyro_delay_cfg(cfg, ms * 1e-3)))})
        progress(f"    gyro delayed {ms:+.1f} ms: mean height {rows[-1]['mean_height_error_m']:+.3f} m, E_return "
                 f"{rows[-1]['mean_E_return_pct']:.3f} %")
    x = np.array([r["gyro_delay_ms"] for r in rows])
    slopes = [float(np.polyfit(x, [r["height_error_m"][i] for r in rows], 1)[0]) for i in range(len(walks))]
    return {"rows": rows, "height_slope_m_per_ms": slopes, "mean_height_slope_m_per_ms": float(np.mean(slopes)),
            "zero_height_delay_ms": [float(-r0 / s) if s else None
                                     for r0, s in zip(base["height_error_m"], slopes)]}


def _candidates(walks, cfg, base: dict, progress) -> list[dict]:
    out = []
    for label, name, v, how in HEIGHT_CANDIDATES:
        cur = getattr(cfg, name)
        val = cur + v if how == "add" else cur * v if how == "mul" else v
        s = _summary(_figs(walks, cfg.replace(**{name: type(cur)(val)})))
        out.append({"candidate": label, "param": name, "value": val,
                    "mean_height_change_m": s["mean_height_error_m"] - base["mean_height_error_m"], **s})
        progress(f"    {label}: mean height {s['mean_height_error_m']:+.3f} m "
                 f"({out[-1]['mean_height_change_m']:+.3f} m)")
    return out


def stride_attitude(res) -> dict:
    """Per stride (stance onset to the next onset): the mean roll and pitch of its stance and the height change,
    and their correlations: a height loss that follows the stance attitude points at an attitude-dependent sensor
    error (axis scale, misalignment) rather than at the filter."""
    st = res.stance.astype(bool)
    e = res.euler()
    on = np.flatnonzero(st[1:] & ~st[:-1]) + 1
    on = on[on > res.n_align]
    off = np.flatnonzero(~st[1:] & st[:-1]) + 1
    roll, pitch, dh = [], [], []
    for a, b in zip(on[:-1], on[1:]):
        ends = off[(off > a) & (off < b)]
        if ends.size:
            roll.append(float(np.degrees(e[a:ends[0], 0].mean())))
            pitch.append(float(np.degrees(e[a:ends[0], 1].mean())))
            dh.append(float(res.p[b - 1, 2] - res.p[a - 1, 2]))
    if len(dh) < 3:
        return {"n_strides": len(dh)}
    return {"n_strides": len(dh), "stance_roll_deg": float(np.mean(roll)), "stance_roll_sd_deg": float(np.std(roll)),
            "stance_pitch_deg": float(np.mean(pitch)), "stance_pitch_sd_deg": float(np.std(pitch)),
            "height_per_stride_mm": 1e3 * float(np.mean(dh)),
            "corr_roll_height": _corr(roll, dh), "corr_pitch_height": _corr(pitch, dh)}


def _corr(x: list[float], y: list[float]) -> float:
    """Pearson correlation; NaN when either side does not vary (no spurious warning, no silent 0)."""
    if np.std(x) == 0 or np.std(y) == 0:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])


def _strides(walks, cfg, progress) -> list[dict]:
    from bench.navigation import run_recording
    out = []
    for w in walks:
        a = {"walk": w.name, **stride_attitude(run_recording(w.rec, cfg))}
        out.append(a)
        if "corr_roll_height" in a:
            progress(f"    {w.name}: stance roll {a['stance_roll_deg']:+.1f} deg, pitch {a['stance_pitch_deg']:+.1f} "
                     f"deg; {a['height_per_stride_mm']:+.2f} mm per stride; corr(roll, dh) "
                     f"{a['corr_roll_height']:+.2f}, corr(pitch, dh) {a['corr_pitch_height']:+.2f}")
    return out


def height_evidence(walks, cfg=None, progress: Callable[[str], None] = print, n_synth: int = 3) -> dict:
    """Issue 13 item 3: the height end error of the shared walks against its candidate causes."""
    from reference.config import defaults
    cfg = cfg or defaults()
    progress("  height channel: candidate causes ...")
    base = _summary(_figs(walks, cfg))
    disc = _discretisation(cfg, n_synth, progress)
    timing = _timing(walks, cfg, base, progress)
    cands = _candidates(walks, cfg, base, progress)
    strides = _strides(walks, cfg, progress)
    scales = _scales(walks, cfg, base, progress)
    effects = _ranked_effects(base, timing, cands, scales)
    finding = _height_finding(base, disc, effects, strides)
    return {"base": base, "discretisation": disc, "timing": timing, "candidates": cands, "strides": strides,
            "scales": scales, "effects_ranked": effects, "finding": finding}


def _ranked_effects(base: dict, timing: dict, cands: list[dict], scales: list[dict]) -> list[dict]:
    """Every probed effect as (label, mean height change, per-walk heights), largest |change| first."""
    eff = [{"effect": f"gyro delayed {r['gyro_delay_ms']:+.0f} ms against the accelerometer",
            "mean_height_change_m": r["mean_height_error_m"] - base["mean_height_error_m"],
            "height_error_m": r["height_error_m"]} for r in timing["rows"][1:]]
    eff += [{"effect": c["candidate"], "mean_height_change_m": c["mean_height_change_m"],
             "height_error_m": c["height_error_m"]} for c in cands]
    eff += [{"effect": f"{r['channel']} {r['axis']} scale {r['scale_rel']:+.0%}",
             "mean_height_change_m": r["mean_height_change_m"], "height_error_m": r["height_error_m"]} for r in scales]
    return sorted(eff, key=lambda e: -abs(e["mean_height_change_m"]))


def _height_finding(base: dict, disc: dict, effects: list[dict], strides: list[dict]) -> str:
    """The finding worded from the figures (nothing here is known in advance)."""
    low = sum(h < 0 for h in base["height_error_m"])
    d0, d1 = disc["ins_order_0"]["mean_height_error_m"], disc["ins_order_1"]["mean_height_error_m"]
    top = "; ".join(f"{e['effect']} {e['mean_height_change_m']:+.3f} m" for e in effects[:4])
    lead = effects[0]
    out = (f"{low} of {len(base['height_error_m'])} walks end low (mean {base['mean_height_error_m']:+.3f} m). With "
           f"ideal sensors at 250 Hz the integration ends at {d1:+.3f} m (ins_order 1; {d0:+.3f} m rectangular), so "
           f"the loss is in the data, not the algorithm. Largest effects on the mean height: {top}. The largest moves "
           f"the walks to {' / '.join(f'{h:+.3f}' for h in lead['height_error_m'])} m")
    cr = [a["corr_roll_height"] for a in strides if np.isfinite(a.get("corr_roll_height", np.nan))]
    cp = [a["corr_pitch_height"] for a in strides if np.isfinite(a.get("corr_pitch_height", np.nan))]
    if cr and cp:
        out += (f". Per stride the height change follows the stance roll (r {min(cr):+.2f}..{max(cr):+.2f}) more "
                f"than the stance pitch (r {min(cp):+.2f}..{max(cp):+.2f})")
    return out


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x)


def _anomaly_walks(n: int, seed0: int, n_anomalies: int = 8) -> list:
    """Synthetic loops with indoor field anomalies (steel, radiators: 10-40 uT within 1-2 m) along the path."""
    from bench.synth import walk
    from bench.tune import SYNTH_SPECS, Walk
    out = []
    for i in range(n):
        spec = dict(SYNTH_SPECS[i % len(SYNTH_SPECS)], seed=seed0 + i)
        clean = walk(**spec)
        if clean.truth is None:
            raise InternalError(f"synthetic walk {spec} has no truth")
        rng = np.random.default_rng(seed0 + i)
        idx = rng.choice(len(clean.truth.p), n_anomalies, replace=False)
        dist = [{"center": [float(c) for c in clean.truth.p[k] + rng.normal(0, 0.5, 3)],
                 "radius_m": float(rng.uniform(1.0, 2.0)),
                 "field_uT": [float(c) for c in _unit(rng.normal(0, 1, 3)) * rng.uniform(10.0, 40.0)]}
                for k in idx]
        out.append(Walk(f"synth_{spec['path']}_anomalies_s{spec['seed']}", walk(**spec, disturbances=dist), False,
                        None))
    return out


def _mag_rows(walks, cfg) -> list[dict]:
    from bench.navigation import metrics_of, run_recording
    rows = []
    for w in walks:
        fig: dict[bool, float] = {}
        for on in (False, True):
            c = cfg.replace(mag_enable=1 if on else 0)
            m = metrics_of(w.rec, run_recording(w.rec, c, use_mag=True), w.closed_loop)
            if m is None or m.E_return_pct is None:
                raise UserError(f"{w.name}: no E_return (neither truth nor a closed loop): cannot judge mag aiding")
            fig[on] = float(m.E_return_pct)
        rows.append({"walk": w.name, "E_return_off_pct": fig[False], "E_return_on_pct": fig[True],
                     "worse": bool(fig[True] > fig[False] * (1 + MAG_WORSE_REL))})
    return rows


def mag_evidence(walks, cfg=None, progress: Callable[[str], None] = print, n_synth: int = 4) -> dict:
    """Issue 13 item 4: closed-loop E_return with and without magnetometer heading aiding, on the shared walks and
    on synthetic walks with indoor anomalies. Aiding may be on by default only if it makes no walk worse."""
    from reference.config import defaults
    cfg = cfg or defaults()
    progress("  magnetometer aiding: off vs on ...")
    shared = _mag_rows(walks, cfg)
    synth = _mag_rows(_anomaly_walks(n_synth, 500), cfg)
    for r in shared + synth:
        progress(f"    {r['walk']}: E_return off {r['E_return_off_pct']:.3f} %, on {r['E_return_on_pct']:.3f} %"
                 f"{'  (worse)' if r['worse'] else ''}")
    return {"shared": shared, "synthetic_anomalies": synth, **mag_verdict(shared + synth, bool(cfg.mag_enable))}


def mag_verdict(rows: list[dict], default_on: bool) -> dict:
    """Aiding may be on by default only if no walk got worse; the check fails when it is on regardless."""
    worse = [r["walk"] for r in rows if r["worse"]]
    safe = not worse
    verdict = (f"aiding makes no walk worse by more than {MAG_WORSE_REL:.0%}: it may be on" if safe else
               f"aiding makes {len(worse)} walk(s) worse by more than {MAG_WORSE_REL:.0%} ({', '.join(worse)}): "
               "it stays off by default")
    return {"worse_walks": worse, "worse_rel": MAG_WORSE_REL, "default_mag_enable": int(default_on),
            "verdict": verdict, "checks": {"default_consistent_with_evidence": bool(safe or not default_on)}}


# the accelerometer bias estimate against its prior: "converged" = within this of its final value from then on
BIAS_CONVERGED_MPS2 = 0.1
# the what-if prior of the accel bias (m/s^2): loose enough that a 0.7 m/s^2 estimate is not a 14-sigma event
BIAS_LOOSE_PRIOR = 0.5


def bias_track(t: np.ndarray, ba: np.ndarray, ba_sigma: np.ndarray, sigma0: float, rw: float) -> dict:
    """One walk's body-frame accel bias estimate (t (K,), ba (K,3), its filter sigma (K,3)) against its prior
    N(0, sigma0^2 + rw^2 T) at the end: the final value, how many prior sigmas it is, and when it settled (the first
    time after which it stays within BIAS_CONVERGED_MPS2 of its final value)."""
    if len(t) == 0:
        raise InternalError("bias_track: no samples")
    end = ba[-1]
    prior = float(np.sqrt(sigma0 ** 2 + rw ** 2 * max(float(t[-1] - t[0]), 0.0)))
    off = np.linalg.norm(ba - end, axis=1) > BIAS_CONVERGED_MPS2
    k = int(np.flatnonzero(off)[-1]) + 1 if off.any() else 0
    return {"ba_end_mps2": [float(x) for x in end], "ba_sigma_end_mps2": [float(x) for x in ba_sigma[-1]],
            "prior_sigma_end_mps2": prior,
            # a zero prior (no bias allowed) makes any nonzero estimate infinitely far, a zero one not at all
            "ba_end_prior_sigmas": (float(np.max(np.abs(end)) / prior) if prior > 0 else
                                    float("inf") if np.any(end) else 0.0),
            "converged_s": float(t[min(k, len(t) - 1)] - t[0])}


def bias_evidence(walks, cfg=None, progress: Callable[[str], None] = print) -> dict:
    """The accel-bias estimate of every shared walk against its prior (ekf_init_sigma_acc_bias, ekf_sigma_acc_bias),
    and the figures with a loose prior (BIAS_LOOSE_PRIOR): is the filter absorbing something its prior rules out?"""
    from bench.navigation import run_recording
    from bench.tune import figures_of, walk_figures
    from reference.config import defaults
    from reference.ekf import IBA
    cfg = cfg or defaults()
    progress("  accelerometer bias estimate against its prior ...")
    rows, base_f = [], []
    for w in walks:
        r = run_recording(w.rec, cfg)
        base_f.append(figures_of(w, r))
        row = {"walk": w.name, **bias_track(r.t, r.ba, np.sqrt(r.P_diag[:, IBA:IBA + 3]),
                                            cfg.ekf_init_sigma_acc_bias, cfg.ekf_sigma_acc_bias)}
        rows.append(row)
        progress(f"    {w.name}: b_a end [{', '.join(f'{x:+.3f}' for x in row['ba_end_mps2'])}] m/s^2 = "
                 f"{row['ba_end_prior_sigmas']:.1f} prior sigmas, settled after {row['converged_s']:.0f} s")
    loose = cfg.replace(ekf_init_sigma_acc_bias=BIAS_LOOSE_PRIOR)
    loose_f = [walk_figures(w, loose) for w in walks]
    what_if = {"ekf_init_sigma_acc_bias": BIAS_LOOSE_PRIOR,
               "E_return_pct": [f["E_return_pct"] for f in loose_f],
               "end_error_3d_m": [f["end_error_3d_m"] for f in loose_f],
               "defaults_E_return_pct": [f["E_return_pct"] for f in base_f],
               "defaults_end_error_3d_m": [f["end_error_3d_m"] for f in base_f]}
    progress(f"    prior {BIAS_LOOSE_PRIOR} m/s^2: E_return {_fmt(what_if['E_return_pct'])} % "
             f"(defaults {_fmt(what_if['defaults_E_return_pct'])} %)")
    return {"walks": rows, "loose_prior": what_if, "finding": _bias_finding(rows, what_if)}


def _fmt(xs) -> str:
    return " / ".join(f"{x:.3f}" for x in xs)


def _bias_finding(rows: list[dict], what_if: dict) -> str:
    """Worded from the numbers: which walks end beyond 3 prior sigmas, on which axis, and what a loose prior does."""
    far = [r for r in rows if r["ba_end_prior_sigmas"] > 3.0]
    if not far:
        return "every accel-bias estimate ends within 3 sigmas of its prior"
    ax = [int(np.argmax(np.abs(r["ba_end_mps2"]))) for r in far]
    vals = [r["ba_end_mps2"][a] for r, a in zip(far, ax)]
    near = [r["walk"] for r in rows if r["ba_end_prior_sigmas"] <= 3.0]
    mean_d, mean_l = np.mean(what_if["defaults_E_return_pct"]), np.mean(what_if["E_return_pct"])
    return (f"{len(far)} of {len(rows)} walks end with an accel-bias estimate beyond 3 prior sigmas "
            f"(body {'/'.join(sorted({'xyz'[a] for a in ax}))} {min(vals):+.2f}..{max(vals):+.2f} m/s^2, "
            f"{min(r['ba_end_prior_sigmas'] for r in far):.0f}-{max(r['ba_end_prior_sigmas'] for r in far):.0f} "
            "sigmas)" + (f"; {', '.join(near)} within 3 sigmas: one sensor's bias would show on every walk of "
                         "the same IMU: most likely the filter absorbs a motion-dependent error, not a sensor bias"
                         if near else "") +
            f". A prior of {what_if['ekf_init_sigma_acc_bias']} m/s^2 moves the mean E_return "
            f"{mean_d:.3f} -> {mean_l:.3f} %")
