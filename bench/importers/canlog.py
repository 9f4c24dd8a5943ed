"""python-can logs (.asc, .blf, .log, .trc, .mf4, .csv, through can.LogReader) of the bench's CAN frames.

The frames are regrouped with the project's own reassembler (protocols.can.FrameAssembler, the DBC
protocols/pyranav.dbc): an ``imu_sample`` is its per-sensor accel and gyro frames completed by IMU_SYNC (seq, t_us),
a ``mag_sample`` likewise; exactly what `bench.replay` sends to a board over CAN and what a board streams in LIVE
mode. Other traffic on the bus (the board's nav output, replies, other devices' ids) is counted and left out; error
and remote frames are skipped.

- Time: the samples' own ``t_us`` (the wire's u32 microseconds, unwrapped), ``seq`` the samples' seq (unwrapped).
  The log's own time stamps of the first and last sample are kept in ``meta.timing``.
- Scale: the wire carries int16 counts. A ``stream_config`` in the log gives the scales; otherwise the options
  (``accel_counts_per_mps2``, ... = ``--accel-scale`` ...), otherwise the MPU9250 at +-16 g / +-2000 deg/s with a
  0.15 uT magnetometer, the scales `bench.replay` puts on the wire for a requantised recording - said in an import
  warning, since nothing in the log confirms it.
- Sensors: those that are not MISSING in every sample (sensors 0..S-1), or ``n_sensors``. Geometry: one sensor
  ``single``, else the nominal pyramid of the bench's board, or ``geometry`` (bench.importers.geometry).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bench.importers import finish_import, warn as _warn
from bench.importers.geometry import geometry_meta
from bench.recording import (AK8963_UT_PER_LSB_16BIT, G0, MPU9250_ACCEL_LSB_PER_G, MPU9250_GYRO_LSB_PER_DPS,
                             STATUS_MISSING, Recording, RecordingError, make_meta, sensor_meta)

CAN_SUFFIXES = (".asc", ".blf", ".log", ".trc", ".mf4", ".csv")
DEFAULT_SCALES = {"accel_counts_per_mps2": MPU9250_ACCEL_LSB_PER_G[16] / G0,
                  "gyro_counts_per_radps": MPU9250_GYRO_LSB_PER_DPS[2000] * 180.0 / math.pi,
                  "mag_counts_per_uT": 1.0 / AK8963_UT_PER_LSB_16BIT}
U32 = 1 << 32


def looks_like_canlog(path: Path, head: bytes, first_line: str) -> bool:
    """What python-can's LogReader reads, from the name and the first bytes (detect_format)."""
    suffixes = [s.lower() for s in path.suffixes]
    suf = suffixes[-2] if suffixes and suffixes[-1] == ".gz" and len(suffixes) > 1 else (suffixes[-1] if suffixes else "")
    if head.startswith(b"LOGG") or head.startswith(b"MDF     "):
        return True
    if suf == ".asc" and (first_line.startswith("date ") or first_line.startswith("base ")):
        return True
    if suf == ".trc" and first_line.startswith(";$FILEVERSION"):
        return True
    if suf == ".log" and first_line.startswith("(") and ")" in first_line and "#" in first_line:
        return True
    return suf == ".csv" and first_line.startswith("timestamp,arbitration_id,extended,remote,error,dlc,data")


