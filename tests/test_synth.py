"""Synthetic walks: exact kinematics (RK4 and the reference strapdown), lever-arm physics, gait realism, the sensor
error model (noise density), determinism, faults, the spec and the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.signal import welch

from bench.recording import AK8963_TO_SENSOR, STATUS_MISSING, STATUS_SATURATED, load, save
from bench.synth import SpecError, motion, normalise_spec, walk
from bench.synth.walk import CHUNK
from reference import sensors as sm

IDEAL = dict(errors="ideal", noise=False, quantise=False)


def _traj(path="figure8", seed=1, gait=None):
    spec = normalise_spec({"path": path, "seed": seed, "gait": gait or {}})
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(4)[0])
    g = motion.GaitParams(**spec["gait"])
    ev = motion.schedule(motion.make_path(path), g, rng)
    return motion.Trajectory.build(ev, g, rng)


def _qmul(a, b):
    w0, x0, y0, z0 = a
    w1, x1, y1, z1 = b
    return np.array([w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1, w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
                     w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1, w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1])


def _rot(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_rk4_integration_of_the_exact_rates_reproduces_the_truth():
    """The specific force and body rate are the exact derivatives of the truth: integrating them (RK4, 1 ms) over
    30 s of constantly turning walking (figure eight) ends within a millimetre and 1e-7 rad of the truth."""
    traj = _traj("figure8")
    dt, T = 1e-3, 30.0
    n = int(T / dt)
    t = np.arange(2 * n + 1) * (dt / 2)
    p, v, a, R, q, w, dw, f = motion.kinematics(*traj.evaluate(t), 9.81)
    g = np.array([0.0, 0.0, -9.81])

    def deriv(s, j):
        return np.r_[0.5 * _qmul(s[:4], np.r_[0.0, w[j]]), _rot(s[:4]) @ f[j] + g, s[4:7]]

    s = np.r_[q[0], v[0], p[0]]
    pos_err = att_err = 0.0
    for k in range(n):
        j = 2 * k
        k1 = deriv(s, j)
        k2 = deriv(s + dt / 2 * k1, j + 1)
        k3 = deriv(s + dt / 2 * k2, j + 1)
        k4 = deriv(s + dt * k3, j + 2)
        s = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if k % 50 == 49:
            pos_err = max(pos_err, float(np.linalg.norm(s[7:] - p[j + 2])))
            dq = _qmul(np.r_[s[0], -s[1:4]] / np.linalg.norm(s[:4]), q[j + 2])
            att_err = max(att_err, 2 * float(np.linalg.norm(dq[1:])))
    assert np.ptp(p[:, 0]) > 10 and np.abs(w).max() > math.radians(300)  # it really walked and turned
    assert pos_err < 1e-3
    assert att_err < 1e-7


def test_recorded_walk_through_the_reference_strapdown():
    """Noiseless, unquantised single-IMU 170 m loop read back from disk and integrated with reference.ins (SPEC 5
    step, and the same step with the mid-step attitude for the specific force). Velocity and attitude are reset to
    the truth in stance (a perfect ZUPT), position never: with the mid-step attitude the whole walk ends within 2 mm
    of the truth; the SPEC v1 step (end-of-step attitude) loses < 5 mm per stride."""
    from reference.ins import ins_step, quat_exp, quat_mul, quat_to_rot

    rec = walk(path="loop170", mode="single", mag_rate_hz=0, **IDEAL)
    si = rec.si()
    tr = rec.truth
    dt = 1.0 / rec.meta["rate_hz"]
    w, f = si.gyro[:, 0], si.accel[:, 0]
    assert np.allclose(f, tr.f_b, atol=1e-6) and np.allclose(w, tr.w_b, atol=1e-6)
    g = np.array([0.0, 0.0, 9.81])

    def run(mid):
        q, v, p, fn = tr.q[0].copy(), tr.v[0].copy(), tr.p[0].copy(), np.zeros(3)
        stride_err, last = [], np.zeros(3)
        for k in range(1, rec.n_samples):
            if tr.stance[k - 1]:
                if k >= 2 and not tr.stance[k - 2]:
                    e = p - tr.p[k - 1]
                    stride_err.append(np.linalg.norm(e - last))
                    last = e
                q, v = tr.q[k - 1].copy(), tr.v[k - 1].copy()
            if not mid:
                ins_step(q, v, p, w[k], f[k], dt, 9.81, fn, np.full(3, np.nan), 0)  # SPEC 5 order 0
            else:
                qn = quat_mul(q, quat_exp(w[k] * dt))
                qn /= np.linalg.norm(qn)
                vn = v + (0.5 * (quat_to_rot(q) + quat_to_rot(qn)) @ f[k] - g) * dt
                p, v, q = p + 0.5 * (v + vn) * dt, vn, qn
        return np.array(stride_err), np.linalg.norm(p - tr.p[-1])

    spec_stride, _ = run(False)
    mid_stride, mid_end = run(True)
    assert len(spec_stride) == rec.meta["synth"]["n_strides"] > 100
    assert spec_stride.max() < 5e-3
    assert mid_end < 2e-3 and mid_stride.max() < 1e-4


def test_lever_arm_physics_from_positions():
    """Each sensor's specific force equals the second derivative of ITS OWN position (p + R r_i, by central
    differences of the truth trajectory) minus gravity, in its own frame; its rate is the body rate in its frame."""
    rec = walk(path="straight", length_m=8.0, mode="array", radius_m=0.05, height_m=0.02, mag_rate_hz=0, **IDEAL)
    si = rec.si()
    # rebuild the generator's trajectory exactly (same seed stream as walk())
    rng = np.random.default_rng(np.random.SeedSequence(0).spawn(4)[0])
    g = motion.GaitParams()
    ev = motion.schedule(motion.make_path("straight", 8.0), g, rng)
    traj = motion.Trajectory.build(ev, g, rng)
    C = np.array(rec.meta["geometry"]["rotations"])
    r = np.array(rec.meta["geometry"]["lever_arms_m"])
    moving = np.flatnonzero(~rec.truth.stance)
    idx = moving[::37]
    t = idx / rec.meta["rate_hz"]
    h = 2e-4
    pos = {}
    for s_off in (-1, 0, 1):
        p, v, a, R, q, w, dw, f = motion.kinematics(*traj.evaluate(t + s_off * h), 9.81)
        pos[s_off] = (p, R)
    R0 = pos[0][1]
    for i in range(4):
        pi = {k: pos[k][0] + np.einsum("nij,j->ni", pos[k][1], r[i]) for k in pos}
        acc_n = (pi[1] - 2 * pi[0] + pi[-1]) / h ** 2
        f_nav = acc_n + np.array([0, 0, 9.81])
        f_sensor = np.einsum("ji,nj->ni", C[i], np.einsum("nji,nj->ni", R0, f_nav))
        assert np.abs(f_sensor - si.accel[idx, i]).max() < 2e-3 * np.abs(si.accel[idx, i]).max()
        # lever arm matters: sensors differ by far more than that tolerance
    d01 = np.abs(si.accel[idx, 0] - (si.accel[idx, 1] @ C[1].T @ C[0])).max()
    assert d01 > 1.0  # m/s^2: centripetal/tangential terms at 5 cm during swing
    wb = rec.truth.w_b[idx]
    for i in range(4):
        assert np.allclose(si.gyro[idx, i], wb @ C[i], atol=1e-5)


def test_gait_realism_and_truth():
    rec = walk(path="loop170", mode="single", seed=4, mag_rate_hz=0, **IDEAL)
    tr = rec.truth
    q = tr.q
    pitch = np.degrees(np.arcsin(np.clip(2 * (q[:, 0] * q[:, 2] - q[:, 3] * q[:, 1]), -1, 1)))
    assert 30 < pitch.max() < 40 and -25 < pitch.min() < -15  # toe-off toe down 35, heel strike toe up 20
    rate = np.degrees(np.linalg.norm(tr.w_b, axis=1))
    assert rate.max() > 300  # swing / foot slap: several hundred deg/s
    # heel-strike impacts of several g on most strides
    sp = np.linalg.norm(tr.f_b, axis=1) / 9.81
    strikes = np.array(rec.meta["synth"]["stride_events_s"]["heel_strike"])
    peaks = [sp[int(s * 1000): int(s * 1000) + 12].max() for s in strikes]
    assert np.median(peaks) > 3.0
    # exactly still in stance, moving otherwise; stance ~ 40 % of the walking time
    st = tr.stance
    assert np.all(tr.v[st] == 0) and np.all(tr.w_b[st] == 0)
    walking = (rec.t_us > 5.5e6) & (rec.t_us < rec.t_us[-1] - 3.5e6)
    assert 0.3 < st[walking].mean() < 0.5
    # a closed loop returns to the start; its length is ~170 m; heading turned one full turn
    assert np.linalg.norm(tr.p[-1] - tr.p[0]) < 1e-9
    assert rec.meta["closed_loop"] is True and 165 < rec.meta["path_length_m"] < 175
    yaw = np.unwrap(np.arctan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]), 1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2)))
    assert yaw[-1] - yaw[0] == pytest.approx(2 * math.pi, abs=1e-6)
    # specific force at rest: +g on body z
    assert np.allclose(tr.f_b[0], [0, 0, 9.81])


def test_paths_stairs_and_long_walks():
    st = walk(path="stairs", mode="single", mag_rate_hz=0, truth_every=10, **IDEAL)
    z = st.truth.p[:, 2]
    assert z.max() == pytest.approx(12 * 0.17, abs=0.25) and abs(z[-1]) < 1e-9
    c = walk(path="corridor", mode="single", mag_rate_hz=0, truth_every=10, **IDEAL)
    assert np.ptp(c.truth.p[:, 0]) > 40 and np.linalg.norm(c.truth.p[-1]) < 1e-9
    lg = walk(path="corridor", mode="single", duration_s=400, mag_rate_hz=0, truth_every=100, **IDEAL)
    assert lg.duration_s >= 400 and np.linalg.norm(lg.truth.p[-1]) < 1e-8
    paused = walk(path="straight", length_m=10, mode="single", mag_rate_hz=0,
                  gait={"pauses": [[8.0, 6.0]]}, **IDEAL)
    plain = walk(path="straight", length_m=10, mode="single", mag_rate_hz=0, **IDEAL)
    assert paused.duration_s == pytest.approx(plain.duration_s + 6.0, abs=1e-3)


def test_noise_density_matches_the_datasheet():
    """White noise: one-sided PSD level 300 ug/sqrt(Hz) and 0.01 deg/s/sqrt(Hz), measured on int16 data."""
    rec = walk(path="straight", length_m=3.0, errors="residual", gait={"still_start_s": 70.0}, mag_rate_hz=0,
               seed=5)
    si = rec.si()
    still = slice(0, 65_000)
    for data, nd in ((si.accel, 300e-6 * 9.80665), (si.gyro, math.radians(0.01))):
        x = data[still].reshape(65_000, -1)
        fr, P = welch(x - x.mean(0), fs=1000.0, nperseg=1024, axis=0)
        band = (fr > 50) & (fr < 450)
        level = math.sqrt(P[band].mean())
        assert level == pytest.approx(nd, rel=0.03)


def test_sensor_model_terms():
    rng = np.random.default_rng(0)
    e = sm.draw_errors(rng, "datasheet")
    assert np.all(np.abs(e.accel.scale) <= 0.03) and np.all(np.abs(e.gyro.cross) <= 0.02)
    assert np.all(np.diag(e.gyro.cross) == 0)
    assert np.abs(e.gyro.bias).max() <= math.radians(5.0) and np.abs(e.accel.bias).max() <= 0.06 * 9.80665
    x = np.tile([0.0, 0.0, 9.81], (1000, 1))
    ch = sm.with_noise(e, False).accel
    y = sm.apply_channel(x, ch, 1000.0, rng)
    assert np.allclose(y, x @ ch.M.T + ch.bias)
    # Gauss-Markov bias: stationary standard deviation as configured, continuous across chunks
    ch = sm.ChannelErrors(bias_instability=0.01, bias_tau_s=0.05)
    st = sm.BiasState()
    parts = [sm.apply_channel(np.zeros((20_000, 3)), ch, 1000.0, rng, st) for _ in range(5)]
    y = np.concatenate(parts)
    assert y.std() == pytest.approx(0.01, rel=0.05)
    assert abs(parts[1][0] - parts[0][-1]).max() < 0.005  # no jump at a chunk boundary
    c, sat = sm.quantise(np.array([[0.0, 1.0, 1e9]]), 100.0)
    assert c.tolist() == [[0, 100, 32767]] and sat.tolist() == [True]


def test_magnetometer_ak8963_axes_and_field():
    rec = walk(path="straight", length_m=6.0, mode="array", seed=2, **IDEAL)
    si = rec.si()  # mag already in MPU sensor axes
    tr = rec.truth
    C = np.array(rec.meta["geometry"]["rotations"])
    k = rec.mag_t_us // 1000  # mag samples fall on every 10th imu sample
    R = np.stack([_rot(q) for q in tr.q[k]])
    for i in range(4):
        m_nav = np.einsum("nij,nj->ni", R, si.mag[:, i] @ C[i].T)
        assert np.allclose(m_nav, [0, 50 * math.cos(math.radians(70)), -50 * math.sin(math.radians(70))], atol=1e-3)
    raw = rec.mag[:, 0].astype(float) / rec.meta["sensors"][0]["mag_counts_per_uT"]
    assert np.allclose(raw @ AK8963_TO_SENSOR.T, si.mag[:, 0])
    assert rec.meta["mag_rate_hz"] == 100.0 and np.all(np.diff(rec.mag_t_us) == 10_000)


def test_local_magnetic_disturbance():
    dist = [{"center": [5.0, 0.0, 0.0], "radius_m": 1.0, "field_uT": [0.0, 0.0, 40.0]}]
    a = walk(path="straight", length_m=10.0, mode="single", **IDEAL).si()
    b = walk(path="straight", length_m=10.0, mode="single", disturbances=dist, **IDEAL).si()
    d = np.linalg.norm(b.mag[:, 0] - a.mag[:, 0], axis=1)
    assert d.max() > 20 and d[:100].max() < 0.01  # 1 nT counts of the unquantised mode


def test_determinism_by_seed(tmp_path):
    spec = dict(path="straight", length_m=6.0, seed=11)
    a, b = walk(**spec), walk(**spec)
    for name in ("accel", "gyro", "status", "mag"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    save(a, tmp_path / "a.rec")
    save(b, tmp_path / "b.rec")
    for f in ("meta.json", "imu.parquet", "mag.parquet", "truth.parquet"):
        assert (tmp_path / "a.rec" / f).read_bytes() == (tmp_path / "b.rec" / f).read_bytes(), f
    c = walk(**{**spec, "seed": 12})
    assert not np.array_equal(a.gyro, c.gyro)
    # a fault on sensor 3 leaves the other sensors' data untouched (independent random streams)
    d = walk(**spec, faults=[{"kind": "dying", "sensor": 3, "start_s": 6.0, "ramp_s": 1.0}])
    assert np.array_equal(a.gyro[:, :3], d.gyro[:, :3]) and not np.array_equal(a.gyro[:, 3], d.gyro[:, 3])


def test_chunking_is_invisible():
    """A walk longer than one chunk has no seam at the chunk boundary (bias states carried)."""
    rec = walk(path="straight", length_m=60.0, mode="single", seed=3, errors="residual", mag_rate_hz=0)
    si = rec.si()
    assert rec.n_samples > CHUNK + 100
    d = np.abs(np.diff(si.gyro[CHUNK - 50: CHUNK + 50, 0], axis=0)).max()
    d_ref = np.abs(np.diff(si.gyro[CHUNK - 150: CHUNK - 50, 0], axis=0)).max()
    assert d < 3 * d_ref


def test_faults_are_visible_in_the_data(tmp_path):
    faults = [
        {"kind": "stuck", "sensor": 0, "channel": "gyro", "start_s": 6.0, "end_s": 8.0},
        {"kind": "dropout", "sensor": 1, "start_s": 7.0, "end_s": 7.5},
        {"kind": "bias_jump", "sensor": 2, "channel": "gyro", "start_s": 9.0, "value": [0.05, 0.0, 0.0]},
        {"kind": "saturation", "sensor": 3, "channel": "accel", "start_s": 5.0, "end_s": 12.0, "level": 19.6},
        {"kind": "dying", "sensor": 3, "start_s": 12.0, "ramp_s": 2.0},
    ]
    rec = walk(path="straight", length_m=20.0, seed=8, faults=faults)
    rec = load(save(rec, tmp_path / "f.rec"))
    si = rec.si()
    t = rec.t_us * 1e-6
    # stuck: gyro of sensor 0 frozen exactly, accel and other sensors still live
    w = (t >= 6.0) & (t < 8.0)
    assert np.all(rec.gyro[w, 0] == rec.gyro[np.flatnonzero(w)[0], 0])
    assert np.ptp(rec.accel[w, 0, 2]) > 10 and np.ptp(rec.gyro[w, 1, 0]) > 10
    # dropout: missing status and NaN in SI
    w = (t >= 7.0) & (t < 7.5)
    assert np.all(rec.status[w, 1] & STATUS_MISSING) and not np.any(rec.status[~w, 1] & STATUS_MISSING)
    assert np.isnan(si.gyro[w, 1]).all()
    # bias jump: stance mean of sensor 2 gyro x (vs sensor 1, same motion) shifts by 0.05 rad/s
    st = rec.truth.stance
    before, after = st & (t > 5.5) & (t < 9.0), st & (t > 9.0)
    diff = lambda m: np.nanmean(si.gyro[m, 2] @ np.array(rec.meta["geometry"]["rotations"])[2].T, axis=0)
    jump_body = diff(after) - diff(before)
    C2 = np.array(rec.meta["synth"]["true_rotations"])[2]
    assert np.linalg.norm(jump_body - C2 @ np.array([0.05, 0, 0])) < 0.01
    # saturation: |accel| clipped at 19.6 m/s^2 and flagged
    w = (t >= 5.0) & (t < 12.0)
    assert np.nanmax(np.abs(si.accel[w, 3])) <= 19.6 + 0.01
    assert np.any(rec.status[w, 3] & STATUS_SATURATED) and np.nanmax(np.abs(si.accel[w, 2])) > 25
    # dying: noise grows over the ramp, then the sensor is gone
    ramp = (t >= 13.0) & (t < 14.0) & st
    calm = (t > 1.0) & (t < 4.0)
    assert np.nanstd(si.gyro[ramp, 3, 0]) > 5 * np.std(si.gyro[calm, 3, 0])
    dead = t >= 14.0
    assert np.all(rec.status[dead, 3] & STATUS_MISSING) and np.all(rec.mag_status[rec.mag_t_us >= 14e6, 3] & STATUS_MISSING)
    # the truth says which/when: SPEC fault-mask bits 4c + i (c: 0 gyro, 1 accel, 2 mag)
    fm = rec.truth.fault_mask
    assert fm is not None
    assert np.all(fm[(t >= 6.0) & (t < 8.0)] & (1 << 0)) and not np.any(fm[t < 5.0])
    assert np.all(fm[t >= 12.0] & ((1 << 3) | (1 << 7) | (1 << 11)))
    assert [f["kind"] for f in rec.meta["faults"]] == [f["kind"] for f in faults]
    assert rec.meta["faults"][4]["dead_from_s"] == 14.0


def test_spec_validation():
    with pytest.raises(SpecError, match="unknown synth key 'pathh'"):
        normalise_spec({"pathh": "loop170"})
    with pytest.raises(SpecError, match="path: expected one of"):
        normalise_spec({"path": "moon"})
    with pytest.raises(SpecError, match=r"faults\[0\] \(stuck\): missing \['start_s'\]"):
        normalise_spec({"faults": [{"kind": "stuck", "sensor": 0}]})
    with pytest.raises(SpecError, match=r"faults\[0\].sensor: expected 0..0"):
        normalise_spec({"mode": "single", "faults": [{"kind": "stuck", "sensor": 1, "start_s": 1}]})
    with pytest.raises(SpecError, match="gait.speed: unknown"):
        normalise_spec({"gait": {"speed": 2}})
    with pytest.raises(SpecError, match="mag_rate_hz: must divide"):
        normalise_spec({"mag_rate_hz": 300})


def test_cli_synth_and_import(tmp_path, capsys):
    from pyranav.cli import main

    spec = tmp_path / "s.yaml"
    spec.write_text("path: straight\nlength_m: 5\nmode: single\nseed: 2\ngait: {cadence_spm: 100}\n")
    out = tmp_path / "w.rec"
    assert main(["synth", "--spec", str(spec), "--set", "mag_rate_hz=50", "--out", str(out),
                 "--json", str(tmp_path / "s.json"), "-q"]) == 0
    rec = load(out)
    assert rec.n_sensors == 1 and rec.meta["mag_rate_hz"] == 50.0
    assert rec.meta["synth"]["spec"]["gait"] == {"cadence_spm": 100}
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["n_samples"] == rec.n_samples and summary["generate_s"] > 0
    assert main(["synth", "--set", "nope=1", "--out", str(tmp_path / "x.rec"), "-q"]) == 2
    assert "unknown synth key 'nope'" in capsys.readouterr().err
    assert not (tmp_path / "x.rec").exists()
    # export to CSV and import it back
    csv = tmp_path / "w.csv"
    assert main(["export", str(out), "--csv", str(csv), "--raw", "-q"]) == 0
    assert main(["import", str(csv), "--out", str(tmp_path / "back.rec"), "-q"]) == 0
    back = load(tmp_path / "back.rec")
    assert np.array_equal(back.accel, rec.accel) and back.accel.dtype == np.int16
    assert np.allclose(back.si().mag, rec.si().mag)


def test_full_scale_saturation_and_temperature_drift():
    """At +-2 g the heel-strike impacts saturate: counts at the int16 limit and STATUS_SATURATED; a temperature ramp
    moves the stance-mean gyro output by temp_coeff * dT."""
    rec = walk(path="straight", length_m=8.0, mode="single", accel_fs_g=2, mag_rate_hz=0, seed=3)
    sat = (rec.status[:, 0] & STATUS_SATURATED) != 0
    assert sat.any() and np.all(np.abs(rec.accel[sat, 0].astype(np.int32)).max(axis=1) >= 32767)
    assert not sat[:4000].any()  # standing still: nowhere near 2 g
    a = walk(path="straight", length_m=8.0, mode="single", errors="datasheet", noise=False, quantise=False,
             mag_rate_hz=0, seed=3)
    b = walk(path="straight", length_m=8.0, mode="single", errors="datasheet", noise=False, quantise=False,
             mag_rate_hz=0, seed=3, temp_drift_C=20.0)
    tc = np.array(b.meta["synth"]["sensor_errors"][0]["gyro"]["temp_coeff"])
    d = b.si().gyro[-1, 0] - a.si().gyro[-1, 0]
    assert np.allclose(d, 20.0 * tc, atol=1e-6) and np.abs(tc).max() > 0


def test_example_specs_are_valid():
    from pathlib import Path
    from bench.synth import load_spec
    specs = sorted((Path(__file__).resolve().parent.parent / "bench" / "synth" / "specs").glob("*.yaml"))
    assert len(specs) >= 5
    for f in specs:
        spec = load_spec(f)
        assert spec["path"] in motion.PATHS, f
    demo = load_spec(specs[[f.name for f in specs].index("faults_demo.yaml")])
    assert {f["kind"] for f in demo["faults"]} == {"bias_jump", "stuck", "dropout", "saturation", "dying"}
    bad = Path(specs[0]).parent.parent / "nonexistent.yaml"
    with pytest.raises(SpecError, match="cannot read the spec"):
        load_spec(bad)


def test_cli_inspect_and_int16_import(tmp_path, capsys):
    from pyranav.cli import main
    out = tmp_path / "w.rec"
    assert main(["synth", "--path", "straight", "--length", "4", "--no-quantise", "--out", str(out), "-q"]) == 0
    assert main(["inspect", str(out), "--json", str(tmp_path / "i.json")]) == 0
    text = capsys.readouterr().out
    assert "synth, 4 sensor(s) (array)" in text and "counts int32" in text
    info = json.loads((tmp_path / "i.json").read_text())
    assert info["has_truth"] is True and info["count_dtype"] == "int32" and len(info["sensors"]) == 4
    assert main(["import", str(out), "--int16", "--out", str(tmp_path / "q.rec"), "-q"]) == 0
    q = load(tmp_path / "q.rec")
    assert q.accel.dtype == np.int16 and np.allclose(q.si().accel, load(out).si().accel, atol=9.80665 / 2048)


def test_optional_stance_sway():
    """gait.stance_sway_*: the planted foot rocks a little (small but nonzero v and w in stance), still exactly
    consistent: a stride's start and end stay still and the loop still closes."""
    kw = dict(path="corridor", mode="single", mag_rate_hz=0, truth_every=1, **IDEAL)
    rec = walk(gait={"stance_sway_deg": 0.3, "stance_sway_mm": 0.5}, **kw)
    st = rec.truth.stance
    v, w = np.abs(rec.truth.v[st]).max(), np.degrees(np.abs(rec.truth.w_b[st]).max())
    assert 1e-4 < v < 0.01 and 0.1 < w < 5.0
    assert np.linalg.norm(rec.truth.p[-1]) < 1e-9
    ff = (np.array(rec.meta["synth"]["stride_events_s"]["foot_flat"]) * 1000).astype(int)
    assert np.all(rec.truth.v[ff + 2] == 0)  # still right after foot-flat (the sway starts later)


