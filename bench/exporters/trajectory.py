"""Trajectory files: CSV, Parquet, TUM, GeoJSON, GPX, KML, from arrays (t, p, q[, stance]).

    from bench.exporters import trajectory as T
    T.write(path, t, p, q, stance, origin=T.parse_origin("59.3293,18.0686,20"), heading_deg=12.5)

Inputs: t (N,) s, strictly increasing (the recording's own time base: ROS imports keep unix time); p (N, 3) m in the
navigation frame ENU (x East, y North, z Up of the solution); q (N, 4) Hamilton body -> nav, scalar first
[w, x, y, z]; stance (N,) bool, optional. The format is taken from the file suffix:

| suffix | content |
|---|---|
| ``.csv`` / ``.parquet`` | ``t_s, px, py, pz, qw, qx, qy, qz, stance`` (+ ``lat_deg, lon_deg, h_m`` with an origin), full float precision |
| ``.tum`` | TUM RGB-D / evo: ``timestamp tx ty tz qx qy qz qw`` per line, space separated, ``#`` header; note the scalar LAST |
| ``.geojson`` | RFC 7946 FeatureCollection: the track as a LineString of ``[lon, lat, h]``, start and end Points |
| ``.gpx`` | GPX 1.1 track (trk/trkseg/trkpt lat lon, ele; time when the time base is unix time) |
| ``.kml`` | KML 2.2 Placemark with a LineString (``lon,lat,h``, altitudeMode absolute) |

Geographic formats need ``origin`` (latitude, longitude in degrees, ellipsoidal height in m, WGS-84) = where the
solution's origin is, and take ``heading_deg``: the compass bearing (degrees clockwise from true North) of the
solution's y axis, i.e. the rotation of its ENU frame (0: the solution's axes are true East/North; a solution
aligned without a magnetometer has an arbitrary heading). Positions are rotated by the heading into true ENU at the
origin and converted to geodetic coordinates with pymap3d's ENU -> WGS-84 (the local tangent plane at the origin).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from common.errors import UserError
from common.files import atomic_path, atomic_write

FORMATS = {".csv": "csv", ".parquet": "parquet", ".tum": "tum", ".geojson": "geojson", ".gpx": "gpx", ".kml": "kml"}
GEOGRAPHIC = ("geojson", "gpx", "kml")
UNIX_TIME_MIN_S = 1e8   # a time base this large is unix time (1973 on): GPX gets <time> elements


@dataclass(frozen=True)
class Origin:
    lat_deg: float
    lon_deg: float
    h_m: float = 0.0

    def as_dict(self) -> dict:
        return {"lat_deg": self.lat_deg, "lon_deg": self.lon_deg, "h_m": self.h_m}


def parse_origin(text: str) -> Origin:
    """'lat,lon[,h]' in degrees (and m) -> Origin; UserError naming what is wrong."""
    parts = [x.strip() for x in str(text).split(",")]
    try:
        vals = [float(x) for x in parts]
    except ValueError:
        raise UserError(f"--origin {text!r}: expected 'lat,lon[,h]' in degrees (and metres), e.g. 59.3293,18.0686,20") from None
    if len(vals) not in (2, 3) or not all(math.isfinite(v) for v in vals):
        raise UserError(f"--origin {text!r}: expected 2 or 3 finite numbers 'lat,lon[,h]'")
    if not -90 <= vals[0] <= 90 or not -180 <= vals[1] <= 360:
        raise UserError(f"--origin {text!r}: latitude must be in [-90, 90] and longitude in [-180, 360] degrees")
    return Origin(*vals)


def format_of(path) -> str:
    """The trajectory format of a file name (its suffix); UserError listing the known ones."""
    suf = Path(path).suffix.lower()
    if suf not in FORMATS:
        raise UserError(f"--trajectory {path}: unknown suffix {suf or '(none)'!r}; expected one of "
                         f"{', '.join(FORMATS)}")
    return FORMATS[suf]


def time_origin_s(meta: dict) -> float:
    """The source clock's time (s) of a recording's t_us = 0, when its importer kept one (ROS: timing.t0_us, OpenShoe:
    timing.t0_unix_s), else 0: exports then carry the source's own time stamps (e.g. to compare with other ROS data)."""
    timing = meta.get("timing") or {}
    if timing.get("t0_us") is not None:
        return float(timing["t0_us"]) * 1e-6
    return float(timing.get("t0_unix_s") or 0.0)


def check_request(path, origin: Origin | str | None) -> str:
    """Validate a --trajectory request before any long work: the format, and an origin for geographic formats."""
    fmt = format_of(path)
    if fmt in GEOGRAPHIC and origin is None:
        raise UserError(f"--trajectory {path}: {fmt} holds geographic coordinates: give --origin lat,lon[,h] "
                         "(and --heading DEG, the bearing of the solution's y axis)")
    return fmt


