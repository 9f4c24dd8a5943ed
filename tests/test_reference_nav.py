"""Navigation blocks: quaternions, alignment, strapdown, detectors, EKF predict/update/yaw lock."""

import math

import numpy as np

from reference import detectors as det
from reference import ekf
from reference import ins

G = 9.81


def test_quaternion_basics():
    q = ins.euler_to_quat(0.1, -0.2, 1.0)
    R = ins.quat_to_rot(q)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(ins.rot_to_euler(R), (0.1, -0.2, 1.0), atol=1e-12)
    # exp of a rotation about z by 90 deg maps body x to nav y
    qz = ins.quat_exp(np.array([0.0, 0.0, math.pi / 2]))
    np.testing.assert_allclose(ins.quat_to_rot(qz) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    # composition: R(p (x) q) = R(p) R(q)
    p = ins.euler_to_quat(0.3, 0.1, -0.5)
    np.testing.assert_allclose(ins.quat_to_rot(ins.quat_mul(p, q)), ins.quat_to_rot(p) @ R, atol=1e-12)


def test_alignment_roll_pitch_heading():
    q_true = ins.euler_to_quat(0.05, -0.08, 0.7)
    R = ins.quat_to_rot(q_true)
    f_b = R.T @ [0, 0, G]
    m_n = np.array([0.0, 20.0, -45.0])  # north and down
    m_b = R.T @ m_n
    q = np.empty(4)
    bg = np.empty(3)
    norm, dip = ins.align(f_b, np.array([0.01, 0.0, -0.02]), m_b, True, True, q, bg)
    np.testing.assert_allclose(ins.rot_to_euler(ins.quat_to_rot(q)), (0.05, -0.08, 0.7), atol=1e-12)
    np.testing.assert_allclose(bg, [0.01, 0.0, -0.02])
    assert abs(norm - np.linalg.norm(m_n)) < 1e-9 and abs(dip - math.atan2(45, 20)) < 1e-12
    ins.align(f_b, np.zeros(3), np.full(3, np.nan), True, True, q, bg)
    assert abs(ins.rot_to_euler(ins.quat_to_rot(q))[2]) < 1e-12  # no mag: yaw 0


def test_strapdown_constant_rate_and_acceleration():
    q = np.array([1.0, 0, 0, 0])
    v = np.zeros(3)
    p = np.zeros(3)
    fn = np.empty(3)
    dt = 0.001
    nan3 = np.full(3, np.nan)
    for order in (0, 1):
        q = np.array([1.0, 0, 0, 0])
        v[:] = 0
        wp = nan3.copy()
        for _ in range(1000):  # 1 s of 0.5 rad/s about z, standing: yaw 0.5 rad, no velocity
            ins.ins_step(q, v, p, np.array([0, 0, 0.5]), np.array([0, 0, G]), dt, G, fn, wp, order)
            wp[:] = [0, 0, 0.5]
        assert abs(ins.rot_to_euler(ins.quat_to_rot(q))[2] - 0.5) < 1e-12
        np.testing.assert_allclose(v, 0, atol=1e-12)
    # coning motion w(t) = a [cos(W t), sin(W t), 0]: both updates track a 100x finer integration (at these rates
    # the coning term is small; order 1 is exact to second order for linearly varying rates)
    a_, W_ = 0.5, 2 * np.pi * 2.0
    dt2 = 0.004
    errs = {}
    for order in (0, 1):
        q = np.array([1.0, 0, 0, 0])
        wp = nan3.copy()
        for k in range(1, 251):
            w = a_ * np.array([np.cos(W_ * k * dt2), np.sin(W_ * k * dt2), 0.0])
            ins.ins_step(q, np.zeros(3), np.zeros(3), w, np.zeros(3), dt2, G, fn, wp, order)
            wp[:] = w
        errs[order] = q
    # reference: fine integration at 100x the rate
    q = np.array([1.0, 0, 0, 0])
    wp = nan3.copy()
    for k in range(1, 25001):
        w = a_ * np.array([np.cos(W_ * k * dt2 / 100), np.sin(W_ * k * dt2 / 100), 0.0])
        ins.ins_step(q, np.zeros(3), np.zeros(3), w, np.zeros(3), dt2 / 100, G, fn, wp, 1)
        wp[:] = w
    e0 = np.linalg.norm(errs[0] - q)
    e1 = np.linalg.norm(errs[1] - q)
    assert e0 < 1e-4 and e1 < 1e-4
    q = np.array([1.0, 0, 0, 0])
    v[:] = 0
    p[:] = 0
    for _ in range(1000):
        ins.ins_step(q, v, p, np.zeros(3), np.array([1.0, 0, G]), dt, G, fn, nan3, 0)
    np.testing.assert_allclose(v, [1.0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(p, [0.5, 0, 0], atol=1e-9)  # trapezoid: exact for constant acceleration


def test_detectors_trailing_window():
    rf, rw, cnt = det.new_state(3)
    still_f = np.array([0.0, 0.0, G])
    Ts = [det.detector_step(rf, rw, cnt, still_f, np.zeros(3), det.GLRT, 0.01, 0.01, G) for _ in range(3)]
    assert math.isnan(Ts[0]) and math.isnan(Ts[1]) and Ts[2] == 0.0
    T = det.detector_step(rf, rw, cnt, still_f, np.array([0.1, 0, 0]), det.GLRT, 0.01, 0.01, G)
    assert abs(T - (0.1 ** 2 / 1e-4) / 3) < 1e-9  # only the newest sample moves: (1/W) |w|^2 / sigma_w^2
    assert abs(det.detector_step(rf, rw, cnt, still_f, np.zeros(3), det.ARE, 0.01, 0.01, G) - 100 / 3) < 1e-9
    for _ in range(2):
        det.detector_step(rf, rw, cnt, still_f, np.zeros(3), det.ARE, 0.01, 0.01, G)
    assert det.detector_step(rf, rw, cnt, still_f, np.zeros(3), det.ARE, 0.01, 0.01, G) == 0.0  # left the window
    T = det.detector_step(rf, rw, cnt, np.array([0, 0, G + 0.3]), np.zeros(3), det.MAG, 0.1, 0.01, G)
    assert abs(T - 9.0 / 3) < 1e-9
    T = det.detector_step(rf, rw, cnt, np.array([0, 0, G]), np.zeros(3), det.MV, 0.1, 0.01, G)
    assert T > 0


def _cov():
    P = ekf.initial_covariance(0.01, 0.01, 0.01, 0.02, 0.001, 0.05, True, True)
    return P


def test_ekf_predict_and_zupt():
    P = _cov()
    q = np.array([1.0, 0, 0, 0])
    R = ins.quat_to_rot(q)
    qd = ekf.process_noise(0.001, 0.1, 1e-3, 1e-5, 1e-4, True, True)
    for _ in range(100):
        ekf.predict(P, R, np.array([0, 0, G]), 0.001, qd)
    np.testing.assert_allclose(P, P.T, atol=0)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    var_v_before = P[3, 3]
    v = np.array([0.05, -0.02, 0.01])
    p = np.zeros(3)
    bg = np.zeros(3)
    ba = np.zeros(3)
    nis = ekf.update_block(P, ekf.IV, 3, 1e-4, -v.copy(), q, v, p, bg, ba, 0, R)
    assert nis > 0
    assert np.all(np.abs(v) < 0.02)           # velocity pulled towards 0
    assert P[3, 3] < var_v_before
    assert np.all(np.linalg.eigvalsh(P) > 0)  # Joseph form keeps P positive definite


def test_zupt_yaw_lock():
    P = _cov()
    q = ins.euler_to_quat(0.0, 0.0, 0.3)
    R = ins.quat_to_rot(q)
    qd = ekf.process_noise(0.001, 0.1, 1e-3, 1e-5, 1e-4, True, True)
    for _ in range(300):  # horizontal acceleration correlates yaw with velocity
        ekf.predict(P, R, np.array([3.0, 1.0, G]), 0.001, qd)
    dyaws = {}
    for mode, yaw_moves in ((0, True), (1, False), (3, False)):
        Pm = P.copy()
        qm = q.copy()
        v = np.array([0.1, -0.2, 0.0])
        bg = np.zeros(3)
        K, S = ekf.gain(Pm, ekf.IV, 3, 1e-4)
        if mode:
            ekf.lock_gains(K, R, mode)
        assert (np.abs(K[ekf.ITH + 2]).max() > 1e-6) == yaw_moves
        if mode & 1:
            u = R[2]
            np.testing.assert_allclose(u @ K[ekf.IBG:ekf.IBG + 3], 0, atol=1e-15)
        if mode & 2:
            assert np.all(K[ekf.IBG:ekf.IBG + 3] == 0)
        ekf.update_block(Pm, ekf.IV, 3, 1e-4, -v.copy(), qm, v, np.zeros(3), bg, np.zeros(3), mode, R)
        dyaws[mode] = abs(ins.rot_to_euler(ins.quat_to_rot(qm))[2] - 0.3)
        assert np.all(np.linalg.eigvalsh(Pm) > 0)
    # locked: only the second-order effect of the roll/pitch correction on the Euler yaw remains
    assert dyaws[0] > 1e-3 and dyaws[1] < 0.02 * dyaws[0] and dyaws[3] < 0.02 * dyaws[0]


def test_angular_rate_update_estimates_bias():
    P = _cov()
    q = np.array([1.0, 0, 0, 0])
    bg = np.zeros(3)
    true_b = np.array([0.002, -0.001, 0.0015])
    rng = np.random.default_rng(1)
    for _ in range(2000):
        w = true_b + rng.normal(0, 0.005, 3)
        ekf.update_block(P, ekf.IBG, 3, 0.005 ** 2, w - bg, q, np.zeros(3), np.zeros(3), bg, np.zeros(3), 0,
                         np.eye(3))
    np.testing.assert_allclose(bg, true_b, atol=3e-4)