def test_gap_fault_and_crop(tmp_path):
    rec = walk(path="straight", length_m=8.0, seed=4, faults=[{"kind": "gap", "start_s": 6.0, "end_s": 6.25}])
    rec = load(save(rec, tmp_path / "g.rec"))
    d = np.diff(rec.seq)
    assert list(np.unique(d)) == [1, 251] and np.diff(rec.t_us).max() == 251_000
    assert len(rec.truth.t_us) == rec.n_samples + 250  # the truth is complete
    assert np.all(np.diff(rec.mag_t_us)[np.diff(rec.mag_t_us) != 10_000] == 260_000)
    assert rec.truth.fault_mask is None or not rec.truth.fault_mask.any()
    part = rec.crop(2.0, 4.0)
    assert part.n_samples == 2000 and part.t_us[0] == 2_000_000 and part.truth.t_us[-1] == 3_999_000
    assert len(part.mag_t_us) == 200 and part.meta["closed_loop"] is False
    with pytest.raises(ValueError, match="leaves no samples"):
        rec.crop(100.0)
    with pytest.raises(SpecError, match="end_s must be after"):
        normalise_spec({"faults": [{"kind": "gap", "start_s": 3.0, "end_s": 2.0}]})


# ------------------------------------------------------------------ every fault kind from the CLI; gaps (issue 11)

