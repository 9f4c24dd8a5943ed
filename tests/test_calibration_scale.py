"""Calibration of raw counts of unknown scale, and the acceptance checks every solution carries (issue 10 item 2).

Seeded synthetic sessions (bench.synth.calibration) of 16-bit devices whose LSB sizes are not declared: the
recording says 1 count per SI unit, like a raw ADC log; the truth knows the real LSB.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bench.recording import save
from bench.synth.calibration import calibration_session
from calibration import calfile
from calibration.gyro import refine_scale
from calibration.session import SolveOptions, solve
from reference.geometry import pyramid

PYRANAV = [sys.executable, "-m", "pyranav"]
UNKNOWN = SolveOptions(accel_scale_known=False, gyro_scale_known=False)


def _scale_errors(rec, res):
    """Per sensor: relative errors of the 3 gyro scales (diag of G G_true^-1 - I), the largest gyro misalignment
    error (rad), and relative errors of the 3 accelerometer scales."""
    out = []
    for sr in res.sensors:
        e = rec.meta["calibration_truth"]["sensors"][sr.index]["est"]
        D = sr.gyro.matrix @ np.linalg.inv(np.array(e["gyro_C"])) - np.eye(3)
        out.append((np.diag(D), np.abs(D[~np.eye(3, dtype=bool)]).max(),
                    sr.accel.params[3:6] / np.array(e["accel_k"]) - 1))
    return out


@pytest.mark.parametrize("gyro_lsb, accel_lsb, seed", [(1e-5, 5e-4, 11), (1e-4, 5e-3, 12), (1e-3, 5e-2, 13)])
def test_unknown_gyro_and_accel_scales_are_recovered_within_0p1_percent(gyro_lsb, accel_lsb, seed):
    rec = calibration_session(12, seed=seed, rate_hz=100, n_sensors=2, gyro_lsb=gyro_lsb, accel_lsb=accel_lsb,
                              declare_scales=False)
    assert rec.scales()[1].tolist() == [1.0, 1.0] and rec.scales()[0].tolist() == [1.0, 1.0]   # nothing declared
    res = solve(rec, UNKNOWN)
    assert res.accepted, res.acceptance["failed"]
    for (g_err, g_mis, a_err), sr in zip(_scale_errors(rec, res), res.sensors):
        assert np.abs(g_err).max() < 1e-3, g_err              # 0.1 % of truth, from nothing declared
        assert g_mis < 2e-3
        assert np.abs(a_err).max() < 1e-3, a_err
        lsb = rec.meta["calibration_truth"]["sensors"][sr.index]["gyro_lsb_si"]
        assert sr.gyro.search.closed_form == pytest.approx(lsb, rel=0.05)    # the closed form alone: a few %
        assert not sr.gyro.search.at_edge


def test_a_declared_gyro_scale_that_is_wrong_is_caught_by_the_turns():
    """A wrong full-scale setting (declared 4x too coarse): the fit starts from the turns' scale and says so."""
    rec = calibration_session(12, seed=21, rate_hz=100, n_sensors=1)
    rec.meta["sensors"][0]["gyro_counts_per_radps"] /= 4.0
    res = solve(rec)
    assert res.accepted, res.acceptance["failed"]
    e = rec.meta["calibration_truth"]["sensors"][0]["est"]
    D = res.sensors[0].gyro.matrix @ np.linalg.inv(np.array(e["gyro_C"])) - np.eye(3)
    assert np.abs(np.diag(D)).max() < 1e-3
    assert any("declared gyro scale" in w and "differs" in w for w in res.warnings)


def _attitudes_without_z_turns():
    """15 poses reached by turning only about sensor 0's x and y axes: its gyro z axis never turns."""
    C0 = pyramid(present=(0,)).C[0]
    R = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_matrix()
    att = [R]
    for k, a in enumerate([90, 70, -120, 50, 100, -80, 140, 60, -95, 110, 45, -65, 85, 75]):
        R = R @ Rotation.from_rotvec(math.radians(a) * C0[:, k % 2]).as_matrix()
        att.append(R)
    return att


