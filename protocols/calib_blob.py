"""Calibration blob: the fixed binary layout of messages.yaml `calib_blob` (same as proto_calib_* in C).

    from protocols import calib_blob as cb
    blob = cb.identity(n_sensors=4, unit_id=1)                 # dict: header fields + "sensors": [dict x 4]
    blob["sensors"][0]["accel_bias"] = [0.01, 0, 0]
    data = cb.pack(blob)                # bytes, cb.BLOB_LEN long, trailing CRC-32 (zlib); calib_id None -> content id
    blob2 = cb.unpack(data)             # raises CalibBlobError(code, field, sensor) when invalid
    bad = cb.validate(blob2)            # None, or Invalid(code, name, field, sensor, index, detail): which field
    cb.content_id(data)                 # the calib_id the blob must carry (CRC-32 of its content)

Per sensor: accel_bias[3] m/s^2, accel_matrix[9] (row-major, a = M (a_raw - b)), gyro_bias[3] rad/s,
gyro_matrix[9], mag_hard_iron[3] uT, mag_soft_iron[9], q_sb[4] (sensor->body, [w,x,y,z]), lever_arm[3] m,
noise[3] (accel m/s^2, gyro rad/s, mag uT). Unused sensor records (index >= n_sensors) are zero and unchecked.
Checks, in the C order: size, CRC, magic, version, n_sensors, values (range, finite, |q_sb|), matrix conditioning
(det != 0, Frobenius condition number <= MATRIX_COND_MAX), calib_id == content_id.
"""

from __future__ import annotations

from typing import Any

from common.errors import UserError

import struct
import zlib
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocols import spec

_HDR, HEADER_LEN = spec._layout(spec.CALIB_BLOB["header"], "calib_blob.header")
_SEN, SENSOR_LEN = spec._layout(spec.CALIB_BLOB["sensor"], "calib_blob.sensor")
MAGIC = int(spec.CALIB_BLOB["magic"])
SCHEMA_VERSION = int(spec.CALIB_BLOB["schema_version"])
BLOB_LEN = HEADER_LEN + spec.MAX_SENSORS * SENSOR_LEN + 4
QUAT_NORM_TOL = float(spec.CALIB_BLOB["quat_norm_tol"])
_HST = struct.Struct("<" + "".join(f.struct_code for f in _HDR))
_SST = struct.Struct("<" + "".join(f.struct_code for f in _SEN))
MATRIX_COND_MAX = float(spec.CALIB_BLOB["matrix_cond_max"])
MATRICES = ("accel_matrix", "gyro_matrix", "mag_soft_iron")
RANGES: dict[str, tuple[float, float]] = {fy["name"]: tuple(fy["range"])
                                          for fy in spec.CALIB_BLOB["header"] + spec.CALIB_BLOB["sensor"]
                                          if fy.get("range")}
HEADER_FIELDS = tuple(f.name for f in _HDR)
SENSOR_FIELDS = {f.name: f.count for f in _SEN}
ID_OFFSET = next(f.offset for f in _HDR if f.name == "calib_id")


@dataclass(frozen=True)
class Invalid:
    """Why a blob fails validation: the error code the firmware NACKs with, and the field that failed."""
    code: int
    field: str                  # header or sensor field name
    detail: str
    sensor: int | None = None   # sensor record index for sensor fields
    index: int | None = None    # element index inside the field

    @property
    def name(self) -> str:
        return spec.ERROR_NAMES[self.code]

    def __str__(self) -> str:
        where = (f"sensor {self.sensor} " if self.sensor is not None else "") + self.field
        where += f"[{self.index}]" if self.index is not None else ""
        return f"{self.name}: {where}: {self.detail}"


class CalibBlobError(UserError, ValueError):
    def __init__(self, code: int, detail: str, field: str | None = None, sensor: int | None = None):
        super().__init__(f"calibration blob: {spec.ERROR_NAMES[code]}: {detail}")
        self.code = code
        self.name = spec.ERROR_NAMES[code]
        self.field = field
        self.sensor = sensor

    @classmethod
    def of(cls, bad: Invalid) -> "CalibBlobError":
        d = str(bad).split(": ", 1)[1]
        return cls(bad.code, d, bad.field, bad.sensor)


def zero_sensor() -> dict[str, Any]:
    return {name: np.zeros(n, np.float32) for name, n in SENSOR_FIELDS.items()}