def _window(rec, f):
    t = rec.t_us * 1e-6
    return (t >= f["start_s"]) & (t < (f.get("end_s") or np.inf))


def _stuck(rec, f):
    w = _window(rec, f)
    return np.all(rec.gyro[w, 1] == rec.gyro[np.flatnonzero(w)[0], 1]) and np.ptp(rec.gyro[~w, 1, 2]) > 10


def _bias_jump(rec, f):
    # the same motion on sensors 0 and 1: the bias step shows in their stance-mean difference, in sensor axes
    si, st = rec.si(), rec.truth.stance
    t = rec.t_us * 1e-6
    C = np.array(rec.meta["synth"]["true_rotations"])
    body = np.einsum("sij,nsj->nsi", C, si.gyro)
    d = lambda m: body[m, 1].mean(0) - body[m, 0].mean(0)
    step = d(st & (t > f["start_s"] + 0.5)) - d(st & (t < f["start_s"]) & (t > 0.5))
    return np.linalg.norm(step - C[1] @ np.array(f["value"])) < 0.01


def _dropout(rec, f):
    w = _window(rec, f)
    return bool(np.all(rec.status[w, 1] & STATUS_MISSING) and not np.any(rec.status[~w, 1] & STATUS_MISSING))


def _saturation(rec, f):
    w = _window(rec, f)
    a = np.abs(rec.si().accel)
    return a[w, 1].max() <= f["level"] + 0.01 and a[w, 0].max() > f["level"] + 1 and np.any(rec.status[w, 1] & STATUS_SATURATED)


