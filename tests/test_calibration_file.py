"""Calibration file (schema, validation, blob), CLI solve on a raw-ADC CSV, verify, report, capture guide."""

from __future__ import annotations

import copy
import json
import subprocess
import sys

import numpy as np
import pytest

from bench.recording import save as save_rec
from bench.synth.calibration import calibration_session
from calibration import calfile, device
from calibration.errors import CalibrationError
from calibration.guide import CaptureGuide
from calibration.session import SolveOptions, nominal_rotations, solve
from protocols import calib_blob as cb

PYRANAV = [sys.executable, "-m", "pyranav"]


@pytest.fixture(scope="module")
def solved():
    rec = calibration_session(14, seed=31, unit_seed=77, rate_hz=250)
    res = solve(rec, SolveOptions())
    return rec, res, calfile.build_document(res, software="test")


def test_document_has_the_schema_fields_and_round_trips(solved, tmp_path):
    rec, res, doc = solved
    assert doc["schema"] == "pyranav-calibration" and doc["schema_version"] == 1
    assert doc["unit_id"] == "synth-unit" and doc["sensor_ids"] == ["s0", "s1", "s2", "s3"]
    assert doc["temperature_C"] == pytest.approx(25.0)
    assert doc["model"]["accel"] == "imutk"
    s = doc["sensors"][0]
    for k in ("bias", "scale", "misalignment"):
        assert len(s["accel"][k]["value"]) == 3 and len(s["accel"][k]["sigma"]) == 3
        assert all(v > 0 for v in s["accel"][k]["sigma"])
    assert s["accel"]["bias"]["unit"] == "counts" and s["accel"]["misalignment"]["unit"] == "rad"
    assert s["accel"]["residuals"]["after_rms_mps2"] < s["accel"]["residuals"]["before_rms_mps2"] / 50
    assert len(s["accel"]["residuals"]["per_pose_after_mps2"]) == 14
    assert s["noise"]["accel"]["white_density_unit"] == "m/s^2/sqrt(Hz)"
    assert "per-sample sigma = N*sqrt(rate_hz)" in s["noise"]["accel"]["convention"]
    assert s["mounting"]["measured"] and len(s["mounting"]["q_sb"]) == 4
    assert "mean of the sensors' mounting errors zero" in doc["frame"]
    p = calfile.save(doc, tmp_path / "u.cal.json")
    back = calfile.load(p)
    assert back == json.loads(json.dumps(doc))
    assert calfile.calib_id(back) == doc["calib_id"]
    assert not list(tmp_path.glob("*.tmp"))


def test_validation_names_the_offending_key(solved, tmp_path):
    _, _, doc = solved
    bad = copy.deepcopy(doc)
    bad["sensors"][2]["accel"]["matrix"] = [[1, 0], [0, 1]]
    with pytest.raises(CalibrationError, match=r"sensors\[2\]\.accel\.matrix: expected shape \(3, 3\)"):
        calfile.validate(bad, "x.json")
    bad = copy.deepcopy(doc)
    bad["schema_version"] = 99
    with pytest.raises(CalibrationError, match="schema_version: this pyranav reads version 1, got 99"):
        calfile.validate(bad)
    bad = copy.deepcopy(doc)
    del bad["sensors"][0]["mounting"]
    with pytest.raises(CalibrationError, match=r"sensors\[0\]\.mounting: missing"):
        calfile.validate(bad)
    bad = copy.deepcopy(doc)
    bad["sensors"][1]["mounting"]["R_sb"] = (2 * np.eye(3)).tolist()
    with pytest.raises(CalibrationError, match="not a rotation"):
        calfile.validate(bad)
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="broken.json: not a JSON calibration file"):
        calfile.load(tmp_path / "broken.json")


