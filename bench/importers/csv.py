"""Plain CSV with documented columns (docs/recordings.md, "Plain CSV").

- Optional leading comment lines ``# key: value`` give metadata: ``rate_hz``, ``mag_rate_hz``, ``unit_id``,
  ``closed_loop`` (true/false), ``path_length_m``, ``calibration_id``, ``mag_axes`` (sensor|ak8963) and the scales of raw
  count columns ``accel_counts_per_mps2``, ``gyro_counts_per_radps``, ``mag_counts_per_uT`` (one number for all
  sensors, or a comma-free list separated by spaces, one per sensor).
- Header row, comma separated. Time: ``t_us`` (integer microseconds), ``t_ms``, ``t_ns`` or ``t_s`` (seconds).
  Optional ``seq``. No time column: give ``rate_hz`` (``--rate``); sample k is at k / rate (or (seq - seq0) / rate).
- Per sensor s = 0, 1, ... (the index may be omitted when there is one sensor): ``ax{s} ay{s} az{s}``,
  ``gx{s} gy{s} gz{s}``, optional ``mx{s} my{s} mz{s}`` and ``status{s}``. A name without unit suffix is raw counts
  (the scale must be given); with a suffix it is a physical value: accel ``_mps2`` or ``_g``, gyro ``_radps`` or
  ``_dps``, mag ``_uT`` or ``_G``. All sensors and axes of one quantity use the same unit.
- Magnetometer cells may be empty (or nan) on rows without a magnetometer reading; empty accel/gyro cells mark the
  sensor's sample MISSING.
- No header (or a foreign one): ``columns`` (``--columns``) names the file's columns in order with the names above
  (``_`` skips a column); a first line that is not numbers is then a header, and is ignored. The separator is
  found on the first line: comma, semicolon, tab, else whitespace.
- ``units`` (``--units``) gives the unit of names without a suffix: ``counts`` (default: raw counts, a scale is
  needed), ``si`` (m/s^2, rad/s, uT) or ``g-dps`` (g, deg/s, uT).
Physical values are stored as int32 counts at the bench.recording IMPORT_* scales; raw counts keep their scale.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.importers import finish_import
from bench.importers.text import data_rows, read_text
from bench.recording import (G0, IMPORT_ACCEL_COUNTS_PER_MPS2, IMPORT_GYRO_COUNTS_PER_RADPS, IMPORT_MAG_COUNTS_PER_UT,
                             STATUS_MISSING, Recording, RecordingError, make_meta, sensor_meta, single_geometry)

_NAME = re.compile(r"^([agm])([xyz])(\d*)(?:_(mps2|g|radps|dps|uT|G))?$")
_UNIT = {"a": {"mps2": 1.0, "g": G0}, "g": {"radps": 1.0, "dps": math.pi / 180.0}, "m": {"uT": 1.0, "G": 100.0}}
_SCALE_KEY = {"a": "accel_counts_per_mps2", "g": "gyro_counts_per_radps", "m": "mag_counts_per_uT"}
_IMPORT_SCALE = {"a": IMPORT_ACCEL_COUNTS_PER_MPS2, "g": IMPORT_GYRO_COUNTS_PER_RADPS, "m": IMPORT_MAG_COUNTS_PER_UT}
_TIME_SCALE_US = {"t_us": 1.0, "t_ms": 1e3, "t_s": 1e6, "t_ns": 1e-3}
_SKIP = ("_", "-", "skip")
UNITS = {"counts": {}, "si": {"a": "mps2", "g": "radps", "m": "uT"}, "g-dps": {"a": "g", "g": "dps", "m": "uT"}}
_META_KEYS = {"rate_hz", "mag_rate_hz", "unit_id", "closed_loop", "path_length_m", "calibration_id", "mag_axes",
              *_SCALE_KEY.values()}


def read_csv(path, columns=None, units: str | None = None, **options) -> Recording:
    """options override the ``# key: value`` metadata (same keys). columns: the file's column names in order (a
    list or a comma-separated string) for a file without a header; units: counts | si | g-dps for names without a
    unit suffix (module docstring)."""
    path = Path(path)
    tf = read_text(path)
    meta_kv, i = _metadata_lines(path, tf.lines)
    for k, v in options.items():
        if v is not None:
            if k not in _META_KEYS:
                raise TypeError(f"read_csv: unknown option {k!r}")
            meta_kv[k] = str(v) if not isinstance(v, (list, tuple)) else " ".join(map(str, v))
    units = units or "counts"
    if units not in UNITS:
        raise RecordingError(path, "option units", f"expected one of {sorted(UNITS)}, got {units!r}")
    if i >= len(tf.lines):
        raise RecordingError(path, f"line {i + 1}", "no header row (expected e.g. 't_s,ax_mps2,ay_mps2,...')")
    split = _splitter(tf.lines[i])
    notes = []
    if columns is not None:
        names = [c.strip() for c in (columns.split(",") if isinstance(columns, str) else columns)]
        first_is_header = not _numeric(split(tf.lines[i]))
        if first_is_header:
            notes.append(f"Line {i + 1} (a header) replaced by the given columns.")
        hd = _Header.from_names(path, names, i + 1 if first_is_header else None, units, "rate_hz" in meta_kv,
                                "the given columns")
        first = i + 1 if first_is_header else i
    else:
        if _numeric(split(tf.lines[i])):
            raise RecordingError(path, f"line {i + 1}", "no header row: the first line is data; name the columns "
                                 "(--columns ax,ay,az,gx,gy,gz,...; '_' skips one) and, without a time column, give "
                                 "the sample rate (--rate HZ)")
        if split is not _comma:
            split = _comma  # a header line decides: plain CSV with a header is comma separated
        hd = _Header.from_names(path, [h.strip() for h in tf.lines[i].split(",")], i + 1, units, "rate_hz" in meta_kv,
                                f"line {i + 1}")
        first = i + 1
    d, line_of = _data(tf, first, hd, split)
    t_us, timing = _time(path, hd, d, line_of, meta_kv)
    n, S = len(t_us), hd.n_sensors
    seq = d[:, hd.names.index("seq")].astype(np.int64) if "seq" in hd.names else np.arange(n, dtype=np.int64)
    scales = _scales(path, hd, meta_kv)
    acc, gyr = hd.counts(d, "a", scales), hd.counts(d, "g", scales)
    missing = np.any(np.isnan(acc) | np.isnan(gyr), axis=2)
    acc[missing] = 0.0
    gyr[missing] = 0.0
    raw = all(u is None for u in hd.units.values())
    genuine16 = raw and np.abs(np.r_[acc.ravel(), gyr.ravel()]).max(initial=0) <= 32767
    dtype = np.int16 if genuine16 else np.int32  # genuine int16 raw data stays int16
    _check_range(path, hd, d, line_of, acc, gyr, dtype)
    status = np.zeros((n, S), np.uint8)
    for s, j in hd.status_cols.items():
        if s < S:
            status[:, s] = d[:, j].astype(np.uint8)
    status[missing] |= STATUS_MISSING
    mag = mag_status = None
    mag_t = np.zeros(0, np.int64)
    if hd.has_mag:
        m = hd.counts(d, "m", scales)
        valid = np.all(np.isfinite(m), axis=(1, 2))
        mag_t = t_us[valid]
        mag = np.rint(m[valid]).astype(dtype)
        mag_status = np.zeros((len(mag_t), S), np.uint8)
    meta = _meta(path, hd, meta_kv, scales, t_us, mag_t, dtype)
    if timing:
        meta["timing"] = timing
    if notes:
        meta["notes"] = (meta["notes"] + " " + " ".join(notes)).strip()
    rec = Recording(t_us, seq, np.rint(acc).astype(dtype), np.rint(gyr).astype(dtype), status, meta, mag_t, mag,
                    mag_status, None)
    return finish_import(rec, path, tf.warnings)


def _comma(line: str) -> list[str]:
    return line.split(",")


def _splitter(line: str):
    """The separator of a data file, from its first line: comma, semicolon, tab, else whitespace."""
    for sep in (",", ";", "\t"):
        if sep in line:
            return _comma if sep == "," else (lambda ln, s=sep: ln.split(s))
    return str.split


def _numeric(fields: list[str]) -> bool:
    """Every field is a number or empty (a data line, not a header)."""
    try:
        for f in fields:
            if f.strip() and f.strip().lower() != "nan":
                float(f)
    except ValueError:
        return False
    return any(f.strip() for f in fields)


def _time(path: Path, hd: "_Header", d: np.ndarray, line_of: list[int], meta_kv: dict) -> tuple[np.ndarray, dict | None]:
    """t_us from the time column, or from the sample index (seq when given) at rate_hz."""
    tcol = hd.tcol
    if tcol is None:
        rate = float(meta_kv["rate_hz"])
        if not rate > 0:
            raise RecordingError(path, "rate_hz", f"expected a rate > 0 Hz, got {rate}")
        k = np.arange(len(d), dtype=np.int64)
        how = "sample index"
        if "seq" in hd.names:
            k = d[:, hd.names.index("seq")].astype(np.int64)
            k = k - k[0]
            how = "seq - seq[0]"
        t_us = np.rint(k * (1e6 / rate)).astype(np.int64)
        timing = {"method": f"no time column: t = ({how}) / rate_hz", "rate_hz": rate}
    else:
        t_us = np.rint(d[:, hd.names.index(tcol)] * _TIME_SCALE_US[tcol]).astype(np.int64)
        timing = None
    bad = np.flatnonzero(np.diff(t_us) <= 0)
    if bad.size:
        r = int(bad[0]) + 1
        col = hd.names.index(tcol if tcol else "seq")
        raise RecordingError(path, f"line {line_of[r]} column {col + 1} ({tcol or 'seq'})",
                             f"time must strictly increase, got {t_us[r - 1]} then {t_us[r]} us")
    return t_us, timing


def _metadata_lines(path: Path, lines: list[str]) -> tuple[dict[str, str], int]:
    """The leading '# key: value' lines (and blank lines): the metadata and the index of the header line."""
    meta_kv: dict[str, str] = {}
    i = 0
    while i < len(lines) and (lines[i].startswith("#") or not lines[i].strip()):
        body = lines[i].lstrip("#").strip()
        if body:
            if ":" not in body:
                raise RecordingError(path, f"line {i + 1}", f"expected '# key: value', got {lines[i]!r}")
            k, v = (x.strip() for x in body.split(":", 1))
            if k not in _META_KEYS:
                raise RecordingError(path, f"line {i + 1}", f"unknown metadata key '{k}'; expected one of {sorted(_META_KEYS)}")
            meta_kv[k] = v
        i += 1
    return meta_kv, i


@dataclass
class _Header:
    """The header row: time column, per (quantity, sensor, axis) the column index, units, status columns."""

    line: int
    names: list[str]
    tcol: str | None
    cols: dict[tuple[str, int, str], int]
    units: dict[str, str | None]
    status_cols: dict[int, int]
    n_sensors: int
    has_mag: bool
    where: str = "the header"

    @classmethod
    def from_names(cls, path: Path, header: list[str], hline: int | None, units_default: str = "counts",
                   have_rate: bool = False, where: str = "the header") -> "_Header":
        """hline: the header's line number (None: the names came from the columns option)."""
        at = f"line {hline}" if hline is not None and where.startswith("line") else where
        tcols = [h for h in header if h in _TIME_SCALE_US]
        if len(tcols) > 1:
            raise RecordingError(path, at, f"more than one time column: {tcols}")
        tcol = tcols[0] if tcols else None
        if tcol is None and not have_rate:
            raise RecordingError(path, at, "no time column: expected 't_us', 't_ms' or 't_s' (or give the sample "
                                 "rate: --rate HZ)")
        cols: dict[tuple[str, int, str], int] = {}
        units: dict[str, str | None] = {}
        status_cols: dict[int, int] = {}
        for j, h in enumerate(header):
            if h in _TIME_SCALE_US or h == "seq" or h in _SKIP:
                continue
            ms = re.match(r"^status(\d*)$", h)
            if ms:
                status_cols[int(ms.group(1) or 0)] = j
                continue
            m = _NAME.match(h)
            if not m:
                raise RecordingError(path, f"{at} column {j + 1}", f"unknown column '{h}' (see docs/recordings.md, "
                                     "Plain CSV; '_' skips a column)")
            q, ax, idx, unit = m.groups()
            if unit is None:
                unit = UNITS[units_default].get(q)
            if unit is not None and unit not in _UNIT[q]:
                raise RecordingError(path, f"{at} column {j + 1} ({h})", f"unit '_{unit}' is not a unit of this quantity; expected {sorted(_UNIT[q])}")
            if q in units and units[q] != unit:
                raise RecordingError(path, f"{at} column {j + 1} ({h})", f"mixed units for one quantity ('{units[q]}' and '{unit}')")
            units[q] = unit
            key = (q, int(idx or 0), ax)
            if key in cols:
                raise RecordingError(path, f"{at} column {j + 1} ({h})", "the same axis twice")
            cols[key] = j
        sensors = sorted({s for (q, s, _) in cols})
        if not sensors or sensors != list(range(len(sensors))):
            raise RecordingError(path, at, f"sensor indices must be 0..S-1, got {sensors}")
        S = len(sensors)
        has_mag = any(q == "m" for (q, _, _) in cols)
        for s in range(S):
            for q in ("ag" + ("m" if has_mag else "")):
                for ax in "xyz":
                    if (q, s, ax) not in cols:
                        why = ("every sensor needs ax ay az gx gy gz" if q != "m"
                               else "magnetometer columns are all-or-none")
                        raise RecordingError(path, at, f"missing column '{q}{ax}{s}' ({why})")
        return cls(hline or 0, header, tcol, cols, units, status_cols, S, has_mag, at)

    def counts(self, d: np.ndarray, q: str, scales: dict[str, list[float]]) -> np.ndarray:
        """(n, S, 3) float counts of quantity q ('a', 'g', 'm'); physical units converted at the import scale."""
        out = np.empty((len(d), self.n_sensors, 3))
        unit = self.units[q]
        for s in range(self.n_sensors):
            for k, ax in enumerate("xyz"):
                v = d[:, self.cols[(q, s, ax)]]
                out[:, s, k] = v if unit is None else v * _UNIT[q][unit] * scales[q][s]
        return out