def _dying(rec, f):
    dead = rec.t_us * 1e-6 >= f["start_s"] + f["ramp_s"]
    return bool(np.all(rec.status[dead, 1] & STATUS_MISSING) and not np.any(rec.status[~dead, 1] & STATUS_MISSING))


def _gap(rec, f):
    lo, hi = f["start_s"] * 1e6, f["end_s"] * 1e6
    return (not np.any((rec.t_us >= lo) & (rec.t_us < hi)) and rec.meta["gaps"]["count"] == 1
            and len(rec.truth.t_us) == rec.n_samples + int((hi - lo) / 1000))


FAULT_CASES = {
    "stuck": ({"kind": "stuck", "sensor": 1, "channel": "gyro", "start_s": 2.0, "end_s": 3.0}, _stuck),
    "bias_jump": ({"kind": "bias_jump", "sensor": 1, "channel": "gyro", "start_s": 3.0, "value": [0.0, 0.04, 0.0]},
                  _bias_jump),
    "dropout": ({"kind": "dropout", "sensor": 1, "start_s": 2.0, "end_s": 2.5}, _dropout),
    "saturation": ({"kind": "saturation", "sensor": 1, "channel": "accel", "start_s": 1.0, "level": 12.0}, _saturation),
    "dying": ({"kind": "dying", "sensor": 1, "start_s": 2.0, "ramp_s": 1.0}, _dying),
    "gap": ({"kind": "gap", "start_s": 2.0, "end_s": 2.4}, _gap),
}


