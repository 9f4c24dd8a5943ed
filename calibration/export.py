"""A calibration file (calibration.calfile) in the formats other tools read: Kalibr imu.yaml, imu_tk parameter files,
and a C header of the firmware blob.

    from calibration import calfile, export
    doc = calfile.load("unit7.cal.json")
    export.kalibr_yaml(doc, sensor=0)           # text of Kalibr's imu.yaml
    export.imutk_files(doc, sensor=0)           # {"acc": text, "gyro": text}: imu_tk CalibratedTriad files
    export.c_header(doc)                        # C99 header of the exact blob bytes (calibration.device.doc_to_blob)
    export.export(doc, "kalibr", "out/")        # the files, written atomically; returns what was written

**Kalibr** (``imu.yaml``, one per IMU; an array gets ``imu0.yaml`` ... for Kalibr's multi-IMU calibration):
``accelerometer_noise_density`` m/s^2/sqrt(Hz), ``accelerometer_random_walk`` m/s^3/sqrt(Hz), ``gyroscope_noise_density``
rad/s/sqrt(Hz), ``gyroscope_random_walk`` rad/s^2/sqrt(Hz), ``rostopic``, ``update_rate`` Hz. The values are the
calibration file's Allan figures (``sensors[s].noise``): the white-noise density N (continuous time, sigma(tau) =
N / sqrt(tau), as Kalibr defines it) and the rate random walk K (sigma(tau) = K sqrt(tau / 3); m/s^2/sqrt(s) =
m/s^3/sqrt(Hz)). Kalibr models isotropic noise: the largest of the three axes is written. K needs a still period of
minutes (``calibrate solve --noise LONG_STILL.rec``); without it the export stops and says so, unless it is given.

**imu_tk** (``CalibratedTriad_::load``: misalignment matrix T (3x3), scale matrix K (3x3 diagonal), bias vector b,
whitespace separated, row-major; calibrated = T K (raw - b)): per sensor ``imu{s}_acc.calib`` and
``imu{s}_gyro.calib``. T has a unit diagonal: K = diag(M), T = M K^-1 for the file's matrix M = T K, exactly, for
either accelerometer model; raw in counts, output in m/s^2 and rad/s.

**C header**: the bytes of protocols/calib_blob.py's encoding of the file (what `calibrate upload` sends) as
``static const uint8_t NAME[NAME_LEN]`` with ``NAME_LEN``, ``NAME_ID`` (calib_id), ``NAME_UNIT_ID`` and
``NAME_CRC32`` macros; C99, clean under -Wall -Wextra -Werror -pedantic.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np

from calibration.errors import CalibrationError

FORMATS = ("kalibr", "imutk", "c-header")
_C_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _sensor_indices(doc: dict, sensor: int | None) -> list[int]:
    n = len(doc["sensors"])
    if sensor is None:
        return list(range(n))
    if not 0 <= sensor < n:
        raise CalibrationError(f"--sensor {sensor}: the calibration has sensors 0..{n - 1}")
    return [sensor]


# ------------------------------------------------------------------------------------------------------- Kalibr

def kalibr_values(doc: dict, sensor: int, accel_random_walk: float | None = None,
                  gyro_random_walk: float | None = None) -> dict:
    """Kalibr's six keys (floats in Kalibr's units) from sensor `sensor` of a calibration document."""
    s = doc["sensors"][sensor]
    noise = s.get("noise") or {}
    out = {}
    for ch, given in (("accel", accel_random_walk), ("gyro", gyro_random_walk)):
        nz = noise.get(ch)
        name = "accelerometer" if ch == "accel" else "gyroscope"
        where = f"sensors[{sensor}].noise.{ch}"
        if not nz or nz.get("white_density") is None:
            raise CalibrationError(f"{where}: no noise figures in the calibration file (solve it with a still "
                                   "period: calibrate solve --noise STILL.rec)")
        unit = "m/s^2" if ch == "accel" else "rad/s"
        if nz.get("white_density_unit") != f"{unit}/sqrt(Hz)":
            raise CalibrationError(f"{where}.white_density_unit: expected '{unit}/sqrt(Hz)', got {nz.get('white_density_unit')!r}")
        out[f"{name}_noise_density"] = float(np.max(nz["white_density"]))
        if given is not None:
            out[f"{name}_random_walk"] = float(given)
        elif nz.get("random_walk") is not None:
            if nz.get("random_walk_unit") != f"{unit}/sqrt(s)":
                raise CalibrationError(f"{where}.random_walk_unit: expected '{unit}/sqrt(s)', got {nz.get('random_walk_unit')!r}")
            out[f"{name}_random_walk"] = float(np.max(nz["random_walk"]))
        else:
            flag = "--accel-random-walk" if ch == "accel" else "--gyro-random-walk"
            raise CalibrationError(f"{where}.random_walk: not estimated (the still data was too short for Allan's "
                                   f"+1/2 slope); solve with a long still recording (calibrate solve --noise "
                                   f"STILL.rec) or give {flag} in Kalibr's units")
    rate = (noise.get("accel") or {}).get("rate_hz") or doc.get("session", {}).get("rate_hz")
    if not rate:
        raise CalibrationError(f"sensors[{sensor}].noise.accel.rate_hz: the sample rate is unknown")
    out["update_rate"] = float(rate)
    return out


def kalibr_yaml(doc: dict, sensor: int = 0, rostopic: str | None = None, accel_random_walk: float | None = None,
                gyro_random_walk: float | None = None) -> str:
    """Text of Kalibr's imu.yaml for one sensor."""
    v = kalibr_values(doc, sensor, accel_random_walk, gyro_random_walk)
    topic = rostopic or f"/imu{sensor}"
    s = doc["sensors"][sensor]
    src = (s.get("noise") or {}).get("source", "")
    return (f"# Kalibr IMU noise model of sensor {sensor} ({s['id']}) of unit {doc['unit_id']}, calibration "
            f"{doc['calib_id']:#010x}.\n"
            f"# Written by pyranav calibrate export from the Allan figures ({src}); the largest axis of each. "
            "Kalibr advises inflating them for real conditions.\n"
            "#Accelerometers\n"
            f"accelerometer_noise_density: {v['accelerometer_noise_density']:.6e}   #Noise density (continuous-time), m/s^2/sqrt(Hz)\n"
            f"accelerometer_random_walk:   {v['accelerometer_random_walk']:.6e}   #Bias random walk, m/s^3/sqrt(Hz)\n"
            "#Gyroscopes\n"
            f"gyroscope_noise_density:     {v['gyroscope_noise_density']:.6e}   #Noise density (continuous-time), rad/s/sqrt(Hz)\n"
            f"gyroscope_random_walk:       {v['gyroscope_random_walk']:.6e}   #Bias random walk, rad/s^2/sqrt(Hz)\n"
            f"rostopic:                    {topic}   #the IMU ROS topic\n"
            f"update_rate:                 {v['update_rate']:.6g}   #Hz (for discretization of the values above)\n")


