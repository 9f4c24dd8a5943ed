"""Upload / download / verify round trip with the REAL twin process (build/twin/pyranav-twin over a pty):
the calibration is validated and stored by the firmware, survives a restart, and changes the navigation output."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from bench.boards.twin import TwinBoard, default_binary
from bench.replay import ReplayError, Session, replay
from bench.synth.calibration import calibration_session
from calibration import calfile, device
from calibration.session import solve
from protocols import calib_blob as cb

PYRANAV = [sys.executable, "-m", "pyranav"]


@pytest.fixture(scope="module")
def twin_binary():
    b = default_binary()
    assert b.exists(), f"{b} missing: `make -C firmware all` builds the twin (make test does)"
    return b


@pytest.fixture(scope="module")
def unit():
    cal = calibration_session(12, seed=61, unit_seed=62, rate_hz=200)
    doc = calfile.build_document(solve(cal))
    walk = calibration_session(4, seed=63, unit_seed=62, rate_hz=200, hold_s=4.0)
    return doc, device.doc_to_blob(doc), walk


def _run(storage, walk, blob=None):
    with TwinBoard(serial="pty", storage=str(storage)) as board:
        sess = Session.open(board, "serial")
        try:
            if blob is not None:
                device.upload(sess, blob)
            back = None
            try:
                back = device.download(sess, slot=device.SLOT_ACTIVE)
            except Exception as exc:  # noqa: BLE001 - no calibration yet is a valid answer here
                back = exc
            status = sess.get_status()
            nav = replay(sess, walk).capture.nav_log()
        finally:
            sess.close()
    return back, status, nav


def test_upload_survives_restart_and_changes_navigation(twin_binary, unit, tmp_path):
    doc, blob, walk = unit
    store = tmp_path / "twin-storage.bin"
    back0, st0, nav0 = _run(store, walk)
    assert st0["calib_id"] == 0
    assert "no calibration" in str(back0) or isinstance(back0, Exception)
    back1, st1, nav1 = _run(store, walk, blob)
    assert back1 == blob                                  # what the firmware holds is what we sent
    assert st1["calib_id"] == doc["calib_id"]
    # a new twin process on the same storage file: the calibration is still there and active
    back2, st2, nav2 = _run(store, walk)
    assert back2 == blob and st2["calib_id"] == doc["calib_id"]
    assert nav0.n_outputs == nav1.n_outputs == nav2.n_outputs > 100
    # the calibration changes the navigation output, and identically before/after the restart
    assert np.abs(nav1.quat - nav0.quat).max() > 1e-3
    np.testing.assert_array_equal(nav2.quat, nav1.quat)
    np.testing.assert_array_equal(nav2.pos, nav1.pos)


def test_firmware_refuses_a_corrupt_blob_and_keeps_the_old_one(twin_binary, unit, tmp_path):
    doc, blob, walk = unit
    store = tmp_path / "s.bin"
    bad = bytearray(blob)
    bad[40] ^= 0xFF                                     # inside sensor 0's record: trailing CRC now wrong
    with TwinBoard(serial="pty", storage=str(store)) as board:
        sess = Session.open(board, "serial")
        device.upload(sess, blob)
        with pytest.raises(ReplayError, match="calib_bad_crc"):
            device.upload(sess, bytes(bad))
        # values out of range with a correct CRC
        d = cb.unpack(blob)
        d["sensors"][0]["accel_matrix"][0] = 7.0
        with pytest.raises(ReplayError, match="calib_bad_value"):
            device.upload(sess, cb.pack(d))
        assert device.download(sess, slot=device.SLOT_ACTIVE) == blob
        assert sess.get_status()["calib_id"] == doc["calib_id"]
        sess.close()


def test_cli_upload_download_verify(twin_binary, unit, tmp_path):
    doc, blob, walk = unit
    cal = calfile.save(doc, tmp_path / "u.cal.json")
    store = tmp_path / "store.bin"
    up = subprocess.run(PYRANAV + ["calibrate", "upload", str(cal), "--board", "twin", "--storage", str(store),
                                   "--quiet"], capture_output=True, text=True, timeout=120)
    assert up.returncode == 0, up.stderr
    assert "read back identical" in up.stdout and f"{doc['calib_id']:#010x}" in up.stdout
    dl = subprocess.run(PYRANAV + ["calibrate", "download", "--board", "twin", "--storage", str(store), "-o",
                                   str(tmp_path / "dl.bin"), "--compare", str(cal)],
                        capture_output=True, text=True, timeout=120)
    assert dl.returncode == 0, dl.stderr
    assert f"matches {cal}" in dl.stdout
    assert (tmp_path / "dl.bin").read_bytes() == blob
    from bench.recording import save
    save(walk, tmp_path / "fresh.rec")
    # a fresh session of the same unit checks out against the file that is on the unit
    v = subprocess.run(PYRANAV + ["calibrate", "verify", str(cal), str(tmp_path / "fresh.rec")],
                       capture_output=True, text=True, timeout=120)
    assert v.returncode == 0 and "verify: PASS" in v.stdout, v.stdout + v.stderr
    # CAN has no calibration messages: a clear refusal
    c = subprocess.run(PYRANAV + ["calibrate", "upload", str(cal), "--can", "socketcand:127.0.0.1:1:can0"],
                       capture_output=True, text=True, timeout=60)
    assert c.returncode == 2 and "needs a serial link" in c.stderr
