"""The versioned calibration file (JSON; schema in docs/calibration.md) and its conversion to the binary blob.

Written atomically (tmp + os.replace). load() validates and names the offending key. blob_dict() converts to the
firmware's calibration blob (protocols/messages.yaml `calib_blob`, packed by protocols.calib_blob): the blob works on
raw readings already in SI through the stream's declared scales, so count-domain parameters are rescaled here.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import zlib
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from calibration.errors import CalibrationError

SCHEMA = "pyranav-calibration"
SCHEMA_VERSION = 1
FRAME_CONVENTION = (
    "mounting rotations R_sb map each sensor's calibrated frame into the array body frame. The body frame is the "
    "nominal pyramid frame (Z up along the symmetry axis when the shoe is flat, X forward, Y left) turned by the "
    "small rotation that makes the mean of the sensors' mounting errors zero (the fused array is the reference); "
    "with unknown pose attitudes no other common rotation is observable. Accelerometers measure specific force.")


def _f(x) -> list | float | None:
    if x is None:
        return None
    a = np.asarray(x, dtype=float)
    return a.round(12).tolist() if a.ndim else float(round(float(a), 12))


def _rms(x) -> float:
    x = np.asarray(x, float)
    return float(np.sqrt(np.mean(x ** 2))) if x.size else 0.0


def _quat(R: np.ndarray) -> list[float]:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    q = np.array([w, x, y, z])
    return _f(q if q[0] >= 0 else -q)


def _noise_dict(noise, curve, unit: str, fs: float) -> dict | None:
    if noise is None:
        return None
    rw_unit = {"m/s^2": "m/s^2/sqrt(s)", "rad/s": "rad/s/sqrt(s)"}[unit]
    return {
        "white_density": _f([n.white for n in noise]), "white_density_unit": f"{unit}/sqrt(Hz)",
        "convention": "continuous-time: Allan sigma(tau) = N/sqrt(tau); per-sample sigma = N*sqrt(rate_hz)",
        "sigma_sample": _f([n.sigma_sample for n in noise]), "sigma_sample_unit": unit, "rate_hz": float(fs),
        "bias_instability": _f([n.bias_instability for n in noise]), "bias_instability_unit": unit,
        "bias_instability_tau_s": _f([n.tau_bi for n in noise]),
        "random_walk": None if any(n.random_walk is None for n in noise) else _f([n.random_walk for n in noise]),
        "random_walk_unit": rw_unit,
        "allan": {"tau_s": _f(curve.taus), "adev": _f(curve.adev), "unit": unit} if curve is not None else None,
    }


def unit_id_u32(unit_id: str) -> int:
    """The blob's numeric unit id: the string if it is a number, else its CRC-32."""
    s = str(unit_id)
    if s.isdigit() and int(s) < 2 ** 32:
        return int(s)
    return zlib.crc32(s.encode()) & 0xFFFFFFFF


