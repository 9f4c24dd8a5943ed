"""Calibration upload / download over the protocol (serial; the CAN mapping carries no calibration messages).

upload: calib_begin(total_len, crc32, slot) -> calib_chunk x N (48 bytes each, contiguous offsets) ->
calib_end(activate) -> save(calib); the firmware validates (magic, schema version, size, CRC, value ranges) and NACKs
with a calib_* error code, which is raised here with its name. download: calib_read(slot, offset, len) until
total_len bytes are in. Slots: 0 = A, 1 = B, 2 = the active calibration (firmware app.h APP_CALIB_*).
"""

from __future__ import annotations

import zlib
from typing import Any

import numpy as np

from calibration.errors import CalibrationError
from protocols import calib_blob as cb
from protocols import spec

SLOT_A, SLOT_B, SLOT_ACTIVE = 0, 1, 2
SAVE_CALIB = 0x02
CHUNK = spec.CALIB_CHUNK_MAX


def doc_to_blob(doc: dict) -> bytes:
    """Pack a calibration document (calibration.calfile) into the firmware blob; raises if the blob is invalid."""
    from calibration.calfile import blob_fields
    f = blob_fields(doc)
    n = len(f["sensors"])
    if n > spec.MAX_SENSORS:
        raise CalibrationError(f"the blob holds at most {spec.MAX_SENSORS} sensors, the file has {n}")
    blob = cb.identity(n_sensors=n, unit_id=f["unit_id"], calib_id=f["calib_id"])
    for i, s in enumerate(f["sensors"]):
        for k, v in s.items():
            blob["sensors"][i][k] = np.asarray(v, np.float32)
    code = cb.validate(blob)
    if code:
        bad = []
        for i, s in enumerate(blob["sensors"][:n]):
            for k, v in s.items():
                lo, hi = cb._RANGES[k]
                a = np.asarray(v, float)
                if np.any(a < lo) or np.any(a > hi) or not np.all(np.isfinite(a)):
                    bad.append(f"sensor {i} {k} = {np.round(a, 5).tolist()} outside [{lo}, {hi}]")
        raise CalibrationError(f"calibration does not fit the firmware blob ({spec.ERROR_NAMES[code]}): "
                               + "; ".join(bad[:4]))
    return cb.pack(blob)


def upload(sess: Any, data: bytes, *, slot: int = SLOT_A, activate: bool = True, save: bool = True,
           progress=None) -> None:
    """Send the blob bytes to the board over a bench.replay.Session; raises bench.replay.ReplayError on NACK."""
    sess.command("calib_begin", total_len=len(data), crc32=zlib.crc32(data) & 0xFFFFFFFF, slot=slot)
    for off in range(0, len(data), CHUNK):
        part = data[off:off + CHUNK]
        sess.command("calib_chunk", offset=off, len=len(part), data=list(part) + [0] * (CHUNK - len(part)))
        if progress:
            progress(off + len(part), len(data))
    sess.command("calib_end", activate=1 if activate else 0)
    if save:
        sess.command("save", what=SAVE_CALIB)


def download(sess: Any, *, slot: int = SLOT_ACTIVE) -> bytes:
    out = bytearray()
    total = None
    while total is None or len(out) < total:
        n0 = len(sess.capture.calib_data)
        sess.command("calib_read", slot=slot, offset=len(out), len=CHUNK)
        replies = sess.capture.calib_data[n0:]
        if not replies:
            raise CalibrationError("calib_read acknowledged without calib_data")
        r = replies[-1]
        total = int(r["total_len"])
        if total == 0:
            raise CalibrationError(f"the board holds no calibration in slot {slot}")
        if int(r["offset"]) != len(out):
            raise CalibrationError(f"calib_data offset {r['offset']} != requested {len(out)}")
        n = int(r["len"])
        if n == 0:
            raise CalibrationError("calib_data returned no bytes before the end of the blob")
        out += bytes(int(x) & 0xFF for x in list(r["data"])[:n])
    return bytes(out[:total])


def compare_blob(a: bytes, b: bytes) -> list[str]:
    """Differences between two blobs (field names), [] when identical."""
    if a == b:
        return []
    ua, ub = cb.unpack(a, check=False), cb.unpack(b, check=False)
    diffs = []
    for k in cb.HEADER_FIELDS:
        if ua[k] != ub[k]:
            diffs.append(f"{k}: {ua[k]} != {ub[k]}")
    for i, (sa, sb) in enumerate(zip(ua["sensors"], ub["sensors"])):
        for k in sa:
            if not np.array_equal(np.asarray(sa[k]), np.asarray(sb[k])):
                diffs.append(f"sensor {i} {k}")
    return diffs or ["bytes differ (CRC)"]