def test_every_fault_kind_has_a_cli_case():
    from bench.cli import SYNTH_FAULT_KINDS
    from bench.synth import FAULT_KINDS
    assert set(FAULT_CASES) == set(FAULT_KINDS) == set(SYNTH_FAULT_KINDS)  # the tests and `synth --help`


@pytest.mark.parametrize("kind", sorted(FAULT_CASES))
def test_cli_makes_every_fault_kind(tmp_path, capsys, kind):
    """`pyranav synth --fault JSON` makes each documented kind; the recording shows it and the truth says it."""
    from pyranav.cli import main
    fault, visible = FAULT_CASES[kind]
    out = tmp_path / f"{kind}.rec"
    assert main(["synth", "--path", "straight", "--length", "3", "--seed", "3", "--errors", "residual",
                 "--fault", json.dumps(fault), "--out", str(out), "-q"]) == 0, capsys.readouterr().err
    rec = load(out)
    assert [f["kind"] for f in rec.meta["faults"]] == [kind]
    assert visible(rec, fault), kind
    if kind == "gap":
        assert rec.truth.fault_mask is None or not rec.truth.fault_mask.any()  # rows lost, no sensor at fault
    else:
        bits = rec.truth.fault_mask[np.searchsorted(rec.truth.t_us, rec.t_us)]
        assert np.any(bits & (1 << (4 * {"gyro": 0, "accel": 1}.get(fault.get("channel"), 0) + 1)))