def build_document(res, *, unit_id: str | None = None, software: str = "") -> dict:
    """A calibration document (dict) from a calibration.session.SolveResult."""
    meta = res.rec_meta
    uid = unit_id if unit_id is not None else (meta.get("unit_id") or "unknown")
    la_all = meta.get("geometry", {}).get("lever_arms_m")
    sensors = []
    for j, sr in enumerate(res.sensors):
        a = sr.accel
        sig = a.sigma
        acc = {
            "model": a.model, "input_unit": "counts", "output_unit": "m/s^2",
            "equation": "a = T K (r - b)" if a.model == "imutk" else "a = S (r - b), S symmetric",
            "bias": {"value": _f(a.bias), "sigma": _f(sig[:3]), "unit": "counts",
                     "value_si": _f(a.bias / sr.accel_cps), "sigma_si": _f(sig[:3] * np.abs(a.scale_factors())),
                     "unit_si": "m/s^2 (bias / declared scale; sigma through the fitted scale)"},
            "matrix": _f(a.matrix), "matrix_unit": "(m/s^2)/count",
            "residuals": {"before_rms_mps2": _rms(a.resid_before), "after_rms_mps2": _rms(a.resid_after),
                          "after_max_abs_mps2": float(np.max(np.abs(a.resid_after))), "chi2_per_dof": a.chi2_dof,
                          "per_pose_before_mps2": _f(a.resid_before), "per_pose_after_mps2": _f(a.resid_after),
                          "note": "|a| - g per pose; before = declared scale, no bias"},
        }
        if a.model == "imutk":
            acc["scale"] = {"value": _f(a.params[3:6]), "sigma": _f(sig[3:6]), "unit": "(m/s^2)/count"}
            acc["misalignment"] = {"names": ["t_xy", "t_xz", "t_yz"], "value": _f(a.params[6:9]),
                                   "sigma": _f(sig[6:9]), "unit": "rad"}
        else:
            acc["matrix_params"] = {"names": a.names[3:], "value": _f(a.params[3:]), "sigma": _f(sig[3:]),
                                    "unit": "(m/s^2)/count"}
        g = sr.gyro
        gyro = None
        if g is not None:
            gyro = {"input_unit": "counts", "output_unit": "rad/s", "equation": "w = T_g K_g (r - b_g)",
                    "bias": {"value": _f(g.bias), "sigma": _f(g.bias_per_pose.std(axis=0, ddof=1)
                                                             / math.sqrt(len(g.bias_per_pose))), "unit": "counts",
                             "value_si": _f(g.bias / sr.gyro_cps), "unit_si": "rad/s",
                             "pose_spread": _f(g.bias_per_pose.std(axis=0, ddof=1))},
                    "matrix": _f(g.matrix if g.matrix is not None else np.eye(3) / sr.gyro_cps),
                    "matrix_unit": "(rad/s)/count", "matrix_estimated": g.matrix is not None,
                    "note": g.note}
            if g.matrix is not None:
                gyro["scale"] = {"value": _f(g.params[:3]), "sigma": _f(g.sigma[:3]), "unit": "(rad/s)/count"}
                gyro["misalignment"] = {"names": g.names[3:], "value": _f(g.params[3:]), "sigma": _f(g.sigma[3:]),
                                        "unit": "rad"}
                gyro["residuals"] = {"before_rms_rad": _rms(g.resid_before), "after_rms_rad": _rms(g.resid_after),
                                     "rotations_deg": _f(g.rotations_deg),
                                     "note": "angle between integrated and measured gravity direction per turn"}
        mag = None
        if sr.mag is not None:
            m = sr.mag
            ak = meta["sensors"][sr.index].get("mag_axes", "sensor") == "ak8963"
            mag = {"input_unit": "counts", "output_unit": "uT", "equation": "m = S_m (r - h)",
                   "axes": "sensor (the accel/gyro axes; AK8963 readings remapped x=y_ak, y=x_ak, z=-z_ak)"
                   if ak else "sensor",
                   "hard_iron": {"value": _f(m.hard_iron), "unit": "counts"}, "soft_iron": _f(m.soft_iron),
                   "soft_iron_unit": "uT/count", "field_uT": m.field_uT, "coverage": m.coverage,
                   "rms_rel": m.rms_rel, "axis_ratio": m.axis_ratio, "samples": m.n_samples}
        if res.alignment is not None:
            R = res.alignment.rotations[j]
            mount = {"R_sb": _f(R), "q_sb": _quat(R), "error_from_nominal_mrad": _f(res.alignment.errors_mrad[j]),
                     "sigma_mrad": _f(res.alignment.sigma_mrad[j]),
                     "resid_rms_mrad": _rms(res.alignment.resid_mrad[j]), "measured": True}
            rc = getattr(res, "rate_check", None)
            if rc:
                mount["rate_check"] = {"angle_mrad": rc["angle_mrad"][j], "resid_rms_radps": rc["resid_rms_radps"][j],
                                       "samples": rc["samples"],
                                       "note": "angle between this R_sb and the rotation that maps the sensor's "
                                               "calibrated rates onto the fused body rate during the turns"}
        else:
            R = res.nominal[j]
            mount = {"R_sb": _f(R), "q_sb": _quat(R), "error_from_nominal_mrad": [0.0, 0.0, 0.0],
                     "sigma_mrad": None, "resid_rms_mrad": None, "measured": False}
        sensors.append({
            "id": sr.sensor_id, "index": sr.index,
            "scales_declared": {"accel_counts_per_mps2": sr.accel_cps, "gyro_counts_per_radps": sr.gyro_cps,
                                "mag_counts_per_uT": meta["sensors"][sr.index].get("mag_counts_per_uT")},
            "accel": acc, "gyro": gyro, "mag": mag, "mag_note": sr.mag_note, "mounting": mount,
            "lever_arm_m": _f(la_all[sr.index]) if la_all else [0.0, 0.0, 0.0],
            "noise": {"source": res.noise_source, "accel": _noise_dict(sr.noise_accel, sr.allan_accel, "m/s^2", res.fs),
                      "gyro": _noise_dict(sr.noise_gyro, sr.allan_gyro, "rad/s", res.fs)},
        })
    doc = {
        "schema": SCHEMA, "schema_version": SCHEMA_VERSION, "calib_id": 0,
        "unit_id": str(uid), "unit_id_u32": unit_id_u32(uid), "sensor_ids": [s["id"] for s in sensors],
        "created_utc": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
        "software": software, "temperature_C": res.temperature_C, "gravity_mps2": res.options.gravity,
        "frame": FRAME_CONVENTION,
        "model": {"accel": res.options.model, "gyro": "imutk-gyro (K_g 3 + T_g 6)", "mag": "ellipsoid (symmetric S)"},
        "session": {"source": meta.get("source", ""), "rate_hz": res.fs, "n_poses": len(res.poses),
                    "solve_time_s": round(res.solve_time_s, 4),
                    "poses": [iv.as_dict() for iv in res.poses],
                    "rejected": [iv.as_dict() for iv in res.intervals if not iv.accepted],
                    "pose_up_body": _f(res.pose_dirs_body)},
        "sensors": sensors, "warnings": list(res.warnings),
        "acceptance": getattr(res, "acceptance", None),   # calibration.acceptance: checks, limits, pass / fail
    }
    doc["calib_id"] = calib_id(doc)
    return doc


