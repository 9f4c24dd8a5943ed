"""SPEC 3 stream status in the reference pipeline: saturated / stale rows left out of fusion and FDI (the same as
rows without a reading), used after all when they are all a channel has; status-flagged sensors in the fault mask
(bit 16 + i) and in the nav_solution sensor bits (pipeline.sensor_mask)."""

from __future__ import annotations

import numpy as np
import pytest

from bench.navigation import geometry_of
from bench.recording import STATUS_SATURATED, wire_status
from bench.synth.walk import walk
from reference.config import NavConfig
from reference.pipeline import FB_STATUS, SS_GYRO_SAT, SS_STALE, run, sensor_mask


@pytest.fixture(scope="module")
def saturated():
    rec = walk(path="straight", length_m=8.0, seed=5, faults=[{"kind": "saturation", "sensor": 0, "start_s": 5.0}])
    si = rec.si()
    return rec, si, si.t - si.t[0], geometry_of(rec), NavConfig.from_params()


def test_saturated_rows_are_left_out_like_missing_ones(saturated):
    rec, si, t, g, cfg = saturated
    sat = (si.status[:, 0] & STATUS_SATURATED) != 0
    assert 20 < sat.sum() < 0.5 * sat.size          # the foot's impacts clip sensor 0 at 2 g, not the whole walk
    a = run(t, si.gyro, si.accel, None, g, cfg, mode="triad", status=wire_status(si.status))
    gyro, acc = si.gyro.copy(), si.accel.copy()
    gyro[sat, 0] = np.nan
    acc[sat, 0] = np.nan
    b = run(t, gyro, acc, None, g, cfg, mode="triad")
    np.testing.assert_array_equal(a.p, b.p)
    np.testing.assert_array_equal(a.f, b.f)
    flagged = ((a.fault >> FB_STATUS) & 0xF).astype(np.int64)
    np.testing.assert_array_equal(flagged, np.where(sat, 1, 0))     # sensor 0 exactly on its saturated samples
    np.testing.assert_array_equal(a.fault & 0xFFFF, b.fault & 0xFFFF)
    assert np.all(sensor_mask(a.fault)[sat] & 1)


def test_suspect_rows_are_used_when_they_are_all_there_is(saturated):
    rec, si, t, g, cfg = saturated
    st = np.zeros(si.status.shape, np.uint8)
    k = np.arange(4500, 4510)
    st[k, :] = SS_GYRO_SAT                      # every sensor's gyro clipped: without them no rate at all
    st[k[:5], 2] |= SS_STALE
    a = run(t, si.gyro, si.accel, None, g, cfg, mode="triad", status=st)
    b = run(t, si.gyro, si.accel, None, g, cfg, mode="triad")
    np.testing.assert_array_equal(a.w[k], b.w[k])      # all gyro rows used, as without status
    assert np.all(np.isfinite(a.w[k]))
    assert not np.array_equal(a.f[k[:5]], b.f[k[:5]])  # sensor 2's stale accel rows were left out
    np.testing.assert_array_equal(a.f[k[5:]], b.f[k[5:]])
    np.testing.assert_array_equal((a.fault[k] >> FB_STATUS) & 0xF, np.full(k.size, 0xF))
    assert not np.any(a.fault[:4500] >> FB_STATUS)


def test_status_shape_is_checked(saturated):
    from reference.pipeline import InputError
    rec, si, t, g, cfg = saturated
    with pytest.raises(InputError, match="status must be"):
        run(t, si.gyro, si.accel, None, g, cfg, mode="triad", status=np.zeros((3, 4), np.uint8))


def test_recording_and_wire_status_bits_round_trip():
    from bench.recording import STATUS_MISSING, STATUS_SOURCE, STATUS_STALE, recording_status
    rec = np.array([0, STATUS_MISSING, STATUS_SATURATED, STATUS_STALE, STATUS_SOURCE, STATUS_SATURATED | STATUS_STALE],
                   np.uint8)
    w = wire_status(rec)
    np.testing.assert_array_equal(w, [0, 0x01, 0x02 | 0x04, 0x08, 0, 0x06 | 0x08])   # protocols sensor_status bits
    np.testing.assert_array_equal(wire_status(rec, mag=True)[2], 0x20)             # a magnetometer's: overflow
    np.testing.assert_array_equal(recording_status(w), np.where(rec == STATUS_SOURCE, 0, rec))