def identity_sensor() -> dict[str, Any]:
    s = zero_sensor()
    eye = np.eye(3, dtype=np.float32).reshape(-1)
    s["accel_matrix"], s["gyro_matrix"], s["mag_soft_iron"] = eye.copy(), eye.copy(), eye.copy()
    s["q_sb"] = np.array([1, 0, 0, 0], np.float32)
    s["noise"] = np.array([0.01, 0.0017453292, 0.5], np.float32)
    return s


def identity(n_sensors: int = spec.MAX_SENSORS, unit_id: int = 0, calib_id: int | None = None,
             flags: int = 0) -> dict[str, Any]:
    """A valid blob: identity matrices, zero biases, identity mounting, OpenShoe-like noise sigmas.
    calib_id None: pack() fills in the content id (the only id the firmware accepts)."""
    return {"magic": MAGIC, "schema_version": SCHEMA_VERSION, "n_sensors": n_sensors, "flags": flags,
            "unit_id": unit_id, "calib_id": calib_id,
            "sensors": [identity_sensor() if i < n_sensors else zero_sensor() for i in range(spec.MAX_SENSORS)]}


def content_id(data: bytes) -> int:
    """The calib_id a packed blob must carry: CRC-32 (zlib) of the bytes before the trailing CRC with the calib_id
    field read as zero; 1 if that CRC is 0 (0 means "no calibration")."""
    data = bytes(data)
    body = data[:ID_OFFSET] + b"\0\0\0\0" + data[ID_OFFSET + 4:BLOB_LEN - 4]
    return zlib.crc32(body) or 1


def pack(blob: dict[str, Any]) -> bytes:
    """Bytes of the blob (BLOB_LEN), CRC-32 appended; calib_id None (or missing) -> content_id. Does not validate
    (so tests can build bad blobs)."""
    sensors = list(blob.get("sensors", []))
    if len(sensors) > spec.MAX_SENSORS:
        raise ValueError(f"calibration blob: {len(sensors)} sensor records > {spec.MAX_SENSORS}")
    sensors += [zero_sensor()] * (spec.MAX_SENSORS - len(sensors))
    hdr = []
    for name, f in zip(HEADER_FIELDS, _HDR):
        v = blob.get(name)
        v = 0 if v is None else int(v)
        hi = (1 << (8 * f.size)) - 1
        if not 0 <= v <= hi:
            raise CalibBlobError(spec.ERRORS["calib_bad_value"], f"{name} = {v}: expected 0..{hi}", name)
        hdr.append(v)
    out = bytearray(_HST.pack(*hdr))
    for i, s in enumerate(sensors):
        vals: list[float] = []
        for name, n in SENSOR_FIELDS.items():
            a = np.asarray(s.get(name, np.zeros(n)), dtype=np.float32).reshape(-1)
            if a.size != n:
                raise ValueError(f"calibration blob: sensor {i} {name}: {a.size} values, expected {n}")
            vals.extend(float(x) for x in a)
        out += _SST.pack(*vals)
    if blob.get("calib_id") is None:
        struct.pack_into("<I", out, ID_OFFSET, content_id(bytes(out) + b"\0\0\0\0"))
    out += struct.pack("<I", zlib.crc32(out))
    return bytes(out)


def matrix_ok(m: npt.ArrayLike) -> bool:
    """det != 0 and Frobenius condition number |M|_F |M^-1|_F <= MATRIX_COND_MAX, in float32 with the operation
    order of the C proto_calib_matrix_ok (so both sides agree on every blob)."""
    f = np.float32
    m = [f(x) for x in np.asarray(m, np.float32).reshape(-1)]
    c = [f(m[4] * m[8] - m[5] * m[7]), f(m[5] * m[6] - m[3] * m[8]), f(m[3] * m[7] - m[4] * m[6]),
         f(m[2] * m[7] - m[1] * m[8]), f(m[0] * m[8] - m[2] * m[6]), f(m[1] * m[6] - m[0] * m[7]),
         f(m[1] * m[5] - m[2] * m[4]), f(m[2] * m[3] - m[0] * m[5]), f(m[0] * m[4] - m[1] * m[3])]
    det = f(f(f(m[0] * c[0]) + f(m[1] * c[1])) + f(m[2] * c[2]))
    nm = nc = f(0.0)
    for i in range(9):
        nm = f(nm + f(m[i] * m[i]))
        nc = f(nc + f(c[i] * c[i]))
    k = f(MATRIX_COND_MAX)
    with np.errstate(over="ignore", invalid="ignore"):
        return bool(det != 0 and f(nm * nc) <= f(f(k * k) * f(det * det)))