def calib_id(doc: dict) -> int:
    """The calibration's id: the CRC-32 of its content, i.e. of the firmware blob the document converts to
    (protocols.calib_blob.content_id: every calibrated value, mounting, lever arm, noise, unit id; 1..2^32-1).
    The unit checks the same rule on upload, so an edited file or blob is refused."""
    from protocols import calib_blob as cb
    b = blob_dict(doc)
    b["calib_id"] = None
    return cb.unpack(cb.pack(b), check=False)["calib_id"]


def check_calib_id(doc: dict, path: str = "<calibration>") -> None:
    """Raise CalibrationError when the document's calib_id is not the CRC-32 of its content (it was edited after
    `calibrate solve`, or written by another tool)."""
    want = calib_id(doc)
    if int(doc["calib_id"]) != want:
        raise CalibrationError(f"{path}: calib_id: {int(doc['calib_id']):#010x} is not the CRC-32 of the "
                               f"calibration content ({want:#010x}): the file was changed after it was solved; "
                               "solve it again (or restore the original)")


def save(doc: dict, path) -> Path:
    path = Path(path)
    validate(doc, str(path))
    from common.files import atomic_write
    atomic_write(path, json.dumps(doc, indent=1) + "\n")
    return path


def load(path) -> dict:
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such calibration file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationError(f"{path}: not a JSON calibration file ({exc})") from None
    validate(doc, str(path))
    return doc


def _req(d, key, typ, where, path):
    if not isinstance(d, dict) or key not in d:
        raise CalibrationError(f"{path}: {where}{key}: missing (required)")
    v = d[key]
    if typ is not None and not isinstance(v, typ):
        raise CalibrationError(f"{path}: {where}{key}: expected {getattr(typ, '__name__', typ)}, got {type(v).__name__}")
    return v


