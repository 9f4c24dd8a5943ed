"""x-io Technologies CSV logs (NGIMU, x-IMU3, and the x-io Gait-Tracking example files).

Accepted inputs (one IMU, an array of N = 1):
- a CSV whose header has ``Time (s)`` or ``Timestamp (us)`` and ``Gyroscope X/Y/Z (deg/s)``, ``Accelerometer X/Y/Z (g)``,
  optionally ``Magnetometer X/Y/Z (uT)`` (NGIMU ``sensors.csv``, Gait-Tracking ``short_walk.csv``, x-IMU3
  ``Inertial.csv``). Other columns (Barometer, ...) are ignored.
- an x-IMU3 log directory (``Inertial.csv`` + optional ``Magnetometer.csv`` with ``Timestamp (us),X Axis (a.u.),...``),
  or an NGIMU device directory holding ``sensors.csv``. ``Inertial.csv`` given as a file also picks up its sibling
  ``Magnetometer.csv``.

Details: there is no sample counter, so seq numbers the samples on the nominal grid (lost samples = seq gaps);
rows that repeat the previous row's timestamp exactly are dropped (the Gait-Tracking files contain such
duplicates; their values are identical); a timestamp going backwards is an error. NGIMU logs repeat the last
magnetometer reading on every row: only rows where the reading changes are kept as magnetometer samples. The x-IMU3
magnetometer is in arbitrary units (a.u., ~uT after its factory calibration): stored as if uT and said so in the notes.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from bench.importers import finish_import
from bench.importers.text import data_rows, read_text
from bench.recording import (G0, IMPORT_ACCEL_COUNTS_PER_MPS2, IMPORT_GYRO_COUNTS_PER_RADPS, IMPORT_MAG_COUNTS_PER_UT,
                             Recording, RecordingError, make_meta, sensor_meta, single_geometry)

_COL = re.compile(r"^(Gyroscope|Accelerometer|Magnetometer) ([XYZ]) \(([^)]*)\)$")
_MAGFILE_COL = re.compile(r"^([XYZ]) Axis \(([^)]*)\)$")
_UNITS = {"Gyroscope": {"deg/s": math.pi / 180.0}, "Accelerometer": {"g": G0}, "Magnetometer": {"uT": 1.0, "a.u.": 1.0}}


def _read_numeric_csv(path: Path, warned: list[str]):
    """Header names + float matrix; errors name the line and column of the first non-number. A final line cut
    mid-write is dropped (bench.importers.text) and its warning appended to `warned`."""
    tf = read_text(path)
    lines = tf.lines
    if not lines:
        raise RecordingError(path, "line 1", "empty file, expected an x-io CSV header")
    header = [h.strip() for h in lines[0].split(",")]

    def parse(n: int, parts: list[str]) -> list[float]:
        if len(parts) != len(header):
            raise RecordingError(path, f"line {n}", f"expected {len(header)} comma-separated values (as the header), got {len(parts)}")
        try:
            return [float(p) for p in parts]
        except ValueError:
            j = next(j for j, p in enumerate(parts) if not _isfloat(p))
            raise RecordingError(path, f"line {n} column {j + 1} ({header[j]})", f"expected a number, got {parts[j]!r}") from None

    rows, _ = data_rows(tf, 1, lambda line: line.split(","), parse, len(header))
    warned.extend(tf.warnings)
    if not rows:
        raise RecordingError(path, "line 2", "no data rows after the header")
    return header, np.array(rows, dtype=float)


def _isfloat(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _time_us(path: Path, header: list[str], d: np.ndarray) -> np.ndarray:
    if "Timestamp (us)" in header:
        return np.rint(d[:, header.index("Timestamp (us)")]).astype(np.int64)
    if "Time (s)" in header:
        return np.rint(d[:, header.index("Time (s)")] * 1e6).astype(np.int64)
    raise RecordingError(path, "line 1", "no time column: expected 'Time (s)' or 'Timestamp (us)'")


def _dedupe(path: Path, t: np.ndarray, d: np.ndarray, what: str):
    dt = np.diff(t)
    back = np.flatnonzero(dt < 0)
    if back.size:
        i = int(back[0]) + 1
        raise RecordingError(path, f"data row {i + 1} (line {i + 2})", f"{what} timestamp goes backwards ({t[i - 1]} -> {t[i]} us)")
    keep = np.r_[True, dt > 0]
    return t[keep], d[keep], int((~keep).sum())


def read_xio(path, closed_loop: bool = False, path_length_m: float | None = None) -> Recording:
    path = Path(path)
    mag_file = None
    if path.is_dir():
        if (path / "Inertial.csv").is_file():
            main, mag_file = path / "Inertial.csv", path / "Magnetometer.csv"
        elif (path / "sensors.csv").is_file():
            main = path / "sensors.csv"
        else:
            raise RecordingError(path, None, "x-io directory without Inertial.csv or sensors.csv")
    else:
        main = path
        if path.name == "Inertial.csv":
            mag_file = path.with_name("Magnetometer.csv")
    warned: list[str] = []
    header, d = _read_numeric_csv(main, warned)
    cols: dict[tuple[str, str], tuple[int, float]] = {}
    for j, h in enumerate(header):
        m = _COL.match(h)
        if m:
            kind, ax, unit = m.groups()
            if unit not in _UNITS[kind]:
                raise RecordingError(main, f"line 1 column {j + 1} ({h})", f"unit '{unit}' not understood; expected {sorted(_UNITS[kind])}")
            cols[(kind, ax)] = (j, _UNITS[kind][unit])
    for kind in ("Gyroscope", "Accelerometer"):
        for ax in "XYZ":
            if (kind, ax) not in cols:
                raise RecordingError(main, "line 1", f"missing column '{kind} {ax} ({'deg/s' if kind == 'Gyroscope' else 'g'})'")
    t = _time_us(main, header, d)
    t, d, dup = _dedupe(main, t, d, "sample")
    t0 = int(t[0])

    def block(kind):
        return np.stack([d[:, cols[(kind, ax)][0]] * cols[(kind, ax)][1] for ax in "XYZ"], axis=1)

    accel = np.rint(block("Accelerometer") * IMPORT_ACCEL_COUNTS_PER_MPS2).astype(np.int32)[:, None, :]
    gyro = np.rint(block("Gyroscope") * IMPORT_GYRO_COUNTS_PER_RADPS).astype(np.int32)[:, None, :]
    n = len(t)
    notes = [f"Imported from x-io CSV {main.name}."]
    if dup:
        notes.append(f"{dup} rows with a repeated timestamp dropped.")
    mag = mag_status = None
    mag_t = np.zeros(0, np.int64)
    mag_units = None
    if all(("Magnetometer", ax) in cols for ax in "XYZ"):
        m_si = block("Magnetometer")
        new = np.r_[True, np.any(np.diff(m_si, axis=0) != 0, axis=1)]  # NGIMU holds the last reading on every row
        mag_t, m_si = t[new], m_si[new]
        mag_units = header[cols[("Magnetometer", "X")][0]].split("(")[-1].rstrip(")")
    elif mag_file is not None and mag_file.is_file():
        mh, md = _read_numeric_csv(mag_file, warned)
        idx = {}
        for j, h in enumerate(mh):
            m = _MAGFILE_COL.match(h) or _COL.match(h)
            if m:
                ax, unit = (m.group(1), m.group(2)) if m.re is _MAGFILE_COL else (m.group(2), m.group(3))
                idx[ax] = j
                mag_units = unit
        if set(idx) != set("XYZ"):
            raise RecordingError(mag_file, "line 1", "expected columns 'X Axis (a.u.)', 'Y Axis (a.u.)', 'Z Axis (a.u.)'")
        mt = _time_us(mag_file, mh, md)
        mt, md, _ = _dedupe(mag_file, mt, md, "magnetometer")
        mag_t, m_si = mt, md[:, [idx["X"], idx["Y"], idx["Z"]]]
    if mag_units is not None:
        mag = np.rint(m_si * IMPORT_MAG_COUNTS_PER_UT).astype(np.int32)[:, None, :]
        mag_status = np.zeros((len(mag_t), 1), np.uint8)
        if mag_units != "uT":
            notes.append(f"Magnetometer in {mag_units} (x-io factory-calibrated arbitrary units), stored as if uT.")
    t_all0 = min(t0, int(mag_t[0])) if len(mag_t) else t0
    dts = np.diff(t)
    rate = 1e6 / float(np.median(dts)) if n > 1 else 1.0
    mag_rate = 1e6 / float(np.median(np.diff(mag_t))) if len(mag_t) > 1 else None
    jitter = float(np.percentile(np.abs(dts - np.median(dts)), 99)) if n > 2 else 0.0
    notes.append(f"Nominal rate {rate:.3f} Hz from the median sample interval; 99 % of intervals within {jitter:.0f} us of it.")
    # x-io logs have no sample counter: number the samples on the nominal grid so that lost samples show as seq gaps
    seq = np.arange(n, dtype=np.int64)
    if n > 1:
        grid = np.rint((t - t[0]) / np.median(dts)).astype(np.int64)
        if np.all(np.diff(grid) >= 1):
            seq = grid
            lost = int(grid[-1] + 1 - n)
            if lost:
                notes.append(f"About {lost} samples missing (time gaps of whole sample intervals; seq has the gaps).")
    sens = sensor_meta("x-io", "x-io IMU", IMPORT_ACCEL_COUNTS_PER_MPS2, IMPORT_GYRO_COUNTS_PER_RADPS,
                       IMPORT_MAG_COUNTS_PER_UT if mag is not None else None, None, None, None, "sensor")
    meta = make_meta(source="xio", sensors=[sens], rate_hz=rate, mag_rate_hz=mag_rate, geometry=single_geometry(),
                     count_dtype="int32", unit_id="x-io", closed_loop=closed_loop, path_length_m=path_length_m,
                     source_file=str(main.name), notes=" ".join(notes))
    rec = Recording(t - t_all0, seq, accel, gyro, np.zeros((n, 1), np.uint8), meta,
                    mag_t - t_all0, mag, mag_status, None)
    return finish_import(rec, main, warned)