def test_blob_carries_the_calibration_in_raw_si_units(solved):
    rec, res, doc = solved
    data = device.doc_to_blob(doc)
    assert len(data) == cb.BLOB_LEN
    blob = cb.unpack(data)
    assert blob["n_sensors"] == 4 and blob["calib_id"] == doc["calib_id"]
    for j, s in enumerate(doc["sensors"]):
        b = blob["sensors"][j]
        ca = s["scales_declared"]["accel_counts_per_mps2"]
        # the firmware computes M (raw/lsb - b): the same as the file's C (raw - b_counts)
        raw = np.array([1234.0, -5678.0, 4321.0])
        want = np.asarray(s["accel"]["matrix"]) @ (raw - np.asarray(s["accel"]["bias"]["value"]))
        got = b["accel_matrix"].reshape(3, 3).astype(float) @ (raw / ca - b["accel_bias"].astype(float))
        np.testing.assert_allclose(got, want, rtol=2e-6, atol=1e-5)
        np.testing.assert_allclose(b["q_sb"], s["mounting"]["q_sb"], atol=1e-7)
        assert b["noise"][0] > 0 and b["noise"][1] > 0
    # a calibration that the firmware would refuse is refused before upload
    bad = copy.deepcopy(doc)
    bad["sensors"][0]["accel"]["bias"]["value"] = [1e6, 0, 0]
    with pytest.raises(CalibrationError, match="sensor 0 accel_bias"):
        device.doc_to_blob(bad)


def _raw_adc_csv(path, seed=5):
    """A four-sensor session as a plain CSV of raw ADC counts at 100 Hz: unknown scales of hundreds of counts per
    m/s^2, offsets near mid-scale (32768), no scale line."""
    rec = calibration_session(16, seed=seed, rate_hz=100, hold_s=4.0)
    si = rec.si()
    rng = np.random.default_rng(seed)
    S = rec.n_sensors
    a_sc = rng.uniform(200, 600, (S, 3))
    a_off = 32768 + rng.uniform(-400, 400, (S, 3))
    g_sc = rng.uniform(800, 1600, (S, 3))
    g_off = 32768 + rng.uniform(-300, 300, (S, 3))
    acc = np.rint(si.accel * a_sc + a_off)
    gyr = np.rint(si.gyro * g_sc + g_off)
    cols = ["t_s"] + [f"{q}{a}{s}" for s in range(S) for q in "ag" for a in "xyz"]
    data = np.concatenate([si.t[:, None]] + [np.c_[acc[:, s], gyr[:, s]] for s in range(S)], axis=1)
    with open(path, "w") as fh:
        fh.write(",".join(cols) + "\n")
        for row in data:
            fh.write(f"{row[0]:.5f}," + ",".join(str(int(v)) for v in row[1:]) + "\n")
    return rec, a_sc, a_off, g_sc