# -------------------------------------------------------------------------------------------------- conversion

def to_true_enu(p: np.ndarray, heading_deg: float = 0.0) -> np.ndarray:
    """Solution ENU -> true ENU at the origin: rotate about Up so that the solution's y axis points at heading_deg
    (clockwise from North)."""
    h = math.radians(heading_deg)
    c, s = math.cos(h), math.sin(h)
    p = np.asarray(p, float)
    return np.c_[c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1], p[:, 2]]


def to_geodetic(p: np.ndarray, origin: Origin, heading_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat_deg, lon_deg, h_m) of solution positions p (N, 3) on WGS-84 (pymap3d.enu2geodetic)."""
    import pymap3d
    e = to_true_enu(p, heading_deg)
    lat, lon, h = pymap3d.enu2geodetic(e[:, 0], e[:, 1], e[:, 2], origin.lat_deg, origin.lon_deg, origin.h_m)
    return np.asarray(lat, float), np.asarray(lon, float), np.asarray(h, float)


def _check(t, p, q, stance):
    t = np.asarray(t, float).reshape(-1)
    p = np.asarray(p, float)
    q = np.asarray(q, float)
    n = t.size
    if p.shape != (n, 3) or q.shape != (n, 4):
        raise ValueError(f"trajectory: t (N,), p (N, 3), q (N, 4) expected, got {t.shape}, {p.shape}, {q.shape}")
    if n and np.any(np.diff(t) <= 0):
        i = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise ValueError(f"trajectory: times must strictly increase (row {i}: {t[i - 1]} then {t[i]})")
    st = None if stance is None else np.asarray(stance, bool).reshape(-1)
    if st is not None and st.shape != (n,):
        raise ValueError(f"trajectory: stance (N,) expected, got {st.shape}")
    return t, p, q, st


# ------------------------------------------------------------------------------------------------------ writers

def table(t, p, q, stance=None, origin: Origin | None = None, heading_deg: float = 0.0):
    """The trajectory as a pandas DataFrame (the CSV / Parquet content)."""
    import pandas as pd
    t, p, q, st = _check(t, p, q, stance)
    d = {"t_s": t, "px": p[:, 0], "py": p[:, 1], "pz": p[:, 2], "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2],
         "qz": q[:, 3]}
    if st is not None:
        d["stance"] = st
    if origin is not None:
        d["lat_deg"], d["lon_deg"], d["h_m"] = to_geodetic(p, origin, heading_deg)
    return pd.DataFrame(d)


def write(path, t, p, q, stance=None, *, origin: Origin | str | None = None, heading_deg: float = 0.0,
          name: str = "pyranav trajectory") -> dict:
    """Write the trajectory in the format of path's suffix (module docstring); returns a summary dict."""
    path = Path(path)
    if isinstance(origin, str):
        origin = parse_origin(origin)
    fmt = check_request(path, origin)
    t, p, q, st = _check(t, p, q, stance)
    heading_deg = float(heading_deg or 0.0)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt in ("csv", "parquet"):
        df = table(t, p, q, st, origin, heading_deg)
        with atomic_path(path) as tmp:
            if fmt == "csv":
                df.to_csv(tmp, index=False)
            else:
                df.to_parquet(tmp, index=False)
    elif fmt == "tum":
        atomic_write(path, tum_text(t, p, q))
    else:
        lat, lon, h = to_geodetic(p, origin, heading_deg)
        text = {"geojson": _geojson, "gpx": _gpx, "kml": _kml}[fmt](t, lat, lon, h, origin, heading_deg, name)
        atomic_write(path, text)
    return {"path": str(path), "format": fmt, "n_points": int(t.size), "t_first_s": float(t[0]) if t.size else None,
            "t_last_s": float(t[-1]) if t.size else None,
            "origin": origin.as_dict() if origin is not None else None, "heading_deg": heading_deg}


def tum_text(t, p, q) -> str:
    """TUM trajectory text: 'timestamp tx ty tz qx qy qz qw' (quaternion scalar last, as evo reads it)."""
    t, p, q, _ = _check(t, p, q, None)
    rows = np.c_[t, p, q[:, 1], q[:, 2], q[:, 3], q[:, 0]]
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    lines += [f"{r[0]:.6f} {r[1]:.6f} {r[2]:.6f} {r[3]:.6f} {r[4]:.9f} {r[5]:.9f} {r[6]:.9f} {r[7]:.9f}" for r in rows]
    return "\n".join(lines) + "\n"


