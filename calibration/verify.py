"""Check a fresh static session against a calibration file: calibrated gravity norm per pose (|a| - g), its RMS,
and - for an array - how well the sensors agree on the gravity direction in the body frame after their mounting
rotations. Pass/fail against tolerances in mg and mrad."""

from __future__ import annotations

import numpy as np

from calibration.errors import CalibrationError
from calibration.static import StaticParams, detect_static


def verify(doc: dict, rec, params: StaticParams | None = None, *, tol_rms_mg: float = 1.0, tol_max_mg: float = 3.0,
           tol_align_mrad: float = 1.0) -> dict:
    g = float(doc.get("gravity_mps2", 9.80665))
    rec_ids = list(rec.meta["sensor_ids"])
    idx = []
    for s in doc["sensors"]:
        if s["id"] not in rec_ids:
            raise CalibrationError(f"calibration sensor {s['id']} is not in the recording (sensors {rec_ids})")
        idx.append(rec_ids.index(s["id"]))
    a_cps, _, _ = rec.scales()
    t = rec.t_us * 1e-6
    acc = rec.accel[:, idx].astype(float)
    gyr = rec.gyro[:, idx].astype(float)
    ivs = [iv for iv in detect_static(t, acc.reshape(len(t), -1), gyr.reshape(len(t), -1) if np.any(gyr) else None,
                                      params) if iv.accepted]
    if len(ivs) < 3:
        raise CalibrationError(f"verify needs >= 3 still poses in the recording, found {len(ivs)}")
    lines = [f"verify calibration {doc['calib_id']:#010x} of unit {doc['unit_id']} on {len(ivs)} poses"]
    per_sensor = []
    ok = True
    body = []
    for j, s in enumerate(doc["sensors"]):
        k = float(s["scales_declared"]["accel_counts_per_mps2"]) / float(a_cps[idx[j]])   # recording -> file counts
        C = np.asarray(s["accel"]["matrix"], float)
        b = np.asarray(s["accel"]["bias"]["value"], float)
        R = np.asarray(s["mounting"]["R_sb"], float)
        means = np.array([acc[iv.start:iv.stop, j][iv.mask].mean(axis=0) for iv in ivs]) * k
        a = (means - b) @ C.T
        r_mg = (np.linalg.norm(a, axis=1) - g) / 9.80665 * 1e3
        rms, mx = float(np.sqrt(np.mean(r_mg ** 2))), float(np.max(np.abs(r_mg)))
        good = rms <= tol_rms_mg and mx <= tol_max_mg
        ok &= good
        per_sensor.append({"id": s["id"], "rms_mg": rms, "max_mg": mx, "per_pose_mg": r_mg.tolist(), "pass": good})
        lines.append(f"  {s['id']}: |a|-g rms {rms:.3f} mg (limit {tol_rms_mg:g}), max {mx:.3f} mg "
                     f"(limit {tol_max_mg:g}) -> {'pass' if good else 'FAIL'}")
        body.append((a / np.linalg.norm(a, axis=1, keepdims=True)) @ R.T)
    align = None
    if len(body) > 1:
        B = np.array(body)
        v = B.mean(axis=0)
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        ang = np.arccos(np.clip(np.sum(B * v[None], axis=2), -1, 1)) * 1e3
        align = {"rms_mrad": float(np.sqrt(np.mean(ang ** 2))), "max_mrad": float(ang.max()),
                 "per_sensor_rms_mrad": np.sqrt(np.mean(ang ** 2, axis=1)).tolist()}
        good = align["rms_mrad"] <= tol_align_mrad
        ok &= good
        align["pass"] = good
        lines.append(f"  array: sensors agree on gravity within {align['rms_mrad']:.3f} mrad rms (limit "
                     f"{tol_align_mrad:g}), max {align['max_mrad']:.3f} mrad -> {'pass' if good else 'FAIL'}")
    return {"pass": bool(ok), "n_poses": len(ivs), "sensors": per_sensor, "alignment": align, "lines": lines,
            "calib_id": doc["calib_id"]}
