"""Metrics exactly as PAPER.md defines them."""

import numpy as np
import pytest

from reference.metrics import e_dist, e_return, error_along_path, path_length, walk_metrics


def test_paper_formulas():
    # two tests: return errors (3,4) and (0,1) m, true lengths 100 and 200 m, measured 98 and 204 m
    r = [np.hypot(3, 4), 1.0]
    L = [100.0, 200.0]
    assert e_return(r, L) == pytest.approx((5 / 100 + 1 / 200) / 2 * 100)   # 2.75 %
    assert e_dist(L, [98.0, 204.0]) == pytest.approx((2 / 100 + 4 / 200) / 2 * 100)   # 2.0 %


def test_walk_metrics_square_loop():
    side = np.linspace(0, 10, 101)
    p = np.concatenate([np.c_[side, 0 * side], np.c_[10 + 0 * side, side], np.c_[side[::-1], 10 + 0 * side],
                        np.c_[0 * side, side[::-1]]])
    p = np.c_[p, np.zeros(len(p))]
    assert path_length(p) == pytest.approx(40.0)
    p[-1] += [0.3, 0.4, 0.5]
    m = walk_metrics(p, np.zeros(3), 40.0)
    assert m.return_error_m == pytest.approx(0.5)
    assert m.end_error_3d_m == pytest.approx(np.sqrt(0.5))
    assert m.E_return_pct == pytest.approx(0.5 / 40 * 100)
    assert m.e_dist_pct == pytest.approx(abs(40 - m.L_meas_m) / 40 * 100)
    m2 = walk_metrics(p, np.zeros(3))   # no true length: L is the solution's own, and it says so
    assert m2.L_source == "solution" and m2.L_m == pytest.approx(m2.L_meas_m) and m2.e_dist_pct is None
    assert m2.E_return_pct == pytest.approx(0.5 / m2.L_meas_m * 100)


def test_error_along_path():
    t = np.linspace(0, 10, 11)
    truth = np.c_[t, 0 * t, 0 * t]
    sol = truth + [0, 1.0, 0]
    # path length over 0.1 s steps: 1 kHz jitter does not add up
    tt = np.arange(0, 10, 0.001)
    line = np.c_[tt, 0 * tt] + np.random.default_rng(0).normal(0, 1e-3, (len(tt), 2))
    assert path_length(line) > 15
    assert path_length(line, tt) == pytest.approx(10.0, abs=0.05)
    np.testing.assert_allclose(error_along_path(t[:-1] + 0.5, sol[:-1] + [0.5, 0, 0], t, truth), 1.0)