def _iso(t: float) -> str:
    return _dt.datetime.fromtimestamp(t, tz=_dt.timezone.utc).isoformat(timespec="microseconds").replace("+00:00", "Z")


def _geojson(t, lat, lon, h, origin, heading_deg, name) -> str:
    coords = [[round(float(a), 9), round(float(b), 9), round(float(c), 4)] for a, b, c in zip(lon, lat, h)]
    props = {"name": name, "origin": origin.as_dict(), "heading_deg": heading_deg, "crs": "WGS-84 (EPSG:4326)",
             "n_points": len(coords), "t_s": [round(float(x), 6) for x in t]}
    feats = [{"type": "Feature", "geometry": {"type": "LineString", "coordinates": coords}, "properties": props}]
    if coords:
        feats += [{"type": "Feature", "geometry": {"type": "Point", "coordinates": coords[k]},
                   "properties": {"name": label, "t_s": float(t[k])}} for k, label in ((0, "start"), (-1, "end"))]
    return json.dumps({"type": "FeatureCollection", "features": feats}) + "\n"


def _gpx(t, lat, lon, h, origin, heading_deg, name) -> str:
    unix = t.size > 0 and t[0] >= UNIX_TIME_MIN_S
    pts = []
    for k in range(t.size):
        tm = f"<time>{_iso(float(t[k]))}</time>" if unix else ""
        pts.append(f'<trkpt lat="{lat[k]:.9f}" lon="{lon[k]:.9f}"><ele>{h[k]:.4f}</ele>{tm}</trkpt>')
    desc = (f"origin {origin.lat_deg}, {origin.lon_deg}, {origin.h_m} m; heading {heading_deg} deg"
            + ("" if unix else "; times relative (no absolute time base), not written"))
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<gpx version="1.1" creator="pyranav" xmlns="http://www.topografix.com/GPX/1/1">\n'
            f"<trk><name>{escape(name)}</name><desc>{escape(desc)}</desc><trkseg>\n" + "\n".join(pts)
            + "\n</trkseg></trk>\n</gpx>\n")


def _kml(t, lat, lon, h, origin, heading_deg, name) -> str:
    coords = " ".join(f"{lon[k]:.9f},{lat[k]:.9f},{h[k]:.4f}" for k in range(t.size))
    desc = f"origin {origin.lat_deg}, {origin.lon_deg}, {origin.h_m} m; heading {heading_deg} deg; {t.size} points"
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<kml xmlns="http://www.opengis.net/kml/2.2">\n<Document>\n'
            f"<name>{escape(name)}</name>\n<Placemark><name>{escape(name)}</name>"
            f"<description>{escape(desc)}</description>\n<LineString><altitudeMode>absolute</altitudeMode>"
            f"<coordinates>{coords}</coordinates></LineString></Placemark>\n</Document>\n</kml>\n")


def write_device(path, dev, wire, origin=None, heading_deg: float = 0.0) -> dict:
    """A board's trajectory (hil.criteria.DeviceTrack: one row per nav output) on the time base of the recording
    replayed (`wire`: the time of the input sample each output reflects)."""
    k = np.clip(np.asarray(dev.sample_seq, np.int64), 0, len(wire.t_us) - 1)
    keep = np.r_[True, np.diff(k) > 0] if k.size else np.zeros(0, bool)   # repeated outputs of one sample: once
    t = wire.t_us[k][keep] * 1e-6 + time_origin_s(wire.meta)
    return write(path, t, dev.pos[keep], dev.quat[keep], np.asarray(dev.stance, bool)[keep],
                 origin=origin, heading_deg=heading_deg, name="device trajectory")


# --------------------------------------------------------------------------------------------------------- CLI

def add_arguments(parser) -> None:
    """--trajectory / --origin / --heading, for `pyranav nav` and `pyranav hil replay`."""
    parser.add_argument("--trajectory", metavar="OUT",
                        help="write the trajectory; format from the suffix: .csv .parquet (t_s, p, q, stance) .tum "
                             "(evo: timestamp tx ty tz qx qy qz qw) .geojson .gpx .kml (need --origin)")
    parser.add_argument("--origin", type=_origin_arg, metavar="LAT,LON[,H]",
                        help="WGS-84 position of the trajectory's origin (degrees, m): geographic exports; the CSV "
                             "and Parquet then add lat_deg, lon_deg, h_m")
    parser.add_argument("--heading", type=float, default=0.0, metavar="DEG",
                        help="bearing (deg clockwise from true North) of the solution's y axis: rotates its ENU "
                             "frame for the geographic exports (default 0)")


def _origin_arg(text: str) -> Origin:
    import argparse
    try:
        return parse_origin(text)
    except UserError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix(f"--origin {text!r}: ")) from None