def read_canlog(path, accel_counts_per_mps2=None, gyro_counts_per_radps=None, mag_counts_per_uT=None,
                rate_hz: float | None = None, n_sensors: int | None = None, geometry=None, closed_loop: bool = False,
                path_length_m: float | None = None) -> Recording:
    """A recording from the imu_sample (+ mag_sample) frames of a python-can log (module docstring)."""
    import can

    from protocols import can as pcan
    from protocols.serial import FrameError

    path = Path(path)
    asm = pcan.FrameAssembler()
    imu, mag, configs = [], [], []
    other: dict[str, int] = {}
    errors: dict[str, int] = {}
    log_t = []
    n_msgs = skipped = 0
    try:
        reader = can.LogReader(str(path))
    except Exception as exc:  # unknown suffix, missing optional reader, unreadable header
        raise RecordingError(path, None, f"not a CAN log python-can can read ({type(exc).__name__}: {exc})") from None
    try:
        for msg in reader:
            n_msgs += 1
            if msg.is_error_frame or msg.is_remote_frame or msg.is_fd or len(msg.data) > 8:
                skipped += 1        # not frames of ours: error, remote and CAN FD frames of the bus
                continue
            for item in asm.feed(msg):
                if isinstance(item, FrameError):
                    errors[item.name] = errors.get(item.name, 0) + 1
                elif item.name == "imu_sample":
                    imu.append(item)
                    log_t.append(float(msg.timestamp))
                elif item.name == "mag_sample":
                    mag.append(item)
                elif item.name == "stream_config":
                    configs.append(item.fields)
                else:
                    other[item.name] = other.get(item.name, 0) + 1
    except RecordingError:
        raise
    except Exception as exc:
        raise RecordingError(path, f"CAN message {n_msgs + 1}", f"cannot be read ({type(exc).__name__}: {exc})") from None
    finally:
        stop = getattr(reader, "stop", None)
        if stop:
            stop()
    if not imu:
        raise RecordingError(path, None, f"no imu_sample frames among {n_msgs} CAN messages (ids 0x100-0x108 of "
                             f"protocols/pyranav.dbc); decoded: {other or 'nothing'}, errors: {errors or 'none'}")
    warned: list[str] = []
    t_us = _unwrap(path, np.array([f.t_us for f in imu], np.int64), "imu_sample t_us")
    seq = _unwrap(path, np.array([f.seq for f in imu], np.int64), "imu_sample seq", strict=False)
    acc = np.stack([np.asarray(f.fields["accel"]).reshape(-1, 3) for f in imu]).astype(np.int16)
    gyr = np.stack([np.asarray(f.fields["gyro"]).reshape(-1, 3) for f in imu]).astype(np.int16)
    st = np.stack([np.asarray(f.fields["status"]).reshape(-1) for f in imu]).astype(np.uint8)
    present = np.flatnonzero(~np.all(st & STATUS_MISSING, axis=0))
    S = int(n_sensors) if n_sensors else (int(present.max()) + 1 if present.size else 1)
    if not 1 <= S <= acc.shape[1]:
        raise RecordingError(path, "option n_sensors", f"expected 1..{acc.shape[1]}, got {S}")
    scales, scale_note = _scales(path, configs, S, accel_counts_per_mps2, gyro_counts_per_radps, mag_counts_per_uT,
                                 warned)
    mag_t = np.zeros(0, np.int64)
    mag_c = mag_st = None
    if mag:
        mag_t = _unwrap(path, np.array([f.t_us for f in mag], np.int64), "mag_sample t_us")
        mag_c = np.stack([np.asarray(f.fields["mag"]).reshape(-1, 3)[:S] for f in mag]).astype(np.int16)
        mag_st = np.stack([np.asarray(f.fields["status"]).reshape(-1)[:S] for f in mag]).astype(np.uint8)
    rate = float(rate_hz) if rate_hz else (configs[-1]["sample_rate"] if configs and configs[-1]["sample_rate"] > 0
                                            else 1e6 / float(np.median(np.diff(t_us))) if len(t_us) > 1 else 1.0)
    geo, geo_note = geometry_meta(geometry, S, path, default="pyramid")
    sensors = [sensor_meta(f"can{s}", "MPU9250 (CAN frames)", scales["accel_counts_per_mps2"][s],
                           scales["gyro_counts_per_radps"][s], scales["mag_counts_per_uT"][s] if mag else None,
                           32767 / scales["accel_counts_per_mps2"][s], 32767 / scales["gyro_counts_per_radps"][s],
                           None, "sensor") for s in range(S)]
    notes = [f"Imported from the CAN log {path.name}: {len(imu)} imu_sample and {len(mag)} mag_sample messages "
             f"reassembled from {n_msgs} CAN messages (protocols/pyranav.dbc).", scale_note, geo_note]
    if other:
        notes.append("Other messages left out: " + ", ".join(f"{k} {v}" for k, v in sorted(other.items())) + ".")
    if errors:
        notes.append("Frames that did not reassemble: " + ", ".join(f"{k} {v}" for k, v in sorted(errors.items()))
                     + " (other devices' ids, or groups cut by lost frames).")
    if skipped:
        notes.append(f"{skipped} error/remote/CAN FD frames skipped.")
    timing = {"t_us": "the samples' own time (IMU_SYNC t_us, unwrapped)", "log_t_first_s": log_t[0],
              "log_t_last_s": log_t[-1], "can_errors": errors}
    meta = make_meta(source="canlog", sensors=sensors, rate_hz=rate,
                     mag_rate_hz=(1e6 / float(np.median(np.diff(mag_t)))) if len(mag_t) > 1 else None,
                     geometry=geo, count_dtype="int16", unit_id="can", closed_loop=closed_loop,
                     path_length_m=path_length_m, source_file=path.name, timing=timing, notes=" ".join(notes))
    rec = Recording(t_us, seq, acc[:, :S].copy(), gyr[:, :S].copy(), st[:, :S].copy(), meta, mag_t, mag_c, mag_st)
    return finish_import(rec, path, warned)


