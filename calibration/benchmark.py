"""`pyranav bench calibration`: estimation error vs truth and vs the Cramer-Rao bound, and solve time.

For each pose count (12, 18, 36 by default) and seed, a synthetic four-sensor session (bench.synth.calibration) with
MPU9250 noise (300 ug/sqrt(Hz), 0.01 deg/s/sqrt(Hz)) and `hold_s` per pose is solved end to end (still detection
included). Per parameter class the RMS error over seeds and sensors is compared with the RMS of the Cramer-Rao
bound (calibration.accel.accel_crb at the true parameters, the session's pose directions and its true noise).

Unknown-scale cases: 16-bit devices of given LSB sizes (gyro 1e-5, 1e-4, 1e-3 rad/s per count with accelerometer
5e-4, 5e-3, 5e-2 m/s^2 per count by default), nothing declared (the recording says 1 count per SI unit), 12 poses
at 100 Hz like a raw ADC log: the scales found against truth (target: every gyro and accel scale within 0.1 %),
the accelerometer again against its CRB, and every solution must pass its acceptance checks.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np

from bench.synth.calibration import calibration_session
from calibration.crb import truth_errors
from calibration.session import SolveOptions, solve

# the issue's CRB figures (300 ug/sqrt(Hz), 4 s per pose), for reference next to our own computation
ISSUE_CRB = {12: {"bias_mg": 0.13, "scale_ppm": 180.0, "nonorth_mrad": 0.24},
             36: {"bias_mg": 0.034, "scale_ppm": 49.0, "nonorth_mrad": 0.075}}
TARGETS = {"ratio_max": 2.0, "mount_mrad_max": 0.5, "solve_s_max": 5.0, "unknown_scale_max_ppm": 1000.0}
UNKNOWN_LSB = ((1e-5, 5e-4), (1e-4, 5e-3), (1e-3, 5e-2))     # (gyro rad/s, accel m/s^2) per count


def run_one(n_poses: int, seed: int, hold_s: float = 4.0, lsb: tuple[float, float] | None = None,
            **session) -> dict:
    """One session: declared MPU9250 scales at 1 kHz, or (lsb = (gyro, accel) SI per count) undeclared raw counts
    at 100 Hz; `session` overrides calibration_session arguments."""
    if lsb is None:
        rec = calibration_session(n_poses, **{"hold_s": hold_s, "seed": seed, **session})
    else:
        rec = calibration_session(n_poses, **{"hold_s": hold_s, "seed": seed, "rate_hz": 100.0, "gyro_lsb": lsb[0],
                                              "accel_lsb": lsb[1], "declare_scales": False, **session})
    tr = rec.meta["calibration_truth"]
    t0, c0 = time.perf_counter(), time.process_time()
    res = solve(rec, SolveOptions(gravity=tr["gravity_mps2"], min_poses=min(12, n_poses),
                                  accel_scale_known=lsb is None, gyro_scale_known=lsb is None))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    out = truth_errors(res, tr, rec.meta["sensors"])
    out["solve_s"] = wall
    out["solve_cpu_s"] = cpu
    out["n_poses_found"] = len(res.poses)
    out["acceptance_failed"] = list(res.acceptance["failed"])
    out["checks"] = [(c["name"], c["value"], c["limit"], c["relation"]) for c in res.acceptance["checks"]
                     if isinstance(c["value"], float)]
    return out


def worst_checks(checks: list[tuple]) -> dict:
    """Per acceptance check: the worst value seen (max for '<=' limits, min for '>='), the limit and the margin
    (limit / worst, or worst / limit for '>='; for condition numbers the excess over 1)."""
    out: dict[str, dict] = {}
    for name, v, lim, rel in checks:
        w = out.get(name)
        if w is None or (v < w["worst"] if rel == ">=" else v > w["worst"]):
            out[name] = {"worst": v, "limit": lim, "relation": rel}
    for name, w in out.items():
        v, lim = w["worst"], w["limit"]
        if name.endswith("conditioning"):
            v, lim = v - 1.0, lim - 1.0
        w["margin"] = (v / lim if w["relation"] == ">=" else lim / v) if v > 0 else None
    return out


def _rms(x):
    x = np.asarray(x, float)
    return float(np.sqrt(np.mean(x ** 2))) if x.size else None


def _entry(acc: dict, n: int) -> tuple[dict, bool]:
    """The accelerometer figures against the CRB, mounting, gyro and magnetometer of one case."""
    ok = True
    entry = {}
    for p in ("bias_mg", "scale_ppm", "nonorth_mrad"):
        err, crb = _rms(acc[p]), _rms(acc["crb_" + p])
        entry[p] = {"rms_error": err, "crb": crb, "ratio": err / crb,
                    "issue_crb": ISSUE_CRB.get(n, {}).get(p),
                    "pass": err / crb <= TARGETS["ratio_max"]}
        ok &= entry[p]["pass"]
    m = np.asarray(acc["mount_mrad"])
    entry["mount_mrad"] = {"rms": _rms(m), "max": float(m.max()), "pass": bool(m.max() <= TARGETS["mount_mrad_max"])}
    ok &= entry["mount_mrad"]["pass"]
    entry["gyro"] = {"bias_rms_deg_per_h": _rms(acc["gyro_bias_dph"]),
                     "scale_rms_ppm": _rms(acc["gyro_scale_ppm"]),
                     "scale_max_abs_ppm": float(np.max(np.abs(acc["gyro_scale_ppm"]))) if acc["gyro_scale_ppm"]
                     else None,
                     "misalign_rms_mrad": _rms(acc["gyro_misalign_mrad"])}
    entry["mag_hard_iron_rms_uT"] = _rms(acc["mag_hard_iron_uT"])
    entry["acceptance"] = {"failed": acc["acceptance_failed"], "pass": not acc["acceptance_failed"],
                           "worst": worst_checks(acc["checks"])}
    ok &= entry["acceptance"]["pass"]
    return entry, bool(ok)


def run_unknown(lsbs=UNKNOWN_LSB, seeds: int = 4, n_poses: int = 12, hold_s: float = 4.0, progress=print) -> dict:
    """The unknown-scale cases: per (gyro, accel) LSB pair, `seeds` sessions of raw counts with nothing declared."""
    out = {}
    for lsb in lsbs:
        acc: dict[str, list] = {}
        cpus = []
        for s in range(seeds):
            r = run_one(n_poses, 2000 + s, hold_s, lsb=lsb)
            r.pop("solve_s")
            cpus.append(r.pop("solve_cpu_s"))
            r.pop("n_poses_found")
            for k, v in r.items():
                acc.setdefault(k, []).extend(v)
            progress(f"bench calibration: unknown scales gyro {lsb[0]:g} rad/s, accel {lsb[1]:g} m/s^2 per count, "
                     f"seed {s + 1}/{seeds}: solve {cpus[-1]:.2f} s CPU")
        entry, ok = _entry(acc, n_poses)
        a_max = float(np.max(np.abs(acc["scale_ppm"])))
        entry["accel_scale_max_abs_ppm"] = a_max
        entry["scales_within_target"] = bool(a_max <= TARGETS["unknown_scale_max_ppm"]
                                             and entry["gyro"]["scale_max_abs_ppm"] <= TARGETS["unknown_scale_max_ppm"])
        entry["solve_cpu_max_s"] = float(np.max(cpus))
        entry["pass"] = bool(ok and entry["scales_within_target"])
        out[f"gyro {lsb[0]:g} / accel {lsb[1]:g}"] = entry
    return out


# the wider set of sessions the acceptance limits were chosen on (docs/calibration.md "Acceptance checks")
STUDY_CASES = (
    [("declared", n, {"rate_hz": 200.0}, None) for n in (12, 18, 36) for _ in range(3)]
    + [("declared 1 kHz", 12, {}, None)] * 2
    + [("bias instability + warm-up", 12, {"rate_hz": 200.0, "bias_noise": True, "temp_drift": True}, None)] * 2
    + [("3 s holds, 1.5 s turns", 12, {"rate_hz": 200.0, "hold_s": 3.0, "move_s": 1.5}, None)] * 2
    + [(f"unknown gyro {g:g} accel {a:g}", n, {}, (g, a)) for g, a in
       ((1e-5, 5e-4), (1e-4, 5e-3), (3e-4, 1e-3), (1e-3, 5e-2), (2.2e-3, 5e-3)) for n in (12, 18)])
# 2.2e-3 rad/s per count: +-4000 deg/s, the widest 16-bit gyros made; coarser ones: docs/calibration.md "Limits"


def acceptance_study(progress=print) -> dict:
    """Every STUDY_CASES session (4 sensors), solved end to end: the worst value of each acceptance check, the
    largest scale errors against truth, and any failure."""
    checks, failed, g_err, a_err = [], [], [], []
    for i, (tag, n, kw, lsb) in enumerate(STUDY_CASES):
        r = run_one(n, 3000 + i, kw.get("hold_s", 4.0), lsb=lsb, **{k: v for k, v in kw.items() if k != "hold_s"})
        checks += r["checks"]
        failed += [f"{tag} (seed {3000 + i}): {f}" for f in r["acceptance_failed"]]
        g_err += r["gyro_scale_ppm"]
        a_err += r["scale_ppm"]
        progress(f"acceptance study {i + 1}/{len(STUDY_CASES)}: {tag}, {n} poses")
    return {"cases": len(STUDY_CASES), "solutions": 4 * len(STUDY_CASES), "worst": worst_checks(checks),
            "failed": failed, "gyro_scale_max_abs_ppm": float(np.max(np.abs(g_err))),
            "accel_scale_max_abs_ppm": float(np.max(np.abs(a_err)))}


def run(pose_counts=(12, 18, 36), seeds: int = 8, hold_s: float = 4.0, progress=print,
        unknown_lsb=UNKNOWN_LSB) -> dict:
    results = {}
    ok = True
    for n in pose_counts:
        acc: dict[str, list] = {}
        times, cpus = [], []
        for s in range(seeds):
            r = run_one(n, 1000 + s, hold_s)
            times.append(r.pop("solve_s"))
            cpus.append(r.pop("solve_cpu_s"))
            if r.pop("n_poses_found") != n:
                raise RuntimeError(f"{n} poses, seed {s}: the detector found a different number of poses")
            for k, v in r.items():
                acc.setdefault(k, []).extend(v)
            progress(f"bench calibration: {n} poses, seed {s + 1}/{seeds}: solve {times[-1]:.2f} s wall, "
                     f"{cpus[-1]:.2f} s CPU")
        entry, ok_n = _entry(acc, n)
        ok &= ok_n
        # pass on CPU time: the bench host is shared, wall time includes other processes' load
        entry["solve_s"] = {"wall_mean": float(np.mean(times)), "wall_max": float(np.max(times)),
                            "cpu_mean": float(np.mean(cpus)), "cpu_max": float(np.max(cpus)),
                            "load_avg_1min": os.getloadavg()[0],
                            "pass": bool(np.max(cpus) <= TARGETS["solve_s_max"])}
        ok &= entry["solve_s"]["pass"]
        results[str(n)] = entry
    unknown = run_unknown(unknown_lsb, seeds=max(2, seeds // 2), hold_s=hold_s, progress=progress) if unknown_lsb \
        else {}
    ok &= all(e["pass"] for e in unknown.values())
    return {"benchmark": "calibration", "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "host": platform.node(), "python": platform.python_version(),
            "config": {"pose_counts": list(pose_counts), "seeds": seeds, "hold_s": hold_s, "sensors": 4,
                       "accel_noise": "300 ug/sqrt(Hz), sigma_sample = n sqrt(fs/2), fs = 1000 Hz",
                       "gyro_noise": "0.01 deg/s/sqrt(Hz)", "model": "imutk",
                       "errors": "RMS over seeds x sensors x axes; crb = RMS of the per-parameter Cramer-Rao sigma",
                       "mount": "angle of R_est^T R_true per sensor, both in the mean-zero array frame"},
            "unknown_scale_config": {"lsb_pairs": [list(x) for x in unknown_lsb], "seeds": max(2, seeds // 2),
                                     "poses": 12, "rate_hz": 100.0, "sensors": 4,
                                     "declared": "nothing (1 count per SI unit, as a raw ADC log)"},
            "targets": TARGETS, "results": results, "unknown_scale": unknown, "pass": bool(ok)}


def write_json(doc: dict, path) -> None:
    from common.files import write_json as _write
    _write(path, doc)