def test_too_little_rotation_about_one_axis_fails_coverage_and_exits_2(tmp_path):
    rec = calibration_session(15, seed=31, rate_hz=100, n_sensors=1, mount_err_deg=0.0,
                              attitudes=_attitudes_without_z_turns())
    res = solve(rec)
    assert not res.accepted
    cov = {c["name"]: c for c in res.acceptance["checks"] if c["name"].startswith("gyro_coverage")}
    assert cov["gyro_coverage_x"]["pass"] and cov["gyro_coverage_y"]["pass"]
    assert cov["gyro_coverage_z"]["pass"] is False
    assert cov["gyro_coverage_z"]["value"] < 0.1 * cov["gyro_coverage_x"]["value"]
    assert "s0: gyro_coverage_z" in res.acceptance["failed"]
    save(rec, tmp_path / "noz.rec")
    out = tmp_path / "noz.cal.json"
    r = subprocess.run(PYRANAV + ["calibrate", "solve", str(tmp_path / "noz.rec"), "-o", str(out), "--quiet",
                                  "--json", str(tmp_path / "sum.json"), "--report", str(tmp_path / "rep")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert "gyro_coverage_z" in r.stderr and "z axis" in r.stderr and "turn the unit about its z axis" in r.stderr
    assert not out.exists()                                   # nothing to upload by mistake
    summary = json.loads((tmp_path / "sum.json").read_text())
    assert summary["pass"] is False and summary["calibration"] is None
    assert "s0: gyro_coverage_z" in summary["acceptance"]["failed"]
    page = (tmp_path / "rep" / "index.html").read_text()
    assert "FAILED" in page and "gyro_coverage_z" in page


def test_bracket_extension_and_edge_of_the_search_range():
    # a minimum 300x away from the start: the bracket grows until the minimum is inside
    cost = lambda f: (math.log(f) - math.log(3e-3)) ** 2      # noqa: E731
    s, br, ext, edge = refine_scale(cost, 1e-5)
    assert not edge and ext >= 3 and s == pytest.approx(3e-3, rel=1e-4) and br[0] < 3e-3 < br[1]
    # a minimum outside the allowed range: reported at the edge, never taken as found
    s, br, ext, edge = refine_scale(cost, 1e-5, (1e-7, 1e-4))
    assert edge and s == pytest.approx(1e-4, rel=0.1)


def test_a_gyro_scale_outside_the_search_range_fails_the_search_check_with_exit_2(tmp_path):
    rec = calibration_session(12, seed=41, rate_hz=100, n_sensors=1, gyro_lsb=1e-3, declare_scales=False)
    res = solve(rec, SolveOptions(accel_scale_known=False, gyro_scale_known=False, gyro_scale_range=(1e-6, 1e-5)))
    chk = {c["name"]: c for c in res.acceptance["checks"]}
    assert chk["gyro_scale_search"]["pass"] is False and chk["gyro_scale_search"]["detail"]["at_edge"]
    assert chk["gyro_estimated"]["pass"] is False and not res.accepted
    save(rec, tmp_path / "s.rec")
    r = subprocess.run(PYRANAV + ["calibrate", "solve", str(tmp_path / "s.rec"), "-o", str(tmp_path / "s.cal.json"),
                                  "--quiet", "--accel-scale", "unknown", "--gyro-scale", "unknown",
                                  "--gyro-scale-range", "1e-6,1e-5"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "gyro_scale_search" in r.stderr and "edge of the search range" in r.stderr
    # the default range finds it, through the CLI, and the file carries every check with its limit
    r = subprocess.run(PYRANAV + ["calibrate", "solve", str(tmp_path / "s.rec"), "-o", str(tmp_path / "s.cal.json"),
                                  "--quiet", "--accel-scale", "unknown", "--gyro-scale", "unknown"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    doc = calfile.load(tmp_path / "s.cal.json")
    e = rec.meta["calibration_truth"]["sensors"][0]["est"]
    D = np.asarray(doc["sensors"][0]["gyro"]["matrix"]) @ np.linalg.inv(np.array(e["gyro_C"])) - np.eye(3)
    assert np.abs(np.diag(D)).max() < 1e-3
    acc = doc["acceptance"]
    assert acc["pass"] and acc["limits"]["gyro_coverage_min_deg"] > 0
    names = {c["name"] for c in acc["checks"]}
    assert {"accel_norm_rms", "accel_norm_max", "accel_conditioning", "gyro_coverage_x", "gyro_coverage_y",
            "gyro_coverage_z", "gyro_turn_residual", "gyro_conditioning", "gyro_scale_search"} <= names
    for c in acc["checks"]:
        assert c["pass"] is True and ("limit" in c and "value" in c)
    turn = next(c for c in acc["checks"] if c["name"] == "gyro_turn_residual")
    assert turn["detail"]["after_rms_rad"] < 0.01 * turn["detail"]["no_rotation_rms_rad"]


def test_a_pose_the_model_cannot_explain_fails_the_accel_norm_check():
    """One pose's readings shifted by 20 mg along gravity without any motion (a disturbed pose): the fit cannot
    absorb it."""
    rec = calibration_session(14, seed=51, rate_hz=100, n_sensors=1)
    p = rec.meta["calibration_truth"]["poses_s"][6]
    t = rec.t_us * 1e-6
    sel = (t >= p[0]) & (t <= p[1])
    m = rec.accel[sel, 0].mean(axis=0)
    ax = int(np.argmax(np.abs(m)))
    rec.accel[sel, 0, ax] += np.int16(np.sign(m[ax]) * round(0.02 * 9.80665
                                                             * rec.meta["sensors"][0]["accel_counts_per_mps2"]))
    res = solve(rec)
    chk = {c["name"]: c for c in res.acceptance["checks"]}
    assert chk["accel_norm_max"]["pass"] is False and chk["accel_norm_max"]["value"] > 3.0
    assert "s0: accel_norm_max" in res.acceptance["failed"]
