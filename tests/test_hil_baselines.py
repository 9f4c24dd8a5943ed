"""Baselines, history, trend page, `hil compare` and the release gate, through the real CLI on the real twin.

One short seeded walk (4 m straight, 10.8 s at 1 kHz, serial, triad) is run as its own one-scenario suite with a good and a degraded
ZUPT (ekf_sigma_zupt 0.01 -> 10 m/s: the board and the reference both get it, so device-vs-reference still
agrees and every absolute limit passes, but the navigation against truth is worse)."""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

from hil import baselines as B

REPO = Path(__file__).resolve().parents[1]
PYRANAV = [sys.executable, "-m", "pyranav"]
NAME = "bl_walk"
GOOD, DEGRADED = 0.01, 10.0   # 10 m/s: a ZUPT that hardly corrects (E_return 0.27 % -> 2.8 %)
HEIGHT = {"device_vs_truth.height_error_m", "reference_vs_truth.height_error_m"}


def cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([*PYRANAV, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)


def scenario(path: Path, sigma_zupt: float) -> Path:
    d = yaml.safe_load((REPO / "hil/scenarios/quick_serial_triad.yaml").read_text())
    d["stream"] = {"synth": {"path": "straight", "length_m": 4, "seed": 11, "errors": "residual"}}   # 10.8 s
    d["name"] = NAME
    d["params"] = {"nav_output_divider": 10, "ekf_sigma_zupt": sigma_zupt}
    d["criteria"]["device_vs_truth"] = {"max_e_return_pct": 3.0, "max_end_error_m": 1.0}   # the nightly's limits
    path.write_text(yaml.safe_dump(d))
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """good (no baseline) -> baseline; degraded (regressed) -> baseline; good again (improved) -> baseline."""
    from bench.boards.twin import default_binary
    assert default_binary().exists(), f"twin not built ({default_binary()}): run `make build` (make test does)"
    tmp = tmp_path_factory.mktemp("bl")
    scn = tmp / f"{NAME}.yaml"
    opts = ["--baselines", str(tmp / "baselines"), "--history", str(tmp / "history")]
    out = {"tmp": tmp, "scn": scn, "opts": opts}

    def run(key: str, sigma: float) -> None:
        scenario(scn, sigma)
        out[key] = cli("hil", "run", str(scn), "--report", str(tmp / key), *opts)
        out[key + "_summary"] = json.loads((tmp / key / "summary.json").read_text())

    def update(key: str) -> subprocess.CompletedProcess:
        p = cli("hil", "baseline", "update", str(scn), "--from", str(tmp / key), "--baselines", str(tmp / "baselines"))
        assert p.returncode == 0, p.stdout + p.stderr
        out["update_" + key] = p
        return p
    run("good", GOOD)
    update("good")
    out["baseline_good"] = json.loads((tmp / "baselines" / f"{NAME}.json").read_text())
    run("degraded", DEGRADED)
    update("degraded")
    run("improved", GOOD)
    update("improved")
    out["baseline_final"] = B.load(tmp / "baselines" / f"{NAME}.json")
    return out


def test_degraded_zupt_fails_as_regressed_while_the_limits_pass(runs):
    p, s = runs["degraded"], runs["degraded_summary"]
    assert p.returncode == 1, p.stdout + p.stderr
    r = s["scenarios"][0]
    assert r["status"] == "failed"
    assert r["criteria"] and all(c["passed"] for c in r["criteria"])   # every absolute limit still passes
    assert r["baseline"]["verdict"] == "regressed"
    checks = {c["figure"]: c for c in r["baseline"]["checks"]}
    e = checks["device_vs_truth.end_error_3d_m"]
    assert e["verdict"] == "regressed" and e["new"] > e["old"]
    # the old value is the good run's, as the baseline recorded it
    assert e["old"] == runs["baseline_good"]["scenarios"][NAME]["figures"]["device_vs_truth.end_error_3d_m"]["value"]
    # what did not depend on the ZUPT stayed inside its band: the link counters, the truth's own path length
    assert checks["link.crc_errors"]["verdict"] == "ok" and checks["device_vs_truth.L_m"]["verdict"] == "ok"
    assert "baseline: device_vs_truth.end_error_3d_m: regressed from" in p.stdout
    fail = ET.parse(runs["tmp"] / "degraded" / "junit.xml").getroot().find(".//testcase/failure")
    assert fail is not None and "regressed" in fail.text
    assert "regressed" in (runs["tmp"] / "degraded" / "index.html").read_text()


def test_an_improvement_fails_until_the_baseline_is_updated(runs):
    p, r = runs["improved"], runs["improved_summary"]["scenarios"][0]
    assert p.returncode == 1, p.stdout + p.stderr
    assert r["status"] == "failed" and r["criteria"] and all(c["passed"] for c in r["criteria"])
    checks = {c["figure"]: c for c in r["baseline"]["checks"]}
    # every figure the ZUPT drives improved; the only ones allowed to move the other way are the signed height
    # errors, which stay within 1 cm of zero on this flat 4 m walk and may change sign (-6.5 -> +8.1 mm here)
    worse = {k for k, c in checks.items() if c["verdict"] == "regressed"}
    assert worse <= HEIGHT, worse
    assert all(abs(checks[k]["new"]) < 0.01 for k in worse), worse
    assert r["baseline"]["verdict"] == ("regressed" if worse else "improved")
    for k in ("device_vs_truth.end_error_3d_m", "device_vs_truth.E_return_pct", "reference_vs_truth.e_dist_pct"):
        assert checks[k]["verdict"] == "improved" and checks[k]["new"] < checks[k]["old"], k
    assert "baseline: device_vs_truth.end_error_3d_m: improved from" in p.stdout
    # the update names the figures that moved; against the updated baseline the same run is clean
    assert "device_vs_truth.end_error_3d_m: improved from" in runs["update_improved"].stdout
    again = B.compare_result(r, runs["baseline_final"]["scenarios"][NAME])
    assert again["verdict"] == "ok" and not again["failed"]


def test_runs_are_byte_identical_in_every_deterministic_figure(runs):
    # "good" and "improved" are two runs of the same scenario, in separate processes and twins
    good = B.deterministic(B.flat_figures(runs["good_summary"]["scenarios"][0]))
    again = B.deterministic(B.flat_figures(runs["improved_summary"]["scenarios"][0]))
    assert len(good) > 20 and json.dumps(good, sort_keys=True) == json.dumps(again, sort_keys=True)
    assert "duration_s" in B.flat_figures(runs["good_summary"]["scenarios"][0]) and "duration_s" not in good


def test_history_accumulates_and_the_trend_page_renders(runs):
    entries = sorted((runs["tmp"] / "history" / NAME).glob("*.json"))
    assert len(entries) == 3
    last = json.loads(entries[-1].read_text())
    assert last["schema"] == "pyranav-hil-history" and last["scenarios"][NAME]["status"] == "failed"
    assert last["report"] == str((runs["tmp"] / "improved").resolve())
    third = runs["improved_summary"]["scenarios"][0]["baseline"]["verdict"]   # "improved" (see the test above)
    assert third in ("improved", "regressed")
    assert [json.loads(e.read_text())["scenarios"][NAME]["baseline"] for e in entries] == \
        [None, "regressed", third]   # the good run had no baseline
    page = (runs["tmp"] / "improved" / "trend.html").read_text()
    assert "trend.html" in (runs["tmp"] / "improved" / "index.html").read_text()
    assert page.count("<tr><td>") == 3     # one row per run
    for k in ("../good/", "../degraded/", ""):   # links to every run's report (this one's beside the page)
        assert f"href='{k}index.html'" in page
    sid = "spec-trend-bl_walk-device_vs_truth-end_error_3d_m"
    spec = json.loads(page.split(f"<script type='application/json' id='{sid}'>")[1].split("</script>")[0])
    ys = next(d for d in spec["data"] if d.get("name") == "device_vs_truth.end_error_3d_m")["y"]
    # drawn minus the baseline the improved run was checked against (the degraded run's value): the two good runs
    # equally far below it, the degraded run on it
    assert len(ys) == 3 and ys[0] < -1e-3 and ys[1] == 0.0 and ys[2] == ys[0]
    assert any(s.get("type") == "rect" for s in spec["layout"]["shapes"])   # the baseline band
    assert "duration_s (trend only)" in page


def test_compare_reports_the_moved_figures(runs):
    out = runs["tmp"] / "cmp.json"
    p = cli("hil", "compare", str(runs["tmp"] / "good"), str(runs["tmp"] / "degraded"), "--json", str(out))
    assert p.returncode == 0, p.stdout + p.stderr
    d = json.loads(out.read_text())
    moved = {r["figure"]: r for r in d["moved"]}
    assert moved["device_vs_truth.end_error_3d_m"]["verdict"] == "regressed"
    assert "link.crc_errors" not in moved and not any(B.rule_for(k).trend for k in moved)
    assert f"{NAME}: device_vs_truth.end_error_3d_m: regressed from" in p.stdout
    assert d["counts"]["regressed"] == sum(1 for r in d["rows"] if r["verdict"] == "regressed") >= 1
    same = cli("hil", "compare", str(runs["tmp"] / "good"), str(runs["tmp"] / "improved"))
    assert same.returncode == 0 and " 0 moved" in same.stdout
    bad = cli("hil", "compare", str(runs["tmp"]), str(runs["tmp"] / "good"))
    assert bad.returncode == 2 and "no summary.json" in bad.stderr


def test_release_gate_refuses_a_regression_unless_accepted(runs):
    from bench.boards.twin import default_binary
    tmp, scn = runs["tmp"], runs["scn"]
    base = ["--baselines", str(tmp / "baselines"), "--history", str(tmp / "history-release")]
    scenario(scn, DEGRADED)   # the baseline is the good one (last update); the release build regressed
    p = cli("hil", "validate", str(default_binary()), "--suite", str(scn), "--report", str(tmp / "rel"), *base)
    assert p.returncode == 1, p.stdout + p.stderr
    v = json.loads((tmp / "rel" / "validation.json").read_text())
    assert v["result"] == "FAIL" and v["baseline_gate"]["regressions"]
    assert "regression: bl_walk: device_vs_truth.end_error_3d_m: regressed" in p.stderr
    reason = "ZUPT sigma raised for the stairs trial, accepted by the field team"
    p = cli("hil", "validate", str(default_binary()), "--suite", str(scn), "--report", str(tmp / "rel2"), *base,
            "--accept-regression", reason)
    assert p.returncode == 0, p.stdout + p.stderr
    v = json.loads((tmp / "rel2" / "validation.json").read_text())
    assert v["result"] == "PASS" and v["baseline_gate"]["accepted_reason"] == reason
    md = (tmp / "rel2" / "VALIDATION.md").read_text()
    assert reason in md and "device_vs_truth.end_error_3d_m: regressed" in md
    # two releases compared figure by figure from their records
    c = cli("hil", "compare", str(tmp / "rel" / "validation.json"), str(tmp / "rel2" / "validation.json"))
    assert c.returncode == 0 and " 0 moved" in c.stdout, c.stdout + c.stderr


def test_bands_and_directions():
    old = {"value": 1.0, "abs": 0.0, "rel": 1e-6, "better": "lower"}
    assert B.check_figure("x", old, 1.0 + 0.9e-6).verdict == "ok"
    assert B.check_figure("x", old, 1.0 + 1.1e-6).verdict == "regressed"
    assert B.check_figure("x", old, 1.0 - 1.1e-6).verdict == "improved"
    assert B.check_figure("x", dict(old, better="higher"), 0.9).verdict == "regressed"
    assert B.check_figure("x", dict(old, value=-0.5, better="smaller"), 0.4).verdict == "improved"
    assert B.check_figure("link.frames_ok", {"value": 100}, 101).verdict == "changed"
    assert B.check_figure("x", old, None).verdict == "missing"
    assert B.check_figure("x", None, 3.0).verdict == "new"
    # a figure measured in neither run (e.g. no fault in the scenario) is ok, and its message needs no band
    unmeasured = B.check_figure("x", None, None)
    assert unmeasured.verdict == "ok" and unmeasured.message() == "x: ok from None to None"
    assert B.check_figure("x", old, 1.0 + 1.1e-6).message().endswith("(band +-1e-06)")
    assert B.rule_for("replay.latency_p95_ms").trend and B.rule_for("duration_s").trend
    assert B.rule_for("link.seq_gaps") == B.Rule(better="lower")
    assert B.rule_for("device_vs_truth.E_return_pct").better == "lower"


def test_committed_baselines_cover_their_suites():
    from hil.scenario import load_suite
    for path in sorted(B.BASELINE_DIR.glob("*.json")):
        data = B.load(path)
        _, scenarios = load_suite(path.stem)
        assert sorted(data["scenarios"]) == sorted(s.name for s in scenarios), path
        for name, e in data["scenarios"].items():
            assert not any(B.rule_for(k).trend for k in e["figures"]), (path, name)
    assert {p.stem for p in B.BASELINE_DIR.glob("*.json")} >= {"quick"}


def test_bad_baseline_file_is_a_usage_error(tmp_path):
    (tmp_path / "quick.json").write_text('{"schema": "pyranav-hil-baseline", "scenarios": {"a": {"figures": '
                                         '{"x": 3}}}}')
    p = cli("hil", "run", "quick", "--baselines", str(tmp_path), "--report", str(tmp_path / "r"))
    assert p.returncode == 2 and "quick.json: scenarios.a.figures.x" in p.stderr
