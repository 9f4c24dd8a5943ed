"""`pyranav bench calibration`: estimation error vs truth and vs the Cramer-Rao bound, and solve time.

For each pose count (12, 18, 36 by default) and seed, a synthetic four-sensor session (bench.synth.calibration) with
MPU9250 noise (300 ug/sqrt(Hz), 0.01 deg/s/sqrt(Hz)) and `hold_s` per pose is solved end to end (still detection
included). Per parameter class the RMS error over seeds and sensors is compared with the RMS of the Cramer-Rao
bound (calibration.accel.accel_crb at the true parameters, the session's pose directions and its true noise).
"""

from __future__ import annotations

import math
import os
import platform
import time

import numpy as np
from scipy.spatial.transform import Rotation

from bench.synth.calibration import calibration_session
from calibration.accel import G0, accel_crb
from calibration.session import SolveOptions, solve

# the issue's CRB figures (300 ug/sqrt(Hz), 4 s per pose), for reference next to our own computation
ISSUE_CRB = {12: {"bias_mg": 0.13, "scale_ppm": 180.0, "nonorth_mrad": 0.24},
             36: {"bias_mg": 0.034, "scale_ppm": 49.0, "nonorth_mrad": 0.075}}
TARGETS = {"ratio_max": 2.0, "mount_mrad_max": 0.5, "solve_s_max": 5.0}


def _truth_frame(tr_sensors, nominal):
    Rt = np.array([s["est"]["mount_R"] for s in tr_sensors])
    et = Rotation.from_matrix(np.einsum("sij,skj->sik", Rt, nominal)).as_rotvec()
    G = Rotation.from_rotvec(-et.mean(axis=0)).as_matrix()
    return np.einsum("ij,sjk->sik", G, Rt)


def run_one(n_poses: int, seed: int, hold_s: float = 4.0) -> dict:
    rec = calibration_session(n_poses, hold_s=hold_s, seed=seed)
    tr = rec.meta["calibration_truth"]
    t0, c0 = time.perf_counter(), time.process_time()
    res = solve(rec, SolveOptions(gravity=tr["gravity_mps2"], min_poses=min(12, n_poses)))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    Rt = _truth_frame(tr["sensors"], res.nominal)
    out = {"bias_mg": [], "scale_ppm": [], "nonorth_mrad": [], "crb_bias_mg": [], "crb_scale_ppm": [],
           "crb_nonorth_mrad": [], "mount_mrad": [], "gyro_bias_dph": [], "gyro_scale_ppm": [],
           "gyro_misalign_mrad": [], "mag_hard_iron_uT": []}
    for j, sr in enumerate(res.sensors):
        e = tr["sensors"][sr.index]["est"]
        cpa = sr.accel_cps
        kt = np.array(e["accel_k"])
        bt = np.array(e["accel_bias_counts"])
        a = sr.accel
        out["bias_mg"] += ((a.bias - bt) * kt / G0 * 1e3).tolist()
        out["scale_ppm"] += ((a.params[3:6] / kt - 1) * 1e6).tolist()
        out["nonorth_mrad"] += ((a.params[6:9] - np.array(e["accel_t"])) * 1e3).tolist()
        # CRB at the truth with the true noise (counts^2 per sample)
        Ct = np.array(e["accel_C"])
        Q, _ = np.linalg.qr(Ct)
        dirs = sr.dirs
        nv = np.full(3, (tr["accel_sigma_sample_mps2"] * cpa) ** 2)
        counts = np.array([p.mask.sum() for p in res.poses], float)
        Ut = np.linalg.cholesky(Ct.T @ Ct).T     # = T K of the truth
        crb = np.sqrt(np.diag(accel_crb(Ut, bt, dirs, counts, nv, "imutk", tr["gravity_mps2"])))
        out["crb_bias_mg"] += (crb[:3] * kt / G0 * 1e3).tolist()
        out["crb_scale_ppm"] += (crb[3:6] / kt * 1e6).tolist()
        out["crb_nonorth_mrad"] += (crb[6:9] * 1e3).tolist()
        if res.alignment is not None:
            dR = res.alignment.rotations[j].T @ Rt[sr.index]
            out["mount_mrad"].append(float(np.linalg.norm(Rotation.from_matrix(dR).as_rotvec()) * 1e3))
        g = sr.gyro
        if g is not None:
            out["gyro_bias_dph"] += (((g.bias - np.array(e["gyro_bias_counts"])) / sr.gyro_cps)
                                     * 180 / math.pi * 3600).tolist()
            if g.matrix is not None:
                D = g.matrix @ np.linalg.inv(np.array(e["gyro_C"])) - np.eye(3)
                out["gyro_scale_ppm"] += (np.diag(D) * 1e6).tolist()
                out["gyro_misalign_mrad"] += (D[~np.eye(3, dtype=bool)] * 1e3).tolist()
        if sr.mag is not None:
            cm = rec.meta["sensors"][sr.index]["mag_counts_per_uT"]
            out["mag_hard_iron_uT"] += ((sr.mag.hard_iron - np.array(e["mag_hard_counts"])) / cm).tolist()
    out["solve_s"] = wall
    out["solve_cpu_s"] = cpu
    out["n_poses_found"] = len(res.poses)
    return out


def _rms(x):
    x = np.asarray(x, float)
    return float(np.sqrt(np.mean(x ** 2))) if x.size else None


def run(pose_counts=(12, 18, 36), seeds: int = 8, hold_s: float = 4.0, progress=print) -> dict:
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
                         "misalign_rms_mrad": _rms(acc["gyro_misalign_mrad"])}
        entry["mag_hard_iron_rms_uT"] = _rms(acc["mag_hard_iron_uT"])
        # pass on CPU time: the bench host is shared, wall time includes other processes' load
        entry["solve_s"] = {"wall_mean": float(np.mean(times)), "wall_max": float(np.max(times)),
                            "cpu_mean": float(np.mean(cpus)), "cpu_max": float(np.max(cpus)),
                            "load_avg_1min": os.getloadavg()[0],
                            "pass": bool(np.max(cpus) <= TARGETS["solve_s_max"])}
        ok &= entry["solve_s"]["pass"]
        results[str(n)] = entry
    return {"benchmark": "calibration", "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "host": platform.node(), "python": platform.python_version(),
            "config": {"pose_counts": list(pose_counts), "seeds": seeds, "hold_s": hold_s, "sensors": 4,
                       "accel_noise": "300 ug/sqrt(Hz), sigma_sample = n sqrt(fs/2), fs = 1000 Hz",
                       "gyro_noise": "0.01 deg/s/sqrt(Hz)", "model": "imutk",
                       "errors": "RMS over seeds x sensors x axes; crb = RMS of the per-parameter Cramer-Rao sigma",
                       "mount": "angle of R_est^T R_true per sensor, both in the mean-zero array frame"},
            "targets": TARGETS, "results": results, "pass": bool(ok)}


def write_json(doc: dict, path) -> None:
    from common.files import write_json as _write
    _write(path, doc)
