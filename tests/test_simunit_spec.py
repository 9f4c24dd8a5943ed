"""The simulated unit's bench side without a twin: the unit spec (checked, truth beside it, the same draw as the
synthetic sessions), its physics (register values from the one error model) and the control-channel encoding."""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest

from bench.recording import AK8963_TO_SENSOR
from bench.synth.calibration import calibration_session
from bench.unit import channel, motion
from bench.unit.physics import Physics
from bench.unit.session import CaptureOperator
from bench.unit.spec import (ACCEL_COUNTS_PER_MPS2, GYRO_COUNTS_PER_RADPS, UnitSpecError, load_unit, normalise_spec,
                             read_spec, truth_path)


def test_spec_errors_name_the_file_and_field(tmp_path):
    p = tmp_path / "u.yaml"
    p.write_text("unit_id: 3\nseeed: 4\n")
    with pytest.raises(UnitSpecError, match=r"u\.yaml: unknown key\(s\) seeed"):
        read_spec(p)
    p.write_text("unit_id: 3\nfaults: [{kind: drdy, sensor: 5, at_s: 1}]\n")
    with pytest.raises(UnitSpecError, match=r"faults\[0\]\.sensor = 5: the unit has sensors 0\.\.3"):
        read_spec(p)
    p.write_text("unit_id: 3\nfaults: [{kind: drdy, sensor: 1}]\n")
    with pytest.raises(UnitSpecError, match=r"faults\[0\] \(drdy\): missing at_s"):
        read_spec(p)
    p.write_text("unit_id: 3\n  seed: [\n")
    with pytest.raises(UnitSpecError, match=r"u\.yaml:\d+:\d+: not valid YAML"):
        read_spec(p)
    with pytest.raises(UnitSpecError, match=r"who_am_i.*value = 113"):
        normalise_spec({"faults": [{"kind": "who_am_i", "sensor": 0, "value": 0x71}]})
    with pytest.raises(UnitSpecError, match="unit_id = 4294967296"):
        normalise_spec({"unit_id": 2 ** 32})


def test_truth_is_written_beside_the_spec_and_is_the_synthetic_sessions_unit(tmp_path):
    p = tmp_path / "unit7.yaml"
    p.write_text("unit_id: 7\nseed: 62\n")
    u = load_unit(p)
    t = json.loads(truth_path(p).read_text())
    assert truth_path(p).name == "unit7.truth.json" and t["unit_id"] == 7
    assert t["truth_calib_id"] == u.truth["truth_calib_id"]
    again = load_unit(p)                 # same spec, same unit, same file
    assert truth_path(p).read_text() == json.dumps(again.truth, indent=1) + "\n" or \
        json.loads(truth_path(p).read_text()) == json.loads(json.dumps(again.truth))
    # one error model: the unit of seed S is the unit of `calibrate synth --unit-seed S` (same draw)
    rec = calibration_session(4, seed=1, unit_seed=62, rate_hz=100.0, hold_s=1.0)
    st = rec.meta["calibration_truth"]["sensors"]
    for a, b in zip(t["calibration_truth"]["sensors"], st):
        for k in ("accel_M", "accel_bias_mps2", "gyro_M", "gyro_bias_radps", "mount_R", "mag_hard_uT", "mag_M"):
            np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-15)
    # ... at the driver's scales (+-16 g, +-2000 deg/s): the estimators' truth there
    assert math.isclose(t["calibration_truth"]["sensors"][0]["accel_lsb_si"], 16 * 9.80665 / 32768)
    assert t["scales"]["accel_fs_g"] == 16 and t["scales"]["gyro_fs_dps"] == 2000
    other = load_unit({"unit_id": 7, "seed": 63})
    assert other.truth["truth_calib_id"] != u.truth["truth_calib_id"]


def test_physics_registers_follow_the_error_model():
    u = load_unit({"unit_id": 1, "seed": 5, "accel_noise_ug": 0.0, "gyro_noise_dps": 0.0})
    for e in u.errors:
        e.mag.white = 0.0
    R = motion.attitude_up(np.array([0.3, -0.2, 0.93]), 0.7)
    m = motion.PoseMotion(R)
    ch = m.chunk(20)
    acc, gyr, temp, mag, mv = Physics(u, 1).registers(ch)
    assert acc.shape == (20, 4, 3) and mag.shape == (20, 4, 3) and list(np.flatnonzero(mv)) == [0, 10]
    g_b = R.T @ np.array([0.0, 0.0, 9.80665])
    m_b = R.T @ motion.field_nav(50.0, 60.0)
    for i, e in enumerate(u.errors):
        want = e.accel.M @ (u.R[i].T @ g_b) + e.accel.bias
        assert np.all(acc[:, i] == np.rint(want * ACCEL_COUNTS_PER_MPS2).astype(np.int16)[None])
        assert np.all(gyr[:, i] == np.rint(e.gyro.bias * GYRO_COUNTS_PER_RADPS).astype(np.int16)[None])
        # the AK8963's own registers: its axes, before the fuse-ROM adjustment the driver applies
        m_s = e.mag.M @ (u.R[i].T @ m_b) + e.mag.bias
        raw = AK8963_TO_SENSOR @ m_s / 0.15 / u.mag_adj[i]
        np.testing.assert_array_equal(mag[0, i], np.rint(raw).astype(np.int16))
    assert np.all(temp == round((25.0 - 21.0) * 333.87))


