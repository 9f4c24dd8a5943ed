"""SPEC 2.1 timing alignment (reference.timing): exact on ramps, chunk-invariant, restarted by gaps, NaN-safe; in
the pipeline a no-op when every latency is equal, and on a synthetic walk with the device's DLPF it removes the
height error the gyro-accel delay mismatch causes."""

from __future__ import annotations

import numpy as np
import pytest

from reference import timing

RATE = 1000.0
RS = np.repeat(np.arange(4), 3)
CASE = dict(gyro_delay_s=5.9e-3, accel_delay_s=4.88e-3, offsets_s=[0.0, 1.5e-4, 3.0e-4, 4.5e-4])


def _aligner(**kw):
    c = {**CASE, **kw}
    return timing.Aligner(RS, c["gyro_delay_s"], c["accel_delay_s"], c["offsets_s"], RATE, 5.0)


def test_lags_bring_every_row_to_the_largest_latency():
    """Latency of a row = channel delay - sensor offset; the added delay makes every latency the largest (gyro of
    sensor 0: 5.9 ms): gyro rows of sensor s get o_s, accel rows 1.02 ms + o_s (in samples at 1 kHz)."""
    eg, ea = timing.lags(RS, **CASE, rate=RATE)
    off = np.array(CASE["offsets_s"])[RS]
    assert np.allclose(eg, off * RATE) and np.allclose(ea, (5.9e-3 - 4.88e-3 + off) * RATE)


def test_exact_on_ramps_chunk_invariant():
    """Rows that are ramps come out as the same ramps delayed by their lag (linear interpolation is exact on
    them) once the history is full; cutting the run into chunks changes nothing."""
    K = 40
    t = np.arange(K) / RATE
    slope = np.arange(1, 13, dtype=float)
    Zg = t[:, None] * slope[None, :] * RATE
    Za = 3.0 + 2.0 * Zg
    og, oa = _aligner().step(t, Zg, Za)
    eg, ea = timing.lags(RS, **CASE, rate=RATE)
    k = np.arange(K)[:, None]
    assert np.allclose(og[6:], ((k - eg[None, :]) * slope)[6:], atol=1e-9)
    assert np.allclose(oa[6:], (3.0 + 2.0 * (k - ea[None, :]) * slope)[6:], atol=1e-9)
    al = _aligner()
    parts = [al.step(t[a:a + 7], Zg[a:a + 7], Za[a:a + 7]) for a in range(0, K, 7)]
    assert np.array_equal(np.concatenate([p[0] for p in parts]), og)
    assert np.array_equal(np.concatenate([p[1] for p in parts]), oa)


def test_gap_restarts_history_and_nan_is_not_spread():
    """At the start and right after a gap every row is its own sample (no past to interpolate with); a NaN older
    sample leaves the newer one alone, so a one-sample dropout is not lengthened."""
    K = 12
    t = np.arange(K) / RATE
    t[6:] += 0.05
    rng = np.random.default_rng(1)
    Zg, Za = rng.normal(size=(K, 12)), rng.normal(size=(K, 12))
    Zg[3, :] = np.nan
    Za[3, :] = np.nan
    og, oa = _aligner().step(t, Zg, Za)
    assert np.array_equal(og[0], Zg[0]) and np.array_equal(og[6], Zg[6]) and np.array_equal(oa[6], Za[6])
    # gyro rows (lag < 1 sample) read samples 3 and 2 at 3: NaN there, finite at 4 (the NaN is the older end)
    assert np.all(np.isnan(og[3])) and np.all(np.isfinite(og[4]))
    # accel rows (lag 1.02-1.47 samples) are a sample later: the dropout moves to 4, it does not grow
    assert np.all(np.isfinite(oa[3])) and np.all(np.isnan(oa[4])) and np.all(np.isfinite(oa[5]))


def test_pipeline_equal_latencies_is_a_noop():
    """timing_align on with equal delays and no offsets: the navigation result is identical to off."""
    from bench.navigation import run_recording
    from bench.synth import walk
    from reference.config import defaults
    rec = walk(path="straight", length_m=8.0, seed=3, mag_rate_hz=0)
    a = run_recording(rec, defaults())
    c = defaults()
    b = run_recording(rec, c.replace(timing_align=1, timing_accel_delay_s=c.timing_gyro_delay_s))
    assert np.array_equal(a.p, b.p) and np.array_equal(a.q, b.q)


@pytest.fixture(scope="module")
def dlpf_walks():
    from bench.tune import SYNTH_SPECS, Walk
    from bench.synth import walk
    spec = dict(SYNTH_SPECS[0], seed=100)
    return (Walk("plain", walk(**spec), False, None),
            Walk("dlpf", walk(**spec, gyro_dlpf_cfg=1, accel_dlpf_cfg=1), False, None))


def test_compensation_removes_the_dlpf_height_error(dlpf_walks):
    """The device's DLPF 1 (gyro 2.9 ms, accel 1.88 ms) on a 60 m synthetic loop raises the end height by more
    than 5 cm against the same walk without DLPF; aligned (timing_align with those delays) it is within 2 cm of
    it (measured: +0.21 m, then +0.001 m; docs/navigation.md)."""
    from bench.tune import walk_figures
    from reference.config import defaults
    plain, dlpf = dlpf_walks
    h0 = walk_figures(plain, defaults())["height_error_m"]
    h1 = walk_figures(dlpf, defaults())["height_error_m"]
    h2 = walk_figures(dlpf, defaults().replace(timing_align=1))["height_error_m"]
    assert h1 - h0 > 0.05
    assert abs(h2 - h0) < 0.02