def _unwrap(path, v: np.ndarray, what: str, strict: bool = True) -> np.ndarray:
    """u32 counters unwrapped; a counter that steps back by less than half its range is a second stream."""
    d = np.diff(v)
    back = np.flatnonzero((d <= 0) & (d > -(U32 // 2)))
    if back.size and strict:
        i = int(back[0]) + 1
        raise RecordingError(path, f"{what} of sample {i}", f"goes back from {v[i - 1]} to {v[i]}: the log holds "
                             "more than one stream (cut it, e.g. by time with can.logconvert or your log tool)")
    return v + (np.cumsum(np.r_[0, d < -(U32 // 2)]) << 32)


def _scales(path, configs, S, a, g, m, warned) -> tuple[dict, str]:
    given = {"accel_counts_per_mps2": a, "gyro_counts_per_radps": g, "mag_counts_per_uT": m}
    out = {}
    if configs:
        cfg = configs[-1]
        out = {"accel_counts_per_mps2": [float(x) for x in cfg["accel_lsb"][:S]],
               "gyro_counts_per_radps": [float(x) for x in cfg["gyro_lsb"][:S]],
               "mag_counts_per_uT": [float(x) or DEFAULT_SCALES["mag_counts_per_uT"] for x in cfg["mag_lsb"][:S]]}
        note = "Scales from the log's stream_config."
    else:
        note = "Scales: " + ", ".join(f"{k} {'given' if given[k] is not None else 'MPU9250 default'}" for k in given) + "."
    assumed = []
    for k, v in given.items():
        if v is not None:
            vals = [float(x) for x in (v.split() if isinstance(v, str) else (v if isinstance(v, (list, tuple)) else [v]))]
            if len(vals) == 1:
                vals *= S
            if len(vals) != S or min(vals) <= 0:
                raise RecordingError(path, f"option {k}", f"expected 1 or {S} positive numbers, got {v!r}")
            out[k] = vals
        elif k not in out:
            out[k] = [DEFAULT_SCALES[k]] * S
            assumed.append(k)
    if assumed and not configs:
        _warn(warned, f"{path}: the log has no stream_config: {', '.join(assumed)} assumed to be the MPU9250 at "
                      "+-16 g / +-2000 deg/s / 0.15 uT (the scales bench.replay sends); give --accel-scale / "
                      "--gyro-scale / --mag-scale if the stream had others")
    return out, note

