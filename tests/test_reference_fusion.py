"""Fusion: LS/WLS, lever arm compensation, parity-space FDI with isolation and exclusion."""

import numpy as np

from reference import geometry as geo
from reference.fusion import chi2_threshold, fuse, lever_arm_correct, parity_matrix, parity_statistic, wls


def test_ls_recovers_vector_and_variance():
    H, rs, _ = geo.design_matrix(geo.pyramid(), "paper")
    rng = np.random.default_rng(3)
    x = np.array([0.3, -1.2, 9.7])
    Z = (H @ x)[None] + rng.normal(0, 0.1, (20000, 4))
    X, T, flags = fuse(H, rs, 0.1, Z, fdi=False, triad=False)
    np.testing.assert_allclose(X.mean(0), x, atol=0.003)
    np.testing.assert_allclose(X.var(0), 0.75 * 0.01, rtol=0.05)  # the paper's 0.75 sigma^2
    # parity statistic ~ chi2(1): mean 1
    assert abs(T.mean() - 1.0) < 0.05


def test_wls_weights():
    H, rs, _ = geo.design_matrix(geo.pyramid(), "triad")
    x = np.array([1.0, 2.0, 3.0])
    z = H @ x
    z[0:3] += 5.0  # sensor 0 off, but with a huge variance it hardly matters
    w = np.ones(12)
    w[0:3] = 1e-8
    ok, xh, T, rows = wls(H, z, w, np.ones(12, bool))
    assert ok and rows == 12
    np.testing.assert_allclose(xh, x, atol=1e-6)
    ok, xl, _, _ = wls(H, z, np.ones(12), np.ones(12, bool))
    assert np.linalg.norm(xl - x) > 1.0  # plain LS is pulled by 5/4 per axis


def test_parity_forms_agree():
    H, rs, _ = geo.design_matrix(geo.pyramid(), "triad")
    V = parity_matrix(H)
    assert V.shape == (9, 12)
    np.testing.assert_allclose(V @ H, 0, atol=1e-12)
    rng = np.random.default_rng(0)
    z = H @ rng.normal(size=3) + rng.normal(0, 0.2, 12)
    ok, x, T, rows = wls(H, z, np.full(12, 1 / 0.04), np.ones(12, bool))
    assert abs(T - parity_statistic(H, 0.04 * np.eye(12), z)) < 1e-9


def test_chi2_threshold_close_to_exact():
    from scipy.stats import chi2, norm
    zq = 4.75
    for d, tol in ((1, 0.16), (3, 0.08), (6, 0.04), (9, 0.03)):
        exact = chi2.isf(norm.sf(zq), d)
        assert 0 <= chi2_threshold(d, zq) / exact - 1 < tol  # Wilson-Hilferty: slightly conservative


def test_lever_arm_compensation():
    g = geo.pyramid(radius_m=0.02, height_m=0.01)
    H, rs, _ = geo.design_matrix(g, "triad")
    row_r = g.r[rs]
    w = np.array([1.0, -3.0, 8.0])
    dw = np.array([20.0, 5.0, -40.0])
    f0 = np.array([0.5, 0.2, 9.8])
    z = np.empty(12)
    for j in range(12):
        i = rs[j]
        fi = f0 + np.cross(dw, g.r[i]) + np.cross(w, np.cross(w, g.r[i]))
        z[j] = H[j] @ fi
    zc = lever_arm_correct(H, row_r, z, w, dw)
    ok, x, T, _ = wls(H, zc, np.ones(12), np.ones(12, bool))
    np.testing.assert_allclose(x, f0, atol=1e-12)
    ok, xr, Tr, _ = wls(H, z, np.ones(12), np.ones(12, bool))
    assert np.linalg.norm(xr - f0) > 0.05 and Tr > 1e-3 and T < 1e-20


def test_fdi_detects_isolates_excludes_in_triad_mode():
    H, rs, _ = geo.design_matrix(geo.pyramid(), "triad")
    rng = np.random.default_rng(7)
    K = 400
    x = np.array([0.1, 0.2, -0.3])
    Z = (H @ x)[None] + rng.normal(0, 0.01, (K, 12))
    Z[200:, 6:9] += 0.5  # sensor 2: bias jump of 0.5 (50 sigma) from sample 200
    X, T, flags = fuse(H, rs, 0.01, Z, fdi=True, triad=True, zq=4.75, persist=5)
    assert not np.any(flags[:200] & 0b1111)            # no false exclusions before the fault
    assert np.all(flags[200:205] & (1 << 4))           # detected on the first faulty samples ...
    assert not np.any(flags[205:] & (1 << 4))          # ... then sensor 2 is excluded (after persist = 5)
    assert np.all(flags[200:] & (1 << 2))              # sensor 2 isolated/excluded
    assert not np.any(flags[200:] & 0b1011)            # and no other sensor
    np.testing.assert_allclose(X[200:].mean(0), x, atol=0.002)   # output unaffected by the fault
    X0, _, _ = fuse(H, rs, 0.01, Z, fdi=False, triad=True)
    assert np.linalg.norm(X0[200:].mean(0) - x) > 0.1   # without FDI it is biased


def test_fdi_paper_mode_detects_only():
    H, rs, _ = geo.design_matrix(geo.pyramid(), "paper")
    rng = np.random.default_rng(8)
    Z = (H @ np.array([0.0, 0.0, 9.8]))[None] + rng.normal(0, 0.01, (100, 4))
    Z[50:, 1] += 0.5
    X, T, flags = fuse(H, rs, 0.01, Z, fdi=True, triad=False)
    assert np.all(flags[50:] & (1 << 4)) and not np.any(flags[:50] & (1 << 4))
    assert not np.any(flags & 0b1111)  # one parity dof: cannot isolate
    assert np.all(T[50:] > 100)
