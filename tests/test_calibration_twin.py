"""Upload / download / verify round trip with the REAL twin process (build/twin/pyranav-twin over a pty, and over
CAN alone through ISO-TP):
the calibration is validated and stored by the firmware, survives a restart, and changes the navigation output; a
calibration built from the synthetic truth, and the solved one, bring the twin's tilt in the still poses of a fresh
session of the same unit to the sensor-noise floor (< 1.5 mrad), where the uncalibrated unit is 4-160 mrad off, and
the twin agrees with the Python reference given the same calibrated inputs (the blob convention is the reference's).

Session artefacts the accuracy test removes on purpose (measured, docs/calibration.md "Navigation check"): the
alignment lasts until the detector sees motion, and the walking-tuned threshold (detector_gamma 30000) sees the slow
raised-cosine start of the first turn only 0.235 s late, after 24 mrad of tilt: init_max_s = 5 s ends it in the
first still pose. The same threshold keeps stance (ZUPT) on the slow start and end of every turn, which costs 2-19
mrad of tilt after the turns with IDEAL sensors: detector_gamma = 300 brings that floor to 0.15-1 mrad."""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest

from bench.boards.twin import TwinBoard
from bench.replay import ReplayError, Session, replay
from bench.synth.calibration import calibration_session
from calibration import calfile, device
from calibration.session import solve
from protocols import calib_blob as cb
from reference import geometry as geo
from reference import pipeline
from reference.config import defaults
from scipy.spatial.transform import Rotation

PYRANAV = [sys.executable, "-m", "pyranav"]
UNIT = calfile.unit_id_u32("synth-unit")    # the synthetic sessions' unit: the twin runs as that unit


@pytest.fixture(scope="module")
def unit():
    cal = calibration_session(12, seed=61, unit_seed=62, rate_hz=200)
    doc = calfile.build_document(solve(cal))
    assert doc["unit_id_u32"] == UNIT
    walk = calibration_session(4, seed=63, unit_seed=62, rate_hz=200, hold_s=4.0)
    return doc, device.doc_to_blob(doc), walk


def _run(storage, walk, blob=None, *, geometry="triad", params=None):
    with TwinBoard(serial="pty", storage=str(storage), unit_id=UNIT) as board:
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
            nav = replay(sess, walk, geometry=geometry, params=params).capture.nav_log()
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
    with TwinBoard(serial="pty", storage=str(store), unit_id=UNIT) as board:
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


