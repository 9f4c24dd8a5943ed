"""Each calibration estimator against synthetic truth (bench.synth.calibration sessions, seeded)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bench.synth.calibration import calibration_session
from calibration.accel import G0, accel_crb, fit_accel, pooled_mean_cov
from calibration.alignment import align
from calibration.ellipsoid import fit_ellipsoid
from calibration.errors import CalibrationError
from calibration.mag import fit_mag
from calibration.noise import allan, read_out
from calibration.session import SolveOptions, solve
from calibration.static import StaticParams, detect_static


@pytest.fixture(scope="module")
def session36():
    rec = calibration_session(36, seed=101, rate_hz=500)
    return rec, solve(rec, SolveOptions())


@pytest.fixture(scope="module")
def session36_full():
    rec = calibration_session(36, seed=101, rate_hz=500)
    return rec, solve(rec, SolveOptions(model="full"))


def _truth(rec, i):
    return rec.meta["calibration_truth"]["sensors"][i]


def test_static_detection_finds_every_pose_with_its_times():
    rec = calibration_session(12, seed=3, rate_hz=200, hold_s=4.0, move_s=2.0)
    t = rec.t_us * 1e-6
    ivs = detect_static(t, rec.accel.reshape(len(t), -1).astype(float), rec.gyro.reshape(len(t), -1).astype(float))
    truth = rec.meta["calibration_truth"]["poses_s"]
    acc = [iv for iv in ivs if iv.accepted]
    assert len(acc) == len(truth) == 12
    for iv, (a, b) in zip(acc, truth):
        # inside the true still interval, losing at most window/2 + trim at each end
        assert a - 1e-6 <= iv.t0 <= a + 0.45
        assert b - 0.45 <= iv.t1 <= b + 1e-6
        assert iv.mask.sum() / 200.0 >= 3.0


def test_static_detection_bridges_a_short_bump_and_keeps_one_pose():
    rec = calibration_session(12, seed=4, rate_hz=200)
    t = rec.t_us * 1e-6
    acc = rec.accel.astype(float).copy()
    a, b = rec.meta["calibration_truth"]["poses_s"][3]
    i0 = int((a + 2.0) * 200)
    acc[i0:i0 + 10] += 400.0 * np.sin(np.arange(10))[:, None, None]   # 50 ms knock, all sensors
    ivs = [iv for iv in detect_static(t, acc.reshape(len(t), -1), rec.gyro.reshape(len(t), -1).astype(float))
           if iv.accepted]
    assert len(ivs) == 12
    iv = ivs[3]
    assert iv.t0 < a + 0.5 and iv.t1 > b - 0.5
    # the bump samples are left out of the pose
    assert not iv.mask[i0 - iv.start:i0 - iv.start + 10].any()


def test_static_detection_rejects_a_pose_held_too_short():
    rec = calibration_session(12, seed=5, rate_hz=200, hold_s=4.0)
    t = rec.t_us * 1e-6
    ivs = detect_static(t, rec.accel.reshape(len(t), -1).astype(float), None, StaticParams(hold_s=5.0))
    # the first pose (initial still + hold = 6 s) passes, the 4 s holds are too short for a 5 s hold time
    assert ivs[0].accepted
    assert sum(iv.accepted for iv in ivs) == 1
    assert "motion during the pose" in ivs[1].reason


def test_ellipsoid_fit_is_exact_on_noiseless_points():
    rng = np.random.default_rng(0)
    u = rng.normal(size=(40, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    A = np.array([[1.05, 0.02, -0.01], [0.0, 0.97, 0.03], [0.0, 0.0, 1.02]])
    c = np.array([30.0, -12.0, 7.0])
    x = u @ np.linalg.inv(A).T * 50.0 + c
    e = fit_ellipsoid(x)
    np.testing.assert_allclose(e.centre, c, atol=1e-8)
    np.testing.assert_allclose(e.shape, (A.T @ A) / 2500.0, rtol=1e-8)
    assert e.rms_rel < 1e-10


def test_accel_imutk_matches_truth_within_crb(session36):
    rec, res = session36
    z = {"b": [], "k": [], "t": []}
    for sr in res.sensors:
        e = _truth(rec, sr.index)["est"]
        a = sr.accel
        kt = np.array(e["accel_k"])
        Ct = np.array(e["accel_C"])
        Ut = np.linalg.cholesky(Ct.T @ Ct).T
        nv = np.full(3, (rec.meta["calibration_truth"]["accel_sigma_sample_mps2"] * sr.accel_cps) ** 2)
        counts = np.array([p.mask.sum() for p in res.poses], float)
        crb = np.sqrt(np.diag(accel_crb(Ut, np.array(e["accel_bias_counts"]), sr.dirs, counts, nv)))
        z["b"] += list((a.bias - e["accel_bias_counts"]) / crb[:3])
        z["k"] += list((a.params[3:6] - kt) / crb[3:6])
        z["t"] += list((a.params[6:9] - e["accel_t"]) / crb[6:9])
        # the fit's own uncertainty agrees with the CRB (same information, estimated noise)
        np.testing.assert_allclose(a.sigma, crb, rtol=0.35)
        assert 0.3 < a.chi2_dof < 2.5
        assert np.sqrt(np.mean(a.resid_after ** 2)) < 0.3e-3 * G0
        assert np.sqrt(np.mean(a.resid_before ** 2)) > 5e-3 * G0
    for k, v in z.items():
        rms = float(np.sqrt(np.mean(np.square(v))))
        assert 0.4 < rms < 2.0, (k, rms)


def test_accel_full_model_gives_the_same_body_frame_matrix(session36, session36_full):
    rec, r1 = session36
    _, r2 = session36_full
    for s1, s2 in zip(r1.sensors, r2.sensors):
        np.testing.assert_allclose(s2.accel.resid_after, s1.accel.resid_after, atol=2e-6)
        C2 = s2.accel.matrix
        assert np.allclose(C2, C2.T)                      # symmetric cross-coupling
    D = []
    for j in range(4):
        M1 = r1.alignment.rotations[j] @ r1.sensors[j].accel.matrix
        M2 = r2.alignment.rotations[j] @ r2.sensors[j].accel.matrix
        D.append(M2 @ np.linalg.inv(M1))
    # raw counts -> body: both models with their mounting rotations agree up to ONE common rotation (the array
    # frame is defined by the mean of the sensors, whose calibrated frames differ between the models)
    for d in D:
        assert np.abs(d @ d.T - np.eye(3)).max() < 2e-4
        assert np.abs(d - D[0]).max() < 5e-4


def test_accel_fit_on_raw_counts_with_mid_scale_offsets():
    rng = np.random.default_rng(7)
    n = 24
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    C = np.diag(1 / np.array([420.0, 380.0, 455.0])) @ np.array([[1, 0.01, -0.02], [0, 1, 0.015], [0, 0, 1.0]])
    b = np.array([32768 + 310.0, 32768 - 150.0, 32768 + 40.0])
    means = (u * G0) @ np.linalg.inv(C).T + b + rng.normal(0, 0.3, (n, 3))
    fit = fit_accel(means, np.full(n, 400.0), np.full(3, 36.0))
    np.testing.assert_allclose(fit.bias, b, atol=2.0)
    Q, U = np.linalg.qr(C)
    U = np.diag(np.sign(np.diag(U))) @ U
    k = np.diag(U)
    np.testing.assert_allclose(fit.params[3:6], k, rtol=5e-4)
    np.testing.assert_allclose(fit.params[6:9], [U[0, 1] / k[1], U[0, 2] / k[2], U[1, 2] / k[2]], atol=5e-4)


def test_gyro_bias_scale_and_misalignment_against_truth(session36):
    rec, res = session36
    for sr in res.sensors:
        e = _truth(rec, sr.index)["est"]
        g = sr.gyro
        bias_err = (g.bias - np.array(e["gyro_bias_counts"])) / sr.gyro_cps
        assert np.abs(np.degrees(bias_err)).max() < 0.005          # deg/s, from ~2 deg/s
        D = g.matrix @ np.linalg.inv(np.array(e["gyro_C"])) - np.eye(3)
        assert np.abs(np.diag(D)).max() < 1e-3                     # scale < 1000 ppm (from 3 %)
        assert np.abs(D[~np.eye(3, dtype=bool)]).max() < 1e-3      # misalignment < 1 mrad (from 2 %)
        assert np.sqrt(np.mean(g.resid_after ** 2)) < 0.1 * np.sqrt(np.mean(g.resid_before ** 2))


def test_magnetometer_hard_and_soft_iron_against_truth(session36):
    rec, res = session36
    for sr in res.sensors:
        t = _truth(rec, sr.index)
        cm = rec.meta["sensors"][sr.index]["mag_counts_per_uT"]
        m = sr.mag
        np.testing.assert_allclose(m.hard_iron / cm, t["mag_hard_uT"], atol=0.1)
        # S (m - h) = field * unit vector: S ~ inverse of the truth distortion (up to a rotation: S symmetric)
        Mm = np.array(t["mag_M"])
        P = m.soft_iron * cm @ Mm
        PP = P @ P.T
        # a rotation times the scale F/50: the absolute field is not known to the fit (F = fitted radius)
        np.testing.assert_allclose(PP / PP.trace() * 3, np.eye(3), atol=3e-3)
        np.testing.assert_allclose(np.sqrt(PP.trace() / 3), m.field_uT / 50.0, rtol=1e-3)
        assert abs(m.field_uT - 50.0) < 3.0
        assert m.coverage > 0.8


def test_magnetometer_refuses_poor_coverage_and_non_ellipsoids():
    rng = np.random.default_rng(1)
    th = rng.uniform(0, 2 * np.pi, 500)
    ring = np.c_[np.cos(th), np.sin(th), 0.05 * rng.normal(size=500)] * 45 + [10, -5, 3]   # one plane only
    with pytest.raises(CalibrationError, match="cover"):
        fit_mag(ring)
    u = rng.normal(size=(800, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    dist = u * 45 * (1 + 0.3 * np.sign(u[:, 0:1]) * u[:, 0:1] ** 2) + 0.5 * rng.normal(size=(800, 3))
    dist[::7] *= 1.4                                                # local disturbances: not an ellipsoid
    with pytest.raises(CalibrationError, match="not an ellipsoid|deviate"):
        fit_mag(dist)
    flat = u * [45, 45, 10]
    with pytest.raises(CalibrationError, match="axis ratio"):
        fit_mag(flat)


def test_array_alignment_against_truth(session36):
    rec, res = session36
    tr = rec.meta["calibration_truth"]["sensors"]
    Rt = np.array([s["est"]["mount_R"] for s in tr])
    et = Rotation.from_matrix(np.einsum("sij,skj->sik", Rt, res.nominal)).as_rotvec()
    G = Rotation.from_rotvec(-et.mean(axis=0)).as_matrix()
    Rt = np.einsum("ij,sjk->sik", G, Rt)
    for i in range(4):
        err = np.linalg.norm(Rotation.from_matrix(res.alignment.rotations[i].T @ Rt[i]).as_rotvec())
        assert err < 0.5e-3
        # the mounting errors themselves were ~1 deg: the estimate moved far from nominal
        assert np.linalg.norm(res.alignment.errors_mrad[i]) > 5.0
    # gauge: mean mounting error is zero
    assert np.abs(res.alignment.errors_mrad.mean(axis=0)).max() < 1e-6
    # the angular rate shared by all sensors during the turns confirms the gravity-based rotations
    assert res.rate_check["samples"] > 1000
    assert max(res.rate_check["angle_mrad"]) < 0.5


def test_alignment_recovers_rotation_about_gravity_from_multiple_poses():
    rng = np.random.default_rng(2)
    v = rng.normal(size=(10, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    nominal = np.stack([np.eye(3)] * 3)
    true = np.stack([Rotation.from_rotvec(r).as_matrix() for r in ([0, 0, 0.02], [0.01, 0, -0.01], [0, -0.015, 0])])
    mean = Rotation.from_matrix(true).mean().as_matrix()
    dirs = np.einsum("sji,kj->ski", true, v)                       # u = R^T v (noiseless)
    ali = align(dirs, nominal)
    e = Rotation.from_matrix(np.einsum("sij,skj->sik", true, nominal)).as_rotvec()
    G = Rotation.from_rotvec(-e.mean(axis=0)).as_matrix()
    for i in range(3):
        assert np.abs(ali.rotations[i] - G @ true[i]).max() < 1e-6
    assert np.abs(G - mean.T).max() < 1e-4           # the frame is turned back by the mean error


def test_allan_white_noise_density_and_bias_instability():
    rng = np.random.default_rng(3)
    fs = 200.0
    N = 2e-3                                                       # unit/sqrt(Hz), continuous
    x = rng.normal(0, N * np.sqrt(fs), (60000, 3))
    x[:, 2] += np.cumsum(rng.normal(0, 1e-4, 60000))               # a random walk on z
    c = allan(x, fs)
    out = read_out(c, fs)
    for a in range(2):
        assert abs(out[a].white / N - 1) < 0.1
        assert abs(out[a].sigma_sample / (N * np.sqrt(fs)) - 1) < 0.1
    assert out[2].random_walk is not None
    K = 1e-4 * np.sqrt(fs)                                         # unit/sqrt(s)
    assert 0.5 < out[2].random_walk / K < 2.0
    assert out[0].bias_instability < out[0].white                  # flat white noise: no instability floor


def test_crb_scales_with_pose_count_and_noise():
    from bench.synth.calibration import fibonacci_dirs
    C = np.eye(3) / 1000.0
    b = np.zeros(3)
    s12 = np.sqrt(np.diag(accel_crb(C, b, fibonacci_dirs(12), np.full(12, 4000.0), np.full(3, 100.0))))
    s48 = np.sqrt(np.diag(accel_crb(C, b, fibonacci_dirs(48), np.full(48, 4000.0), np.full(3, 100.0))))
    s48b = np.sqrt(np.diag(accel_crb(C, b, fibonacci_dirs(48), np.full(48, 4000.0), np.full(3, 400.0))))
    np.testing.assert_allclose(s12 / s48, 2.0, rtol=0.15)          # 4x the poses -> half the sigma
    assert abs(np.mean(s12 / s48) - 2.0) < 0.06
    np.testing.assert_allclose(s48b / s48, 2.0, rtol=1e-9)         # 2x the noise -> 2x the sigma
    # isotropic design: bias sigma = sigma_mean * sqrt(3 / n) / sqrt(1) in the ideal case
    sig_mean = 10.0 / np.sqrt(4000.0)
    assert 0.9 < s48[0] / (sig_mean * np.sqrt(3 / 48)) < 1.2


def test_pooled_noise_sees_correlated_noise():
    rng = np.random.default_rng(4)
    w = rng.normal(0, 1.0, (20000, 3))
    seg = np.convolve(w[:, 0], np.ones(4) / 4, mode="same")       # low-pass: 4-sample correlation
    segs = [np.c_[seg[i:i + 2000], seg[i:i + 2000], seg[i:i + 2000]] for i in range(0, 20000, 2000)]
    v = pooled_mean_cov(segs)
    # variance of a mean of n samples = v / n; white-equivalent is 1.0 (sum of the filter taps squared x 16)
    assert 0.7 < v[0] < 1.3


def test_temperature_drift_session_still_calibrates_and_records_temperature():
    from calibration import calfile
    rec = calibration_session(18, seed=5, rate_hz=200, temp_drift=True)
    res = solve(rec)
    doc = calfile.build_document(res)
    lo, hi = rec.meta["calibration_truth"]["temperature_C"]
    assert lo < doc["temperature_C"] < hi and hi - lo > 3.0
    for sr in res.sensors:
        e = _truth(rec, sr.index)["est"]
        D = sr.gyro.matrix @ np.linalg.inv(np.array(e["gyro_C"])) - np.eye(3)
        assert np.abs(np.diag(D)).max() < 1e-3     # the per-pose bias interpolation follows the gyro drift
        # the accelerometer bias drifts too (datasheet tempco, no temperature model): the gravity directions move
        # by a few mrad, which shows as a gyro-to-accel misalignment of that size
        assert np.abs(D).max() < 5e-3
        # the per-pose biases follow the thermal drift of the truth (first vs last pose)
        t = _truth(rec, sr.index)
        mid = np.array([(p.t0 + p.t1) / 2 for p in (res.poses[0], res.poses[-1])])
        temp = 25.0 + 8.0 * (1 - np.exp(-mid / 120.0))
        want = np.array(t["gyro_tempco_radps_per_C"]) * (temp[1] - temp[0]) * sr.gyro_cps
        got = sr.gyro.bias_per_pose[-1] - sr.gyro.bias_per_pose[0]
        np.testing.assert_allclose(got, want, atol=1.2)             # counts: drift up to ~3, noise 0.35 rms
