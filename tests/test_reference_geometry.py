"""Array geometry: the paper's design result and the H matrices of both measurement modes."""

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from reference import geometry as geo


def test_alpha_opt_minimises_trace():
    res = minimize_scalar(lambda a: geo.trace_cov_paper(a), bounds=(0.1, 1.5), method="bounded",
                          options={"xatol": 1e-10})
    assert abs(np.degrees(res.x) - 35.264) < 1e-3
    assert abs(geo.ALPHA_OPT_DEG - 35.26439) < 1e-5
    # numerically from H too: trace((H^T H)^-1) over a grid of alpha has its minimum at 35.26 deg
    alphas = np.radians(np.linspace(20, 50, 3001))
    tr = [np.trace(np.linalg.inv(geo.design_matrix(geo.pyramid(np.degrees(a)), "paper")[0].T
                                 @ geo.design_matrix(geo.pyramid(np.degrees(a)), "paper")[0])) for a in alphas]
    assert abs(np.degrees(alphas[int(np.argmin(tr))]) - 35.264) < 0.011


def test_variance_075_per_axis_and_entries():
    H, rs, ax = geo.design_matrix(geo.pyramid(), "paper")
    assert H.shape == (4, 3)
    np.testing.assert_allclose(np.abs(H), np.sqrt(3) / 3, atol=1e-12)
    np.testing.assert_allclose(H, geo.paper_h(np.radians(geo.ALPHA_OPT_DEG), np.radians(45)), atol=1e-12)
    P = geo.ls_covariance(H, 1.0)
    np.testing.assert_allclose(np.diag(P), 0.75, atol=1e-12)
    np.testing.assert_allclose(P, 0.75 * np.eye(3), atol=1e-12)
    assert abs(2 * np.cos(np.radians(geo.ALPHA_OPT_DEG)) ** 2 - 4 / 3) < 1e-12  # 1.333x better than orthogonal


def test_triad_mode_and_mounting():
    g = geo.pyramid()
    H, rs, ax = geo.design_matrix(g, "triad")
    assert H.shape == (12, 3)
    np.testing.assert_allclose(H.T @ H, 4 * np.eye(3), atol=1e-12)  # four orthonormal triads
    for i, b in enumerate((45, 135, 225, 315)):
        C = g.C[i]
        np.testing.assert_allclose(C @ C.T, np.eye(3), atol=1e-12)
        assert abs(np.linalg.det(C) - 1) < 1e-12
        np.testing.assert_allclose(C[:, 2], geo.face_normal(np.radians(geo.ALPHA_OPT_DEG), np.radians(b)), atol=1e-12)
        np.testing.assert_allclose(g.r[i], [0.012 * np.cos(np.radians(b)), 0.012 * np.sin(np.radians(b)), 0],
                                   atol=1e-15)
    # the paper-mode rows are the triads' z rows
    Hp, _, _ = geo.design_matrix(g, "paper")
    np.testing.assert_allclose(Hp, H[2::3], atol=1e-15)
    # subsets: 3 sensors in paper mode are still rank 3, 2 are not
    assert np.linalg.matrix_rank(geo.design_matrix(geo.pyramid(present=(0, 1, 2)), "paper")[0]) == 3
    assert np.linalg.matrix_rank(geo.design_matrix(geo.pyramid(present=(0, 1)), "paper")[0]) == 2


def test_geometry_guard_observability_rule():
    """SPEC 1 geometry acceptance: H must observe all three axes (the fusion's own conditioning rule)."""
    from common.errors import UserError
    from reference.geometry import GeometryError, check_observable, check_sensor_indices, design_matrix, pyramid
    for present in [(0, 1, 2), (0, 1, 3), (1, 2, 3), (0, 2, 3), (0, 1, 2, 3)]:
        obs = check_observable(pyramid(present=present), "paper")
        assert set(obs) == {"gyro", "accel", "mag"} and obs["gyro"]["rank"] == 3
    for present in [(0,), (0, 1), (2, 3)]:
        with pytest.raises(GeometryError, match="cannot observe all three axes"):
            check_observable(pyramid(present=present), "paper")
        assert check_observable(pyramid(present=present), "triad")["accel"]["rank"] == 3
    # coplanar face normals (tilt 0 deg would put every normal in the base plane): rank 2 with four sensors
    flat = pyramid(alpha_deg=1e-9, present=(0, 1, 2, 3))
    assert np.linalg.matrix_rank(design_matrix(flat, "paper")[0], tol=1e-6) == 2
    with pytest.raises(GeometryError):
        check_observable(flat, "paper")
    assert issubclass(GeometryError, UserError)
    assert check_sensor_indices([2, 0], 4) == [2, 0]
    for bad, msg in (([0, 0, 1], "more than once"), ([7], "out of range"), ([], "no sensors"), (["a"], "integers"),
                     ([-1], "out of range")):
        with pytest.raises(GeometryError, match=msg):
            check_sensor_indices(bad, 4)


def test_pipeline_refuses_unobservable_geometry():
    from reference.geometry import GeometryError, pyramid
    from reference.pipeline import run
    K = 1000
    z = np.zeros((K, 2, 3))
    with pytest.raises(GeometryError):
        run(np.arange(K) / 1000.0, z, z + 9.81, None, pyramid(present=(0, 1)), None, rate=1000.0, mode="paper")
