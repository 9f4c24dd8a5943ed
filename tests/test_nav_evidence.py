"""bench.nav_evidence (the height-cause and magnetometer evidence of bench nav) and bench nav's checks."""

import numpy as np

from bench.nav_cli import nav_checks
from bench.nav_evidence import gyro_delay_cfg, mag_verdict


def test_gyro_delay_cfg_delays_the_gyro_rows_by_the_time_asked():
    # through the SPEC 2.1 block itself: the lags it computes for the configured latencies
    from reference.config import defaults
    from reference.timing import lags
    rate = 250.0
    for delay, eg, ea in ((2e-3, 0.5, 0.0), (-4e-3, 0.0, 1.0), (0.0, 0.0, 0.0)):
        c = gyro_delay_cfg(defaults().replace(timing_offset1_s=1e-3), delay)
        assert c.timing_align == 1 and c.timing_offset1_s == 0.0
        g, a = lags([0], c.timing_gyro_delay_s, c.timing_accel_delay_s, [0.0], rate)
        np.testing.assert_allclose([g[0], a[0]], [eg, ea], atol=1e-9)


def test_scale_axis_scales_one_axis_of_one_channel():
    from bench.nav_evidence import scale_axis
    from bench.recording import Recording
    n = 5
    g = np.full((n, 2, 3), 1000, np.int32)
    rec = Recording(np.arange(n) * 1000, np.arange(n), g.copy(), g.copy(), np.zeros((n, 2), np.uint8), {})
    out = scale_axis(rec, "gyro", 0, 0.01)
    assert np.all(out.gyro[:, :, 0] == 1010) and np.all(out.gyro[:, :, 1:] == 1000)
    np.testing.assert_array_equal(out.accel, rec.accel)
    assert out.gyro.dtype == np.int32


def test_mag_verdict_keeps_aiding_off_when_any_walk_gets_worse():
    rows = [{"walk": "a", "worse": False}, {"walk": "b", "worse": True}]
    off = mag_verdict(rows, default_on=False)
    assert off["worse_walks"] == ["b"] and "stays off" in off["verdict"]
    assert off["checks"]["default_consistent_with_evidence"]
    on = mag_verdict(rows, default_on=True)        # on by default against the evidence: the check fails
    assert not on["checks"]["default_consistent_with_evidence"]
    fine = mag_verdict(rows[:1], default_on=True)
    assert fine["checks"]["default_consistent_with_evidence"] and "may be on" in fine["verdict"]


def test_bench_nav_checks_name_each_failed_goal():
    out = {"openshoe": {"pass": True, "lowo": {"pass": False},
                        "mag_evidence": {"checks": {"default_consistent_with_evidence": True}}}}
    assert nav_checks(out) == {"openshoe_E_return_targets": True, "openshoe_lowo_targets": False,
                               "mag_default_consistent_with_evidence": True}
    assert nav_checks({"speed": {}}) == {}


def test_stride_attitude_finds_a_height_loss_that_follows_the_roll():
    from types import SimpleNamespace

    from bench.nav_evidence import stride_attitude
    # 10 strides of 20 samples (10 stance + 10 swing); stride i has stance roll r_i and loses 1 mm per degree
    rng = np.random.default_rng(3)
    rolls = rng.uniform(4.0, 12.0, 10)
    stance, z = [], []
    h = 0.0
    for r in rolls:
        stance += [1] * 10 + [0] * 10
        z += [h] * 10 + list(np.linspace(h, h - 1e-3 * r, 10))
        h -= 1e-3 * r
    p = np.zeros((len(z), 3))
    p[:, 2] = z
    res = SimpleNamespace(stance=np.array(stance), p=p, n_align=0,
                          euler=lambda: np.array([[np.radians(r), np.radians(1.0), 0.0] for r in np.repeat(rolls, 20)]))
    a = stride_attitude(res)
    # stance from sample 0 is no onset; onsets at 20, 40 .. 180 give 8 strides (the last onset has no successor)
    assert a["n_strides"] == 8
    assert a["corr_roll_height"] < -0.99
    assert abs(a["stance_pitch_deg"] - 1.0) < 1e-9 and a["stance_pitch_sd_deg"] < 1e-9
    assert np.isnan(a["corr_pitch_height"])         # a pitch that does not vary correlates with nothing
    assert a["height_per_stride_mm"] < 0


def test_bias_track_measures_the_estimate_against_its_prior_and_when_it_settled():
    from bench.nav_evidence import bias_track
    t = np.arange(0.0, 100.0, 0.1)
    ba = np.zeros((t.size, 3))
    ba[:, 0] = -0.7 * np.clip(t / 20.0, 0.0, 1.0)          # ramps to -0.7 m/s^2 over 20 s, then holds
    ba[:, 1] = 0.02
    r = bias_track(t, ba, np.full((t.size, 3), 0.01), sigma0=0.05, rw=1e-4)
    prior = np.sqrt(0.05 ** 2 + 1e-8 * t[-1])
    assert np.isclose(r["prior_sigma_end_mps2"], prior)
    assert np.isclose(r["ba_end_prior_sigmas"], 0.7 / prior)
    assert r["ba_end_mps2"] == [-0.7, 0.02, 0.0]
    # within 0.1 of -0.7 from -0.6 on: 20 s * 6/7 (one sample either side)
    assert abs(r["converged_s"] - 20.0 * 6.0 / 7.0) <= 0.1
    flat = bias_track(t, np.full((t.size, 3), 0.01), np.full((t.size, 3), 0.01), 0.05, 0.0)
    assert flat["converged_s"] == 0.0 and flat["ba_end_prior_sigmas"] < 1.0
    zero = np.zeros((t.size, 3))
    assert bias_track(t, zero, zero, 0.0, 0.0)["ba_end_prior_sigmas"] == 0.0      # no bias allowed, none found
    assert bias_track(t, ba, zero, 0.0, 0.0)["ba_end_prior_sigmas"] == float("inf")


def test_bias_finding_is_worded_from_the_walks_beyond_their_prior():
    from bench.nav_evidence import _bias_finding
    what_if = {"ekf_init_sigma_acc_bias": 0.5, "E_return_pct": [0.2, 0.2], "defaults_E_return_pct": [0.3, 0.1]}
    rows = [{"walk": "a", "ba_end_mps2": [-0.68, 0.05, 0.0], "ba_end_prior_sigmas": 13.6},
            {"walk": "b", "ba_end_mps2": [0.07, 0.0, 0.0], "ba_end_prior_sigmas": 1.4}]
    f = _bias_finding(rows, what_if)
    assert f.startswith("1 of 2 walks") and "body x -0.68..-0.68" in f and "b within 3 sigmas" in f
    assert "0.200 -> 0.200 %" in f
    assert _bias_finding(rows[1:], what_if).startswith("every accel-bias estimate ends within 3 sigmas")