# -------------------------------------------------------------------------------------------------------- imu_tk

def imutk_triad(matrix, bias) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T misalignment with unit diagonal, K diagonal scale, b bias) with T K = matrix exactly."""
    M = np.asarray(matrix, float).reshape(3, 3)
    k = np.diag(M).copy()
    if np.any(k == 0) or not np.all(np.isfinite(M)):
        raise CalibrationError(f"matrix {M.tolist()}: a zero diagonal has no imu_tk (T K) form")
    return M / k[None, :], np.diag(k), np.asarray(bias, float).reshape(3)


def _triad_text(T, K, b) -> str:
    def rows(A):
        return "\n".join(" ".join(f"{x:.15g}" for x in r) for r in np.atleast_2d(A))
    return f"{rows(T)}\n\n{rows(K)}\n\n{rows(np.asarray(b).reshape(3, 1))}\n\n"


def imutk_files(doc: dict, sensor: int = 0) -> dict[str, str]:
    """{'acc': text, 'gyro': text}: imu_tk CalibratedTriad parameter files of one sensor (raw counts in)."""
    s = doc["sensors"][sensor]
    a = s["accel"]
    out = {"acc": _triad_text(*imutk_triad(a["matrix"], a["bias"]["value"]))}
    g = s.get("gyro")
    if g is None:
        raise CalibrationError(f"sensors[{sensor}].gyro: the calibration has no gyroscope part")
    out["gyro"] = _triad_text(*imutk_triad(g["matrix"], g["bias"]["value"]))
    return out


# ------------------------------------------------------------------------------------------------------ C header

def c_header(doc: dict, name: str = "pyranav_calib_blob") -> str:
    """A C99 header holding the exact blob bytes of the calibration (calibration.device.doc_to_blob)."""
    from calibration.device import doc_to_blob
    from protocols import calib_blob as cb
    if not _C_IDENT.match(name):
        raise CalibrationError(f"--name {name!r}: not a C identifier")
    data = doc_to_blob(doc)
    up = name.upper()
    crc = struct.unpack_from("<I", data, len(data) - 4)[0]
    body = ",\n".join("    " + ", ".join(f"0x{b:02x}" for b in data[i:i + 12]) for i in range(0, len(data), 12))
    n = len(doc["sensors"])
    return (f"/* Calibration blob of unit {_c_comment(doc['unit_id'])}, calib_id {doc['calib_id']:#010x}, {n} sensor(s).\n"
            f" * Generated by `pyranav calibrate export --format c-header`; do not edit. The bytes are the firmware\n"
            f" * blob (protocols/messages.yaml calib_blob, schema {cb.SCHEMA_VERSION}, CRC-32 last), as `calibrate upload` sends it. */\n"
            f"#ifndef {up}_H\n#define {up}_H\n\n#include <stdint.h>\n\n"
            f"#define {up}_LEN {len(data)}u\n#define {up}_ID 0x{doc['calib_id']:08x}u\n"
            f"#define {up}_UNIT_ID 0x{int(doc.get('unit_id_u32', 0)):08x}u\n#define {up}_CRC32 0x{crc:08x}u\n\n"
            f"static const uint8_t {name}[{up}_LEN] = {{\n{body}\n}};\n\n#endif /* {up}_H */\n")


def _c_comment(text: str) -> str:
    return str(text).replace("*/", "* /")


# ---------------------------------------------------------------------------------------------------- to files

def export(doc: dict, fmt: str, out, *, sensor: int | None = None, rostopic: str | None = None,
           accel_random_walk: float | None = None, gyro_random_walk: float | None = None,
           name: str = "pyranav_calib_blob") -> list[dict]:
    """Write the export; returns [{path, what}] of the files written (atomically).

    kalibr: one sensor (a single-sensor file, or `sensor`) -> OUT is the yaml file; several -> OUT is a directory
    that gets imu{s}.yaml. imutk: OUT is a directory that gets imu{s}_acc.calib and imu{s}_gyro.calib. c-header:
    OUT is the .h file."""
    from common.files import atomic_write
    if fmt not in FORMATS:
        raise CalibrationError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    out = Path(out)
    idx = _sensor_indices(doc, sensor)
    files: list[tuple[Path, str, str]] = []
    if fmt == "kalibr":
        if len(idx) == 1 and out.suffix in (".yaml", ".yml"):
            files.append((out, kalibr_yaml(doc, idx[0], rostopic, accel_random_walk, gyro_random_walk),
                          f"Kalibr imu.yaml of sensor {idx[0]}"))
        else:
            if out.suffix in (".yaml", ".yml"):
                raise CalibrationError(f"-o {out}: {len(idx)} sensors give one imu{{s}}.yaml each: give a directory "
                                       "(or --sensor K for one file)")
            for s in idx:
                topic = f"{rostopic.rstrip('/')}{s}" if rostopic else None
                files.append((out / f"imu{s}.yaml", kalibr_yaml(doc, s, topic, accel_random_walk, gyro_random_walk),
                              f"Kalibr imu.yaml of sensor {s}"))
    elif fmt == "imutk":
        if out.suffix:
            raise CalibrationError(f"-o {out}: imu_tk exports are two files per sensor: give a directory")
        for s in idx:
            f = imutk_files(doc, s)
            files += [(out / f"imu{s}_acc.calib", f["acc"], f"imu_tk accelerometer of sensor {s}"),
                      (out / f"imu{s}_gyro.calib", f["gyro"], f"imu_tk gyroscope of sensor {s}")]
    else:
        if sensor is not None:
            raise CalibrationError("--sensor: the blob holds every sensor of the calibration")
        files.append((out, c_header(doc, name), "C header of the calibration blob"))
    for path, text, _ in files:   # every file is computed before any is written
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, text)
    return [{"path": str(p), "what": w} for p, _, w in files]
