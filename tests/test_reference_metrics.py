"""Metrics exactly as PAPER.md defines them, on the one path grid of SPEC 9 (stance-to-stance path points)."""

import numpy as np
import pytest

from reference.metrics import (PathPoints, e_dist, e_return, error_along_path, path_length, path_points,
                               walk_metrics)


def test_paper_formulas():
    # two tests: return errors (3,4) and (0,1) m, true lengths 100 and 200 m, measured 98 and 204 m
    r = [np.hypot(3, 4), 1.0]
    L = [100.0, 200.0]
    assert e_return(r, L) == pytest.approx((5 / 100 + 1 / 200) / 2 * 100)   # 2.75 %
    assert e_dist(L, [98.0, 204.0]) == pytest.approx((2 / 100 + 4 / 200) / 2 * 100)   # 2.0 %


def test_walk_metrics_square_loop():
    corners = np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0], [0.3, 0.4, 0.5]], float)
    assert path_length(corners[:4]) == pytest.approx(30.0)
    m = walk_metrics(corners, np.zeros(3), 40.0)
    assert m.return_error_m == pytest.approx(0.5)
    assert m.end_error_3d_m == pytest.approx(np.sqrt(0.5))
    assert m.height_error_m == pytest.approx(0.5)
    assert m.E_return_pct == pytest.approx(0.5 / 40 * 100)
    assert m.L_meas_m == pytest.approx(30 + np.hypot(0.3, 9.6))
    assert m.e_dist_pct == pytest.approx(abs(40 - m.L_meas_m) / 40 * 100)
    assert m.n_path_points == 5 and m.grid == "stance-to-stance"
    m2 = walk_metrics(corners, np.zeros(3))   # no true length: L is the solution's own, and it says so
    assert m2.L_source == "solution" and m2.L_m == pytest.approx(m2.L_meas_m) and m2.e_dist_pct is None
    assert m2.E_return_pct == pytest.approx(0.5 / m2.L_meas_m * 100)
    m3 = walk_metrics(corners, corners[-1], 0.0)   # a truth that stood still: the end errors only
    assert m3.E_return_pct is None and m3.e_dist_pct is None and m3.return_error_m == 0.0


def _stride_track(rng, n_strides=12, rate=1000):
    """A walk of straight 1.4 m strides: 0.4 s stance (ZUPT-like 1 mm jitter), 0.6 s swing with a lateral bow."""
    t, p, st = [], [], []
    x = 0.0
    for k in range(n_strides):
        ts = np.arange(400) / rate
        t.append(k + ts)
        p.append(np.c_[np.full(400, x), rng.normal(0, 1e-3, 400), np.zeros(400)])
        st.append(np.ones(400, bool))
        u = np.arange(1, 601) / 600
        t.append(k + 0.4 + u * 0.6)
        p.append(np.c_[x + 1.4 * u, 0.05 * np.sin(np.pi * u), 0.1 * np.sin(np.pi * u)])
        st.append(np.zeros(600, bool))
        x += 1.4
    return np.concatenate(t), np.vstack(p), np.concatenate(st)


def test_path_points_are_stance_ends_and_ignore_jitter():
    t, p, st = _stride_track(np.random.default_rng(0))
    pt, pp = path_points(t, p, st)
    # first sample, the last sample of each of the 12 stances, the last sample
    assert len(pt) == 14 and pt[0] == t[0] and pt[-1] == t[-1]
    assert path_length(pp) == pytest.approx(12 * 1.4, abs=0.02)      # the stride chords, not the jitter
    assert path_length(p) > 12 * 1.4 + 0.3                            # every sample: jitter and bow add up


@pytest.mark.parametrize("divider", [1, 10, 32])
def test_decimation_does_not_change_L(divider):
    t, p, st = _stride_track(np.random.default_rng(1))
    L_full = path_length(path_points(t, p, st)[1])
    k = np.arange(divider - 1, len(t), divider)       # a device output every `divider` samples
    L_dec = path_length(path_points(t[k], p[k], st[k])[1])
    assert abs(L_dec - L_full) < 0.005                # the stance positions agree to the jitter (1 mm)


@pytest.mark.parametrize("chunk", [1, 7, 400, 1000, 5000])
def test_path_points_in_chunks_equal_whole(chunk):
    t, p, st = _stride_track(np.random.default_rng(2))
    ref_t, ref_p = path_points(t, p, st)
    acc = PathPoints()
    for a in range(0, len(t), chunk):
        acc.add(t[a:a + chunk], p[a:a + chunk], st[a:a + chunk])
    ct, cp = acc.points()
    np.testing.assert_array_equal(ct, ref_t)
    np.testing.assert_array_equal(cp, ref_p)
    one = PathPoints()
    one.add(t[:1], p[:1], st[:1])
    assert one.points()[0].tolist() == [t[0]]


def test_error_along_path():
    t = np.linspace(0, 10, 11)
    truth = np.c_[t, 0 * t, 0 * t]
    sol = truth + [0, 1.0, 0]
    np.testing.assert_allclose(error_along_path(t[:-1] + 0.5, sol[:-1] + [0.5, 0, 0], t, truth), 1.0)
