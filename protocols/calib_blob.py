"""Calibration blob: the fixed binary layout of messages.yaml `calib_blob` (same as proto_calib_* in C).

    from protocols import calib_blob as cb
    blob = cb.identity(n_sensors=4, unit_id=1, calib_id=7)    # dict: header fields + "sensors": [dict x 4]
    blob["sensors"][0]["accel_bias"] = [0.01, 0, 0]
    data = cb.pack(blob)                                       # bytes, cb.BLOB_LEN long, trailing CRC-32 (zlib)
    blob2 = cb.unpack(data)                                    # raises CalibBlobError(code, ...) when invalid
    cb.validate(blob2)                                         # -> 0 or spec.ERRORS["calib_bad_*"]

Per sensor: accel_bias[3] m/s^2, accel_matrix[9] (row-major, a = M (a_raw - b)), gyro_bias[3] rad/s,
gyro_matrix[9], mag_hard_iron[3] uT, mag_soft_iron[9], q_sb[4] (sensor->body, [w,x,y,z]), lever_arm[3] m,
noise[3] (accel m/s^2, gyro rad/s, mag uT). Unused sensor records (index >= n_sensors) are zero and unchecked.
"""

from __future__ import annotations

from common.errors import UserError

import struct
import zlib

import numpy as np

from protocols import spec

_HDR, HEADER_LEN = spec._layout(spec.CALIB_BLOB["header"], "calib_blob.header")
_SEN, SENSOR_LEN = spec._layout(spec.CALIB_BLOB["sensor"], "calib_blob.sensor")
MAGIC = int(spec.CALIB_BLOB["magic"])
SCHEMA_VERSION = int(spec.CALIB_BLOB["schema_version"])
BLOB_LEN = HEADER_LEN + spec.MAX_SENSORS * SENSOR_LEN + 4
QUAT_NORM_TOL = float(spec.CALIB_BLOB["quat_norm_tol"])
_HST = struct.Struct("<" + "".join(f.struct_code for f in _HDR))
_SST = struct.Struct("<" + "".join(f.struct_code for f in _SEN))
_RANGES = {fy["name"]: fy.get("range") for fy in spec.CALIB_BLOB["header"] + spec.CALIB_BLOB["sensor"]}
HEADER_FIELDS = tuple(f.name for f in _HDR)
SENSOR_FIELDS = {f.name: f.count for f in _SEN}


class CalibBlobError(UserError, ValueError):
    def __init__(self, code: int, detail: str):
        super().__init__(f"calibration blob: {spec.ERROR_NAMES[code]}: {detail}")
        self.code = code
        self.name = spec.ERROR_NAMES[code]


def zero_sensor() -> dict:
    return {name: np.zeros(n, np.float32) for name, n in SENSOR_FIELDS.items()}


def identity_sensor() -> dict:
    s = zero_sensor()
    eye = np.eye(3, dtype=np.float32).reshape(-1)
    s["accel_matrix"], s["gyro_matrix"], s["mag_soft_iron"] = eye.copy(), eye.copy(), eye.copy()
    s["q_sb"] = np.array([1, 0, 0, 0], np.float32)
    s["noise"] = np.array([0.01, 0.0017453292, 0.5], np.float32)
    return s


def identity(n_sensors: int = spec.MAX_SENSORS, unit_id: int = 0, calib_id: int = 0, flags: int = 0) -> dict:
    """A valid blob: identity matrices, zero biases, identity mounting, OpenShoe-like noise sigmas."""
    return {"magic": MAGIC, "schema_version": SCHEMA_VERSION, "n_sensors": n_sensors, "flags": flags,
            "unit_id": unit_id, "calib_id": calib_id,
            "sensors": [identity_sensor() if i < n_sensors else zero_sensor() for i in range(spec.MAX_SENSORS)]}