def _data(tf, first: int, hd: _Header, split=_comma) -> tuple[np.ndarray, list[int]]:
    """The data rows as floats (NaN = an empty sensor cell), with their line numbers."""
    path, header = tf.path, hd.names

    def parse(n: int, parts: list[str]) -> list[float]:
        if len(parts) != len(header):
            raise RecordingError(path, f"line {n}", f"expected {len(header)} values (as the header), got {len(parts)}")
        vals = []
        for j, p in enumerate(parts):
            p = p.strip()
            if header[j] in _SKIP:
                vals.append(np.nan)
                continue
            if p == "" or p.lower() == "nan":
                if header[j][0] in "agm" and not header[j].startswith("status"):
                    vals.append(np.nan)  # no reading: mag row absent / accel-gyro sample MISSING
                    continue
                raise RecordingError(path, f"line {n} column {j + 1} ({header[j]})", "empty value (only sensor value cells may be empty)")
            try:
                vals.append(float(p))
            except ValueError:
                raise RecordingError(path, f"line {n} column {j + 1} ({header[j]})", f"expected a number, got {p!r}") from None
        return vals

    def complete(fields: list[str], prev: list[str]) -> bool:
        # an unterminated last line that ends in an empty cell where the line before has a value was cut there
        return bool(fields[-1].strip()) or not prev[-1].strip()

    rows, line_of = data_rows(tf, first, split, parse, len(header), complete)
    if not rows:
        raise RecordingError(path, f"line {first + 1}", "no data rows")
    return np.array(rows), line_of


