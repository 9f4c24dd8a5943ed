"""`pyranav bench live` for a minute against the real twin: the view reads the capture while the replay thread feeds
it (this used to die within 6-16 s with "cannot reshape array"), and what it shows is the walk."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from bench import recording as R
from bench.boards.twin import default_binary
from bench.synth import walk

DURATION_S = 60.0
DIVIDER = 10


@pytest.mark.slow
def test_bench_live_replays_into_the_twin_for_a_minute(tmp_path):
    assert default_binary().exists(), "the twin is missing: `make -C firmware all` builds it"
    rec_path = R.save(walk(path="straight", length_m=100, seed=3), tmp_path / "walk.rec")   # ~85 s of walk
    snap, cap = tmp_path / "live.png", tmp_path / "cap"
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "pyranav", "bench", "live", "--board", "twin", "--replay",
                        str(rec_path), "--no-gui", "--duration", str(DURATION_S), "--divider", str(DIVIDER),
                        "--snapshot", str(snap), "--snapshot-every", "0.5", "--out", str(cap), "-v"],
                       capture_output=True, text=True, timeout=240)
    wall = time.monotonic() - t0
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr + r.stdout and "internal error" not in r.stderr
    assert wall >= DURATION_S, f"a real-time replay of {DURATION_S} s ended after {wall:.1f} s"

    nav = pd.read_parquet(cap / "nav.parquet")
    n_in = int(DURATION_S * 1000)          # the walk is 1 kHz; --duration crops the replay to the watched minute
    assert n_in // DIVIDER - 2 <= len(nav) <= n_in // DIVIDER, len(nav)
    assert np.all(np.diff(nav["sample_seq"].to_numpy()) > 0), "fixes out of order or repeated"
    pos = nav[["px", "py"]].to_numpy()
    assert np.isfinite(pos).all()
    truth = R.load(rec_path).crop(0.0, DURATION_S).truth
    dev_len = np.sum(np.linalg.norm(np.diff(pos, axis=0), axis=1))
    true_len = np.sum(np.linalg.norm(np.diff(truth.p[:, :2], axis=0), axis=1))
    assert abs(dev_len - true_len) < 0.03 * true_len, (dev_len, true_len)
    assert snap.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"{len(nav)} navigation fixes" in r.stdout
    # -v: the board's life and its link in the log on stderr, in order
    lines = r.stderr.splitlines()
    started = next(i for i, x in enumerate(lines) if " INFO bench.boards.base: " in x and "started pid" in x)
    opened = next(i for i, x in enumerate(lines) if " INFO bench.transport: opened serial " in x)
    stopping = next(i for i, x in enumerate(lines) if " INFO bench.boards.base: " in x and "stopping pid" in x)
    assert started < opened < stopping, lines
    assert not any(" DEBUG " in x for x in lines), "-v is INFO; -vv is DEBUG"
