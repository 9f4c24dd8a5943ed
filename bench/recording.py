"""Recordings: the on-disk format for sensor streams (raw counts + what is needed to interpret them) and their truth.

A recording is a directory ``NAME.rec/`` holding

- ``meta.json``     format version, source, rates, per-sensor scales, geometry, calibration id, faults, notes
- ``imu.parquet``   ``seq, t_us`` then per sensor ``s``: ``ax{s} ay{s} az{s} gx{s} gy{s} gz{s}`` (counts), ``status{s}``
- ``mag.parquet``   ``t_us`` then per sensor ``mx{s} my{s} mz{s}`` (counts), ``status{s}``   (absent: no magnetometer)
- ``truth.parquet`` ``t_us, px py pz, vx vy vz, qw qx qy qz, stance`` (+ optional ``fx fy fz wx wy wz``)  (optional)

The format is documented for users (pandas) in docs/recordings.md; this module is its only implementation.
``load(path)`` also reads the foreign formats handled by bench.importers (OpenShoe, x-io CSV, plain CSV, ROS bags and
topic CSV, python-can logs, the bench's captures).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.errors import UserError
from common.jsonio import to_jsonable

FORMAT_NAME = "pyranav-recording"
FORMAT_VERSION = 1
G0 = 9.80665  # standard gravity: the "g" of every g-unit source (m/s^2)

# status bits (per sensor per sample), the same in imu.parquet and mag.parquet
STATUS_OK = 0
STATUS_MISSING = 1     # no sample from this sensor at this time: the counts are meaningless (stored as 0)
STATUS_SATURATED = 2   # at least one axis is at the end of the count range
STATUS_STALE = 4       # the sensor repeated its previous value (stuck/not updated), as far as the source knows
STATUS_SOURCE = 8      # source-specific flag (see meta notes)


def wire_status(status: np.ndarray, mag: bool = False) -> np.ndarray:
    """Recording status bits -> the stream's per-sensor status bits (protocols/messages.yaml flags.sensor_status,
    what the board and reference.pipeline act on, SPEC 3 status): missing -> missing; saturated -> accel_sat | gyro_sat
    (the recording does not say which; a magnetometer's -> mag_overflow); stale -> stale; source-specific -> none."""
    from protocols.spec import FLAGS
    ss = FLAGS["sensor_status"]
    st = np.asarray(status).astype(np.uint8)
    sat = ss["mag_overflow"] if mag else (ss["accel_sat"] | ss["gyro_sat"])
    out = np.where(st & STATUS_MISSING, ss["missing"], 0) | np.where(st & STATUS_SATURATED, sat, 0)
    out |= np.where(st & STATUS_STALE, ss["stale"], 0)
    return out.astype(np.uint8)


def recording_status(wire: np.ndarray) -> np.ndarray:
    """The stream's per-sensor status bits -> recording status bits (the inverse of wire_status for what a recording
    can say): missing / bus error -> missing; accel_sat / gyro_sat / mag_overflow -> saturated; stale -> stale."""
    from protocols.spec import FLAGS
    ss = FLAGS["sensor_status"]
    w = np.asarray(wire).astype(np.uint8)
    out = np.where(w & (ss["missing"] | ss["bus_error"]), STATUS_MISSING, 0)
    out |= np.where(w & (ss["accel_sat"] | ss["gyro_sat"] | ss["mag_overflow"]), STATUS_SATURATED, 0)
    out |= np.where(w & ss["stale"], STATUS_STALE, 0)
    return out.astype(np.uint8)


# AK8963 axes expressed in MPU9250 (accel/gyro) axes: m_mpu = AK8963_TO_SENSOR @ m_ak
# (AK8963 x = MPU y, y = MPU x, z = -MPU z; the matrix is its own inverse)
AK8963_TO_SENSOR = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

# MPU9250 sensitivities (datasheet): accel LSB/g per full scale, gyro LSB/(deg/s) per full scale
MPU9250_ACCEL_LSB_PER_G = {2: 16384.0, 4: 8192.0, 8: 4096.0, 16: 2048.0}
MPU9250_GYRO_LSB_PER_DPS = {250: 131.0, 500: 65.5, 1000: 32.8, 2000: 16.4}
AK8963_UT_PER_LSB_16BIT = 0.15  # 16-bit output mode: 0.15 uT/LSB, +-4912 uT

# counts for sources that deliver floats (OpenShoe, x-io, SI CSV): int32 with a fine, round scale so the
# import is lossless for practical purposes (0.1 ug, 0.06 mdeg/s, 1 nT) and replayable at any int16 scale later
IMPORT_ACCEL_COUNTS_PER_MPS2 = 1e6
IMPORT_GYRO_COUNTS_PER_RADPS = 1e6
IMPORT_MAG_COUNTS_PER_UT = 1e3

COUNT_DTYPES = {"int16": np.int16, "int32": np.int32}
TRUTH_COLUMNS = ("px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz")
TRUTH_OPTIONAL = ("fx", "fy", "fz", "wx", "wy", "wz")


class RecordingError(UserError, ValueError):
    """A malformed or inconsistent recording/input file. The message names the file, the place and what was expected."""

    def __init__(self, path, where: str | None, problem: str):
        self.path = str(path)
        self.where = where
        self.problem = problem
        loc = f"{self.path}" + (f", {where}" if where else "")
        super().__init__(f"{loc}: {problem}")


@dataclass
class Truth:
    """Ground truth of the array centre (body frame origin) in the navigation frame (ENU, m, m/s).

    q: body->nav Hamilton quaternion [w, x, y, z]; stance: the foot is (ideally) still; f_b / w_b: the ideal
    specific force (m/s^2) and angular rate (rad/s) of the body frame at its origin, in body axes (synthetic only);
    fault_mask: which sensor/channel is faulty per row, bit 4c + i (c: 0 gyro, 1 accel, 2 mag; i: sensor).
    """

    t_us: np.ndarray
    p: np.ndarray
    v: np.ndarray
    q: np.ndarray
    stance: np.ndarray
    f_b: np.ndarray | None = None
    w_b: np.ndarray | None = None
    fault_mask: np.ndarray | None = None  # (K,) uint16, SPEC fault-mask bits 4c + i of the injected faults


@dataclass
class SIData:
    """A recording in SI float64: t s (from t_us), accel m/s^2 and gyro rad/s in each sensor's own frame, mag uT in the
    same sensor frame as accel/gyro (AK8963 axes already mapped). Samples whose status has STATUS_MISSING are NaN."""

    t: np.ndarray          # (N,)
    accel: np.ndarray      # (N,S,3)
    gyro: np.ndarray       # (N,S,3)
    status: np.ndarray     # (N,S) uint8
    mag_t: np.ndarray      # (M,)
    mag: np.ndarray        # (M,S,3)
    mag_status: np.ndarray  # (M,S)


@dataclass
class Recording:
    """Raw counts + metadata. S sensors (a single IMU is S = 1). See docs/recordings.md for meta keys."""

    t_us: np.ndarray               # (N,) int64, microseconds, strictly increasing (need not start at 0)
    seq: np.ndarray                # (N,) int64 sample counter of the source
    accel: np.ndarray              # (N,S,3) counts (int16 or int32, meta["count_dtype"])
    gyro: np.ndarray               # (N,S,3) counts
    status: np.ndarray             # (N,S) uint8
    meta: dict
    mag_t_us: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    mag: np.ndarray | None = None  # (M,S,3) counts, or None when the recording has no magnetometer
    mag_status: np.ndarray | None = None
    truth: Truth | None = None

    @property
    def n_sensors(self) -> int:
        return int(self.accel.shape[1])

    @property
    def n_samples(self) -> int:
        return int(self.accel.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.t_us[-1] - self.t_us[0]) * 1e-6 if len(self.t_us) > 1 else 0.0

    def scales(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-sensor (S,) counts per m/s^2, counts per rad/s, counts per uT."""
        sens = self.meta["sensors"]
        a = np.array([s["accel_counts_per_mps2"] for s in sens], float)
        g = np.array([s["gyro_counts_per_radps"] for s in sens], float)
        m = np.array([s.get("mag_counts_per_uT") or np.nan for s in sens], float)
        return a, g, m

    def si(self) -> SIData:
        """Float64 SI arrays (see SIData)."""
        a_sc, g_sc, m_sc = self.scales()
        missing = (self.status & STATUS_MISSING) != 0
        acc = self.accel.astype(np.float64) / a_sc[None, :, None]
        gyr = self.gyro.astype(np.float64) / g_sc[None, :, None]
        acc[missing] = np.nan
        gyr[missing] = np.nan
        if self.mag is not None and len(self.mag_t_us):
            mag = self.mag.astype(np.float64) / m_sc[None, :, None]
            for s, sens in enumerate(self.meta["sensors"]):
                if sens.get("mag_axes", "sensor") == "ak8963":
                    mag[:, s, :] = mag[:, s, :] @ AK8963_TO_SENSOR.T
            mag[(self.mag_status & STATUS_MISSING) != 0] = np.nan
            mag_t = self.mag_t_us * 1e-6
            mst = self.mag_status
        else:
            mag = np.zeros((0, self.n_sensors, 3))
            mag_t = np.zeros(0)
            mst = np.zeros((0, self.n_sensors), np.uint8)
        return SIData(self.t_us * 1e-6, acc, gyr, self.status, mag_t, mag, mst)

    # ------------------------------------------------------------------------------------- derived, the one place

    @property
    def needs_requantise(self) -> bool:
        """True when the wire (int16 counts in sensor axes) needs requantise() first: counts that are not int16, or
        a magnetometer in AK8963 axes."""
        return self.meta.get("count_dtype") != "int16" or (
            self.mag is not None and any(s.get("mag_axes") == "ak8963" for s in self.meta["sensors"]))

    def geometry(self):
        """The nominal mounting of the recording's sensors as a reference.geometry.ArrayGeometry
        (geometry_from_meta)."""
        return geometry_from_meta(self.meta, self.n_sensors)

    def gaps(self, max_periods: float | None = None) -> list:
        """Time gaps of the accel/gyro stream (reference.gaps.find_gaps): intervals longer than max_periods nominal
        periods (default: parameter gap_max_periods). Times on the recording's time base, t_us / 1e6 (= SIData.t)."""
        from reference.gaps import DEFAULT_MAX_PERIODS, find_gaps
        return find_gaps(self.t_us * 1e-6, float(self.meta["rate_hz"]),
                         DEFAULT_MAX_PERIODS if max_periods is None else max_periods)

    def gap_summary(self, max_periods: float | None = None) -> dict:
        """reference.gaps.gap_summary of gaps(max_periods), with the threshold used: what meta["gaps"] holds."""
        from reference.gaps import DEFAULT_MAX_PERIODS, gap_summary
        mp = DEFAULT_MAX_PERIODS if max_periods is None else float(max_periods)
        return {**gap_summary(self.gaps(mp)), "max_periods": mp, "rate_hz": float(self.meta["rate_hz"])}

    def validate(self, path="<recording>") -> None:
        """Raise RecordingError if arrays and meta disagree (shapes, dtypes, monotonic time, scales, truth)."""
        validate_meta(self.meta, path)
        n, s = self.accel.shape[:2]
        if self.accel.shape != (n, s, 3) or self.gyro.shape != (n, s, 3):
            raise RecordingError(path, "imu", f"accel/gyro must be (N,S,3), got {self.accel.shape}/{self.gyro.shape}")
        if s != self.meta["n_sensors"]:
            raise RecordingError(path, "meta.json n_sensors", f"expected {s} (the data has {s} sensors), got {self.meta['n_sensors']}")
        if self.t_us.shape != (n,) or self.seq.shape != (n,) or self.status.shape != (n, s):
            raise RecordingError(path, "imu", "t_us/seq must be (N,), status (N,S)")
        if n == 0:
            raise RecordingError(path, "imu", "expected at least one sample, got none")
        _check_increasing(self.t_us, path, "imu t_us")
        if self.mag is not None:
            m = len(self.mag_t_us)
            if self.mag.shape != (m, s, 3) or self.mag_status is None or self.mag_status.shape != (m, s):
                raise RecordingError(path, "mag", f"mag must be (M,S,3) with status (M,S), got {self.mag.shape}")
            if m:
                _check_increasing(self.mag_t_us, path, "mag t_us")
        if self.truth is not None:
            tr = self.truth
            k = len(tr.t_us)
            for name, arr, shape in (("t_us", tr.t_us, (k,)), ("p", tr.p, (k, 3)), ("v", tr.v, (k, 3)),
                                     ("q", tr.q, (k, 4)), ("stance", tr.stance, (k,)), ("f_b", tr.f_b, (k, 3)),
                                     ("w_b", tr.w_b, (k, 3)), ("fault_mask", tr.fault_mask, (k,))):
                if arr is not None and np.shape(arr) != shape:
                    raise RecordingError(path, f"truth {name}", f"expected shape {shape} (one per truth row, "
                                                                f"{k} rows), got {np.shape(arr)}")
            _check_increasing(tr.t_us, path, "truth t_us")

    # ------------------------------------------------------------------------------------------- cutting, the one way

    def head(self, n: int) -> "Recording":
        """The first n samples; magnetometer and truth (fault_mask included) up to the last kept sample's time.
        The recording itself when it has no more than n samples."""
        n = int(n)
        if n < 1:
            raise ValueError(f"head({n}) leaves no samples")
        if n >= self.n_samples:
            return self
        t_end = int(self.t_us[n - 1])
        return self._subset(np.arange(n), self.mag_t_us <= t_end,
                            None if self.truth is None else self.truth.t_us <= t_end,
                            f"Cut to the first {n} samples.", True)

    def crop(self, t_start_s: float = 0.0, t_end_s: float | None = None) -> "Recording":
        """The part from t_start_s to t_end_s (seconds from the first sample; end exclusive), magnetometer and truth
        (fault_mask included) too. The time stamps keep their values (t_us does not restart at 0)."""
        t0 = int(self.t_us[0])
        lo = t0 + int(round(t_start_s * 1e6))
        hi = t0 + int(round(t_end_s * 1e6)) if t_end_s is not None else None

        def sel(t):
            m = t >= lo
            return m if hi is None else m & (t < hi)

        k = np.flatnonzero(sel(self.t_us))
        if not k.size:
            raise ValueError(f"crop({t_start_s}, {t_end_s}) leaves no samples (recording is {self.duration_s:.3f} s)")
        shortened = t_start_s > 0 or (t_end_s is not None and t_end_s < self.duration_s)
        return self._subset(k, sel(self.mag_t_us), None if self.truth is None else sel(self.truth.t_us),
                            f"Cropped to [{t_start_s}, {t_end_s}) s.", shortened)

    def _subset(self, k: np.ndarray, mk: np.ndarray, tk: np.ndarray | None, note: str, shortened: bool) -> "Recording":
        """Rows k of every table: imu rows k, magnetometer rows mk, truth rows tk (every truth column)."""
        truth = None
        if self.truth is not None:
            tr = self.truth
            truth = Truth(*(None if a is None else a[tk] for a in (tr.t_us, tr.p, tr.v, tr.q, tr.stance, tr.f_b, tr.w_b,
                                                                    tr.fault_mask)))
        meta = json.loads(json.dumps(to_jsonable(self.meta)))
        meta["notes"] = (meta.get("notes", "") + " " + note).strip()
        if shortened:
            meta["closed_loop"] = False  # a part of a loop does not return to its start
            meta["path_length_m"] = None
        has_mag = self.mag is not None
        rec = Recording(self.t_us[k], self.seq[k], self.accel[k], self.gyro[k], self.status[k], meta,
                        self.mag_t_us[mk] if has_mag else self.mag_t_us, self.mag[mk] if has_mag else None,
                        self.mag_status[mk] if has_mag else None, truth)
        rec.meta["gaps"] = rec.gap_summary()
        return rec

    def requantise(self, accel_fs_g: int = 16, gyro_fs_dps: int = 2000, mag_counts_per_uT: float = 1 / 0.15) -> "Recording":
        """A copy in int16 counts at MPU9250 scales (e.g. to replay an imported float recording to a board).
        Values beyond the range saturate and get STATUS_SATURATED."""
        si = self.si()
        a_sc = MPU9250_ACCEL_LSB_PER_G[accel_fs_g] / G0
        g_sc = MPU9250_GYRO_LSB_PER_DPS[gyro_fs_dps] * 180.0 / math.pi
        acc, sat_a = _to_int16(si.accel * a_sc)
        gyr, sat_g = _to_int16(si.gyro * g_sc)
        status = self.status | (STATUS_SATURATED * (sat_a | sat_g)).astype(np.uint8)
        meta = json.loads(json.dumps(self.meta))
        meta["count_dtype"] = "int16"
        for sens in meta["sensors"]:
            sens["accel_counts_per_mps2"] = a_sc
            sens["gyro_counts_per_radps"] = g_sc
            sens["accel_fs_mps2"] = accel_fs_g * G0
            sens["gyro_fs_radps"] = math.radians(gyro_fs_dps)
            if self.mag is not None:
                sens["mag_counts_per_uT"] = mag_counts_per_uT
                sens["mag_axes"] = "sensor"  # si() already mapped AK8963 axes
        mag = mag_status = None
        if self.mag is not None:
            mag, sat_m = _to_int16(si.mag * mag_counts_per_uT)
            mag_status = self.mag_status | (STATUS_SATURATED * sat_m).astype(np.uint8)
        meta["notes"] = (meta.get("notes", "") + f" Requantised to int16 (+-{accel_fs_g} g, +-{gyro_fs_dps} deg/s).").strip()
        return Recording(self.t_us.copy(), self.seq.copy(), acc, gyr, status, meta, self.mag_t_us.copy(), mag,
                         mag_status, self.truth)


def _to_int16(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.nan_to_num(x, nan=0.0)
    r = np.rint(x)
    sat = np.any((r >= 32767) | (r <= -32768), axis=-1)
    return np.clip(r, -32768, 32767).astype(np.int16), sat


def _check_increasing(t: np.ndarray, path, what: str) -> None:
    d = np.diff(t)
    bad = np.flatnonzero(d <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise RecordingError(path, f"{what} row {i}", f"timestamps must strictly increase, got {int(t[i - 1])} then {int(t[i])}")


# ----------------------------------------------------------------------------------------------------------- meta

def sensor_meta(sensor_id: str, model: str, accel_counts_per_mps2: float, gyro_counts_per_radps: float,
                mag_counts_per_uT: float | None, accel_fs_mps2: float | None, gyro_fs_radps: float | None,
                mag_fs_uT: float | None = None, mag_axes: str = "sensor") -> dict:
    return {
        "id": sensor_id, "model": model,
        "accel_counts_per_mps2": float(accel_counts_per_mps2), "gyro_counts_per_radps": float(gyro_counts_per_radps),
        "mag_counts_per_uT": None if mag_counts_per_uT is None else float(mag_counts_per_uT),
        "accel_fs_mps2": None if accel_fs_mps2 is None else float(accel_fs_mps2),
        "gyro_fs_radps": None if gyro_fs_radps is None else float(gyro_fs_radps),
        "mag_fs_uT": None if mag_fs_uT is None else float(mag_fs_uT),
        "mag_axes": mag_axes,
    }


def mpu9250_sensor_meta(sensor_id: str, accel_fs_g: int = 16, gyro_fs_dps: int = 2000) -> dict:
    """Scales of an MPU9250 at the given full scales, AK8963 16-bit mode (0.15 uT/LSB, AK8963 axes)."""
    return sensor_meta(sensor_id, "MPU9250", MPU9250_ACCEL_LSB_PER_G[accel_fs_g] / G0,
                       MPU9250_GYRO_LSB_PER_DPS[gyro_fs_dps] * 180.0 / math.pi, 1.0 / AK8963_UT_PER_LSB_16BIT,
                       accel_fs_g * G0, math.radians(gyro_fs_dps), 4912.0, "ak8963")


def make_meta(*, source: str, sensors: list[dict], rate_hz: float, mag_rate_hz: float | None, geometry: dict,
              count_dtype: str = "int16", unit_id: str = "", calibration_id: str | None = None,
              closed_loop: bool = False, path_length_m: float | None = None, faults: list | None = None,
              notes: str = "", **extra) -> dict:
    meta = {
        "format": FORMAT_NAME, "version": FORMAT_VERSION, "source": source, "unit_id": unit_id,
        "n_sensors": len(sensors), "sensor_ids": [s["id"] for s in sensors], "count_dtype": count_dtype,
        "rate_hz": float(rate_hz), "mag_rate_hz": None if mag_rate_hz is None else float(mag_rate_hz),
        "sensors": sensors, "geometry": geometry, "calibration_id": calibration_id,
        "closed_loop": bool(closed_loop), "path_length_m": None if path_length_m is None else float(path_length_m),
        "faults": faults or [], "notes": notes,
    }
    meta.update(extra)
    return meta


def single_geometry() -> dict:
    """One IMU whose sensor frame is the body frame."""
    return {"mode": "single", "alpha_deg": None, "azimuths_deg": None, "lever_arms_m": [[0.0, 0.0, 0.0]],
            "rotations": [np.eye(3).tolist()]}


_REQUIRED_META = {
    "format": str, "version": int, "source": str, "n_sensors": int, "sensor_ids": list, "count_dtype": str,
    "rate_hz": (int, float), "sensors": list, "geometry": dict, "closed_loop": bool,
}
_REQUIRED_SENSOR = {"id": str, "accel_counts_per_mps2": (int, float), "gyro_counts_per_radps": (int, float)}


def validate_meta(meta, path="meta.json") -> None:
    if not isinstance(meta, dict):
        raise RecordingError(path, None, "expected a JSON object at the top level")
    for key, typ in _REQUIRED_META.items():
        if key not in meta:
            raise RecordingError(path, f"key '{key}'", "missing (required)")
        if not isinstance(meta[key], typ) or (typ is int and isinstance(meta[key], bool)):
            raise RecordingError(path, f"key '{key}'", f"expected {_tname(typ)}, got {type(meta[key]).__name__}")
    if meta["format"] != FORMAT_NAME:
        raise RecordingError(path, "key 'format'", f"expected '{FORMAT_NAME}', got '{meta['format']}'")
    if meta["version"] > FORMAT_VERSION:
        raise RecordingError(path, "key 'version'", f"expected <= {FORMAT_VERSION} (this pyranav), got {meta['version']}")
    if meta["count_dtype"] not in COUNT_DTYPES:
        raise RecordingError(path, "key 'count_dtype'", f"expected one of {sorted(COUNT_DTYPES)}, got '{meta['count_dtype']}'")
    s = meta["n_sensors"]
    if not 1 <= s <= 16:
        raise RecordingError(path, "key 'n_sensors'", f"expected 1..16, got {s}")
    if len(meta["sensors"]) != s or len(meta["sensor_ids"]) != s:
        raise RecordingError(path, "key 'sensors'", f"expected {s} entries (n_sensors) in sensors and sensor_ids")
    if not meta["rate_hz"] > 0:
        raise RecordingError(path, "key 'rate_hz'", f"expected > 0, got {meta['rate_hz']}")
    for i, sens in enumerate(meta["sensors"]):
        for key, typ in _REQUIRED_SENSOR.items():
            if not isinstance(sens.get(key), typ):
                raise RecordingError(path, f"sensors[{i}].{key}", f"expected {_tname(typ)}, got {sens.get(key)!r}")
        for key in ("accel_counts_per_mps2", "gyro_counts_per_radps"):
            if not sens[key] > 0:
                raise RecordingError(path, f"sensors[{i}].{key}", f"expected > 0, got {sens[key]}")
        if sens.get("mag_axes", "sensor") not in ("sensor", "ak8963"):
            raise RecordingError(path, f"sensors[{i}].mag_axes", f"expected 'sensor' or 'ak8963', got {sens['mag_axes']!r}")
    geo = meta["geometry"]
    if geo.get("mode") not in ("single", "array"):
        raise RecordingError(path, "geometry.mode", f"expected 'single' or 'array', got {geo.get('mode')!r}")
    la = geo.get("lever_arms_m")
    if la is not None and np.shape(la) != (s, 3):
        raise RecordingError(path, "geometry.lever_arms_m", f"expected {s} x 3 numbers, got shape {np.shape(la)}")
    rot = geo.get("rotations")
    if rot is not None and rot != "nominal" and np.shape(rot) != (s, 3, 3):
        raise RecordingError(path, "geometry.rotations", f"expected 'nominal' or {s} 3x3 matrices, got shape {np.shape(rot)}")


def _tname(typ) -> str:
    if isinstance(typ, tuple):
        return "a number"
    return {str: "a string", int: "an integer", list: "a list", dict: "an object", bool: "true/false"}.get(typ, typ.__name__)


# ------------------------------------------------------------------------------------------------------ save/load

def imu_columns(n_sensors: int) -> list[str]:
    cols = ["seq", "t_us"]
    for s in range(n_sensors):
        cols += [f"ax{s}", f"ay{s}", f"az{s}", f"gx{s}", f"gy{s}", f"gz{s}", f"status{s}"]
    return cols


def imu_arrays(d, n: int, s: int, dt) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(accel (n, s, 3), gyro (n, s, 3), status (n, s)) from the imu table's columns (imu_columns) in d."""
    accel = np.empty((n, s, 3), dt)
    gyro = np.empty((n, s, 3), dt)
    status = np.empty((n, s), np.uint8)
    for i in range(s):
        for k, ax in enumerate("xyz"):
            accel[:, i, k] = d[f"a{ax}{i}"]
            gyro[:, i, k] = d[f"g{ax}{i}"]
        status[:, i] = d[f"status{i}"]
    return accel, gyro, status


def mag_columns(n_sensors: int) -> list[str]:
    cols = ["t_us"]
    for s in range(n_sensors):
        cols += [f"mx{s}", f"my{s}", f"mz{s}", f"status{s}"]
    return cols


def save(rec: Recording, path, overwrite: bool = True) -> Path:
    """Write rec to directory `path` (NAME.rec) atomically: a temporary sibling directory, then os.replace."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    rec.validate(path)
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise RecordingError(path, None, "exists (pass overwrite=True to replace it)")
        # only ever replace a recording (or an empty directory): never someone's other directory or file
        if not path.is_dir() or path.is_symlink() or not ((path / "meta.json").is_file() or not any(path.iterdir())):
            raise RecordingError(path, None, "exists and is not a recording directory; refusing to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        os.chmod(tmp, 0o755)  # mkdtemp makes it private; a recording is an ordinary directory
        dt = COUNT_DTYPES[rec.meta["count_dtype"]]
        s = rec.n_sensors
        cols = {"seq": pa.array(rec.seq.astype(np.int64)), "t_us": pa.array(rec.t_us.astype(np.int64))}
        for i in range(s):
            for k, ax in enumerate("xyz"):
                cols[f"a{ax}{i}"] = pa.array(rec.accel[:, i, k].astype(dt))
            for k, ax in enumerate("xyz"):
                cols[f"g{ax}{i}"] = pa.array(rec.gyro[:, i, k].astype(dt))
            cols[f"status{i}"] = pa.array(rec.status[:, i].astype(np.uint8))
        pq.write_table(pa.table(cols), tmp / "imu.parquet", compression="zstd")
        if rec.mag is not None:
            cols = {"t_us": pa.array(rec.mag_t_us.astype(np.int64))}
            for i in range(s):
                for k, ax in enumerate("xyz"):
                    cols[f"m{ax}{i}"] = pa.array(rec.mag[:, i, k].astype(dt))
                cols[f"status{i}"] = pa.array(rec.mag_status[:, i].astype(np.uint8))
            pq.write_table(pa.table(cols), tmp / "mag.parquet", compression="zstd")
        if rec.truth is not None:
            tr = rec.truth
            cols = {"t_us": pa.array(tr.t_us.astype(np.int64))}
            for name, arr, comps in (("p", tr.p, "xyz"), ("v", tr.v, "xyz"), ("q", tr.q, "wxyz")):
                for k, c in enumerate(comps):
                    cols[f"{name}{c}"] = pa.array(np.asarray(arr[:, k], np.float64))
            cols["stance"] = pa.array(np.asarray(tr.stance, bool))
            for name, arr in (("f", tr.f_b), ("w", tr.w_b)):
                if arr is not None:
                    for k, c in enumerate("xyz"):
                        cols[f"{name}{c}"] = pa.array(np.asarray(arr[:, k], np.float64))
            if tr.fault_mask is not None:
                cols["fault_mask"] = pa.array(np.asarray(tr.fault_mask, np.uint16))
            pq.write_table(pa.table(cols), tmp / "truth.parquet", compression="zstd")
        meta = dict(rec.meta)
        meta["has_mag"] = rec.mag is not None
        meta["has_truth"] = rec.truth is not None
        meta["n_samples"] = rec.n_samples
        meta["gaps"] = rec.gap_summary()  # always what the data shows (the default gap_max_periods)
        (tmp / "meta.json").write_text(json.dumps(to_jsonable(meta), indent=1) + "\n")
        if path.exists():
            old = path.with_name(f".{path.name}.old.{os.getpid()}")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def _read_table(path: Path, required: list[str], int_cols: dict[str, tuple]):
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for corrupt files
        raise RecordingError(path, None, f"not a readable parquet file ({exc})") from None
    names = table.column_names
    for c in required:
        if c not in names:
            raise RecordingError(path, f"column '{c}'", f"missing; expected columns {required[:8]}{'...' if len(required) > 8 else ''}")
    out = {}
    for c in required:
        arr = table.column(c).to_numpy(zero_copy_only=False)
        kinds = int_cols.get(c)
        if kinds is not None and arr.dtype.kind not in kinds:
            raise RecordingError(path, f"column '{c}'", f"expected {'integer' if 'i' in kinds else 'boolean'} values, got {arr.dtype}")
        out[c] = arr
    return out, names


def load_native(path) -> Recording:
    path = Path(path)
    meta_path = path / "meta.json"
    if not meta_path.is_file():
        raise RecordingError(path, None, "not a recording directory: meta.json is missing")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise RecordingError(meta_path, f"line {exc.lineno} column {exc.colno}", f"invalid JSON ({exc.msg})") from None
    validate_meta(meta, meta_path)
    s = meta["n_sensors"]
    dt = COUNT_DTYPES[meta["count_dtype"]]
    icols = imu_columns(s)
    ints = {c: ("i", "u") for c in icols}
    d, _ = _read_table(path / "imu.parquet", icols, ints) if (path / "imu.parquet").is_file() else _missing(path, "imu.parquet")
    n = len(d["t_us"])
    accel, gyro, status = imu_arrays(d, n, s, dt)
    mag = mag_status = None
    mag_t = np.zeros(0, np.int64)
    if (path / "mag.parquet").is_file():
        mc = mag_columns(s)
        dm, _ = _read_table(path / "mag.parquet", mc, {c: ("i", "u") for c in mc})
        m = len(dm["t_us"])
        mag_t = dm["t_us"].astype(np.int64)
        mag = np.empty((m, s, 3), dt)
        mag_status = np.empty((m, s), np.uint8)
        for i in range(s):
            for k, ax in enumerate("xyz"):
                mag[:, i, k] = dm[f"m{ax}{i}"]
            mag_status[:, i] = dm[f"status{i}"]
    elif meta.get("has_mag"):
        _missing(path, "mag.parquet")
    truth = None
    if (path / "truth.parquet").is_file():
        tc = ["t_us", *TRUTH_COLUMNS, "stance"]
        dtr, names = _read_table(path / "truth.parquet", tc, {"t_us": ("i", "u"), "stance": ("b", "i", "u")})
        extra = {}
        if all(c in names for c in TRUTH_OPTIONAL):
            extra, _ = _read_table(path / "truth.parquet", list(TRUTH_OPTIONAL), {})
        fmask = None
        if "fault_mask" in names:
            fmask = _read_table(path / "truth.parquet", ["fault_mask"], {"fault_mask": ("i", "u")})[0]["fault_mask"]
            fmask = fmask.astype(np.uint16)
        truth = Truth(
            dtr["t_us"].astype(np.int64),
            np.c_[dtr["px"], dtr["py"], dtr["pz"]].astype(float),
            np.c_[dtr["vx"], dtr["vy"], dtr["vz"]].astype(float),
            np.c_[dtr["qw"], dtr["qx"], dtr["qy"], dtr["qz"]].astype(float),
            dtr["stance"].astype(bool),
            np.c_[extra["fx"], extra["fy"], extra["fz"]] if extra else None,
            np.c_[extra["wx"], extra["wy"], extra["wz"]] if extra else None,
            fmask,
        )
    elif meta.get("has_truth"):
        _missing(path, "truth.parquet")
    rec = Recording(d["t_us"].astype(np.int64), d["seq"].astype(np.int64), accel, gyro, status, meta, mag_t, mag,
                    mag_status, truth)
    rec.validate(path)
    rec.meta["gaps"] = rec.gap_summary()  # recordings written before gaps were stored, or edited by hand
    return rec


def _missing(path: Path, name: str):
    raise RecordingError(path / name, None, "missing (required by meta.json)" if name != "imu.parquet" else "missing (every recording has imu.parquet)")


FORMATS = ("native", "openshoe", "xio", "csv", "ros", "canlog", "capture")


def detect_format(path) -> str:
    """'native' (NAME.rec directory), 'openshoe' (data_inert.txt), 'xio' (x-io CSV file or x-IMU3 log directory),
    'ros' (ROS 1/2 bag, ROS topic CSV), 'canlog' (python-can log of the bench's CAN frames), 'capture' (a
    bench.capture directory or serial byte log), 'csv' (plain CSV, docs/recordings.md). Raises RecordingError when
    nothing matches."""
    from bench.importers.capture import is_capture_dir
    from bench.importers.ros import is_bag
    path = Path(path)
    if not path.exists():
        raise RecordingError(path, None, "no such file or directory")
    if path.is_dir():
        if (path / "meta.json").is_file():
            return "native"
        if (path / "Inertial.csv").is_file() or (path / "sensors.csv").is_file():
            return "xio"
        if is_bag(path):
            return "ros"
        if is_capture_dir(path):
            return "capture"
        raise RecordingError(path, None, "directory is neither a recording (meta.json), an x-io log (Inertial.csv / "
                             "sensors.csv), a ROS 2 bag (metadata.yaml) nor a capture (raw.bin / live.rec)")
    if is_bag(path):
        return "ros"
    from bench.importers.canlog import looks_like_canlog
    from bench.importers.ros import looks_like_ros_csv
    from bench.importers.text import head_text
    try:
        with open(path, "rb") as fh:
            magic = fh.read(16)
        head = head_text(path)
    except OSError as exc:
        raise RecordingError(path, None, f"cannot read ({exc.strerror or exc})") from None
    first = next((h for h in head if h.strip() and not h.startswith("#")), "")
    if looks_like_canlog(path, magic, head[0] if head else ""):
        return "canlog"
    if path.name == "raw.bin" or _protocol_bytes(path):
        return "capture"
    text = "\n".join(head)
    if "Inertial data" in text or "Filtered ts" in text:
        return "openshoe"
    if "Gyroscope X (deg/s)" in first or first.startswith("Timestamp (us)") or first.startswith("Time (s)"):
        return "xio"
    if looks_like_ros_csv(head):
        return "ros"
    if "," in first or _numbers_line(first):
        return "csv"
    raise RecordingError(path, "line 1", "unknown format: expected a recording directory, an OpenShoe data_inert.txt, "
                         "an x-io CSV, a ROS bag or topic CSV, a python-can log, a capture or a plain CSV")


def _protocol_bytes(path: Path) -> bool:
    """The file starts with frames of the serial protocol (a byte log such as a capture's raw.bin)."""
    from protocols import serial as pserial
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if b"\x00" not in head or head.startswith((b"\xfd7zXZ", b"\x1f\x8b", b"BZh")):
        return False
    return any(isinstance(it, pserial.Frame) for it in pserial.Decoder().feed(head))


def _numbers_line(line: str) -> bool:
    """A line of numbers (a CSV without a header, any separator): read as plain CSV with --columns."""
    parts = line.replace(";", " ").replace("\t", " ").split()
    try:
        return bool(parts) and all(float(p) is not None for p in parts)
    except ValueError:
        return False


def load(path, fmt: str | None = None, **options) -> Recording:
    """Read any supported recording. fmt: one of FORMATS or None to detect. options go to the importer
    (e.g. scales for a raw-count CSV, see bench.importers.csv; topics for ROS, bench.importers.ros). Column names
    (option columns) make it a plain CSV."""
    fmt = fmt or ("csv" if options.get("columns") else detect_format(path))
    if fmt in ("native", "pyranav", "rec"):  # aliases used by scenario files
        return load_native(path)
    if fmt == "openshoe":
        from bench.importers.openshoe import read_openshoe
        return read_openshoe(path, **options)
    if fmt == "xio":
        from bench.importers.xio import read_xio
        return read_xio(path, **options)
    if fmt == "csv":
        from bench.importers.csv import read_csv
        return read_csv(path, **options)
    if fmt == "ros":
        from bench.importers.ros import read_ros
        return read_ros(path, **options)
    if fmt == "canlog":
        from bench.importers.canlog import read_canlog
        return read_canlog(path, **options)
    if fmt == "capture":
        from bench.importers.capture import read_capture
        return read_capture(path, **options)
    raise RecordingError(path, None, f"unknown format '{fmt}': expected one of {FORMATS}")


def geometry_from_meta(meta: dict, n: int):
    """The nominal mounting of n sensors described by a recording's meta["geometry"], as a
    reference.geometry.ArrayGeometry: its rotations when given, else the pyramid of alpha_deg (default ALPHA_OPT_DEG)
    and azimuths_deg (default the pyramid's); lever arms from lever_arms_m (default 0)."""
    from reference import geometry as geo
    g = meta["geometry"]
    where = meta.get("source_file") or "<recording>"
    if g.get("mode") == "single":
        if n != 1:
            raise RecordingError(where, "meta geometry.mode", f"'single' needs 1 sensor, the recording has {n}")
        return geo.single()
    la = g.get("lever_arms_m")
    r = np.asarray(la, float) if la is not None else np.zeros((n, 3))
    rot = g.get("rotations")
    if isinstance(rot, list) and np.shape(rot) == (n, 3, 3):
        return geo.ArrayGeometry(np.asarray(rot, float), r, tuple(range(n)), "array", g.get("alpha_deg"),
                                 tuple(g.get("azimuths_deg") or ()))
    alpha = g.get("alpha_deg") or geo.ALPHA_OPT_DEG
    az = g.get("azimuths_deg")
    if not az:
        if n > 4:
            raise RecordingError(where, "meta geometry.rotations", f"{n} sensors: give rotations or azimuths_deg "
                                 "(the nominal pyramid has 4 faces)")
        az = list(geo.pyramid(alpha, present=tuple(range(n))).azimuth_deg)
    if len(az) != n:
        raise RecordingError(where, "meta geometry.azimuths_deg", f"expected {n} azimuths, got {len(az)}")
    C = np.stack([geo.mounting_rotation(np.radians(alpha), np.radians(b)) for b in az])
    return geo.ArrayGeometry(C, r, tuple(range(n)), "array", alpha, tuple(az))
