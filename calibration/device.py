"""Calibration upload / download over the protocol (serial, or CAN through ISO-TP: bench.replay.CanChannel).

upload: calib_begin(total_len, crc32, slot) -> calib_chunk x N (48 bytes each, contiguous offsets) ->
calib_end(activate, force_unit) -> save(calib). The host refuses before sending what the unit would refuse
(`check_blob`, `check_for_unit`); the firmware checks again (transfer CRC, magic, version, size, CRC, value ranges,
matrix conditioning, calib_id = CRC of the content, sensor count, unit id) and NACKs with a named calib_* code,
raised here as bench.replay.ReplayError with its name. activate = 0 stages the blob: the save stores it in the
backup slot (the slot not in use) and the active calibration stays; status.saved_slot says which slot was written.
download: calib_read(slot, offset, len) until total_len bytes are in. Slots: 0 = A, 1 = B, 2 = the active
calibration (calib_read) / automatic (calib_begin: the slot the A/B scheme writes).
"""

from __future__ import annotations

import zlib
from typing import Any

import numpy as np

from calibration.errors import CalibrationError
from protocols import calib_blob as cb
from protocols import spec

SLOT_A, SLOT_B, SLOT_ACTIVE = 0, 1, 2
SLOT_AUTO = 2
SAVE_CALIB = 0x02
CHUNK = spec.CALIB_CHUNK_MAX
NO_SLOT = 0xFF


def check_blob(blob: dict, where: str = "calibration") -> None:
    """Raise CalibrationError naming the field when the blob would be refused by any unit (values, conditioning);
    the calib_id rule is calfile.check_calib_id's."""
    bad = cb.validate(blob)
    if bad is None:
        return
    v = np.asarray(blob["sensors"][bad.sensor][bad.field], float).round(6).tolist() if bad.sensor is not None \
        else blob.get(bad.field)
    raise CalibrationError(f"{where}: the firmware would refuse it ({bad}); values {v}")


def doc_to_blob(doc: dict, path: str = "calibration") -> bytes:
    """Pack a calibration document (calibration.calfile) into the firmware blob; raises CalibrationError naming
    the field when it would be refused (value, conditioning, calib_id not the CRC of the content)."""
    from calibration.calfile import blob_dict, check_calib_id
    blob = blob_dict(doc)
    check_blob(blob, path)
    check_calib_id(doc, path)
    data = cb.pack(blob)
    assert cb.unpack(data)["calib_id"] == int(doc["calib_id"])
    return data


def check_for_unit(data: bytes, status: dict, *, force_unit: bool = False, path: str = "calibration") -> None:
    """Raise CalibrationError when the unit (its get_status) would refuse this blob: sensor count, unit id."""
    b = cb.unpack(data, check=False)
    n_unit = int(status.get("n_sensors", 0))
    if n_unit and int(b["n_sensors"]) != n_unit:
        raise CalibrationError(f"{path}: the calibration has {b['n_sensors']} sensors, the unit has {n_unit}: "
                               "it belongs to another unit or misses sensors (calib_sensor_count)")
    uid = int(status.get("unit_id", 0))
    if not force_unit and int(b["unit_id"]) != uid:
        raise CalibrationError(f"{path}: the calibration is for unit id {b['unit_id']} ({b['unit_id']:#010x}), "
                               f"the unit reports {uid} (calib_wrong_unit); --force-unit uploads it anyway")


def upload(sess: Any, data: bytes, *, slot: int = SLOT_AUTO, activate: bool = True, save: bool = True,
           force_unit: bool = False, progress=None) -> dict:
    """Send the blob bytes to the board over a bench.replay.Session; raises bench.replay.ReplayError on NACK.
    Returns the board's status after the upload (calib_id, calib_slot, saved_slot, calib_origin ...)."""
    sess.command("calib_begin", total_len=len(data), crc32=zlib.crc32(data) & 0xFFFFFFFF, slot=slot)
    for off in range(0, len(data), CHUNK):
        part = data[off:off + CHUNK]
        sess.command("calib_chunk", offset=off, len=len(part), data=list(part) + [0] * (CHUNK - len(part)))
        if progress:
            progress(off + len(part), len(data))
    sess.command("calib_end", activate=1 if activate else 0, force_unit=1 if force_unit else 0)
    if save:
        sess.command("save", what=SAVE_CALIB)
    return sess.get_status()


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
