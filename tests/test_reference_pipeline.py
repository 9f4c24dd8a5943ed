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
    # an uncalibrated array (datasheet errors: scale/misalignment of a few %) needs the wide signal-proportional
    # term; the default 0.01 is for a calibrated one (residual errors; at 0.01 this walk isolates on 6.7 % of the
    # samples before the fault, docs/hil.md Reliability)
    from reference.config import NavConfig
    cfg = NavConfig.from_params(fdi_rel_gyro=0.08, fdi_rel_acc=0.08)
    res = run_recording(rec, cfg, "triad", use_mag=False)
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


# ---- the sub-blocks (SPEC 8.2) and their generated parameter index

def test_param_index_is_generated_from_params_yaml():
    """reference/params_gen.py is a generated file (the staleness test covers it), in params.yaml id order, and the
    parameter vector carries each config value at its index; every index the kernel reads is a NavConfig field
    (a device-only row read by the kernel would silently be its table default)."""
    import dataclasses
    import inspect
    import re

    from protocols import codegen, params
    from reference import params_gen, pipeline
    from reference.config import NavConfig

    path = codegen.ROOT / "reference" / "params_gen.py"
    assert codegen.generate()[path] == path.read_text()
    assert params_gen.NAMES == tuple(p.name for p in params.BY_ID.values())
    cfg = defaults().replace(detector_gamma=1234.0, ekf_sigma_zupt=0.02, gap_max_periods=7.0, mag_enable=1)
    prm = pipeline._param_vector(cfg)
    assert prm.shape == (params_gen.COUNT,)
    for name in ("detector_gamma", "ekf_sigma_zupt", "gap_max_periods", "mag_enable", "gravity"):
        assert prm[getattr(params_gen, "P_" + name.upper())] == getattr(cfg, name)
    assert prm[params_gen.P_NAV_OUTPUT_DIVIDER] == params.BY_NAME["nav_output_divider"].default
    fields = {f.name for f in dataclasses.fields(NavConfig)}
    read = set(re.findall(r"\bP_([A-Z0-9_]+)\b", inspect.getsource(pipeline)))
    assert read and {r.lower() for r in read} <= fields


def _aiding_state(cfg):
    from reference import ins, pipeline
    prm = pipeline._param_vector(cfg)
    st = pipeline.new_state(12, 4, 3)
    st.v[:] = [0.02, -0.01, 0.005]
    st.P[:, :] = np.diag([1e-4] * 9 + [1e-6] * 6)
    st.sc[pipeline.S_MAG_REF_NORM] = np.hypot(20.0, 40.0)
    st.sc[pipeline.S_MAG_REF_DIP] = np.arctan2(40.0, 20.0)
    return pipeline, ins, prm, st


def test_aiding_scheduler_gates_the_updates():
    """_aiding (SPEC 8 step 6): a ZUPT every stance sample, the ARU only once the stance has lasted
    ekf_aru_min_still_s (it moves the gyro bias), one heading attempt per stance after mag_stance_delay samples,
    the counters reset out of stance."""
    cfg = defaults().replace(mag_enable=1, mag_stance_delay=2, ekf_aru=1, ekf_aru_min_still_s=0.005)
    pl, ins, prm, st = _aiding_state(cfg)
    m = np.array([0.0, 20.0, -40.0])
    w = np.array([1e-3, -2e-3, 5e-4])
    y3 = np.zeros(3)
    out, bg_moved = [], []
    for stance in [1] * 8 + [0, 0] + [1] * 4:
        bg0 = st.bg.copy()
        R = ins.quat_to_rot(st.q)
        out.append(pl._aiding(st, bool(stance), w, m, R, prm, 1000.0, y3))
        bg_moved.append(not np.array_equal(bg0, st.bg))
    zupt = [bool(s & pl.ST_ZUPT) for s in out]
    mag = [bool(s & (pl.ST_MAG_USED | pl.ST_MAG_REJECTED)) for s in out]
    assert zupt == [True] * 8 + [False, False] + [True] * 4
    assert mag == [False, False, True] + [False] * 9 + [True, False]   # the 3rd sample of each stance
    assert out[2] & pl.ST_MAG_USED   # the field agrees with the reference: used
    # ARU (the only update that observes the gyro bias under ekf_zupt_yaw_lock 3) from the 6th stance sample on
    assert bg_moved == [False] * 5 + [True] * 3 + [False] * 6
    assert st.sc[pl.S_STANCE_RUN] == 4 and st.sc[pl.S_MAG_DONE] == 1
    # the ZUPTs drove the velocity to zero
    assert np.abs(st.v).max() < 1e-3


def test_detector_threshold_adapts_to_the_previous_low_region():
    """_detector_threshold (SPEC 6): detector_gamma until a low region ended, then c x its minimum, clamped."""
    from reference import pipeline as pl
    cfg = defaults().replace(detector_adapt=3.0, detector_gamma=1.0e4, detector_gamma_max=1.0e5)
    prm = pl._param_vector(cfg)
    st = pl.new_state(12, 4, 3)
    T = [5e3, 2e4, 8e3, 5e5, 5e5, 3e4, 9e4, 2e6, 1.0]
    gam = [pl._detector_threshold(st, t, prm) for t in T]
    assert gam[:4] == [1e4] * 4          # the first region (min 5e3) ends at sample 3 (T >= detector_gamma_max)
    assert gam[4:8] == [1.5e4] * 4       # 3 x 5e3 from the next sample on (gamma before the sample's tracking)
    assert gam[8] == pytest.approx(9e4)  # 3 x 3e4 after the second region, under the clamp
    st2 = pl.new_state(12, 4, 3)
    for t in [9e4, 2e6]:
        pl._detector_threshold(st2, t, prm)
    assert pl._detector_threshold(st2, 1.0, prm) == 1e5   # 3 x 9e4 clamped to detector_gamma_max