def _cli(*args, timeout=180):
    return subprocess.run(PYRANAV + ["calibrate", *map(str, args)], capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def cli(capsys):
    """The same command line run in this process (pyranav.cli.main): no interpreter start-up per call, so the
    many refusal cases cost seconds; test_cli_upload_download_verify covers the real `python -m pyranav`."""
    from pyranav.cli import main

    def run(*args, timeout=None):
        capsys.readouterr()
        rc = main(["calibrate", *map(str, args)])
        out = capsys.readouterr()
        return subprocess.CompletedProcess(args, rc, out.out, out.err)
    return run


def test_cli_upload_download_verify(twin_binary, unit, tmp_path):
    doc, blob, walk = unit
    cal = calfile.save(doc, tmp_path / "u.cal.json")
    store = tmp_path / "store.bin"
    twin = ["--board", "twin", "--storage", store, "--unit-number", UNIT]
    up = _cli("upload", cal, *twin, "--quiet", "--json", tmp_path / "up.json")
    assert up.returncode == 0, up.stderr
    assert "read back identical" in up.stdout and f"{doc['calib_id']:#010x}" in up.stdout
    assert "stored in slot A" in up.stdout and "active" in up.stdout
    upj = json.loads((tmp_path / "up.json").read_text())
    assert upj["saved_slot"] == "A" and upj["unit"]["calib_slot"] == 0 and upj["unit"]["calib_id"] == doc["calib_id"]
    dl = _cli("download", *twin, "-o", tmp_path / "dl.bin", "--compare", cal)
    assert dl.returncode == 0, dl.stderr
    assert f"matches {cal}" in dl.stdout
    assert (tmp_path / "dl.bin").read_bytes() == blob
    from bench.recording import save
    save(walk, tmp_path / "fresh.rec")
    # a fresh session of the same unit checks out against the file that is on the unit (gyro included)
    v = _cli("verify", cal, tmp_path / "fresh.rec")
    assert v.returncode == 0 and "verify: PASS" in v.stdout, v.stdout + v.stderr
    assert v.stdout.count(" gyro: ") == 4 and "turn residual" in v.stdout
    # the same round trip over CAN alone (ISO-TP), into a unit with no serial link opened at all
    with TwinBoard(serial=None, can=True, storage=str(tmp_path / "can_store.bin"), unit_id=UNIT) as board:
        r = board.can_spec.resolved()
        can = ["--can", f"socketcand:{r['channel']},host={r['host']},port={r['port']}", "--unit-number", UNIT]
        c = _cli("upload", cal, *can, "--quiet", "--json", tmp_path / "can_up.json")
        assert c.returncode == 0, c.stderr
        cj = json.loads((tmp_path / "can_up.json").read_text())
        assert cj["saved_slot"] == "A" and cj["unit"]["calib_id"] == doc["calib_id"]
        assert cj["read_back_identical"]
        # the same bus named with python-can's own options, and with a python-can config file section
        pycan = ["-i", "socketcand", "-c", r["channel"], "--bus-kwargs", f"host={r['host']}", f"port={r['port']}"]
        d = _cli("download", *pycan, "--unit-number", UNIT, "-o", tmp_path / "can_dl.bin", "--compare", cal,
                 "--json", "-")
        assert d.returncode == 0, d.stderr
        assert (tmp_path / "can_dl.bin").read_bytes() == blob
        dj = json.loads(d.stdout)   # --json -: the result alone on stdout, the human lines on stderr
        assert dj["matches"] is True and dj["bytes"] == len(blob) and dj["calib_id"] == doc["calib_id"]
        assert dj["sha256"] == hashlib.sha256(blob).hexdigest() and f"matches {cal}" in d.stderr
        ini = tmp_path / "can.ini"
        ini.write_text(f"[bench]\ninterface = socketcand\nchannel = {r['channel']}\nhost = {r['host']}\n"
                       f"port = {r['port']}\n")
        d2 = _cli("download", "--can-config", f"{ini}#bench", "--unit-number", UNIT, "-o", tmp_path / "can_dl2.bin")
        assert d2.returncode == 0, d2.stderr
        assert (tmp_path / "can_dl2.bin").read_bytes() == blob
        # one bus, two names: refused before anything is opened
        both = _cli("download", *can, "-i", "socketcand", "-o", tmp_path / "x.bin")
        assert both.returncode == 2 and "both name the bus" in both.stderr and "Traceback" not in both.stderr
        assert board.is_alive() and board.serial_spec is None


def _edited(doc, path, edit, reid=True):
    """A copy of the document changed by edit(doc); with reid its calib_id is made consistent again (so only the
    edited value is wrong)."""
    d = copy.deepcopy(doc)
    edit(d)
    if reid:
        d["calib_id"] = calfile.calib_id(d)
    path.write_text(json.dumps(d))
    return path


def _nothing_stored(store) -> bool:
    return not store.exists() or set(store.read_bytes()) <= {0xFF}


def test_cli_refuses_before_sending(twin_binary, unit, tmp_path, cli):
    """Every calibration the unit would refuse is refused by the CLI before a byte is sent (exit 2, the field
    named); the storage file stays erased."""
    doc, blob, walk = unit
    store = tmp_path / "store.bin"
    twin = ["--board", "twin", "--storage", store, "--unit-number", UNIT]

    def zero_gyro(d):
        d["sensors"][1]["gyro"]["matrix"] = np.zeros((3, 3)).tolist()

    def flat_accel(d):
        d["sensors"][2]["accel"]["matrix"] = np.diag([1.0, 1.0, 1e-3]) @ np.asarray(d["sensors"][2]["accel"]["matrix"])
        d["sensors"][2]["accel"]["matrix"] = d["sensors"][2]["accel"]["matrix"].tolist()

    def three(d):
        d["sensors"] = d["sensors"][:3]

    def nan_bias(d):
        d["sensors"][0]["gyro"]["bias"]["value"] = [float("nan"), 0.0, 0.0]

    cases = [(zero_gyro, True, "calib_singular: sensor 1 gyro_matrix"),
             (flat_accel, True, "calib_singular: sensor 2 accel_matrix"),
             (three, True, "3 sensors, the unit has 4"),
             (lambda d: d.__setitem__("calib_id", d["calib_id"] ^ 0x10), False, "is not the CRC-32"),
             (lambda d: d["sensors"][0]["accel"]["bias"]["value"].__setitem__(0, 1.0), False, "is not the CRC-32")]
    for i, (edit, reid, needle) in enumerate(cases):
        f = _edited(doc, tmp_path / f"bad{i}.cal.json", edit, reid)
        r = cli("upload", f, *twin, "--quiet")
        assert r.returncode == 2 and needle in r.stderr, (needle, r.stdout, r.stderr)
        assert "Traceback" not in r.stderr
        assert _nothing_stored(store), needle
    f = _edited(doc, tmp_path / "nan.cal.json", nan_bias, reid=False)
    r = cli("upload", f, *twin)
    assert r.returncode == 2 and "gyro.bias.value: values must be finite" in r.stderr
    # another unit: refused unless --force-unit
    r = cli("upload", calfile.save(doc, tmp_path / "u.cal.json"), "--board", "twin", "--storage", store,
             "--unit-number", 12345, "--quiet")
    assert r.returncode == 2 and "the unit reports 12345" in r.stderr and "--force-unit" in r.stderr
    assert _nothing_stored(store)
    r = cli("upload", tmp_path / "u.cal.json", "--board", "twin", "--storage", store, "--unit-number", 12345,
             "--quiet", "--force-unit")
    assert r.returncode == 0, r.stderr
    # ids that do not fit the protocol's u32: a named error, not struct.error
    r = cli("upload", tmp_path / "u.cal.json", "--board", "twin", "--unit-number", 2 ** 40)
    assert r.returncode == 2 and "--unit-number" in r.stderr and "Traceback" not in r.stderr
    f = _edited(doc, tmp_path / "huge.cal.json", lambda d: d.__setitem__("unit_id_u32", 2 ** 40), reid=False)
    r = cli("upload", f, *twin)
    assert r.returncode == 2 and "unit_id_u32" in r.stderr and "Traceback" not in r.stderr


def test_cli_no_activate_stores_the_backup(twin_binary, unit, tmp_path, cli):
    doc, blob, walk = unit
    store = tmp_path / "store.bin"
    twin = ["--board", "twin", "--storage", store, "--unit-number", UNIT]
    a = calfile.save(doc, tmp_path / "a.cal.json")
    b = _edited(doc, tmp_path / "b.cal.json", lambda d: d["sensors"][0]["accel"]["bias"]["value"].__setitem__(
        0, d["sensors"][0]["accel"]["bias"]["value"][0] + 1.0))
    assert cli("upload", a, *twin, "--quiet").returncode == 0
    r = cli("upload", b, *twin, "--quiet", "--no-activate")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "stored in slot B" in r.stdout and "not active" in r.stdout and "slot A" in r.stdout
    for slot, f in (("2", a), ("0", a), ("1", b)):             # active, A, B
        dl = cli("download", *twin, "--slot", slot, "-o", tmp_path / f"s{slot}.bin", "--compare", f)
        assert dl.returncode == 0 and f"matches {f}" in dl.stdout, (slot, dl.stdout, dl.stderr)
    r = cli("upload", a, *twin, "--slot", "B", "--quiet")     # B is not in use: allowed
    assert r.returncode == 0 and "stored in slot B" in r.stdout, r.stderr
    r = cli("upload", a, *twin, "--slot", "B", "--quiet")     # now B holds the record in use
    assert r.returncode == 1 and "calib_slot_in_use" in r.stderr, r.stdout + r.stderr
    r = cli("upload", a, *twin, "--no-activate", "--no-save")
    assert r.returncode == 2 and "would change nothing" in r.stderr


def test_cli_verify_catches_bad_gyro_and_missing_sensors(twin_binary, unit, tmp_path, cli):
    doc, blob, walk = unit
    from bench.recording import save
    save(walk, tmp_path / "fresh.rec")

    def scale(d):
        d["sensors"][2]["gyro"]["matrix"] = (np.asarray(d["sensors"][2]["gyro"]["matrix"]) * 1.02).tolist()

    def zero(d):
        d["sensors"][0]["gyro"]["matrix"] = np.zeros((3, 3)).tolist()

    for name, edit, needle in (("scale", scale, "s2 gyro"), ("zero", zero, "s0 gyro"),
                               ("three", lambda d: d.__setitem__("sensors", d["sensors"][:3]), "sensors")):
        f = _edited(doc, tmp_path / f"{name}.cal.json", edit)
        v = cli("verify", f, tmp_path / "fresh.rec", "--json", tmp_path / f"{name}.json")
        assert v.returncode == 1 and "verify: FAIL" in v.stdout and needle in v.stdout.splitlines()[-1], v.stdout
        res = json.loads((tmp_path / f"{name}.json").read_text())
        assert res["pass"] is False and res["limits"]["gyro_turn_mrad"] == 5.0
    res = json.loads((tmp_path / "scale.json").read_text())
    g = res["sensors"][2]["gyro"]
    # measured: good calibration 0.5-0.7 mrad per turn, best-fit scale within 0.03 %; x1.02 -> ~43 mrad, -1.97 %
    assert g["turn_rms_mrad"] > 20 and abs(g["scale_error_pct"] + 1.96) < 0.2 and g["scale_limit_pct"] == 0.3
    assert all(res["sensors"][j]["gyro"]["turn_rms_mrad"] < 2.0 for j in (0, 1, 3))
    assert json.loads((tmp_path / "three.json").read_text())["coverage"]["uncalibrated"] == ["s3"]
    v = cli("verify", tmp_path / "zero.cal.json", tmp_path / "fresh.rec", "--accel-only")
    assert v.returncode == 0 and "gyroscopes NOT checked" in v.stdout


# Alignment inside the first still pose, and a detector that ends stance as soon as a turn starts (module docstring).
NAV_CHECK = {"init_max_s": 5.0, "detector_gamma": 300.0}


def _truth_blob(rec) -> bytes:
    """The blob of the TRUE errors of the synthetic unit: a = M R^T f + b  ->  R M^-1 (a - b), q_sb = R (the same
    for the gyro, and the magnetometer with its hard iron as b)."""
    tr = rec.meta["calibration_truth"]["sensors"]
    b = cb.identity(n_sensors=len(tr), unit_id=UNIT)
    for i, s in enumerate(tr):
        d = b["sensors"][i]
        d["accel_bias"] = np.asarray(s["accel_bias_mps2"], np.float32)
        d["accel_matrix"] = np.linalg.inv(np.asarray(s["accel_M"])).ravel().astype(np.float32)
        d["gyro_bias"] = np.asarray(s["gyro_bias_radps"], np.float32)
        d["gyro_matrix"] = np.linalg.inv(np.asarray(s["gyro_M"])).ravel().astype(np.float32)
        d["mag_hard_iron"] = np.asarray(s["mag_hard_uT"], np.float32)
        d["mag_soft_iron"] = np.linalg.inv(np.asarray(s["mag_M"])).ravel().astype(np.float32)
        x, y, z, w = Rotation.from_matrix(np.asarray(s["mount_R"])).as_quat()
        d["q_sb"] = np.array([w, x, y, z], np.float32)
        d["lever_arm"] = np.asarray(rec.meta["geometry"]["lever_arms_m"][i], np.float32)
    assert cb.validate(b) is None
    return cb.pack(b)


def _solver_frame(doc, rec) -> np.ndarray:
    """D: truth body frame -> the solver's body frame (the unobservable common rotation, fixed by the solver's
    convention 'mean mounting error zero'); per sensor R_solved = D R_true(calibrated frame)."""
    tr = rec.meta["calibration_truth"]["sensors"]
    d = []
    for s, t in zip(doc["sensors"], tr):
        w, x, y, z = s["mounting"]["q_sb"]
        d.append((Rotation.from_quat([x, y, z, w]) * Rotation.from_matrix(np.asarray(t["est"]["mount_R"])).inv())
                 .as_rotvec())
    d = np.array(d)
    # the solver gets the RELATIVE mountings right: one common rotation explains all four to < 0.5 mrad
    assert np.abs(d - d.mean(axis=0)).max() < 0.5e-3, d
    return Rotation.from_rotvec(d.mean(axis=0)).as_matrix()


def _pose_tilt(rec, t_s, quat, D=np.eye(3)) -> np.ndarray:
    """Mean tilt error (mrad) over the last second of each still pose, against the truth seen in frame D."""
    tr = rec.truth
    idx = np.searchsorted(tr.t_us, np.rint(np.asarray(t_s) * 1e6).astype(np.int64)).clip(0, len(tr.t_us) - 1)
    up_true = Rotation.from_quat(tr.q[idx][:, [1, 2, 3, 0]]).inv().apply([0.0, 0.0, 1.0]) @ D.T
    up_est = Rotation.from_quat(np.asarray(quat)[:, [1, 2, 3, 0]]).inv().apply([0.0, 0.0, 1.0])
    ang = np.arccos(np.clip(np.sum(up_true * up_est, axis=1), -1.0, 1.0)) * 1e3
    out = []
    for a, b in rec.meta["calibration_truth"]["poses_s"]:
        sel = (t_s > b - 1.0) & (t_s <= b - 0.05)
        assert sel.sum() > 10, (a, b)
        out.append(ang[sel].mean())
    return np.array(out)


def _twin_tilt(tmp_path, walk, blob, geometry, D=np.eye(3)):
    _, _, nav = _run(tmp_path / f"nav-{geometry}.bin", walk, blob, geometry=geometry, params=NAV_CHECK)
    (tmp_path / f"nav-{geometry}.bin").unlink(missing_ok=True)
    return _pose_tilt(walk, walk.t_us[nav.sample_seq] * 1e-6, nav.quat, D), nav


def test_calibration_levels_the_twin_in_still_poses(twin_binary, unit, tmp_path):
    doc, solved, walk = unit
    truth = _truth_blob(walk)
    D = _solver_frame(doc, walk)
    for geometry in ("triad", "paper"):
        raw, nav0 = _twin_tilt(tmp_path, walk, None, geometry)
        tru, nav1 = _twin_tilt(tmp_path, walk, truth, geometry)
        sol, nav2 = _twin_tilt(tmp_path, walk, solved, geometry, D)
        msg = f"{geometry}: tilt mrad per pose uncalibrated {raw.round(2)}, truth {tru.round(2)}, solved {sol.round(2)}"
        # measured (triad / paper): uncalibrated 4.6-42 / 48-159, truth 0.09-0.93 / 0.14-0.69,
        # solved (in its own body frame) 0.14-0.73 / 0.11-0.65
        assert tru.max() < 1.5 and sol.max() < 1.5, msg
        assert raw.min() > 3.0 and raw.mean() > 10.0 * tru.mean() and raw.mean() > 10.0 * sol.mean(), msg
        assert nav0.n_outputs == nav1.n_outputs > 400
        if geometry == "triad":
            # the unit turns about the array centre, which stays at the origin: measured end |p| 0.95 m
            # uncalibrated, 3.2 mm truth, 2.5 mm solved
            end = [float(np.linalg.norm(n.pos[-1])) for n in (nav0, nav1, nav2)]
            assert end[1] < 0.02 and end[2] < 0.02 and end[0] > 10.0 * max(end[1], end[2]), end
    # the solver's body frame is the mean-mounting frame: against the truth's own body frame the same solved
    # navigation shows that common rotation (21 mrad here), not a navigation error
    sol_truth_frame, _ = _twin_tilt(tmp_path, walk, solved, "triad")
    assert sol_truth_frame.min() > 5.0


def test_twin_and_reference_agree_on_calibrated_inputs(twin_binary, unit, tmp_path):
    """The firmware applies the blob exactly as the reference is fed: SI = M (raw/lsb - b) in the sensor frame, the
    mounting R_sb = q_sb as the sensor -> body rotation of the design (reference geometry C)."""
    _, _, walk = unit
    tru, nav = _twin_tilt(tmp_path, walk, _truth_blob(walk), "triad")
    sm, tr = walk.meta["sensors"], walk.meta["calibration_truth"]["sensors"]
    acc = walk.accel / np.array([s["accel_counts_per_mps2"] for s in sm])[None, :, None]
    gyr = walk.gyro / np.array([s["gyro_counts_per_radps"] for s in sm])[None, :, None]
    mag = walk.mag / np.array([s["mag_counts_per_uT"] for s in sm])[None, :, None]
    for i, s in enumerate(tr):
        acc[:, i] = (acc[:, i] - s["accel_bias_mps2"]) @ np.linalg.inv(np.asarray(s["accel_M"])).T
        gyr[:, i] = (gyr[:, i] - s["gyro_bias_radps"]) @ np.linalg.inv(np.asarray(s["gyro_M"])).T
        mag[:, i] = (mag[:, i] - s["mag_hard_uT"]) @ np.linalg.inv(np.asarray(s["mag_M"])).T
    g = dataclasses.replace(geo.pyramid(), C=np.array([s["mount_R"] for s in tr]),
                            r=np.asarray(walk.meta["geometry"]["lever_arms_m"]))
    t = walk.t_us * 1e-6
    res = pipeline.run(t, gyr, acc, mag, mag_t=walk.mag_t_us * 1e-6, geometry=g, cfg=defaults().replace(**NAV_CHECK), mode="triad")
    ref = _pose_tilt(walk, t, res.q)
    np.testing.assert_allclose(tru, ref, atol=0.05, err_msg=f"twin {tru.round(3)} vs reference {ref.round(3)} mrad")
    # and the same attitude (heading from the calibrated magnetometer included) sample by sample (float32 firmware
    # vs float64 reference)
    aligned = walk.t_us[nav.sample_seq] > NAV_CHECK["init_max_s"] * 1e6 + 50_000
    dq = np.abs(np.sum(res.q[nav.sample_seq[aligned]] * nav.quat[aligned], axis=1))
    err = np.arccos(np.clip(dq, -1.0, 1.0)) * 2e3
    assert aligned.sum() > 3000 and err.max() < 1.0, f"twin vs reference attitude up to {err.max():.3f} mrad"


def test_capture_records_the_units_id(twin_binary):
    """A session captured from a unit carries its id, so the calibration solved from it matches that unit on
    upload without --force-unit (the twin has no sensors to capture from: the id query itself is tested)."""
    from calibration.capture import _unit_id
    with TwinBoard(serial="pty", unit_id=4000000001) as board:
        sess = Session.open(board, "serial")
        try:
            assert _unit_id(sess) == 4000000001
        finally:
            sess.close()
    assert calfile.unit_id_u32(str(4000000001)) == 4000000001
