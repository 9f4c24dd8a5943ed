"""Guided capture of a static multi-pose session from a unit streaming IMU samples (LIVE mode)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from calibration.errors import CalibrationError
from calibration.guide import CaptureGuide
from calibration.static import StaticParams

STREAM_IMU, STREAM_MAG = 0x01, 0x02
MODE_LIVE = 1


def stream_config_from(n_sensors: int, rate_hz: float, accel_lsb: float, gyro_lsb: float,
                       mag_lsb: float = 0.0, mag_rate_hz: float = 0.0) -> dict:
    """A stream_config (the samples' scaling) given by the user: over CAN the unit cannot send its own."""
    return {"n_sensors": n_sensors, "geometry": 1, "sample_format": 0, "reserved": 0, "sample_rate": rate_hz,
            "mag_rate": mag_rate_hz, "alpha": float(np.arctan(1 / np.sqrt(2))), "accel_lsb": [accel_lsb] * 4,
            "gyro_lsb": [gyro_lsb] * 4, "mag_lsb": [mag_lsb] * 4, "calib_id": 0}


def capture(sess, out, *, min_poses: int = 12, hold_s: float = 3.0, init_s: float = 2.0, max_s: float = 900.0,
            printer=print, stream_config: dict | None = None, operator=None) -> Path:
    """Stream from the board over a bench.replay.Session, guide the operator, save the recording when sufficient.
    Over serial the unit's stream_config gives the scaling; over CAN (no stream_config mapping) pass
    `stream_config` (stream_config_from).

    `operator`: who moves a simulated unit (bench.unit.session.CaptureOperator): prime() before LIVE mode starts,
    start() once the samples stream, consumed(n, events, guide) after every `operator.block` samples the guide has
    seen (it turns the unit as the guide asks), stop(). The guide then sees fixed blocks and the recording ends
    with the last block it saw, so a lockstep session is the same every time."""
    from bench import recording as R
    from calibration.session import nominal_rotations
    if operator is not None:
        operator.prime()
    sess.command("set_mode", mode=MODE_LIVE)
    if getattr(sess, "link_kind", "serial") == "can":
        if stream_config is None:
            raise CalibrationError("over CAN the unit cannot send its stream_config (no CAN mapping): give the "
                                   "scaling with --accel-lsb, --gyro-lsb, --rate and --n-sensors, or use --port")
        sess.capture.stream_config = dict(stream_config)
    elif stream_config is not None:
        sess.capture.stream_config = dict(stream_config)
    else:
        sess.command("get_config")
    cfg = sess.capture.stream_config
    if cfg is None:
        raise CalibrationError("the board sent no stream_config: cannot interpret its samples")
    ns = int(cfg["n_sensors"])
    nominal = nominal_rotations({"geometry": {"mode": "array" if ns > 1 else "single",
                                              "alpha_deg": float(np.degrees(cfg["alpha"])) if ns > 1 else None}}, ns)
    guide = CaptureGuide(nominal, min_poses=min_poses, params=StaticParams(init_s=init_s, hold_s=hold_s))
    printer(f"capture: put the unit down and keep it still for {init_s:g} s, then turn it through "
            f"{min_poses}+ orientations, holding each {hold_s:g} s")
    sess.command("stream_start", streams=STREAM_IMU | STREAM_MAG)
    if operator is not None:
        operator.start()
    t_end = time.monotonic() + max_s
    used = 0
    step = int(getattr(operator, "block", 0) or 0)
    try:
        while not guide.done:
            if time.monotonic() > t_end:
                raise CalibrationError(f"capture stopped after {max_s:g} s without a sufficient session: "
                                       f"{len(guide.poses)} poses, missing {', '.join(guide.missing()) or '-'}")
            sess.poll(0.1 if not step else 0.02)
            imu = sess.capture.imu
            if len(imu) - used < max(10, step):
                if operator is not None:
                    operator.consumed(used, [], guide)      # a feeder error surfaces here
                continue
            end = used + step if step else len(imu)
            block = imu[used:end]
            used = end
            t = np.array([tu for _, tu, _ in block], float) * 1e-6
            acc = np.stack([np.asarray(f["accel"]).reshape(-1, 3)[:ns] for _, _, f in block]).astype(float)
            gyr = np.stack([np.asarray(f["gyro"]).reshape(-1, 3)[:ns] for _, _, f in block]).astype(float)
            events = guide.feed(t, acc, gyr)
            for ev in events:
                printer(f"[{ev.t:7.1f} s] {ev.kind}: {ev.text}")
            if operator is not None:
                operator.consumed(used, events, guide)
    finally:
        if operator is not None:
            try:
                operator.stop()
            finally:
                _stop_stream(sess)
        else:
            _stop_stream(sess)
    rec = sess.capture.to_recording(source="pyranav calibrate capture")
    if operator is not None:
        if used < rec.n_samples:
            rec = rec.head(used)     # the session is what the guide saw: the same every time in lockstep
        if hasattr(operator, "meta"):
            rec.meta["simulated_unit"] = operator.meta()
    uid = _unit_id(sess)
    if uid is not None:     # the calibration solved from it then carries this unit's id (upload checks it)
        rec.meta["unit_id"] = str(uid)
    return R.save(rec, out)


def _stop_stream(sess) -> None:
    try:
        sess.command("stream_stop")
    except Exception:  # noqa: BLE001 - the board may be gone; the data we have is still saved below
        pass


def _unit_id(sess):
    """The unit's id from its status (serial), or None when it cannot say (CAN: no status mapping)."""
    from bench.boards.base import BoardError
    if getattr(sess, "link_kind", "serial") == "can":
        return None
    try:
        return int(sess.get_status()["unit_id"])
    except (BoardError, KeyError):
        return None
