"""Bad sessions get a clear CalibrationError that says what is wrong and what to do."""

from __future__ import annotations


import numpy as np
import pytest

from bench.recording import STATUS_MISSING, STATUS_SATURATED
from bench.synth.calibration import calibration_session
from calibration.errors import CalibrationError
from calibration.session import SolveOptions, solve


def _session(n=12, **kw):
    kw.setdefault("rate_hz", 200)
    return calibration_session(n, **kw)


def test_too_few_poses_says_how_many_more_and_which_orientations():
    rec = _session(8, seed=1)
    with pytest.raises(CalibrationError) as ei:
        solve(rec, SolveOptions(min_poses=12))
    msg = str(ei.value)
    assert "8 accepted, at least 12 needed (4 more)" in msg
    assert "Missing orientations:" in msg
    assert "up" in msg.split("Missing orientations:")[1]


def test_motion_during_a_pose_is_named_and_the_pose_not_used():
    rec = _session(12, seed=2)
    a, b = rec.meta["calibration_truth"]["poses_s"][5]
    i0, i1 = int(a * 200), int(b * 200)
    # the unit creeps: a slow 1.5 deg tilt about the sensors' x axes during the hold
    ang = np.radians(1.5) * np.linspace(0, 1, i1 - i0)
    acc = rec.accel[i0:i1].astype(float)
    y, z = acc[..., 1].copy(), acc[..., 2].copy()
    acc[..., 1] = np.cos(ang)[:, None] * y - np.sin(ang)[:, None] * z
    acc[..., 2] = np.sin(ang)[:, None] * y + np.cos(ang)[:, None] * z
    rec.accel[i0:i1] = np.rint(acc).astype(np.int16)
    with pytest.raises(CalibrationError) as ei:
        solve(rec, SolveOptions(min_poses=12))
    msg = str(ei.value)
    assert "11 accepted" in msg and "(1 more)" in msg
    assert "moved during the pose" in msg
    import re
    t_msg = float(re.search(r"rejected: t=([0-9.]+) s", msg).group(1))
    assert a <= t_msg <= a + 0.5
    # with fewer required poses it solves and reports the rejected pose as a warning
    res = solve(rec, SolveOptions(min_poses=11))
    assert len(res.poses) == 11
    assert any("moved during the pose" in w for w in res.warnings)


def test_saturated_samples_are_refused_naming_sensor_pose_and_axis():
    rec = _session(12, seed=3)
    s = 2
    lim = int(0.8 * rec.meta["sensors"][s]["accel_counts_per_mps2"] * 9.80665)
    x = rec.accel[:, s, 0]
    sat = np.abs(x) >= lim
    assert sat.any()
    rec.accel[:, s, 0] = np.clip(x, -lim, lim)
    rec.status[sat, s] |= STATUS_SATURATED
    with pytest.raises(CalibrationError) as ei:
        solve(rec)
    msg = str(ei.value)
    assert "sensor s2 accelerometer: saturated samples" in msg
    assert "axis x" in msg and "pose" in msg
    # the declared full scale alone is enough to catch it (no status bits)
    rec.status[:] = 0
    rec.meta["sensors"][s]["accel_fs_mps2"] = 0.8 * 9.80665
    with pytest.raises(CalibrationError, match="saturated"):
        solve(rec)


def test_raw_counts_declared_as_si_are_refused():
    rec = _session(12, seed=4)
    for sens in rec.meta["sensors"]:
        sens["accel_counts_per_mps2"] = 1.0       # "the counts are m/s^2"
    with pytest.raises(CalibrationError) as ei:
        solve(rec)
    msg = str(ei.value)
    assert "do not fit the declared units" in msg and "raw counts" in msg
    assert "counts per m/s^2" in msg
    # the suggested scale is the real one (to the scale errors of the sensor)
    sug = float(msg.split("suggests ")[1].split(" ")[0])
    assert abs(sug / (8192 / 9.80665) - 1) < 0.05
    # declared unknown: solves
    res = solve(rec, SolveOptions(accel_scale_known=False))
    assert len(res.poses) == 12


def test_a_sensor_with_no_data_is_named():
    rec = _session(12, seed=5)
    rec.accel[:, 3] = 0
    rec.gyro[:, 3] = 0
    rec.status[:, 3] |= STATUS_MISSING
    with pytest.raises(CalibrationError) as ei:
        solve(rec)
    msg = str(ei.value)
    assert "sensor s3 (index 3) has no accelerometer data" in msg
    assert "--sensors" in msg
    # leaving it out works
    res = solve(rec, SolveOptions(sensors=[0, 1, 2]))
    assert [s.sensor_id for s in res.sensors] == ["s0", "s1", "s2"]
    # a zero-filled sensor without status bits is caught as well
    rec2 = _session(12, seed=5)
    rec2.accel[:, 1] = 0
    with pytest.raises(CalibrationError, match="sensor s1 .* no accelerometer data"):
        solve(rec2)


def test_stuck_sensor_is_named():
    rec = _session(12, seed=6)
    rec.accel[:, 0] = rec.accel[0, 0]
    with pytest.raises(CalibrationError, match="sensor s0 .* constant"):
        solve(rec)


def test_degenerate_pose_set_about_one_axis():
    th = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    dirs = np.c_[np.zeros(12), np.cos(th), np.sin(th)]          # all turned about body X
    rec = _session(12, seed=7, dirs=dirs)
    with pytest.raises(CalibrationError) as ei:
        solve(rec)
    msg = str(ei.value)
    assert "degenerate pose set" in msg
    assert "body X" in msg
    assert "+X up" in msg and "-X up" in msg


def test_session_that_does_not_start_still():
    rec = _session(12, seed=8, init_s=0.0, hold_s=0.5)
    with pytest.raises(CalibrationError, match="not still"):
        solve(rec, SolveOptions())


def test_repeated_poses_are_warned_about():
    rng = np.random.default_rng(0)
    from bench.synth.calibration import fibonacci_dirs
    d = fibonacci_dirs(12)
    dirs = np.vstack([d, d[3:4] + 0.01 * rng.normal(size=(1, 3))])
    rec = _session(13, seed=9, dirs=dirs)
    res = solve(rec)
    assert any("repeat the same orientation" in w and "poses 4 and 13" in w for w in res.warnings)
