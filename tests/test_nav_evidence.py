"""bench.nav_evidence (the height-cause and magnetometer evidence of bench nav) and bench nav's checks."""

import numpy as np

from bench.nav_cli import nav_checks
from bench.nav_evidence import mag_verdict, shift_channel
from bench.recording import Recording


def _rec(n=400, rate=250.0):
    t_us = (np.arange(n) * 1e6 / rate).astype(np.int64)
    gyro = np.zeros((n, 1, 3), np.int32)
    gyro[:, 0, 2] = np.arange(n) * 1000            # a ramp: 1000 counts per sample
    return Recording(t_us, np.arange(n), np.zeros((n, 1, 3), np.int32), gyro, np.zeros((n, 1), np.uint8), {})


def test_shift_channel_delays_only_that_channel_by_the_time_asked():
    rec = _rec()
    out = shift_channel(rec, 2e-3)                 # half a sample at 250 Hz: the ramp 500 counts lower
    d = rec.gyro[10:-10, 0, 2].astype(float) - out.gyro[10:-10, 0, 2]
    np.testing.assert_allclose(d, 500.0, atol=1.0)
    assert out.gyro.dtype == rec.gyro.dtype
    np.testing.assert_array_equal(out.accel, rec.accel)
    back = shift_channel(rec, -4e-3)               # a sample early: 1000 counts higher
    np.testing.assert_allclose(back.gyro[10:-10, 0, 2] - rec.gyro[10:-10, 0, 2], 1000.0, atol=1.0)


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