def test_sample_messages_layout():
    acc = np.arange(2 * 3 * 3, dtype=np.int16).reshape(2, 3, 3)
    gyr = -acc
    temp = np.array([[1, 2, 3], [4, 5, 6]], np.int16)
    mag = acc * 10
    data = channel.encode_samples(acc, gyr, temp, mag, np.array([True, False]), dt_us=1000)
    size = 3 + 4 + 21 * 3
    assert len(data) == 2 * size
    typ, length, dt, fs, n = struct.unpack_from("<BHHBB", data, 0)
    assert (typ, length, dt, fs, n) == (channel.SAMPLE, 4 + 21 * 3, 1000, 0x33, 3)
    c1 = struct.unpack_from("<B3hh3h3h", data, 7 + 21)          # chip 1 of sample 0
    assert c1 == (1, 3, 4, 5, 2, -3, -4, -5, 30, 40, 50)
    assert data[size + 7] == 0                                  # sample 1: no new magnetometer data
    with pytest.raises(ValueError):
        channel.encode_samples(acc, gyr, temp, mag, np.ones(2, bool), dt_us=0)


def test_pose_motion_holds_turns_and_follows_a_script():
    rng = np.random.default_rng(3)
    att = motion.auto_script(rng)
    m = motion.PoseMotion.scripted(att, hold_s=1.0, init_s=0.5, rate_hz=100.0)
    R = np.concatenate([m.chunk(50).R for _ in range(60)])
    up = R[:, 2]                                 # body-frame up = R_nb^T e_z
    assert np.allclose(up[:150], att[0][2])      # init + hold
    assert m.turns >= 8
    # each scripted pose is reached and held still (rows of the same attitude)
    for k in range(1, 5):
        assert np.min(np.linalg.norm(up - att[k][2], axis=1)) < 1e-9
    ch = motion.PoseMotion(att[0], rate_hz=100.0).chunk(30)
    assert np.allclose(ch.w, 0.0) and np.allclose(np.linalg.norm(ch.f, axis=1), 9.80665)


class _Guide:
    def __init__(self, missing, poses=()):
        self._m = list(missing)
        self.poses = list(poses)

    def missing(self):
        return self._m


class _Sim:
    def __init__(self, unit):
        self.unit = unit

    def player(self, motion_, session=0):
        from bench.unit.sim import Player
        p = Player.__new__(Player)
        import threading
        p.lock = threading.Lock()
        p.motion = motion_
        p.k = 0
        p.error = None
        return p


def test_guided_operator_turns_to_what_the_guide_says_is_missing():
    from calibration.guide import GuideEvent
    from calibration.session import TARGETS
    op = CaptureOperator(_Sim(load_unit({"seed": 2})), auto=False, seed=4)
    m = op.motion
    op.consumed(1000, [], _Guide(["-Y up"]))
    assert m.next_R is None                                   # no word from the guide: keep holding
    op.consumed(2000, [GuideEvent("pose", 2.0, "pose 1 accepted")], _Guide(["-Y up", "+X up"]))
    assert m.next_R is not None and op.turns_asked[-1]["why"] == "guide: missing -Y up"
    assert op.turns_asked[-1]["at_k"] == 2001 + op.lead       # after the reaction time, deterministic
    up = m.next_R[2]
    assert up @ np.asarray(TARGETS["-Y up"], float) > math.cos(math.radians(20))
    # nothing missing: a new tilt away from the poses so far
    op2 = CaptureOperator(_Sim(load_unit({"seed": 2})), auto=False, seed=4)
    done = [(0, 1, np.array(v, float) / np.linalg.norm(v)) for v in TARGETS.values()]
    op2.consumed(3000, [GuideEvent("pose", 3.0, "pose 14 accepted")], _Guide([], done))
    d = np.array(op2.turns_asked[-1]["up_body"])
    assert max(float(d @ p[2]) for p in done) < math.cos(math.radians(15))
