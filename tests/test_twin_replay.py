"""The real twin process (build/twin/pyranav-twin) against the reference pipeline.

A short synthetic walk is streamed into the twin over its pty (pyserial) and over its socketcand CAN server
(python-can, interface=socketcand) through the bench replay driver; the navigation the twin returns is compared
sample by sample with reference.pipeline on the same recording. Tolerances: float32 C vs float64 Python keeps the
position within a few mm on the 170 m loop (benchmark figure); a 5 cm bound at every output sample and >= 99.5 %
stance agreement are the issue's criteria. Over CAN the position is quantised to 1/1024 m by the frame layout.
"""

from __future__ import annotations

import numpy as np
import pytest

from bench.boards.twin import TwinBoard
from bench.navigation import run_recording
from bench.replay import Session, replay
from bench.synth.walk import walk

POS_TOL_M = 0.05
STANCE_AGREE = 0.995


@pytest.fixture(scope="module")
def short_walk():
    # ~20 m straight walk with the four-sensor pyramid, 1 kHz, magnetometer at 100 Hz, seeded
    return walk(path="straight", length_m=20.0, seed=3)


def _compare(rec, nav, geometry):
    ref = run_recording(rec, mode=geometry)
    n = rec.n_samples
    assert nav.sample_seq.size == n, f"{nav.sample_seq.size} nav outputs for {n} samples"
    assert np.array_equal(nav.sample_seq, np.arange(n)), "nav outputs missing or out of order"
    d = np.linalg.norm(nav.pos - ref.p, axis=1)
    agree = float(np.mean((nav.stance != 0) == ref.stance))
    return d, agree, ref


@pytest.mark.parametrize("geometry", ["triad", "paper"])
def test_twin_serial_pty_matches_reference(twin_binary, short_walk, geometry):
    rec = short_walk
    with TwinBoard(serial="pty") as board:
        sess = Session.open(board, "serial")
        res = replay(sess, rec, geometry=geometry)
        sess.close()
    c = res.link_counters()
    assert c["crc_errors"] == 0 and c["seq_gaps"] == 0 and c["dropped"] == 0, c
    d, agree, ref = _compare(rec, res.capture.nav_log(rec.n_samples), geometry)
    assert d.max() < POS_TOL_M, f"max |p_twin - p_ref| = {d.max():.4f} m at sample {int(d.argmax())}"
    assert agree >= STANCE_AGREE, f"stance agreement {agree:.4%}"
    # the walk really moved (the comparison is not between two zero trajectories)
    assert np.linalg.norm(ref.p[-1, :2]) > 10.0


def test_twin_can_socketcand_matches_reference(twin_binary, short_walk):
    rec = short_walk
    with TwinBoard(serial="pty", can=True) as board:
        ctrl = Session.open(board, "serial")   # version/stream_config/status do not fit the CAN tunnel
        sess = Session.open(board, "can")
        res = replay(sess, rec, geometry="triad", ctrl=ctrl)
        sess.close()
        ctrl.close()
    assert res.link == "can"
    d, agree, ref = _compare(rec, res.capture.nav_log(rec.n_samples), "triad")
    # CAN carries position in 1/1024 m steps (i24): half a step on top of the float32 difference
    assert d.max() < POS_TOL_M + 0.5 / 1024, f"max |p_twin - p_ref| = {d.max():.4f} m over CAN"
    assert agree >= STANCE_AGREE, f"stance agreement {agree:.4%} over CAN"


def test_replay_is_deterministic(twin_binary, short_walk):
    """The same input stream gives the same navigation output, run after run (time from the sample stamps)."""
    rec = walk(path="straight", length_m=6.0, seed=5)
    logs = []
    with TwinBoard(serial="tcp") as board:
        for _ in range(2):
            sess = Session.open(board, "serial")
            res = replay(sess, rec, geometry="triad")
            logs.append(res.capture.nav_log(rec.n_samples))
            sess.close()
    a, b = logs
    assert a.sample_seq.size == rec.n_samples and np.abs(a.pos).max() > 1.0   # a real, moving trajectory
    for name in ("sample_seq", "t_us", "pos", "vel", "quat", "cov", "parity", "stance", "fault_mask"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), f"{name} differs between identical replays"
