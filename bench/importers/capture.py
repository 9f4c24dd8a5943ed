"""The bench's own captures (bench.capture.Capture.save) into recordings.

Accepted inputs (format ``capture``):
- a capture directory (``raw.bin``, ``nav.parquet``, ``events.json``, ...): its ``live.rec`` when the capture holds
  one (the samples a board streamed in LIVE mode, already a recording), else its ``raw.bin``;
- a serial byte log (``raw.bin``, or any file of the protocol's COBS frames, e.g. a serial sniffer's dump): the
  frames are decoded with the protocol's decoder (protocols.serial) and the ``imu_sample`` / ``mag_sample`` frames
  become the recording, scaled by the ``stream_config`` frame in the log, or the scale options, or the MPU9250
  defaults (with an import warning, as for CAN logs). Time = the samples' own ``t_us`` (unwrapped).

A capture of a *replay* holds what the board sent back (navigation output, nav.parquet), not samples: that is said
plainly, the recording replayed is the input to use.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.importers import finish_import, warn as _warn
from bench.recording import Recording, RecordingError, load_native

CAPTURE_FILES = ("raw.bin", "events.json", "nav.parquet", "live.rec")


def is_capture_dir(path: Path) -> bool:
    return path.is_dir() and not (path / "meta.json").is_file() and any((path / f).exists() for f in CAPTURE_FILES)


def read_capture(path, accel_counts_per_mps2=None, gyro_counts_per_radps=None, mag_counts_per_uT=None,
                 rate_hz: float | None = None, geometry=None, closed_loop: bool = False,
                 path_length_m: float | None = None) -> Recording:
    path = Path(path)
    if path.is_dir():
        if (path / "live.rec" / "meta.json").is_file():
            rec = load_native(path / "live.rec")
            rec.meta["source_file"] = str(path.name)
            rec.meta["notes"] = (rec.meta.get("notes", "") + f" From the capture {path.name}/live.rec.").strip()
            if closed_loop:
                rec.meta["closed_loop"] = True
            if path_length_m is not None:
                rec.meta["path_length_m"] = float(path_length_m)
            return finish_import(rec, path / "live.rec", list(rec.meta.get("import_warnings") or []))
        raw = path / "raw.bin"
        if not raw.is_file():
            raise RecordingError(path, None, "capture directory without live.rec or raw.bin: no samples to import")
    else:
        raw = path
    return _from_bytes(raw, accel_counts_per_mps2, gyro_counts_per_radps, mag_counts_per_uT, rate_hz, geometry,
                       closed_loop, path_length_m)


def _from_bytes(path: Path, a, g, m, rate_hz, geometry, closed_loop, path_length_m) -> Recording:
    from bench.capture import Capture
    from bench.importers.canlog import _scales
    from bench.importers.geometry import geometry_meta
    from bench.recording import STATUS_MISSING, make_meta, sensor_meta

    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RecordingError(path, None, f"cannot read ({exc.strerror or exc})") from None
    cap = Capture()
    cap.feed_bytes(data, rx_time=0.0)
    compact = [f for f in cap.imu if "accel" in f[2] and np.asarray(f[2]["accel"]).ndim == 1]
    if compact:
        raise RecordingError(path, None, f"{len(compact)} imu_compact frames: they carry one axis per sensor "
                             "(the face normal), not a recording; use the full samples' source")
    if not cap.imu:
        what = f"{cap.n_nav} nav_solution frames" if cap.n_nav else f"{cap.n_frames} frames"
        raise RecordingError(path, None, f"no imu_sample frames in {len(data)} bytes ({what}, decode errors "
                             f"{cap.errors or 'none'}): a replay's capture holds the board's output, not samples - "
                             "import the recording that was replayed")
    warned: list[str] = []
    seq = np.array([s for s, _, _ in cap.imu], np.int64)
    t = np.array([t for _, t, _ in cap.imu], np.int64)
    t = t + (np.cumsum(np.r_[0, np.diff(t) < -(1 << 31)]) << 32)
    if np.any(np.diff(t) <= 0):
        i = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise RecordingError(path, f"imu_sample {i}", f"t_us goes back from {t[i - 1]} to {t[i]}: more than one "
                             "stream in the log")
    acc = np.stack([np.asarray(f["accel"]).reshape(-1, 3) for _, _, f in cap.imu]).astype(np.int16)
    gyr = np.stack([np.asarray(f["gyro"]).reshape(-1, 3) for _, _, f in cap.imu]).astype(np.int16)
    st = np.stack([np.asarray(f["status"]).reshape(-1) for _, _, f in cap.imu]).astype(np.uint8)
    cfg = cap.stream_config
    present = np.flatnonzero(~np.all(st & STATUS_MISSING, axis=0))
    S = int(cfg["n_sensors"]) if cfg else (int(present.max()) + 1 if present.size else 1)
    scales, note = _scales(path, [cfg] if cfg else [], S, a, g, m, warned)
    mag_t = np.zeros(0, np.int64)
    mag = mst = None
    if cap.mag:
        mag_t = np.array([t for _, t, _ in cap.mag], np.int64)
        mag_t = mag_t + (np.cumsum(np.r_[0, np.diff(mag_t) < -(1 << 31)]) << 32)
        mag = np.stack([np.asarray(f["mag"]).reshape(-1, 3)[:S] for _, _, f in cap.mag]).astype(np.int16)
        mst = np.stack([np.asarray(f["status"]).reshape(-1)[:S] for _, _, f in cap.mag]).astype(np.uint8)
    rate = float(rate_hz) if rate_hz else (float(cfg["sample_rate"]) if cfg and cfg["sample_rate"] > 0 else
                                           1e6 / float(np.median(np.diff(t))) if len(t) > 1 else 1.0)
    geo, geo_note = geometry_meta(geometry, S, path, default="pyramid")
    sensors = [sensor_meta(f"s{i}", "MPU9250", scales["accel_counts_per_mps2"][i], scales["gyro_counts_per_radps"][i],
                           scales["mag_counts_per_uT"][i] if mag is not None else None,
                           32767 / scales["accel_counts_per_mps2"][i], 32767 / scales["gyro_counts_per_radps"][i],
                           None, "sensor") for i in range(S)]
    meta = make_meta(source="capture", sensors=sensors, rate_hz=rate,
                     mag_rate_hz=1e6 / float(np.median(np.diff(mag_t))) if len(mag_t) > 1 else None, geometry=geo,
                     count_dtype="int16", unit_id="capture", closed_loop=closed_loop, path_length_m=path_length_m,
                     source_file=path.name, timing={"t_us": "the samples' own time (frame t_us, unwrapped)"},
                     notes=f"Imported from the serial byte log {path.name}: {len(cap.imu)} imu_sample, "
                           f"{len(cap.mag)} mag_sample frames ({cap.host_decode_errors} decode errors). {note} {geo_note}")
    if cap.errors:
        _warn(warned, f"{path}: {cap.host_decode_errors} frames did not decode ({cap.errors}); their samples are "
                      "missing (seq gaps)")
    rec = Recording(t, seq, acc[:, :S].copy(), gyr[:, :S].copy(), st[:, :S].copy(), meta, mag_t, mag, mst)
    return finish_import(rec, path, warned)

