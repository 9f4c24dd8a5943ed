"""Check a fresh static session against a calibration file, sensor by sensor, every figure with its limit:

- coverage: every sensor of the recording has a calibration in the file (a 3-sensor file does not pass on a
  4-sensor unit);
- accelerometer: calibrated gravity norm per pose (|a| - g), its RMS and maximum (mg);
- gyroscope bias: the calibrated rate in the still poses, which should be zero: the largest per-pose mean |w|
  (deg/s);
- gyroscope scale: between consecutive poses the calibrated rate is integrated (the fresh session's own still-pose
  means removed, so a bias change does not count here) and the predicted gravity direction compared with the
  measured one: the RMS residual per turn (mrad), and the common scale factor that would fit the turns best
  (k - 1 in %; an all-zero or singular gyro matrix cannot turn at all and fails);
- array: how well the sensors agree on the gravity direction in the body frame after their mounting rotations.

Pass only when every check passes; a check that cannot be made (no gyro data, fewer than 3 turns larger than
20 deg) fails unless the caller skips the gyro on purpose (gyro=False).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from calibration.errors import CalibrationError
from calibration.static import StaticParams, detect_static

MIN_TURN_DEG = 20.0     # turns smaller than this carry little scale information (as the gyro solve)


@dataclass
class Limits:
    rms_mg: float = 1.0            # accel |a| - g RMS over the poses
    max_mg: float = 3.0            # and every pose
    align_mrad: float = 1.0        # sensors agree on gravity (RMS)
    gyro_bias_dps: float = 0.5     # largest still-pose mean |w| (calibrated), deg/s
    gyro_turn_mrad: float = 5.0    # RMS gravity-direction residual per turn
    gyro_scale_pct: float = 0.3    # |k - 1| of the best common scale factor


def _integrate(inc: list[np.ndarray]) -> np.ndarray:
    from calibration.gyro import integrate_segments
    L = max(len(x) for x in inc)
    INC = np.zeros((len(inc), L, 3))
    for i, x in enumerate(inc):
        INC[i, :len(x)] = x
    return integrate_segments(INC)


def _turns(t, raw, ivs, block: int):
    """Per turn between consecutive poses: raw-count x s increments with the fresh session's bias removed
    (linearly interpolated between the two poses' still means), 100 Hz blocks."""
    bpp = np.array([raw[iv.start:iv.stop][iv.mask].mean(axis=0) for iv in ivs])
    segs = []
    for k in range(len(ivs) - 1):
        a, b = ivs[k].stop, ivs[k + 1].start
        if b - a < 2:
            continue
        tt = t[a:b]
        w = ((tt - tt[0]) / max(tt[-1] - tt[0], 1e-9))[:, None]
        inc = (raw[a:b] - (bpp[k] * (1 - w) + bpp[k + 1] * w)) * np.diff(t[a:b + 1])[:, None]
        n = len(inc) // block * block
        blk = inc[:n].reshape(-1, block, 3).sum(axis=1) if n else np.zeros((0, 3))
        tail = inc[n:].sum(axis=0)
        blk = np.vstack([blk, tail[None]]) if len(blk) == 0 or np.any(tail) else blk
        segs.append((k, blk))
    return segs


def _gyro_check(G, b_file, raw, t, ivs, dirs, lim: Limits) -> dict:
    """Bias and scale figures of one sensor's gyro calibration G (rad/s per count), b_file (counts)."""
    from protocols import calib_blob as cb
    still = np.array([(raw[iv.start:iv.stop][iv.mask].mean(axis=0) - b_file) @ G.T for iv in ivs])
    bias = np.degrees(np.linalg.norm(still, axis=1))
    out = {"bias_dps_per_pose": bias.tolist(), "bias_max_dps": float(bias.max()), "bias_limit_dps": lim.gyro_bias_dps,
           "condition_number": cb.condition_number(G / np.abs(G).max() if np.any(G) else G)}
    fs = 1.0 / float(np.median(np.diff(t)))
    segs = _turns(t, raw, ivs, max(1, int(fs // 100)))
    rot = np.degrees([np.arccos(np.clip(dirs[k] @ dirs[k + 1], -1, 1)) for k, _ in segs])
    big = [s for s, r in zip(segs, rot) if r > MIN_TURN_DEG]
    out.update(turns=len(big), turn_limit_mrad=lim.gyro_turn_mrad, scale_limit_pct=lim.gyro_scale_pct)
    if len(big) < 3:
        out.update(passed=False, problem=f"{len(big)} turns larger than {MIN_TURN_DEG:g} deg between poses "
                                         "(3 needed): the gyro scale cannot be checked")
        return out
    u0 = np.array([dirs[k] for k, _ in big])
    u1 = np.array([dirs[k + 1] for k, _ in big])

    def resid(scale: float) -> np.ndarray:
        R = _integrate([inc @ (scale * G).T for _, inc in big])
        pred = np.einsum("nji,nj->ni", R, u0)
        return np.arccos(np.clip(np.sum(pred * u1, axis=1), -1, 1))

    r1 = resid(1.0) * 1e3
    k = minimize_scalar(lambda s: float(np.sum(resid(s) ** 2)), bounds=(0.5, 2.0), method="bounded",
                        options={"xatol": 1e-6}).x
    turn_rms = float(np.sqrt(np.mean(r1 ** 2)))
    scale_pct = float((k - 1.0) * 100.0)
    good = bool(turn_rms <= lim.gyro_turn_mrad and abs(scale_pct) <= lim.gyro_scale_pct and
                out["bias_max_dps"] <= lim.gyro_bias_dps and np.isfinite(out["condition_number"]))
    out.update(turn_rms_mrad=turn_rms, turn_max_mrad=float(r1.max()), turn_resid_mrad=r1.tolist(),
               scale_error_pct=scale_pct, passed=good)
    return out


def _index(doc: dict, rec) -> tuple[list[int], list[str]]:
    rec_ids = list(rec.meta["sensor_ids"])
    idx = []
    for s in doc["sensors"]:
        if s["id"] not in rec_ids:
            raise CalibrationError(f"calibration sensor {s['id']} is not in the recording (sensors {rec_ids})")
        idx.append(rec_ids.index(s["id"]))
    return idx, [r for r in rec_ids if r not in {s["id"] for s in doc["sensors"]}]


def _accel(s, acc_j, ivs, k, g, lim: Limits):
    C = np.asarray(s["accel"]["matrix"], float)
    b = np.asarray(s["accel"]["bias"]["value"], float)
    means = np.array([acc_j[iv.start:iv.stop][iv.mask].mean(axis=0) for iv in ivs]) * k
    a = (means - b) @ C.T
    r_mg = (np.linalg.norm(a, axis=1) - g) / 9.80665 * 1e3
    rms, mx = float(np.sqrt(np.mean(r_mg ** 2))), float(np.max(np.abs(r_mg)))
    res = {"rms_mg": rms, "max_mg": mx, "rms_limit_mg": lim.rms_mg, "max_limit_mg": lim.max_mg,
           "per_pose_mg": r_mg.tolist(), "pass": bool(rms <= lim.rms_mg and mx <= lim.max_mg)}
    return res, a / np.linalg.norm(a, axis=1, keepdims=True)


def _sensor(s, j, rec, acc, gyr, ivs, g, lim: Limits, gyro: bool, lines: list[str]) -> tuple[dict, np.ndarray]:
    a_cps, g_cps, _ = rec.scales()
    t = rec.t_us * 1e-6
    k = float(s["scales_declared"]["accel_counts_per_mps2"]) / float(a_cps[j])   # recording -> file counts
    acc_res, dirs = _accel(s, acc[:, j], ivs, k, g, lim)
    ent = {"id": s["id"], "accel": acc_res, "rms_mg": acc_res["rms_mg"], "max_mg": acc_res["max_mg"]}
    lines.append(f"  {s['id']} accel: |a|-g rms {acc_res['rms_mg']:.3f} mg (limit {lim.rms_mg:g}), max "
                 f"{acc_res['max_mg']:.3f} mg (limit {lim.max_mg:g}) -> {'pass' if acc_res['pass'] else 'FAIL'}")
    ok = acc_res["pass"]
    if gyro:
        gy = s.get("gyro")
        if gy is None:
            gres = {"passed": False, "problem": "the file has no gyro calibration for this sensor"}
        elif not np.any(gyr[:, j]):
            gres = {"passed": False, "problem": "the recording has no gyro data"}
        else:
            kg = float(s["scales_declared"]["gyro_counts_per_radps"]) / float(g_cps[j])
            gres = _gyro_check(np.asarray(gy["matrix"], float), np.asarray(gy["bias"]["value"], float),
                               gyr[:, j].astype(float) * kg, t, ivs, dirs, lim)
        gres["pass"] = bool(gres.pop("passed"))
        ent["gyro"] = gres
        ok &= gres["pass"]
        lines.append(_gyro_line(s["id"], gres, lim))
    ent["pass"] = bool(ok)
    return ent, dirs


def _gyro_line(sid: str, gr: dict, lim: Limits) -> str:
    verdict = "pass" if gr["pass"] else "FAIL"
    if "problem" in gr:
        return f"  {sid} gyro: {gr['problem']} -> {verdict}"
    return (f"  {sid} gyro: still-pose bias max {gr['bias_max_dps']:.3f} deg/s (limit {lim.gyro_bias_dps:g}), "
            f"turn residual rms {gr['turn_rms_mrad']:.2f} mrad over {gr['turns']} turns (limit "
            f"{lim.gyro_turn_mrad:g}), best-fit scale {gr['scale_error_pct']:+.3f} % (limit "
            f"+-{lim.gyro_scale_pct:g}) -> {verdict}")


def _alignment(doc, body_dirs, lim: Limits) -> dict | None:
    if len(body_dirs) < 2:
        return None
    B = np.array([d @ np.asarray(s["mounting"]["R_sb"], float).T for s, d in zip(doc["sensors"], body_dirs)])
    v = B.mean(axis=0)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    ang = np.arccos(np.clip(np.sum(B * v[None], axis=2), -1, 1)) * 1e3
    al = {"rms_mrad": float(np.sqrt(np.mean(ang ** 2))), "max_mrad": float(ang.max()), "limit_mrad": lim.align_mrad,
          "per_sensor_rms_mrad": np.sqrt(np.mean(ang ** 2, axis=1)).tolist()}
    al["pass"] = bool(al["rms_mrad"] <= lim.align_mrad)
    return al


def verify(doc: dict, rec, params: StaticParams | None = None, *, limits: Limits | None = None,
           gyro: bool = True, **tol) -> dict:
    """Result dict: pass, per-sensor figures with their limits, alignment, coverage, lines (human report).
    tol: tol_rms_mg / tol_max_mg / tol_align_mrad override the Limits (older keyword names)."""
    lim = limits or Limits()
    for old, new in (("tol_rms_mg", "rms_mg"), ("tol_max_mg", "max_mg"), ("tol_align_mrad", "align_mrad")):
        if old in tol:
            setattr(lim, new, float(tol.pop(old)))
    if tol:
        raise TypeError(f"verify: unknown options {sorted(tol)}")
    g = float(doc.get("gravity_mps2", 9.80665))
    idx, uncovered = _index(doc, rec)
    t = rec.t_us * 1e-6
    acc = rec.accel[:, idx].astype(float)
    gyr = rec.gyro[:, idx].astype(float)
    ivs = [iv for iv in detect_static(t, acc.reshape(len(t), -1), gyr.reshape(len(t), -1) if np.any(gyr) else None,
                                      params) if iv.accepted]
    if len(ivs) < 3:
        raise CalibrationError(f"verify needs >= 3 still poses in the recording, found {len(ivs)}")
    lines = [f"verify calibration {doc['calib_id']:#010x} of unit {doc['unit_id']} on {len(ivs)} poses"]
    coverage = {"recording_sensors": list(rec.meta["sensor_ids"]), "calibrated": [s["id"] for s in doc["sensors"]],
                "uncalibrated": uncovered, "pass": not uncovered}
    lines.append(f"  sensors: {len(doc['sensors'])} of {len(coverage['recording_sensors'])} calibrated"
                 + (f"; no calibration for {uncovered}" if uncovered else "") + f" -> "
                 f"{'pass' if coverage['pass'] else 'FAIL'}")
    per_sensor, body = [], []
    for j, s in enumerate(doc["sensors"]):
        ent, dirs = _sensor(s, j, rec, acc, gyr, ivs, g, lim, gyro, lines)
        per_sensor.append(ent)
        body.append(dirs)
    align = _alignment(doc, body, lim)
    if align is not None:
        lines.append(f"  array: sensors agree on gravity within {align['rms_mrad']:.3f} mrad rms (limit "
                     f"{lim.align_mrad:g}), max {align['max_mrad']:.3f} mrad -> {'pass' if align['pass'] else 'FAIL'}")
    ok = coverage["pass"] and all(e["pass"] for e in per_sensor) and (align is None or align["pass"])
    return {"pass": bool(ok), "n_poses": len(ivs), "coverage": coverage, "sensors": per_sensor, "alignment": align,
            "limits": vars(lim).copy(), "gyro_checked": gyro, "lines": lines, "calib_id": doc["calib_id"]}
