"""The committed golden fixtures of the C blocks (firmware/tests/golden/fixtures.h) and of the navigation sub-blocks
(fixtures_nav.h, SPEC 8.2) are what the reference produces today: regenerate into temporary files and compare byte
for byte (`make -C firmware golden` refreshes them)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
GEN = REPO / "firmware" / "tests" / "golden" / "gen.py"
FIX = REPO / "firmware" / "tests" / "golden" / "fixtures.h"
FIX_NAV = REPO / "firmware" / "tests" / "golden" / "fixtures_nav.h"


def test_golden_fixtures_not_stale(tmp_path):
    out, out_nav = tmp_path / "fixtures.h", tmp_path / "fixtures_nav.h"
    r = subprocess.run([sys.executable, str(GEN), "--out", str(out), "--out-nav", str(out_nav)], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    for new, old in ((out, FIX), (out_nav, FIX_NAV)):
        fresh, committed = new.read_text(), old.read_text()
        if fresh != committed:
            import difflib
            diff = "".join(list(difflib.unified_diff(committed.splitlines(True), fresh.splitlines(True), "committed",
                                                     "regenerated"))[:40])
            raise AssertionError(f"firmware/tests/golden/{old.name} is stale: run `make -C firmware golden` and "
                                 "commit\n" + diff)
    assert "g_upd_zupt_P" in out.read_text() and "g_fu_iso" in out.read_text()
    # every sub-block of SPEC 8.2 with a fixture of its own (the rest are covered through the whole pipeline)
    nav = out_nav.read_text()
    for name in ("g_nth_gam", "g_nal_off", "g_nai_status", "g_npp_P", "g_ngp_Prel"):
        assert name in nav, name