def pack(blob: dict) -> bytes:
    """Bytes of the blob (BLOB_LEN), CRC-32 appended. Does not validate (so tests can build bad blobs)."""
    sensors = list(blob.get("sensors", []))
    if len(sensors) > spec.MAX_SENSORS:
        raise ValueError(f"calibration blob: {len(sensors)} sensor records > {spec.MAX_SENSORS}")
    sensors += [zero_sensor()] * (spec.MAX_SENSORS - len(sensors))
    out = bytearray(_HST.pack(*(int(blob.get(n, 0)) for n in HEADER_FIELDS)))
    for i, s in enumerate(sensors):
        vals = []
        for name, n in SENSOR_FIELDS.items():
            a = np.asarray(s.get(name, np.zeros(n)), dtype=np.float32).reshape(-1)
            if a.size != n:
                raise ValueError(f"calibration blob: sensor {i} {name}: {a.size} values, expected {n}")
            vals.extend(float(x) for x in a)
        out += _SST.pack(*vals)
    out += struct.pack("<I", zlib.crc32(out))
    return bytes(out)


def validate(blob: dict) -> int:
    """0, or the error code proto_calib_validate() returns for the same blob."""
    n = int(blob["n_sensors"])
    lo, hi = _RANGES["n_sensors"]
    if not lo <= n <= hi:
        return spec.ERRORS["calib_bad_size"]
    for s in blob["sensors"][:n]:
        for name in SENSOR_FIELDS:
            a = np.asarray(s[name], np.float32)
            lo, hi = (np.float32(x) for x in _RANGES[name])
            if not np.all(np.isfinite(a)) or np.any(a < lo) or np.any(a > hi):
                return spec.ERRORS["calib_bad_value"]
        q = np.asarray(s["q_sb"], np.float32)
        n2 = _F32sum(q)
        t = np.float32(QUAT_NORM_TOL)
        if not ((np.float32(1) - t) * (np.float32(1) - t) <= n2 <= (np.float32(1) + t) * (np.float32(1) + t)):
            return spec.ERRORS["calib_bad_value"]
    return 0


def _F32sum(q: np.ndarray) -> np.float32:
    # Same operation order as the C check: ((q0*q0 + q1*q1) + q2*q2) + q3*q3 in float32.
    acc = np.float32(q[0] * q[0])
    for k in (1, 2, 3):
        acc = np.float32(acc + np.float32(q[k] * q[k]))
    return acc


def unpack(data: bytes, check: bool = True) -> dict:
    """Blob dict from bytes; with check (default) raises CalibBlobError in the order the C side checks:
    size, CRC, magic, version, n_sensors, values."""
    data = bytes(data)
    if len(data) != BLOB_LEN:
        raise CalibBlobError(spec.ERRORS["calib_bad_size"], f"{len(data)} bytes, expected {BLOB_LEN}")
    want = struct.unpack_from("<I", data, BLOB_LEN - 4)[0]
    got = zlib.crc32(data[:-4])
    if check and want != got:
        raise CalibBlobError(spec.ERRORS["calib_bad_crc"], f"crc32 {got:#010x} != stored {want:#010x}")
    blob = dict(zip(HEADER_FIELDS, _HST.unpack_from(data, 0)))
    sensors = []
    for i in range(spec.MAX_SENSORS):
        flat = _SST.unpack_from(data, HEADER_LEN + i * SENSOR_LEN)
        s, k = {}, 0
        for name, n in SENSOR_FIELDS.items():
            s[name] = np.array(flat[k:k + n], np.float32)
            k += n
        sensors.append(s)
    blob["sensors"] = sensors
    blob["crc32"] = want
    if check:
        if blob["magic"] != MAGIC:
            raise CalibBlobError(spec.ERRORS["calib_bad_magic"], f"magic {blob['magic']:#010x} != {MAGIC:#010x}")
        if blob["schema_version"] != SCHEMA_VERSION:
            raise CalibBlobError(spec.ERRORS["calib_bad_version"],
                                 f"schema {blob['schema_version']} != {SCHEMA_VERSION}")
        code = validate(blob)
        if code:
            raise CalibBlobError(code, "n_sensors or a value out of range / not finite / |q_sb| != 1")
    return blob
