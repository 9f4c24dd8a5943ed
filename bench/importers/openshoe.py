"""OpenShoe `data_inert.txt` (MicroStrain 3DM-GX2 logs bundled with the OpenShoe Matlab code).

Layout: a few text lines, a line starting with ``Header:``, then one whitespace-separated row of 17 columns per sample:
``status(hex) a_x a_y a_z [g] w_x w_y w_z [rad/s] counter checksum(hex) Nr filtered_ts unfiltered_ts predicted_ts
freq m_x m_y m_z [Gauss]``; a row without a magnetometer reading has ``nan`` in m_x..m_z.

Timing: the host timestamps (filtered/unfiltered ts) wander by about 1 ms rms (USB and OS latency) while the IMU's own
timer advances by a constant 78720 ticks (+-0.15 %) per sample, i.e. the device samples on a uniform grid. So
t_us = (Nr - Nr_0) * T, with T the least-squares slope of filtered_ts against Nr over the whole file (T = 4.00405 ms,
249.75 Hz, on the bundled walks). Gaps in Nr (dropped samples) stay gaps in t_us.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from bench.importers import finish_import
from bench.importers.text import data_rows, read_text
from bench.recording import (G0, IMPORT_ACCEL_COUNTS_PER_MPS2, IMPORT_GYRO_COUNTS_PER_RADPS, IMPORT_MAG_COUNTS_PER_UT,
                             STATUS_MISSING, STATUS_SOURCE, Recording, RecordingError, make_meta, sensor_meta,
                             single_geometry)

N_COLUMNS = 17
COLUMN_NAMES = ("status", "a_x", "a_y", "a_z", "w_x", "w_y", "w_z", "counter", "checksum", "Nr", "filtered_ts",
                "unfiltered_ts", "predicted_ts", "freq", "m_x", "m_y", "m_z")
GAUSS_TO_UT = 100.0


def read_openshoe(path, closed_loop: bool = True, path_length_m: float | None = None) -> Recording:
    """Read an OpenShoe data_inert.txt into a single-sensor Recording (int32 counts, see bench.recording IMPORT_*)."""
    path = Path(path)
    tf = read_text(path)
    lines = tf.lines
    start = next((i for i, line in enumerate(lines[:50]) if line.lstrip().startswith("Header:")), None)
    if start is None:
        raise RecordingError(path, "lines 1-50", "no 'Header:' line found (expected an OpenShoe data_inert.txt)")

    def parse(n: int, parts: list[str]) -> tuple[int, int, list[float]]:
        if len(parts) != N_COLUMNS:
            raise RecordingError(path, f"line {n}", f"expected {N_COLUMNS} whitespace-separated columns, got {len(parts)}")
        try:
            st = int(parts[0], 16)
        except ValueError:
            raise RecordingError(path, f"line {n} column 1 (status)", f"expected a hex byte like 0xcb, got {parts[0]!r}") from None
        try:
            ck = int(parts[8], 16)
        except ValueError:
            raise RecordingError(path, f"line {n} column 9 (checksum)", f"expected a hex number, got {parts[8]!r}") from None
        vals = []
        for c in (1, 2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 13, 14, 15, 16):
            try:
                v = float(parts[c])
            except ValueError:
                raise RecordingError(path, f"line {n} column {c + 1} ({COLUMN_NAMES[c]})", f"expected a number, got {parts[c]!r}") from None
            if c < 14 and not np.isfinite(v):
                raise RecordingError(path, f"line {n} column {c + 1} ({COLUMN_NAMES[c]})", f"expected a finite number, got {parts[c]!r}")
            vals.append(v)
        return st, ck, vals

    parsed, line_no = data_rows(tf, start + 1, str.split, parse, N_COLUMNS, _same_digits)
    status = [p[0] for p in parsed]
    rows = [p[2] for p in parsed]
    if len(rows) < 2:
        raise RecordingError(path, f"line {start + 2}", "expected sample rows after the header, found fewer than 2")
    d = np.array(rows)
    acc_g, gyr, nr, fts, mag_g = d[:, 0:3], d[:, 3:6], d[:, 7], d[:, 8], d[:, 12:15]
    if np.any(nr != np.round(nr)):
        k = int(np.flatnonzero(nr != np.round(nr))[0])
        raise RecordingError(path, f"line {line_no[k]} column 10 (Nr)", f"expected an integer sample number, got {nr[k]}")
    dn = np.diff(nr)
    if np.any(dn <= 0):
        k = int(np.flatnonzero(dn <= 0)[0]) + 1
        raise RecordingError(path, f"line {line_no[k]} column 10 (Nr)", f"sample numbers must increase, got {int(nr[k - 1])} then {int(nr[k])}")
    n_rel = nr - nr[0]
    slope, icpt = np.polyfit(n_rel, fts - fts[0], 1)
    if not 1e-4 < slope < 1.0:
        raise RecordingError(path, "column 11 (filtered_ts)", f"timestamps imply a sample period of {slope:.6g} s; expected 0.1 ms .. 1 s")
    resid = (fts - fts[0]) - (slope * n_rel + icpt)
    t_us = np.rint(n_rel * slope * 1e6).astype(np.int64)

    accel = np.rint(acc_g * G0 * IMPORT_ACCEL_COUNTS_PER_MPS2).astype(np.int32)[:, None, :]
    gyro = np.rint(gyr * IMPORT_GYRO_COUNTS_PER_RADPS).astype(np.int32)[:, None, :]
    st = np.array(status, np.int64)
    usual = int(np.bincount(st).argmax())
    imu_status = np.where(st != usual, STATUS_SOURCE, 0).astype(np.uint8)[:, None]
    mag_missing = ~np.all(np.isfinite(mag_g), axis=1)
    mag = np.rint(np.nan_to_num(mag_g) * GAUSS_TO_UT * IMPORT_MAG_COUNTS_PER_UT).astype(np.int32)[:, None, :]
    mag_status = np.where(mag_missing, STATUS_MISSING, 0).astype(np.uint8)[:, None]
    rate = 1.0 / slope
    sens = sensor_meta("3DM-GX2", "MicroStrain 3DM-GX2", IMPORT_ACCEL_COUNTS_PER_MPS2, IMPORT_GYRO_COUNTS_PER_RADPS,
                       IMPORT_MAG_COUNTS_PER_UT, None, None, None, "sensor")
    meta = make_meta(
        source="openshoe", sensors=[sens], rate_hz=rate, mag_rate_hz=rate, geometry=single_geometry(),
        count_dtype="int32", unit_id="OpenShoe 3DM-GX2", closed_loop=closed_loop, path_length_m=path_length_m,
        source_file=path.name,
        timing={"method": "uniform grid: t = (Nr - Nr0) * T, T = least-squares slope of filtered_ts vs Nr",
                "period_s": slope, "host_ts_residual_rms_us": float(resid.std() * 1e6),
                "host_ts_residual_max_us": float(np.abs(resid).max() * 1e6),
                "dropped_samples": int((dn - 1).sum()), "t0_unix_s": float(fts[0])},
        notes=(f"Imported from OpenShoe {path.name}. Device status byte 0x{usual:02x} on {np.mean(st == usual) * 100:.1f} % "
               f"of rows (others flagged STATUS_SOURCE); {int(mag_missing.sum())} rows without magnetometer "
               "(STATUS_MISSING in mag). Sensor frame = body frame (z up at rest)."),
    )
    rec = Recording(t_us, nr.astype(np.int64), accel, gyro, imu_status, meta, t_us.copy(), mag, mag_status, None)
    return finish_import(rec, path, tf.warnings)


_DECIMALS = re.compile(r"^[+-]?\d*\.(\d+)$")


def _same_digits(fields: list[str], prev: list[str]) -> bool:
    """The logger prints every number with a fixed count of decimals: an unterminated last line whose last number
    has fewer decimals than the line before was cut inside that number."""
    a, b = _DECIMALS.match(fields[-1]), _DECIMALS.match(prev[-1])
    if b is None:
        return True  # the line before has no decimals there (nan): nothing to compare with
    return a is not None and len(a.group(1)) >= len(b.group(1))