def _scales(path: Path, hd: _Header, meta_kv: dict[str, str]) -> dict[str, list[float]]:
    """Per quantity the per-sensor counts per SI unit: given (raw-count columns) or the import scale."""
    S = hd.n_sensors
    scales: dict[str, list[float]] = {}
    for q in ("a", "g", "m"):
        if q not in hd.units:
            continue
        if hd.units[q] is not None:
            scales[q] = [_IMPORT_SCALE[q]] * S
            continue
        key = _SCALE_KEY[q]
        if key not in meta_kv:
            raise RecordingError(path, hd.where, f"raw-count columns for '{q}' need the scale '{key}' (a '# {key}: ...' line or option)")
        try:
            vals = [float(x) for x in meta_kv[key].split()]
        except ValueError:
            raise RecordingError(path, f"metadata '{key}'", f"expected numbers, got {meta_kv[key]!r}") from None
        if len(vals) == 1:
            vals *= S
        if len(vals) != S or min(vals) <= 0:
            raise RecordingError(path, f"metadata '{key}'", f"expected 1 or {S} positive numbers, got {meta_kv[key]!r}")
        scales[q] = vals
    return scales


def _check_range(path: Path, hd: _Header, d: np.ndarray, line_of: list[int], acc, gyr, dtype) -> None:
    """Values past the count type would wrap silently (typically raw counts in a column declared as SI units)."""
    limit = np.iinfo(dtype).max
    for q, arr in (("a", acc), ("g", gyr)):
        over = np.argwhere(np.abs(arr) > limit)
        if over.size:
            r, s_, k = (int(x) for x in over[0])
            j = hd.cols[(q, s_, "xyz"[k])]
            raise RecordingError(path, f"line {line_of[r]} column {j + 1} ({hd.names[j]})",
                                 f"value {d[r, j]:g} is out of range for its declared unit; raw ADC counts "
                                 "belong in columns without a unit suffix (with a scale line)")