def condition_number(m: npt.ArrayLike) -> float:
    """Frobenius condition number |M|_F |M^-1|_F in float64 (inf when singular); for messages and reports."""
    a = np.asarray(m, float).reshape(3, 3)
    if not np.all(np.isfinite(a)) or np.linalg.det(a) == 0:
        return float("inf")
    return float(np.linalg.norm(a) * np.linalg.norm(np.linalg.inv(a)))


def validate(blob: dict[str, Any]) -> Invalid | None:
    """None when the blob passes every value check of proto_calib_validate(), else the first failure (the same
    error code and order as the C side) with the field that failed. Does not check size/CRC/magic/version
    (byte-level: unpack) or calib_id (content_id)."""
    n = int(blob["n_sensors"])
    lo, hi = RANGES["n_sensors"]
    if not lo <= n <= hi:
        return Invalid(spec.ERRORS["calib_bad_size"], "n_sensors", f"{n} outside [{lo:g}, {hi:g}]")
    for i, s in enumerate(blob["sensors"][:n]):
        for name in SENSOR_FIELDS:
            a = np.asarray(s[name], np.float32).reshape(-1)
            flo, fhi = (np.float32(x) for x in RANGES[name])
            for k, x in enumerate(a):
                if not np.isfinite(x) or x < flo or x > fhi:
                    return Invalid(spec.ERRORS["calib_bad_value"], name,
                                   f"{float(x):g} {'not finite' if not np.isfinite(x) else 'outside'} "
                                   f"[{float(flo):g}, {float(fhi):g}]", i, k)
        q = np.asarray(s["q_sb"], np.float32)
        n2 = _F32sum(q)
        t = np.float32(QUAT_NORM_TOL)
        if not ((np.float32(1) - t) * (np.float32(1) - t) <= n2 <= (np.float32(1) + t) * (np.float32(1) + t)):
            return Invalid(spec.ERRORS["calib_bad_value"], "q_sb",
                           f"|q| = {float(np.sqrt(n2)):.6f}, expected 1 +- {QUAT_NORM_TOL:g}", i)
    for i, s in enumerate(blob["sensors"][:n]):
        for name in MATRICES:
            if not matrix_ok(s[name]):
                return Invalid(spec.ERRORS["calib_singular"], name,
                               f"condition number {condition_number(s[name]):.4g} (Frobenius; bound "
                               f"{MATRIX_COND_MAX:g}, 3 for a scaled rotation)", i)
    return None


def _F32sum(q: np.ndarray) -> np.float32:
    # Same operation order as the C check: ((q0*q0 + q1*q1) + q2*q2) + q3*q3 in float32.
    acc = np.float32(q[0] * q[0])
    for k in (1, 2, 3):
        acc = np.float32(acc + np.float32(q[k] * q[k]))
    return acc


def unpack(data: bytes, check: bool = True) -> dict[str, Any]:
    """Blob dict from bytes; with check (default) raises CalibBlobError in the order the C side checks:
    size, CRC, magic, version, n_sensors, values, conditioning, calib_id."""
    data = bytes(data)
    if len(data) != BLOB_LEN:
        raise CalibBlobError(spec.ERRORS["calib_bad_size"], f"{len(data)} bytes, expected {BLOB_LEN}", "length")
    want = struct.unpack_from("<I", data, BLOB_LEN - 4)[0]
    got = zlib.crc32(data[:-4])
    if check and want != got:
        raise CalibBlobError(spec.ERRORS["calib_bad_crc"], f"crc32 {got:#010x} != stored {want:#010x}", "crc32")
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
            raise CalibBlobError(spec.ERRORS["calib_bad_magic"], f"magic {blob['magic']:#010x} != {MAGIC:#010x}",
                                 "magic")
        if blob["schema_version"] != SCHEMA_VERSION:
            raise CalibBlobError(spec.ERRORS["calib_bad_version"],
                                 f"schema {blob['schema_version']} != {SCHEMA_VERSION}", "schema_version")
        bad = validate(blob)
        if bad:
            raise CalibBlobError.of(bad)
        want_id = content_id(data)
        if blob["calib_id"] != want_id:
            raise CalibBlobError(spec.ERRORS["calib_bad_id"], f"calib_id {blob['calib_id']:#010x} is not the CRC-32 "
                                 f"of the blob content ({want_id:#010x})", "calib_id")
    return blob