def test_cli_gap_in_a_subprocess(tmp_path):
    """The case of the issue: a documented kind the CLI could not make (exit 2 before, a traceback with a spec file)."""
    import subprocess
    import sys
    spec = tmp_path / "g.yaml"
    spec.write_text("path: straight\nlength_m: 3\nfaults: [{kind: gap, start_s: 2.0, end_s: 2.4}]\n")
    out = tmp_path / "g.rec"
    cli = subprocess.run([sys.executable, "-m", "pyranav", "synth", "--spec", str(spec), "--fault",
                          '{"kind": "gap", "start_s": 4.0, "end_s": 4.1}', "--out", str(out), "-q"],
                         capture_output=True, text=True, timeout=300)
    assert cli.returncode == 0 and "Traceback" not in cli.stderr, cli.stderr
    assert load(out).meta["gaps"]["count"] == 2


def test_gapped_walk_truth_is_consistent():
    """A gap removes rows and nothing else: the kept rows are exactly those of the same walk without it, the truth is
    that walk's complete truth (what the foot did during the gap), and meta/gaps() say where rows are missing."""
    kw = dict(path="straight", length_m=6.0, seed=11, errors="residual",
              faults=[{"kind": "dropout", "sensor": 2, "start_s": 1.0, "end_s": 1.5}])
    full = walk(**kw)
    gapped = walk(**{**kw, "faults": kw["faults"] + [{"kind": "gap", "start_s": 3.0, "end_s": 3.5},
                                                     {"kind": "gap", "start_s": 6.0, "end_s": 6.1}]})
    t = full.t_us
    keep = ~(((t >= 3_000_000) & (t < 3_500_000)) | ((t >= 6_000_000) & (t < 6_100_000)))
    assert gapped.n_samples == full.n_samples - 600 == int(keep.sum())
    for name in ("t_us", "seq", "accel", "gyro", "status"):
        assert np.array_equal(getattr(gapped, name), getattr(full, name)[keep]), name
    mk = ~(((full.mag_t_us >= 3_000_000) & (full.mag_t_us < 3_500_000))
           | ((full.mag_t_us >= 6_000_000) & (full.mag_t_us < 6_100_000)))
    assert np.array_equal(gapped.mag, full.mag[mk]) and np.array_equal(gapped.mag_t_us, full.mag_t_us[mk])
    for name in ("t_us", "p", "v", "q", "stance", "f_b", "w_b", "fault_mask"):
        assert np.array_equal(getattr(gapped.truth, name), getattr(full.truth, name)), name
    gapped.validate()
    g = gapped.meta["gaps"]
    assert g["count"] == 2 and g["missing_samples"] == 600 and g["total_s"] == pytest.approx(0.602)
    assert [(x.index, x.missing) for x in gapped.gaps()] == [(3000, 500), (5500, 100)]
    assert [f.get("rows_removed") for f in gapped.meta["faults"]] == [None, 500, 100]
    # truth at the first sample after the gap: where the foot really is, 0.5 s of walking later
    k = gapped.gaps()[0].index
    j = np.searchsorted(gapped.truth.t_us, gapped.t_us[k])
    assert gapped.truth.t_us[j] == gapped.t_us[k] == 3_500_000
    with pytest.raises(SpecError, match="the gaps remove every sample"):
        walk(path="straight", length_m=2.0, faults=[{"kind": "gap", "start_s": 0.0, "end_s": 1000.0}])
    with pytest.raises(SpecError, match=r"faults\[0\].start_s: expected a number of seconds >= 0"):
        normalise_spec({"faults": [{"kind": "gap", "start_s": "soon", "end_s": 2.0}]})
    # a spec saved by an earlier version (sensor None / channel all on a gap) still normalises
    assert normalise_spec({"faults": [{"kind": "gap", "start_s": 1.0, "end_s": 2.0, "sensor": None,
                                       "channel": "all"}]})["faults"] == [{"kind": "gap", "start_s": 1.0, "end_s": 2.0}]