def test_cli_solve_on_a_raw_adc_csv_of_unknown_scale(tmp_path):
    rec, a_sc, a_off, g_sc = _raw_adc_csv(tmp_path / "adc.csv")
    out = tmp_path / "adc.cal.json"
    r = subprocess.run(PYRANAV + ["calibrate", "solve", str(tmp_path / "adc.csv"), "-o", str(out), "--quiet",
                                  "--json", str(tmp_path / "sum.json")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    doc = calfile.load(out)
    assert doc["session"]["n_poses"] == 16 and doc["session"]["rate_hz"] == pytest.approx(100.0)
    tr = rec.meta["calibration_truth"]["sensors"]
    for j, s in enumerate(doc["sensors"]):
        # truth: raw_adc -> sensor frame = Ma^-1 ((raw - off)/sc - b_a): compare the gravity-relevant part
        Ma = np.array(tr[j]["accel_M"])
        Ct = np.linalg.inv(Ma) @ np.diag(1 / a_sc[j])
        bt = a_off[j] + a_sc[j] * np.array(tr[j]["accel_bias_mps2"])
        C = np.asarray(s["accel"]["matrix"])
        np.testing.assert_allclose(C.T @ C, Ct.T @ Ct, atol=5e-4 * np.diag(Ct.T @ Ct).mean())
        np.testing.assert_allclose(s["accel"]["bias"]["value"], bt, atol=0.002 * a_sc[j].max())
        assert s["accel"]["residuals"]["after_rms_mps2"] < 1e-3 * 9.80665
        # gyro scale found without a declared scale (within 0.5 %)
        G = np.asarray(s["gyro"]["matrix"])
        Gt_norm = np.linalg.norm(np.linalg.inv(np.array(tr[j]["gyro_M"])) @ np.diag(1 / g_sc[j]), axis=0)
        np.testing.assert_allclose(np.linalg.norm(G, axis=0), Gt_norm, rtol=5e-3)
    assert "checks pass" in r.stdout and "FAIL" not in r.stdout     # the acceptance checks, summarised
    summary = json.loads((tmp_path / "sum.json").read_text())
    assert summary["n_poses"] == 16


def test_cli_verify_pass_and_fail_and_report(tmp_path):
    same = calibration_session(12, seed=41, unit_seed=3, rate_hz=100)
    fresh = calibration_session(12, seed=42, unit_seed=3, rate_hz=100)
    other = calibration_session(12, seed=43, unit_seed=4, rate_hz=100)
    for name, r in (("same", same), ("fresh", fresh), ("other", other)):
        save_rec(r, tmp_path / f"{name}.rec")
    cal = tmp_path / "u.cal.json"
    r = subprocess.run(PYRANAV + ["calibrate", "solve", str(tmp_path / "same.rec"), "-o", str(cal), "--quiet",
                                  "--report", str(tmp_path / "rep")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    for png in ("residuals.png", "coverage.png", "allan.png"):
        assert (tmp_path / "rep" / png).stat().st_size > 5000
    html = (tmp_path / "rep" / "index.html").read_text()
    assert "residuals.png" in html and "coverage.png" in html and "allan.png" in html and "s3" in html
    v = subprocess.run(PYRANAV + ["calibrate", "verify", str(cal), str(tmp_path / "fresh.rec"), "--json",
                                  str(tmp_path / "v.json")], capture_output=True, text=True, timeout=300)
    assert v.returncode == 0, v.stdout + v.stderr
    assert "verify: PASS" in v.stdout
    vj = json.loads((tmp_path / "v.json").read_text())
    assert all(s["rms_mg"] < 0.5 for s in vj["sensors"]) and vj["alignment"]["rms_mrad"] < 0.5
    f = subprocess.run(PYRANAV + ["calibrate", "verify", str(cal), str(tmp_path / "other.rec")],
                       capture_output=True, text=True, timeout=300)
    assert f.returncode == 1 and "verify: FAIL" in f.stdout
    # report from the file alone
    r2 = subprocess.run(PYRANAV + ["calibrate", "report", str(cal), "--out", str(tmp_path / "rep2")],
                        capture_output=True, text=True, timeout=300)
    assert r2.returncode == 0 and (tmp_path / "rep2" / "index.html").exists()


def test_cli_errors_are_clear_and_exit_2(tmp_path):
    rec = calibration_session(6, seed=2, rate_hz=200)
    save_rec(rec, tmp_path / "few.rec")
    r = subprocess.run(PYRANAV + ["calibrate", "solve", str(tmp_path / "few.rec"), "--quiet"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    assert "pyranav: error: too few poses: 6 accepted, at least 12 needed (6 more)" in r.stderr
    assert "Traceback" not in r.stderr


def test_raw_counts_in_si_columns_of_a_csv_are_refused(tmp_path):
    # a 10-bit ADC logged into columns that claim m/s^2
    rec = calibration_session(12, seed=3, rate_hz=100, n_sensors=1)
    si = rec.si()
    acc = np.rint(si.accel[:, 0] * 10.0 + 512)
    gyr = si.gyro[:, 0]
    p = tmp_path / "wrong.csv"
    with open(p, "w") as fh:
        fh.write("t_s,ax_mps2,ay_mps2,az_mps2,gx_radps,gy_radps,gz_radps\n")
        for t, a, g in zip(si.t, acc, gyr):
            fh.write(f"{t:.4f},{a[0]:.0f},{a[1]:.0f},{a[2]:.0f},{g[0]:.6f},{g[1]:.6f},{g[2]:.6f}\n")
    r = subprocess.run(PYRANAV + ["calibrate", "solve", str(p), "--quiet"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 2
    assert "do not fit the declared units" in r.stderr and "look like raw counts" in r.stderr


def test_capture_guide_accepts_counts_warns_and_stops_when_sufficient():
    from calibration.session import TARGETS
    d = np.array([np.array(v, float) / np.linalg.norm(v) for v in TARGETS.values()])
    dirs = np.vstack([d[:5], d[4:5], d[5:]])                       # pose 6 repeats pose 5
    rec = calibration_session(15, seed=51, rate_hz=200, hold_s=3.5, dirs=dirs)
    g = CaptureGuide(nominal_rotations(rec.meta, 4), min_poses=12)
    t = rec.t_us * 1e-6
    events = []
    for i in range(0, len(t), 50):                                  # 0.25 s blocks, as they would arrive
        events += g.feed(t[i:i + 50], rec.accel[i:i + 50], rec.gyro[i:i + 50])
        if g.done:
            break
    kinds = [e.kind for e in events]
    assert kinds[0] == "info"
    poses = [e for e in events if e.kind == "pose"]
    assert poses[0].text.startswith("pose 1 accepted") and "1/12 poses" in poses[0].text
    assert "missing:" in poses[0].text and "-Z up" in poses[0].text
    rep = [e for e in events if e.kind == "repeat"]
    assert len(rep) == 1 and "same orientation as pose 5" in rep[0].text
    assert kinds[-1] == "done" and g.done
    assert 12 <= len(g.poses) <= 14
    assert g.missing() == [] or all("corner" in m for m in g.missing())
    # every accepted pose after its hold time (the detector's window and trim hide 0.7 s of it at the edges)
    for e, p in zip(poses, g.poses):
        assert e.t - p[0] >= 3.0 - 0.7 - 1e-6


def test_noise_from_a_separate_still_recording_in_stated_units():
    from calibration import calfile
    still = calibration_session(1, seed=81, unit_seed=82, rate_hz=200, hold_s=120.0, init_s=0.0)
    sess = calibration_session(12, seed=83, unit_seed=82, rate_hz=200)
    res = solve(sess, SolveOptions(noise_recording=still))
    doc = calfile.build_document(res)
    nz = doc["sensors"][0]["noise"]
    assert nz["source"].startswith("separate still recording (120 s)")
    # generator: per-sample sigma = n sqrt(fs/2) with n = 300 ug/sqrt(Hz); Allan white N = sigma / sqrt(fs) = n/sqrt(2)
    n = 300e-6 * 9.80665
    for s in doc["sensors"]:
        a = s["noise"]["accel"]
        np.testing.assert_allclose(a["white_density"], n / np.sqrt(2), rtol=0.1)
        np.testing.assert_allclose(a["sigma_sample"], n * np.sqrt(100.0), rtol=0.1)
        g = s["noise"]["gyro"]
        np.testing.assert_allclose(g["white_density"], np.radians(0.01) / np.sqrt(2), rtol=0.1)
        assert g["white_density_unit"] == "rad/s/sqrt(Hz)" and a["bias_instability_unit"] == "m/s^2"
        assert len(a["allan"]["tau_s"]) >= 10


def test_full_cross_coupling_model_through_the_cli_and_blob(tmp_path):
    rec = calibration_session(14, seed=91, unit_seed=92, rate_hz=100)
    fresh = calibration_session(12, seed=93, unit_seed=92, rate_hz=100)
    save_rec(rec, tmp_path / "a.rec")
    save_rec(fresh, tmp_path / "b.rec")
    cal = tmp_path / "full.cal.json"
    r = subprocess.run(PYRANAV + ["calibrate", "solve", str(tmp_path / "a.rec"), "--model", "full", "-o", str(cal),
                                  "--quiet"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    doc = calfile.load(cal)
    assert doc["model"]["accel"] == "full"
    for s in doc["sensors"]:
        C = np.asarray(s["accel"]["matrix"])
        np.testing.assert_allclose(C, C.T, atol=1e-15)
        assert len(s["accel"]["matrix_params"]["sigma"]) == 6
    assert len(device.doc_to_blob(doc)) == cb.BLOB_LEN
    v = subprocess.run(PYRANAV + ["calibrate", "verify", str(cal), str(tmp_path / "b.rec")], capture_output=True,
                       text=True, timeout=300)
    assert v.returncode == 0 and "verify: PASS" in v.stdout, v.stdout