def _meta(path: Path, hd: _Header, meta_kv: dict[str, str], scales, t_us, mag_t, dtype) -> dict:
    S, n = hd.n_sensors, len(t_us)
    rate = float(meta_kv["rate_hz"]) if "rate_hz" in meta_kv else (1e6 / float(np.median(np.diff(t_us))) if n > 1 else 1.0)
    mag_rate = float(meta_kv["mag_rate_hz"]) if "mag_rate_hz" in meta_kv else (
        1e6 / float(np.median(np.diff(mag_t))) if len(mag_t) > 1 else None)
    mag_axes = meta_kv.get("mag_axes", "sensor")
    sens = [sensor_meta(f"csv{s}", "unknown", scales["a"][s], scales["g"][s], scales["m"][s] if hd.has_mag else None,
                        None, None, None, mag_axes) for s in range(S)]
    if S == 1:
        geometry = single_geometry()
    else:
        from reference.geometry import pyramid
        if S > 4:
            raise RecordingError(path, hd.where, f"{S} sensors: only 1..4 (single IMU or pyramid) are supported")
        geo = pyramid(present=tuple(range(S)))
        geometry = {"mode": "array", "alpha_deg": geo.alpha_deg, "azimuths_deg": list(geo.azimuth_deg),
                    "lever_arms_m": geo.r.tolist(), "rotations": "nominal"}
    cl = meta_kv.get("closed_loop", "false").lower()
    if cl not in ("true", "false", "1", "0", "yes", "no"):
        raise RecordingError(path, "metadata 'closed_loop'", f"expected true/false, got {cl!r}")
    return make_meta(source="csv", sensors=sens, rate_hz=rate, mag_rate_hz=mag_rate, geometry=geometry,
                     count_dtype="int16" if dtype is np.int16 else "int32", unit_id=meta_kv.get("unit_id", ""),
                     calibration_id=meta_kv.get("calibration_id"), closed_loop=cl in ("true", "1", "yes"),
                     path_length_m=float(meta_kv["path_length_m"]) if "path_length_m" in meta_kv else None,
                     source_file=path.name, notes=f"Imported from plain CSV {path.name}.")


