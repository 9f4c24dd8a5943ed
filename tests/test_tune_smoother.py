"""bench.tune (leave-one-walk-out) and reference.smoother (RTS over the error-state EKF), seeded, asserting numbers."""

import numpy as np
import pytest

from bench.tune import Table, Walk, lowo, run_tune, synthetic_walks
from reference.smoother import SmootherError, smooth

SHORT = (dict(path="loop170", length_m=40.0), dict(path="figure8", length_m=35.0, gait={"speed_mps": 1.0}),
         dict(path="corridor", length_m=35.0, gait={"speed_mps": 1.6, "cadence_spm": 125.0}))


def _table(figs):
    """A Table from a (points x walks) matrix of E_return figures."""
    walks = [Walk(f"w{j}", None, j < 2, True) for j in range(len(figs[0]))]
    pts = [{"x": i} for i in range(len(figs))]
    rows = [[{"E_return_pct": e, "end_error_3d_m": e, "height_error_m": -e, "return_error_m": e, "L_m": 1.0,
              "E_return_3d_pct": 100.0 * e} for e in row] for row in figs]
    return Table(walks, pts, rows, {})


def test_lowo_chooses_on_the_3d_figure_by_default():
    # point 0 returns closer horizontally but ends 0.3 m low; point 1 is level: the default figure (3D end error over
    # the path length) must choose point 1 in every fold, the horizontal figure point 0
    t = _table([[0.1, 0.1, 0.1], [0.2, 0.2, 0.2]])
    for j in range(3):
        t.figs[0][j].update(height_error_m=-0.3, end_error_3d_m=0.32, E_return_3d_pct=32.0)
        t.figs[1][j].update(height_error_m=0.0, end_error_3d_m=0.2, E_return_3d_pct=20.0)
    assert [f["chosen"] for f in lowo(t)["folds"]] == [{"x": 1}] * 3
    assert [f["chosen"] for f in lowo(t, "E_return_pct")["folds"]] == [{"x": 0}] * 3
    assert lowo(t)["headline"]["mean_held_out_height_error_m"] == 0.0


def test_lowo_chooses_on_the_training_walks_only():
    # point 0 is best in-sample only because of walk 0; held out, walk 0 must be judged by point 1
    cv = lowo(_table([[0.0, 0.5, 0.5], [1.0, 0.4, 0.4]]), "E_return_pct")
    by = {f["held_out"]: f for f in cv["folds"]}
    assert by["w0"]["chosen"] == {"x": 1} and by["w0"]["held_out_E_return_pct"] == 1.0
    assert by["w1"]["chosen"] == {"x": 0} and by["w1"]["held_out_E_return_pct"] == 0.5
    assert by["w2"]["chosen"] == {"x": 0} and by["w2"]["held_out_E_return_pct"] == 0.5
    assert cv["in_sample_best"]["point"] == {"x": 0}
    # the headline is over the shared walks (w0, w1): (1.0 + 0.5) / 2
    assert cv["headline"]["mean_held_out_E_return_pct"] == pytest.approx(0.75)
    assert cv["max_held_out_E_return_pct"] == 1.0 and not cv["choice_stable"]


def test_lowo_on_synthetic_walks_picks_the_threshold_truth_supports():
    # a threshold below the stance statistic misses every stance (free inertial drift), one above the swing statistic
    # holds the foot still through the swing (the track stops): truth ranks them far below a working one
    walks = synthetic_walks(3, 7, SHORT, mag_rate_hz=0)
    out = run_tune(walks, {"detector_gamma": (1.0, 3.0e4, 1.0e8)})
    assert [f["chosen"]["detector_gamma"] for f in out["lowo"]["folds"]] == [3.0e4] * 3
    mid = out["table"][1]["figures"]
    assert out["lowo"]["headline"]["mean_held_out_E_return_pct"] == pytest.approx(
        np.mean([f["E_return_pct"] for f in mid]))
    for other in (out["table"][0]["figures"], out["table"][2]["figures"]):
        assert np.mean([f["E_return_pct"] for f in other]) > 2 * np.mean([f["E_return_pct"] for f in mid])
    assert out["checks"]["all_figures_finite"]


def _velocity_rms(rec, res, v):
    tr = rec.truth
    tt = (tr.t_us - rec.t_us[0]) * 1e-6
    k = slice(res.n_align, len(res.t))
    vz = np.interp(res.t[k], tt, tr.v[:, 2])
    sp = np.hypot(np.interp(res.t[k], tt, tr.v[:, 0]), np.interp(res.t[k], tt, tr.v[:, 1]))
    # heading-free figures: vertical velocity and horizontal speed against truth
    return np.sqrt(np.mean((v[k, 2] - vz) ** 2)), np.sqrt(np.mean((np.hypot(v[k, 0], v[k, 1]) - sp) ** 2))


def test_smoother_beats_the_causal_filter_on_a_synthetic_walk():
    from bench.navigation import run_recording
    rec = synthetic_walks(1, 1, SHORT, mag_rate_hz=0)[0].rec
    res = run_recording(rec, record=True)
    sm = smooth(res)
    assert sm.n_smoothed > 0.9 * (len(res.t) - res.n_align)
    cz, cs = _velocity_rms(rec, res, res.v)
    sz, ss = _velocity_rms(rec, res, sm.v)
    assert sz < 0.85 * cz and ss < 0.85 * cs
    # the last sample is the filter's (d_N = 0); on average the smoothed position and velocity variances are
    # below the filtered ones (not sample by sample: the constrained ZUPT gains of SPEC 7.1 are not the optimal ones)
    np.testing.assert_array_equal(sm.p[-1], res.p[-1])
    mid = slice(res.n_align + 10, len(res.t) - 10)
    assert np.all(np.isfinite(sm.P_diag[mid])) and np.all(sm.P_diag[mid, :6] >= 0)
    sp_, fp_ = sm.P_diag[mid, :6].mean(axis=0), res.P_diag[mid, :6].mean(axis=0)
    assert np.all(sp_[3:6] < 0.5 * fp_[3:6])     # velocity: the next stance's ZUPTs reach back into the swing
    assert np.all(sp_[0:3] < fp_[0:3])           # position: mostly accumulated (unobservable) drift, a little less


def test_smoother_refuses_a_result_without_its_record():
    from bench.navigation import run_recording
    rec = synthetic_walks(1, 1, SHORT[:1], mag_rate_hz=0, length_m=10.0)[0].rec
    res = run_recording(rec)
    assert res.record is None
    with pytest.raises(SmootherError, match="record=True"):
        smooth(res)
