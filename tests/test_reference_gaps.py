"""Gaps in the sample stream (SPEC 8.1) against truth: rows deleted from a synthetic walk in swing, in stance and
for seconds. A held state loses only what the walker did during the gap (about its displacement); integrating
through it with one huge dt (the pipeline before SPEC 8.1, reproduced with gap_max_periods at its maximum) turns a
0.1 s swing gap into metres of height and a 1 s gap into hundreds of metres."""

from __future__ import annotations

import numpy as np
import pytest

from bench.navigation import run_recording, track_metrics_of
from bench.synth.walk import walk
from gapped import drop_rows, phase_middle, truth_displacement
from reference.config import defaults
from reference.gaps import find_gaps
from reference.pipeline import ST_GAP, ST_RELEVEL, run

THROUGH = dict(gap_max_periods=1e6)   # no sample interval counts as a gap: integrated through (the old behaviour)


@pytest.fixture(scope="module")
def base():
    rec = walk(path="straight", length_m=24.0, seed=7)
    res = run_recording(rec)
    return rec, res, track_metrics_of(rec, res).points_p[-1]


def _end(rec, cfg=None):
    res = run_recording(rec, cfg)
    return res, track_metrics_of(rec, res).points_p[-1]


def _case(base, kind):
    rec = base[0]
    if kind == "0.1 s in stance":
        m, dur = phase_middle(rec, True, 10.0)
        assert dur > 0.2
        return m - 0.05, m + 0.05
    if kind == "0.1 s in swing":
        m, dur = phase_middle(rec, False, 10.0)
        return m - 0.05, m + 0.05
    if kind == "1 s from swing":
        m, _ = phase_middle(rec, False, 10.0)
        return m - 0.1, m + 0.9
    m, _ = phase_middle(rec, False, 8.0)    # 4 s while walking
    return m, m + 4.0


@pytest.mark.parametrize("kind", ["0.1 s in stance", "0.1 s in swing", "1 s from swing", "4 s walking"])
def test_gap_error_against_truth(base, kind):
    rec, res0, end0 = base
    t0, t1 = _case(base, kind)
    g = drop_rows(rec, t0, t1)
    res, end = _end(g)
    # found by the one gap rule, flagged once, on the first sample after it
    gaps = find_gaps(g.t_us * 1e-6, 1000.0, defaults().gap_max_periods)
    assert len(gaps) == 1
    flagged = np.flatnonzero(res.status & ST_GAP)
    assert flagged.tolist() == [gaps[0].index]
    disp = truth_displacement(rec, t0, t1)
    d = end - end0                        # the error the gap caused (same walk without the gap as reference)
    horiz, height = float(np.hypot(d[0], d[1])), float(d[2])
    if kind == "0.1 s in stance":
        # still on both sides: the attitude is kept, nothing is lost
        assert not np.any(res.status & ST_RELEVEL)
        assert horiz < 0.01 and abs(height) < 0.01
        return
    # the foot moved across the gap: tilt re-opened, re-levelled by the next stance's ZUPTs
    assert np.count_nonzero(res.status & ST_RELEVEL) == 1
    assert horiz <= disp + 0.25, (kind, horiz, disp)      # what was walked during the gap, little more
    assert abs(height) < 0.1, (kind, height)
    _, end_t = _end(g, defaults().replace(**THROUGH))
    dt_ = end_t - end0
    if kind == "0.1 s in swing":
        # a short swing gap integrated through costs height (the held run loses only the stride walked during it)
        assert abs(dt_[2]) > max(0.2, 10 * abs(height)), (kind, dt_, d)
    else:
        assert np.linalg.norm(dt_) > 1.5 * np.linalg.norm(d), (kind, dt_, d)   # integrating through is worse


def test_gaps_and_chunks_do_not_change_numbers(base):
    """The chunked loop (KernelState carried between calls) gives the whole run's numbers bit for bit, gaps too."""
    rec = drop_rows(base[0], 9.0, 9.2)
    si = rec.si()
    t = si.t - si.t[0]
    kw = dict(rate=1000.0, mode="triad", mag_t=si.mag_t - si.t[0])
    a = run(t, si.gyro, si.accel, si.mag, None, None, **kw)
    for chunk in (1, 777, 5000):
        b = run(t, si.gyro, si.accel, si.mag, None, None, chunk=chunk, **kw)
        for k in ("p", "q", "v", "status", "fault", "P_diag", "det_T"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=f"{k}, chunk {chunk}")
        assert a.n_align == b.n_align
