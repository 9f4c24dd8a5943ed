"""Synthetic walks' sensor timing and earth models (bench.synth.timing): each effect measured in the generated data
against its model value, and every one off by default (identical arrays)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.interpolate import CubicSpline
from scipy.optimize import minimize_scalar
from scipy.signal import butter, filtfilt

from bench.synth import SpecError, normalise_spec, walk
from bench.synth import timing
from reference.ins import quat_to_rot

IDEAL = dict(errors="ideal", noise=False, quantise=False, mag_rate_hz=0)
SHORT = dict(path="figure8", length_m=20.0, seed=2, **IDEAL)   # ~23 s, turning all the time
RATE = 1000.0


def _lag(x: np.ndarray, y: np.ndarray, lowpass_hz: float | None = None) -> float:
    """d (s) minimising |y(t) - x(t - d)|^2: how late y is against x (cubic-spline interpolation of x); with
    lowpass_hz both are first low-passed without phase (the low-frequency, i.e. group, delay)."""
    if lowpass_hz:
        b, a = butter(4, lowpass_hz / (RATE / 2))
        x, y = filtfilt(b, a, x), filtfilt(b, a, y)
    t = np.arange(len(x)) / RATE
    cs = CubicSpline(t, x)
    sl = slice(100, len(x) - 100)
    res = minimize_scalar(lambda d: float(np.sum((cs(t[sl] - d) - y[sl]) ** 2)), bounds=(-0.05, 0.05),
                          method="bounded", options={"xatol": 1e-8})
    return float(res.x)


@pytest.fixture(scope="module")
def plain():
    return walk(mode="single", **SHORT).si()


def test_earth_rate_in_the_static_gyro_mean():
    """At 50 deg latitude the still start's gyro mean, rotated to the nav frame (ENU) with the true attitude, is the
    earth rate OMEGA_E [0, cos 50, sin 50] = [0, 46.9, 55.9] urad/s, to the 1 urad/s count of an unquantised walk
    (rounding: 0.6 urad/s); at the equator the vertical part is 0. The specific force is untouched."""
    for lat in (50.0, 0.0):
        rec = walk(mode="single", latitude_deg=lat, **SHORT)
        si, tr = rec.si(), rec.truth
        still = np.flatnonzero(tr.stance & (tr.t_us < 4.5e6))
        wn = np.mean([quat_to_rot(tr.q[k]) @ si.gyro[k, 0] for k in still], axis=0)
        want = 7.2921150e-5 * np.array([0.0, math.cos(math.radians(lat)), math.sin(math.radians(lat))])
        assert np.allclose(wn, want, rtol=0, atol=6e-7), (lat, wn, want)
        assert np.allclose(si.accel[:, 0], tr.f_b, atol=2e-6)
        assert rec.meta["synth"]["timing"]["earth_rate_nav_radps"] == pytest.approx(want.tolist())


@pytest.mark.parametrize("model", ["delay", "lowpass"])
def test_dlpf_group_delay_per_channel(plain, model):
    """Gyro DLPF_CFG 3 (41 Hz, 5.9 ms) and accel A_DLPFCFG 3 (44.8 Hz, 4.88 ms): each channel is late against the
    walk without a DLPF by its datasheet delay: exactly (1 us) for the pure delay; at low frequency (< 8 Hz, where
    the walk's energy is) within 0.1 ms for the low-pass, whose -3 dB point is the datasheet bandwidth."""
    rec = walk(mode="single", gyro_dlpf_cfg=3, accel_dlpf_cfg=3, dlpf_model=model, **SHORT)
    si = rec.si()
    tol, lp = (1e-6, None) if model == "delay" else (1e-4, 8.0)
    for ax in range(3):
        assert _lag(plain.gyro[:, 0, ax], si.gyro[:, 0, ax], lp) == pytest.approx(5.9e-3, abs=tol)
        assert _lag(plain.accel[:, 0, ax], si.accel[:, 0, ax], lp) == pytest.approx(4.88e-3, abs=tol)
    tm = rec.meta["synth"]["timing"]
    assert tm["gyro_group_delay_s"] == pytest.approx(5.9e-3) and tm["accel_group_delay_s"] == pytest.approx(4.88e-3)
    if model == "lowpass":
        # the 2-pole filter's -3 dB point is the datasheet bandwidth (41 Hz), at the output rate
        a = tm["gyro_pole"]
        z = np.exp(-2j * math.pi * 41.0 / RATE)
        assert abs((1 - a) ** 2 / (1 - a * z) ** 2) == pytest.approx(1 / math.sqrt(2), rel=0.03)


def test_dlpf_table_delays_follow_the_datasheet():
    """Every setting's realised DC group delay is the datasheet's (both models), delays grow with narrower bands."""
    for ch, table in (("gyro", timing.GYRO_DLPF), ("accel", timing.ACCEL_DLPF)):
        for cfg, (bw, delay) in table.items():
            for model in timing.DLPF_MODELS:
                a, pure = timing.dlpf_design(cfg, ch, RATE, model)
                assert pure >= 0 and timing.dc_group_delay(a, pure, RATE) == pytest.approx(delay, rel=1e-9)
        delays = [table[c][1] for c in sorted(table) if c >= 1]
        assert delays == sorted(delays)


def test_sensor_sampling_offsets_by_cross_correlation():
    """Four sensors sampled 0, 0.1, 0.3, 0.5 ms after the row time: the magnitude of each sensor's angular rate
    (frame- and lever-arm-free) is early against sensor 0's by its offset, to 2 us; the accel carries the same
    offset (its norm at the centre-line sensors is compared the same way, to 20 us)."""
    off = [0.0, 1e-4, 3e-4, 5e-4]
    si = walk(mode="array", sample_offsets_s=off, **SHORT).si()
    n0 = np.linalg.norm(si.gyro[:, 0], axis=1)
    for i in range(1, 4):
        ni = np.linalg.norm(si.gyro[:, i], axis=1)
        # sensor i reads the signal at t + off_i: it is early (negative lag) by off_i - off_0
        assert _lag(n0, ni) == pytest.approx(-(off[i] - off[0]), abs=2e-6), i
    ref = walk(mode="array", **SHORT).si()
    for i in range(4):
        a0 = np.linalg.norm(ref.accel[:, i], axis=1)
        assert _lag(a0, np.linalg.norm(si.accel[:, i], axis=1)) == pytest.approx(-off[i], abs=2e-5), i


def test_models_off_by_default_and_spec_errors():
    """Without the keys (or with them null / zero offsets) the arrays are identical; bad values name their key."""
    a = walk(mode="array", **SHORT)
    b = walk(mode="array", latitude_deg=None, gyro_dlpf_cfg=None, sample_offsets_s=[0.0] * 4, **SHORT)
    assert np.array_equal(a.gyro, b.gyro) and np.array_equal(a.accel, b.accel)
    assert "timing" not in a.meta["synth"]
    for bad, key in (({"latitude_deg": 91}, "latitude_deg"), ({"gyro_dlpf_cfg": 7}, "gyro_dlpf_cfg"),
                     ({"accel_dlpf_cfg": "3"}, "accel_dlpf_cfg"), ({"dlpf_model": "fir"}, "dlpf_model"),
                     ({"sample_offsets_s": [0.0, 1e-4]}, "sample_offsets_s"),
                     ({"sample_offsets_s": [0.0, 0.0, 0.0, 1.0]}, "sample_offsets_s[3]")):
        with pytest.raises(SpecError, match=key.replace("[", r"\[")):
            normalise_spec(bad)