def _arr(d, key, shape, where, path):
    v = _req(d, key, None, where, path)
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise CalibrationError(f"{path}: {where}{key}: expected numbers of shape {shape}") from None
    if a.shape != shape:
        raise CalibrationError(f"{path}: {where}{key}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise CalibrationError(f"{path}: {where}{key}: values must be finite")
    return a


def validate(doc: dict, path: str = "<calibration>") -> None:
    if not isinstance(doc, dict):
        raise CalibrationError(f"{path}: expected a JSON object")
    if doc.get("schema") != SCHEMA:
        raise CalibrationError(f"{path}: schema: expected '{SCHEMA}', got {doc.get('schema')!r}")
    ver = _req(doc, "schema_version", int, "", path)
    if ver != SCHEMA_VERSION:
        raise CalibrationError(f"{path}: schema_version: this pyranav reads version {SCHEMA_VERSION}, got {ver}")
    cid = _req(doc, "calib_id", int, "", path)
    if not 0 <= cid <= 0xFFFFFFFF:
        raise CalibrationError(f"{path}: calib_id: expected 0..4294967295 (u32), got {cid}")
    _req(doc, "unit_id", str, "", path)
    if "unit_id_u32" in doc:
        u = doc["unit_id_u32"]
        if not isinstance(u, int) or isinstance(u, bool) or not 0 <= u <= 0xFFFFFFFF:
            raise CalibrationError(f"{path}: unit_id_u32: expected an integer 0..4294967295 (the unit id stored in "
                                   f"the firmware blob), got {u!r}")
    sens = _req(doc, "sensors", list, "", path)
    if not 1 <= len(sens) <= 16:
        raise CalibrationError(f"{path}: sensors: expected 1..16 entries, got {len(sens)}")
    for i, s in enumerate(sens):
        w = f"sensors[{i}]."
        _req(s, "id", str, w, path)
        a = _req(s, "accel", dict, w, path)
        _arr(a["bias"] if isinstance(a.get("bias"), dict) else {}, "value", (3,), w + "accel.bias.", path)
        C = _arr(a, "matrix", (3, 3), w + "accel.", path)
        if np.linalg.det(C) <= 0:
            raise CalibrationError(f"{path}: {w}accel.matrix: determinant must be positive")
        m = _req(s, "mounting", dict, w, path)
        R = _arr(m, "R_sb", (3, 3), w + "mounting.", path)
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise CalibrationError(f"{path}: {w}mounting.R_sb: not a rotation matrix")
        sc = _req(s, "scales_declared", dict, w, path)
        for k in ("accel_counts_per_mps2", "gyro_counts_per_radps"):
            v = _req(sc, k, (int, float), w + "scales_declared.", path)
            if not v > 0:
                raise CalibrationError(f"{path}: {w}scales_declared.{k}: expected > 0, got {v}")
        if s.get("gyro") is not None:
            _arr(s["gyro"].get("bias", {}), "value", (3,), w + "gyro.bias.", path)
            _arr(s["gyro"], "matrix", (3, 3), w + "gyro.", path)
        if s.get("mag") is not None:
            _arr(s["mag"].get("hard_iron", {}), "value", (3,), w + "mag.hard_iron.", path)
            _arr(s["mag"], "soft_iron", (3, 3), w + "mag.", path)


def blob_dict(doc: dict) -> dict:
    """The firmware blob (protocols.calib_blob dict) of a document: identity records for what the file does not
    give, the document's calib_id (not checked here)."""
    from protocols import calib_blob as cb
    from protocols import spec
    f = blob_fields(doc)
    n = len(f["sensors"])
    if n > spec.MAX_SENSORS:
        raise CalibrationError(f"the firmware blob holds at most {spec.MAX_SENSORS} sensors, the file has {n}")
    blob = cb.identity(n_sensors=n, unit_id=f["unit_id"], calib_id=f["calib_id"])
    for i, s in enumerate(f["sensors"]):
        for k, v in s.items():
            blob["sensors"][i][k] = np.asarray(v, np.float32)
    return blob


def blob_fields(doc: dict) -> dict:
    """The blob's values in its own units (raw SI in, see protocols/messages.yaml calib_blob)."""
    sensors = []
    for s in doc["sensors"]:
        sc = s["scales_declared"]
        ca, cg = float(sc["accel_counts_per_mps2"]), float(sc["gyro_counts_per_radps"])
        cm = sc.get("mag_counts_per_uT") or 1.0
        a = s["accel"]
        rec = {
            "accel_bias": np.asarray(a["bias"]["value"], float) / ca,
            "accel_matrix": (np.asarray(a["matrix"], float) * ca).ravel(),
            "gyro_bias": np.zeros(3), "gyro_matrix": np.eye(3).ravel(),
            "mag_hard_iron": np.zeros(3), "mag_soft_iron": np.eye(3).ravel(),
            "q_sb": np.asarray(s["mounting"]["q_sb"], float),
            "lever_arm": np.asarray(s.get("lever_arm_m") or [0, 0, 0], float),
            "noise": np.zeros(3),
        }
        g = s.get("gyro")
        if g is not None:
            rec["gyro_bias"] = np.asarray(g["bias"]["value"], float) / cg
            rec["gyro_matrix"] = (np.asarray(g["matrix"], float) * cg).ravel()
        m = s.get("mag")
        if m is not None:
            rec["mag_hard_iron"] = np.asarray(m["hard_iron"]["value"], float) / cm
            rec["mag_soft_iron"] = (np.asarray(m["soft_iron"], float) * cm).ravel()
        nz = s.get("noise") or {}
        na, ng = nz.get("accel"), nz.get("gyro")
        rec["noise"] = np.array([
            float(np.mean(na["sigma_sample"])) if na else 0.0,
            float(np.mean(ng["sigma_sample"])) if ng else 0.0,
            0.0 if m is None else float(m["rms_rel"] * m["field_uT"])])
        sensors.append(rec)
    return {"unit_id": int(doc.get("unit_id_u32", unit_id_u32(doc["unit_id"]))), "calib_id": int(doc["calib_id"]),
            "sensors": sensors}
