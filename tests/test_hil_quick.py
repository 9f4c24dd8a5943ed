"""The quick HIL suite and the other hil/bench commands through the real `pyranav` CLI against the real twin."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
PYRANAV = [sys.executable, "-m", "pyranav"]


def cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([*PYRANAV, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)


pytestmark = pytest.mark.usefixtures("twin_binary")   # tests/conftest.py


def test_quick_suite_passes_and_writes_reports(tmp_path):
    rep = tmp_path / "quick"
    p = cli("hil", "run", "quick", "--jobs", "2", "--report", str(rep))
    assert p.returncode == 0, p.stdout + p.stderr
    assert "[3/3]" in p.stdout and "3 passed, 0 flaky (passed on retry), 0 failed, 0 errors" in p.stdout
    summary = json.loads((rep / "summary.json").read_text())
    assert summary["counts"] == {"passed": 3, "flaky": 0, "failed": 0, "error": 0, "skipped": 0, "interrupted": 0,
                                 "pending": 0, "total": 3}
    by = {r["name"]: r for r in summary["scenarios"]}
    assert {r["link"] for r in by.values()} == {"serial", "can"}
    serial = by["quick_serial_triad"]
    crit = {c["name"]: c for c in serial["criteria"]}
    assert crit["device_vs_reference.max_position_m"]["value"] < 0.05
    assert crit["device_vs_reference.min_stance_agreement_pct"]["value"] >= 99.5
    assert serial["figures"]["link_counters"]["nav_outputs"] == 2000
    assert by["quick_crc_injection"]["figures"]["link_counters"]["crc_errors"] == 20
    root = ET.parse(rep / "junit.xml").getroot()
    assert sorted(tc.get("name") for tc in root.iter("testcase")) == sorted(by)
    assert not list(root.iter("failure")) and not list(root.iter("error"))
    html = (rep / "index.html").read_text()
    for name in by:
        for png in ("top.png", "diff.png", "stance.png", "link.png"):
            assert (rep / name / png).stat().st_size > 1000
            assert f"{name}/{png}" in html


def _scenario_file(tmp_path: Path, name: str, **over) -> Path:
    d = yaml.safe_load((REPO / "hil/scenarios/quick_serial_triad.yaml").read_text())
    d["stream"]["max_duration_s"] = 6
    d.update(over)
    d["name"] = name
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def test_failing_criterion_gives_exit_1_and_says_by_how_much(tmp_path):
    f = _scenario_file(tmp_path, "too_strict", criteria={"device_vs_reference": {"max_position_m": 1e-12}})
    p = cli("hil", "run", str(f), "--report", str(tmp_path / "rep"))
    assert p.returncode == 1, p.stdout + p.stderr
    assert "FAILED  too_strict" in p.stdout
    fail = ET.parse(tmp_path / "rep" / "junit.xml").getroot().find(".//testcase/failure")
    assert "device_vs_reference.max_position_m" in fail.get("message") and "off by" in fail.get("message")


def test_board_that_cannot_start_is_an_error_with_exit_1(tmp_path):
    f = _scenario_file(tmp_path, "no_board")
    env = dict(os.environ, PYRANAV_TWIN=str(tmp_path / "missing-twin"))
    p = subprocess.run([*PYRANAV, "hil", "run", str(f), "--report", str(tmp_path / "rep")], cwd=REPO,
                       capture_output=True, text=True, timeout=300, env=env)
    assert p.returncode == 1
    assert "ERROR   no_board" in p.stdout and "missing-twin" in p.stdout
    err = ET.parse(tmp_path / "rep" / "junit.xml").getroot().find(".//testcase/error")
    assert err is not None


def test_shards_and_merge_through_the_cli(tmp_path):
    a = _scenario_file(tmp_path, "a_one")
    b = _scenario_file(tmp_path, "b_two", geometry="paper")
    suite = tmp_path / "mini.yaml"
    # scenario names resolve in hil/scenarios; a suite of files is given as separate runs per shard here
    r1 = cli("hil", "run", str(a), "--shard", "1/1", "--report", str(tmp_path / "s1"))
    r2 = cli("hil", "run", str(b), "--shard", "1/1", "--report", str(tmp_path / "s2"))
    assert r1.returncode == 0 and r2.returncode == 0, r1.stdout + r2.stdout
    m = cli("hil", "merge", str(tmp_path / "s1"), str(tmp_path / "s2"), "--report", str(tmp_path / "all"))
    assert m.returncode == 0, m.stdout + m.stderr
    s = json.loads((tmp_path / "all" / "summary.json").read_text())
    assert [r["name"] for r in s["scenarios"]] == ["a_one", "b_two"]
    assert (tmp_path / "all" / "b_two" / "top.png").exists()
    assert not suite.exists()
    bad = cli("hil", "run", "quick", "--shard", "3/2")
    assert bad.returncode == 2 and "--shard '3/2'" in bad.stderr


def test_replay_command_writes_device_reference_and_difference(tmp_path):
    from bench import recording, synth
    rec = synth.walk(path="loop170", seed=5, errors="residual").head(7000)
    path = recording.save(rec, tmp_path / "walk.rec")
    out = tmp_path / "replay.json"
    p = cli("hil", "replay", str(path), "--board", "twin", "--link", "can", "--geometry", "paper",
            "--json", str(out))
    assert p.returncode == 0, p.stdout + p.stderr
    d = json.loads(out.read_text())
    assert d["status"] == "passed" and d["link"] == "can"
    assert d["difference"]["outputs_compared"] == 700
    assert d["difference"]["max_position_m"] < 0.05
    assert d["reference"]["L_source"] == "truth" and d["reference"]["L_m"] > 1.0
    assert d["device"]["L_m"] == d["reference"]["L_m"]
    assert abs(d["metrics_difference"]["return_error_m"]) < 0.05
    assert d["link_counters"]["seq_gaps"] == 0


def test_validate_reads_the_build_identity(tmp_path):
    from bench.boards.twin import default_binary
    rep = tmp_path / "val"
    p = cli("hil", "validate", str(default_binary()), "--suite", "quick", "--report", str(rep))
    assert p.returncode == 0, p.stdout + p.stderr
    v = json.loads((rep / "validation.json").read_text())
    assert v["result"] == "PASS" and v["version"]["board"] == "twin" and v["version"]["build_id"]
    md = (rep / "VALIDATION.md").read_text()
    assert "build id" in md and "device_vs_reference.max_position_m" in md


def test_live_view_headless_on_the_twin(tmp_path):
    from bench import recording, synth
    rec = synth.walk(path="loop170", seed=6, errors="residual").head(3000)
    path = recording.save(rec, tmp_path / "w.rec")
    snap = tmp_path / "live.png"
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    p = subprocess.run([*PYRANAV, "bench", "live", "--board", "twin", "--replay", str(path), "--snapshot", str(snap),
                        "--out", str(tmp_path / "cap"), "--duration", "20"], cwd=REPO, capture_output=True,
                       text=True, timeout=120, env=env)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "headless" in p.stderr and snap.stat().st_size > 1000
    import pandas as pd
    nav = pd.read_parquet(tmp_path / "cap" / "nav.parquet")
    assert len(nav) == 300


def test_replay_openshoe_closed_loop(tmp_path):
    from bench.datasets import resolve
    walk = resolve("openshoe/walk_100521_3.txt")  # the repository's datasets/ (xz), or $PYRANAV_DATASETS
    assert walk.is_file(), walk
    out = tmp_path / "os.json"
    p = cli("hil", "replay", str(walk), "--board", "twin", "--link", "serial", "--closed-loop", "--divider", "5",
            "--json", str(out))
    assert p.returncode == 0, p.stdout + p.stderr
    d = json.loads(out.read_text())
    assert d["device"]["L_source"] == "solution" and d["device"]["E_return_pct"] < 1.0
    assert abs(d["metrics_difference"]["E_return_pct"]) < 0.05
    assert d["difference"]["stance_agreement_pct"] >= 99.5
