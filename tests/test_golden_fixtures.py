"""The committed golden fixtures of the C blocks (firmware/tests/golden/fixtures.h) are what the reference produces
today: regenerate into a temporary file and compare byte for byte (`make -C firmware golden` refreshes them)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
GEN = REPO / "firmware" / "tests" / "golden" / "gen.py"
FIX = REPO / "firmware" / "tests" / "golden" / "fixtures.h"


def test_golden_fixtures_not_stale(tmp_path):
    out = tmp_path / "fixtures.h"
    r = subprocess.run([sys.executable, str(GEN), "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    fresh, committed = out.read_text(), FIX.read_text()
    if fresh != committed:
        import difflib
        diff = "".join(list(difflib.unified_diff(committed.splitlines(True), fresh.splitlines(True), "committed",
                                                 "regenerated"))[:40])
        raise AssertionError("firmware/tests/golden/fixtures.h is stale: run `make -C firmware golden` and commit\n"
                             + diff)
    assert "g_upd_zupt_P" in fresh and "g_fu_iso" in fresh