def write_csv(rec: Recording, path, si_units: bool = True) -> Path:
    """Export a recording as plain CSV (the inverse of read_csv; SI columns or raw counts + scale comments)."""

    path = Path(path)
    S = rec.n_sensors
    si = rec.si()
    out = {"t_us": rec.t_us, "seq": rec.seq}
    a_sc, g_sc, m_sc = rec.scales()
    for s in range(S):
        for k, ax in enumerate("xyz"):
            out[f"a{ax}{s}" + ("_mps2" if si_units else "")] = si.accel[:, s, k] if si_units else rec.accel[:, s, k]
        for k, ax in enumerate("xyz"):
            out[f"g{ax}{s}" + ("_radps" if si_units else "")] = si.gyro[:, s, k] if si_units else rec.gyro[:, s, k]
    if rec.mag is not None and len(rec.mag_t_us):
        pos = np.searchsorted(rec.t_us, rec.mag_t_us)
        ok = (pos < len(rec.t_us)) & (rec.t_us[np.minimum(pos, len(rec.t_us) - 1)] == rec.mag_t_us)
        for s in range(S):
            for k, ax in enumerate("xyz"):
                col = np.full(len(rec.t_us), np.nan)
                src = si.mag[:, s, k] if si_units else rec.mag[:, s, k].astype(float)
                col[pos[ok]] = src[ok]
                out[f"m{ax}{s}" + ("_uT" if si_units else "")] = col
    for s in range(S):
        out[f"status{s}"] = rec.status[:, s]
    import pandas as pd
    df = pd.DataFrame(out)
    head = [f"# rate_hz: {rec.meta['rate_hz']}"]
    if not si_units:
        head += [f"# accel_counts_per_mps2: {' '.join(map(repr, a_sc.tolist()))}",
                 f"# gyro_counts_per_radps: {' '.join(map(repr, g_sc.tolist()))}"]
        if "mx0" in df.columns:
            head.append(f"# mag_counts_per_uT: {' '.join(map(repr, m_sc.tolist()))}")
            axes = {sens.get("mag_axes", "sensor") for sens in rec.meta["sensors"]}
            if len(axes) != 1:
                raise ValueError("write_csv raw: sensors with different mag_axes cannot share one '# mag_axes' line")
            head.append(f"# mag_axes: {axes.pop()}")
    from common.files import atomic_path
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        fh.write("\n".join(head) + "\n")
        df.to_csv(fh, index=False, float_format="%.9g", na_rep="")
    return path
