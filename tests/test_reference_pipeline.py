"""Whole pipeline: synthetic walks with truth (array vs single), FDI on a dying sensor, the OpenShoe walks."""

import numpy as np
import pytest

from bench.navigation import metrics_of, run_recording
from bench.synth import walk
from reference.config import defaults


@pytest.fixture(scope="module")
def short_walks():
    kw = dict(path="figure8", length_m=40.0, seed=3)
    return walk(mode="single", **kw), walk(mode="array", **kw)


def test_pipeline_synthetic_array_beats_single(short_walks):
    single, array = short_walks
    ms = metrics_of(single, run_recording(single, None, "triad", use_mag=False))
    mt = metrics_of(array, run_recording(array, None, "triad", use_mag=False))
    mp = metrics_of(array, run_recording(array, None, "paper", use_mag=False))
    assert ms.L_source == "truth" and abs(ms.L_m - 40) < 4
    for m in (ms, mt, mp):
        assert m.E_return_pct < 5.0 and m.e_dist_pct < 10.0
    assert mt.return_error_m < ms.return_error_m


def test_pipeline_stance_matches_truth(short_walks):
    _, array = short_walks
    res = run_recording(array, None, "triad", use_mag=False)
    tt = (array.truth.t_us - array.t_us[0]) * 1e-6
    truth_st = np.interp(res.t, tt, array.truth.stance.astype(float)) > 0.5
    k = res.n_align
    agree = np.mean(res.stance[k:] == truth_st[k:])
    assert agree > 0.85
    assert res.n_align > 0.5 * array.meta["rate_hz"]
    # gyro bias: not moved by ZUPTs (ekf_zupt_yaw_lock bit1); the ARU runs only after >= 1 s of standing still,
    # i.e. in the final still phase of the walk
    moving = np.flatnonzero(~truth_st[k:]) + k
    last_move = moving[-1]
    np.testing.assert_array_equal(res.bg[k:last_move], np.broadcast_to(res.bg[k], (last_move - k, 3)))
    assert np.abs(res.bg[-1] - res.bg[last_move]).max() > 0


def test_pipeline_excludes_dying_sensor():
    rec = walk(path="straight", length_m=20.0, seed=5, mode="array",
               faults=[{"kind": "bias_jump", "sensor": 1, "start_s": 8.0, "value": 0.5, "channel": "gyro"}])
    res = run_recording(rec, None, "triad", use_mag=False)
    t = res.t
    after = t > 9.0
    assert np.all(res.fault[after] & (1 << 1))          # gyro of sensor 1 excluded
    assert not np.any(res.fault[after] & 0b1101)        # no other gyro
    before = (t > t[res.n_align]) & (t < 7.9)
    assert np.mean((res.fault[before] & 0xFFF) != 0) < 0.02   # rare transient isolations at most ...
    assert (res.fault[before][-1] & 0xFFF) == 0                # ... and nothing excluded before the fault
    m = metrics_of(rec, res)
    assert m.E_return_pct < 5.0


def test_openshoe_walks_meet_targets():
    from bench.datasets import openshoe_walks
    from bench.recording import load
    walks = openshoe_walks()  # the repository's datasets/ (xz), or $PYRANAV_DATASETS: never skipped
    assert len(walks) == 4
    E = []
    for w in walks:
        rec = load(w)
        res = run_recording(rec, defaults())
        m = metrics_of(rec, res, True)
        assert m.L_source == "solution" and 70 < m.L_m < 110 and m.grid == "stance-to-stance"
        E.append(m.E_return_pct)
    # the targets of bench nav: the metres of the former 0.22 / 0.35 % on the 0.1 s grid (SPEC 9, change log v7)
    assert np.mean(E) <= 0.25 and max(E) <= 0.40, E


def test_magnetometer_heading_update_rejects_disturbed_field():
    cfg = defaults().replace(mag_enable=1, init_use_mag=1)
    kw = dict(path="straight", length_m=20.0, seed=4, mode="array", errors="residual")
    clean = walk(**kw)
    disturbed = walk(**kw, disturbances=[{"center": [10.0, 0.0, 0.0], "radius_m": 2.0, "field_uT": [30.0, 0.0, 0.0]}])
    rc = run_recording(clean, cfg, "triad")
    rd = run_recording(disturbed, cfg, "triad")
    used_c, rej_c = np.flatnonzero(rc.status & 8), np.flatnonzero(rc.status & 16)
    used_d, rej_d = np.flatnonzero(rd.status & 8), np.flatnonzero(rd.status & 16)
    assert len(used_c) >= 10 and len(rej_c) == 0          # one heading update per stance in a clean field
    assert len(rej_d) >= 3                                 # the anomaly at x = 10 m is rejected ...
    assert np.all(np.abs(rd.p[rej_d, 0] - 10.0) < 4.0)     # ... only near it
    assert len(used_d) + len(rej_d) == len(used_c)
    # the heading stays right: the disturbed walk ends where the clean one does
    assert np.linalg.norm(rd.p[-1, :2] - rc.p[-1, :2]) < 0.05
    # and the rejection matters: accepting every heading measurement bends the path at the anomaly
    loose = cfg.replace(mag_reject_norm=100.0, mag_reject_dip=3.2, mag_gate=1e6)
    rl = run_recording(disturbed, loose, "triad")
    assert np.linalg.norm(rl.p[-1, :2] - rc.p[-1, :2]) > 2 * np.linalg.norm(rd.p[-1, :2] - rc.p[-1, :2])
