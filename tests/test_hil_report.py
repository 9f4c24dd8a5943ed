"""Scenario schema, criteria figures, shard split, report writers and merge (no board needed here)."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from hil import criteria as C
from hil.report import merge_reports, write_report
from hil.run import exit_code
from hil.scenario import (SCENARIO_DIR, SUITE_DIR, ScenarioError, load_suite, parse_shard, scenario_from_dict,
                          select_shard)

BASE = {"stream": {"synth": {"path": "loop170"}}, "criteria": {"link": {"max_crc_errors": 0}}}


def test_every_repo_suite_and_scenario_loads():
    for p in SUITE_DIR.glob("*.yaml"):
        name, scns = load_suite(p.stem)
        assert scns, name
    names = {p.stem for p in SCENARIO_DIR.glob("*.yaml")}
    _, nightly = load_suite("nightly")
    assert {s.link for s in nightly} == {"serial", "can"}
    assert {s.geometry for s in nightly} == {"paper", "triad"}
    assert {s.name for s in nightly} <= names


@pytest.mark.parametrize("patch, message", [
    ({"stream": {"synth": {}, "recording": "x"}}, "exactly one of"),
    ({"link": "usb"}, "link 'usb' is not"),
    ({"geometry": "cube"}, "geometry 'cube'"),
    ({"criteria": {"link": {"max_crc_error": 0}}}, "unknown key\\(s\\) max_crc_error"),
    ({"criteria": {"device_vs_reference": {"max_position_m": "far"}}}, "max_position_m = 'far' is not a finite number"),
    ({"criteria": {"fault": {"at_s": 3}}}, "needs 'sensor'"),
    ({"criteria": {}}, "no criteria"),
    ({"board": "hardware:x"}, "unit id"),
    ({"replay": {"mode": "fast"}}, "replay.mode"),
    ({"colour": "red"}, "unknown key\\(s\\) colour"),
    ({"timeout_s": -5}, "timeout_s = -5: must be > 0"),
    ({"stall_s": 0}, "stall_s = 0: must be > 0"),
    ({"timeout_s": "soon"}, "timeout_s = 'soon': expected a finite number"),
    ({"timeout_s": "-1e3"}, "timeout_s = -1000.0: must be > 0"),
    ({"retries": -1}, "retries = -1: must be >= 0"),
    ({"retries": 1.5}, "retries = 1.5: expected a finite integer"),
    ({"rate_hz": 0}, "rate_hz = 0: must be > 0"),
    ({"params": {"nav_output_divder": 10}}, "params.nav_output_divder: not a device parameter"),
    ({"params": {"nav_output_divider": 0}}, "params.nav_output_divider = 0: outside the parameter's bounds"),
    ({"params": {"flow_window": 65}}, "params.flow_window = 65: outside the parameter's bounds \\[1, 64\\]"),
    ({"params": {"nav_output_divider": 2.5}}, "params.nav_output_divider = 2.5: expected a finite integer"),
    ({"params": {"nav_output_divider": True}}, "expected a finite integer"),
    ({"params": {"flow_window": 1, "flow_credit_every": 64}}, "flow_credit_every 64 does not fit flow_window 1"),
    ({"params": {"flow_window": 16, "flow_credit_every": 16}}, "holds 13 sample.*need flow_credit_every <= 13"),
    ({"params": {"flow_window": 8}, "replay": {"window": 16}}, "disagree"),
    ({"replay": {"window": 0}}, "replay.window = 0: must be >= 1"),
    ({"replay": {"chunk": 4096}}, "unknown key\\(s\\) chunk"),
    ({"replay": {"format": "compact"}}, "compact .* needs geometry paper and link serial"),
    ({"board": "qemu", "link": "can"}, "a qemu board has no can link"),
    ({"board": {"kind": "twin", "binry": "x"}}, "unknown option\\(s\\) binry for a twin board"),
    ({"board": "usb"}, "board kind 'usb'"),
    ({"link": "can", "inject": {"crc_errors": 5}}, "crc_errors corrupts serial frames"),
    ({"inject": {"crc_errors": -1}}, "crc_errors = -1: must be >= 0"),
    ({"stream": {"synth": {"path": "loop170", "sed": 3}}}, "stream.synth: unknown synth key 'sed'"),
    ({"stream": {"synth": {"path": "loop170"}, "max_duration_s": -1}}, "max_duration_s = -1: must be > 0"),
    ({"stream": {"recording": "x.txt", "format": "csvv"}}, "stream.format 'csvv'"),
    ({"criteria": {"fault": {"sensor": 7, "at_s": 1.0}}}, "fault.sensor = 7: expected 0..3"),
    ({"criteria": {"fault": {"sensor": 1, "at_s": 1.0, "excluded": "yes"}}}, "excluded = 'yes' is not a bool"),
    ({"criteria": {"device_vs_truth": {"max_e_dist_pct": float("nan")}}}, "max_e_dist_pct = nan"),
    ({"criteria": {"link": {"max_seq_gaps": 2.5}}}, "max_seq_gaps = 2.5 is not a finite integer"),
    ({"closed_loop": "yes"}, "closed_loop = 'yes'"),
    ({"name": "../escape"}, "name '../escape'"),
])
def test_scenario_errors_name_the_field(patch, message):
    data = {**BASE, **patch}
    with pytest.raises(ScenarioError, match=message):
        scenario_from_dict(data, "hil/scenarios/bad.yaml")


def test_yaml_1_1_exponents_without_a_dot_are_numbers(tmp_path):
    import yaml
    text = ("stream: {synth: {path: loop170}}\ntimeout_s: 1e3\n"
            "criteria: {device_vs_reference: {max_position_m: 5e-2}, link: {max_crc_errors: 0}}\n")
    assert isinstance(yaml.safe_load(text)["timeout_s"], str)     # PyYAML reads 1e3 as a string
    (tmp_path / "e.yaml").write_text(text)
    _, [scn] = load_suite(str(tmp_path / "e.yaml"))
    assert scn.timeout_s == 1000.0 and scn.criteria["device_vs_reference"]["max_position_m"] == 0.05


def test_flow_rule_counts_the_magnetometer_frames_of_a_synthetic_walk():
    # 1 kHz with a 100 Hz magnetometer: a window of 8 frames holds int(8 / 1.1) - 1 = 6 samples
    ok = scenario_from_dict({**BASE, "params": {"flow_window": 8, "flow_credit_every": 6}}, "ok.yaml")
    assert ok.replay["window"] == 8
    with pytest.raises(ScenarioError, match="holds 6 sample\\(s\\) with their magnetometer frames"):
        scenario_from_dict({**BASE, "params": {"flow_window": 8, "flow_credit_every": 7}}, "mag.yaml")
    nomag = {"synth": {"path": "loop170", "mag_rate_hz": 0}}
    assert scenario_from_dict({**BASE, "stream": nomag, "params": {"flow_window": 8, "flow_credit_every": 7}},
                              "nomag.yaml").params["flow_credit_every"] == 7


def test_invalid_yaml_names_file_line_and_column(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("description: x\nstream:\n  synth: {path: loop170\ncriteria: {link: {max_crc_errors: 0}}\n")
    with pytest.raises(ScenarioError, match=r"bad\.yaml:4:\d+: not valid YAML"):
        load_suite(str(bad))
    suite = tmp_path / "s.yaml"
    suite.write_text("scenarios: [quick_serial_triad\n  - x: : y\n")
    with pytest.raises(ScenarioError, match=r"s\.yaml:2:\d+: not valid YAML"):
        load_suite(str(suite))
    tab = tmp_path / "tab.yaml"
    tab.write_text("stream:\n\tsynth: {}\n")
    with pytest.raises(ScenarioError, match=r"tab\.yaml:2:1: not valid YAML"):
        load_suite(str(tab))


def test_shards_partition_the_suite():
    scns = [scenario_from_dict({**BASE, "name": f"s{i:02d}"}) for i in range(7)]
    parts = [select_shard(scns, k, 3) for k in (1, 2, 3)]
    names = [s.name for p in parts for s in p]
    assert sorted(names) == sorted(s.name for s in scns) and len(set(names)) == 7
    assert [len(p) for p in parts] == [3, 2, 2]
    assert parse_shard("2/3") == (2, 3)
    for bad in ("0/3", "4/3", "x", "1-2"):
        with pytest.raises(ScenarioError):
            parse_shard(bad)


def _tracks(n=1000, div=10, offset=0.0, stance_flip=0):
    t = np.arange(n) / 1000.0
    pos = np.stack([np.cos(t), np.sin(t), 0 * t], 1)
    quat = np.tile([1.0, 0, 0, 0], (n, 1))
    stance = (np.arange(n) // 100) % 2 == 0
    ref = C.RefTrack(t=t, pos=pos, vel=np.zeros((n, 3)), quat=quat, stance=stance, fault_mask=np.zeros(n, int))
    seq = np.arange(div - 1, n, div)
    dpos = pos[seq].copy()
    dpos[:, 0] += offset * (seq / n)              # grows linearly to `offset`
    ang = np.radians(0.2)
    dq = np.tile([np.cos(ang / 2), 0, 0, np.sin(ang / 2)], (seq.size, 1))
    ss = stance.astype(np.int8).copy()
    ss[:stance_flip] = 1 - ss[:stance_flip]
    dev = C.DeviceTrack(sample_seq=seq, pos=dpos, vel=np.zeros((seq.size, 3)), quat=dq,
                        fault_mask=np.zeros(seq.size, np.uint8), stance=stance[seq].astype(np.uint8),
                        stance_samples=ss)
    return dev, ref, t


def test_device_vs_reference_figures_and_failure_message():
    dev, ref, t = _tracks(offset=0.08, stance_flip=10)
    crit = {"device_vs_reference": {"max_position_m": 0.05, "max_attitude_deg": 0.5,
                                    "min_stance_agreement_pct": 99.5}}
    out, figs = C.evaluate(crit, dev=dev, ref=ref, t_us=(t * 1e6).astype(np.int64), truth_metrics_dev=None,
                           link={}, expected_outputs=100)
    by = {c.name: c for c in out}
    pos = by["device_vs_reference.max_position_m"]
    assert pos.value == pytest.approx(0.08 * 999 / 1000) and not pos.passed
    assert "off by 0.0299" in pos.message() and "limit <= 0.05" in pos.message()
    att = by["device_vs_reference.max_attitude_deg"]
    assert att.value == pytest.approx(0.2, abs=1e-9) and att.passed
    st = by["device_vs_reference.min_stance_agreement_pct"]
    assert st.value == pytest.approx(99.0) and not st.passed


def test_link_and_fault_criteria():
    dev, ref, t = _tracks()
    t_us = (t * 1e6).astype(np.int64)
    fm = np.zeros(dev.n_outputs, np.uint8)
    fm[(t[dev.sample_seq] >= 0.53)] = 1 << 2         # first output >= 0.53 s is sample 539: 39 ms
    dev.fault_mask = fm
    crit = {"fault": {"sensor": 2, "at_s": 0.5, "max_flag_delay_ms": 20, "excluded": True, "no_false_alarm": True},
            "link": {"max_crc_errors": 0, "max_lost_outputs": 0, "min_crc_errors": 1}}
    out, figs = C.evaluate(crit, dev=dev, ref=ref, t_us=t_us, truth_metrics_dev=None,
                           link={"crc_errors": 0, "seq_gaps": 0}, expected_outputs=103)
    by = {c.name: c for c in out}
    assert by["fault.max_flag_delay_ms"].value == pytest.approx(39.0, abs=1e-6)
    assert not by["fault.max_flag_delay_ms"].passed
    assert by["fault.excluded_pct"].passed and by["fault.false_alarms"].passed
    assert by["link.max_crc_errors"].passed and not by["link.min_crc_errors"].passed
    assert by["link.max_lost_outputs"].value == 3 and not by["link.max_lost_outputs"].passed


def _result(name, status, crits=()):
    return {"name": name, "status": status, "board": "twin", "link": "serial", "duration_s": 1.5,
            "criteria": [c.to_dict() for c in crits], "figures": {}, "plots": {},
            "error": "board hung\nlast lines" if status == "error" else None,
            "last_output": "READY\nstuck" if status == "error" else ""}


def test_junit_json_html_and_merge(tmp_path):
    ok = C.check("device_vs_reference.max_position_m", 0.01, 0.05, "<=", "m")
    bad = C.check("device_vs_reference.max_position_m", 0.07, 0.05, "<=", "m")
    a = tmp_path / "shard1"
    b = tmp_path / "shard2"
    (a / "s1").mkdir(parents=True)
    (a / "s1" / "top.png").write_bytes(b"png")
    write_report(a, "nightly", [_result("s1", "passed", [ok]), _result("s3", "error")],
                 {"suite": "nightly", "shard": "1/2", "git": "abc", "host": "h", "date": "d"})
    write_report(b, "nightly", [_result("s2", "failed", [ok, bad])],
                 {"suite": "nightly", "shard": "2/2", "git": "abc", "host": "h", "date": "d"})
    root = ET.parse(b / "junit.xml").getroot()
    cases = root.findall(".//testcase")
    assert len(cases) == 1 and cases[0].get("name") == "s2"
    fail = cases[0].find("failure")
    assert "max_position_m: 0.07 m (limit <= 0.05), off by 0.02 m FAILED" in fail.get("message")
    out = tmp_path / "merged"
    summary = merge_reports(out, [a, b])
    assert summary["counts"] == {"passed": 1, "flaky": 0, "failed": 1, "error": 1, "skipped": 0, "interrupted": 0,
                                 "pending": 0, "total": 3}
    assert (out / "s1" / "top.png").read_bytes() == b"png"
    root = ET.parse(out / "junit.xml").getroot()
    assert [c.get("name") for c in root.findall(".//testcase")] == ["s1", "s2", "s3"]
    err = root.find(".//testcase[@name='s3']/error")
    assert "board hung" in err.get("message") and "stuck" in err.text
    assert json.loads((out / "summary.json").read_text())["meta"]["shard"].startswith("merged")
    html = (out / "index.html").read_text()
    assert "s1/top.png" in html or "FAIL" in html
    assert exit_code(summary) == 1
    with pytest.raises(Exception, match="more than one input"):
        merge_reports(tmp_path / "m2", [a, a])


def test_exit_code_only_for_failures_and_errors():
    assert exit_code({"counts": {"passed": 3, "flaky": 1, "failed": 0, "error": 0, "skipped": 2}}) == 0
    assert exit_code({"counts": {"passed": 3, "failed": 1, "error": 0, "skipped": 0}}) == 1
    assert exit_code({"counts": {"passed": 3, "failed": 0, "error": 1, "skipped": 0}}) == 1
    assert exit_code({"counts": {"passed": 3, "pending": 1}}) == 1
    assert exit_code({"counts": {"passed": 1, "interrupted": 1}, "meta": {"interrupted": "SIGTERM"}}) == 143


def test_flaky_pending_and_interrupted_in_junit_json_html(tmp_path):
    ok = C.check("device_vs_reference.max_position_m", 0.01, 0.05, "<=", "m")
    flaky = {**_result("f1", "flaky", [ok]), "attempts": 2,
             "flaky": "passed on attempt 2 of 2 after: board stopped consuming the stream"}
    pend = {**_result("p1", "pending"), "error": "not finished"}
    intr = {**_result("i1", "interrupted"), "error": "interrupted by SIGTERM before this scenario finished"}
    summary = write_report(tmp_path, "q", [_result("a1", "passed", [ok]), flaky, pend, intr],
                           {"suite": "q", "interrupted": "SIGTERM"})
    assert summary["counts"]["flaky"] == 1 and summary["counts"]["passed"] == 1
    assert summary["counts"]["pending"] == 1 and summary["counts"]["interrupted"] == 1
    root = ET.parse(tmp_path / "junit.xml").getroot()
    assert root.get("errors") == "2" and root.get("failures") == "0" and root.get("tests") == "4"
    f1 = root.find(".//testcase[@name='f1']")
    assert f1.find("failure") is None and f1.find("error") is None and f1.find("skipped") is None
    assert f1.find("properties/property[@name='flaky']").get("value").startswith("passed on attempt 2")
    assert "FLAKY: passed on attempt 2" in f1.find("system-out").text
    assert root.find(".//testcase[@name='p1']/error").get("type") == "pending"
    assert root.find(".//testcase[@name='i1']/error").get("type") == "interrupted"
    s = json.loads((tmp_path / "summary.json").read_text())
    assert {r["name"]: r["status"] for r in s["scenarios"]} == {"a1": "passed", "f1": "flaky", "p1": "pending",
                                                                 "i1": "interrupted"}
    html = (tmp_path / "index.html").read_text()
    assert "1 flaky (passed on retry)" in html and "FLAKY: passed on attempt 2" in html
    assert "run interrupted by SIGTERM" in html
    assert exit_code(summary) == 143
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "summary.json").write_text(json.dumps({"scenarios": [{"name": "x", "status": "green"}]}))
    with pytest.raises(Exception, match="status other than"):
        merge_reports(tmp_path / "m", [bad])


def test_absent_recording_is_an_error_unless_skipping_is_allowed(tmp_path, monkeypatch):
    from hil.run import run_scenario
    monkeypatch.setenv("PYRANAV_DATASETS", str(tmp_path / "no-datasets"))
    scn = scenario_from_dict({"stream": {"recording": "${datasets}/openshoe/walk_100521_2.txt"},
                              "criteria": {"link": {"max_crc_errors": 0}}}, "absent.yaml")

    def no_board(s):
        raise AssertionError("a scenario without its recording must not start a board")
    res = run_scenario(scn, tmp_path, board_factory=no_board)
    assert res["status"] == "error"
    assert "no-datasets/openshoe/walk_100521_2.txt not found" in res["error"] and "--allow-skip" in res["error"]
    res = run_scenario(scn, tmp_path, board_factory=no_board, allow_skip=True)
    assert res["status"] == "skipped"
    assert "no-datasets/openshoe/walk_100521_2.txt not found" in res["error"]


def test_recording_flow_rule_is_checked_before_the_board_starts(tmp_path):
    from bench import recording, synth
    from hil.run import run_scenario
    rec = synth.walk(path="straight", length_m=3, seed=2, errors="residual")   # 1 kHz, 100 Hz magnetometer
    path = recording.save(rec, tmp_path / "w.rec")
    # a recording's magnetometer rate is unknown at load: window 8 with a credit every 7 passes the load check
    scn = scenario_from_dict({"stream": {"recording": str(path)}, "params": {"flow_window": 8,
                              "flow_credit_every": 7}, "criteria": {"link": {"max_crc_errors": 0}}}, "rec.yaml")

    def no_board(s):
        raise AssertionError("flow settings that cannot work must not start a board")
    res = run_scenario(scn, tmp_path, board_factory=no_board)
    assert res["status"] == "error" and res["attempts"] == 0
    assert "flow_credit_every 7 does not fit flow_window 8" in res["error"] and "deadlock" in res["error"]


def test_bench_imports_nothing_from_hil():
    import ast
    from pathlib import Path
    bench = Path(__file__).resolve().parents[1] / "bench"
    offenders = []
    for f in bench.rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            offenders += [f"{f.relative_to(bench.parent)}: {n}" for n in names if n == "hil" or n.startswith("hil.")]
    assert offenders == []


def test_cli_unknown_suite_is_a_clear_error(capsys):
    from pyranav.cli import main
    assert main(["hil", "run", "no_such_suite"]) == 2
    err = capsys.readouterr().err
    assert "no suite or scenario 'no_such_suite'" in err and "nightly" in err


def _write(path, data):
    import yaml
    path.write_text(yaml.safe_dump(data))
    return str(path)


def test_bad_command_lines_exit_2_naming_the_problem(tmp_path, capsys):
    from bench import recording, synth
    from bench.boards.twin import default_binary
    from pyranav.cli import main
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("stream:\n  synth: {path: loop170\ncriteria: {}\n")
    bad_suite = tmp_path / "suite.yaml"
    bad_suite.write_text("scenarios: [a, b\n")
    rec = str(recording.save(synth.walk(path="straight", length_m=2, seed=1), tmp_path / "w.rec"))
    cases = [
        (["hil", "run", str(bad_yaml)], "bad.yaml:3:9: not valid YAML"),
        (["hil", "run", str(bad_suite)], "suite.yaml:2:1: not valid YAML"),
        (["hil", "run", _write(tmp_path / "neg.yaml", {**BASE, "timeout_s": -1})], "timeout_s = -1: must be > 0"),
        (["hil", "run", _write(tmp_path / "p.yaml", {**BASE, "params": {"gravity": 1e9}})], "params.gravity"),
        (["hil", "run", _write(tmp_path / "u.yaml", {**BASE, "params": {"gravty": 9.8}})], "not a device parameter"),
        (["hil", "run", _write(tmp_path / "f.yaml", {**BASE, "params": {"flow_window": 1, "flow_credit_every": 64}})],
         "would deadlock"),
        (["hil", "run", _write(tmp_path / "q.yaml", {**BASE, "board": "qemu", "link": "can"})], "no can link"),
        (["hil", "run", _write(tmp_path / "h.yaml", {**BASE, "board": "hardware:3"})], "--bench-config FILE"),
        (["hil", "replay", rec, "--board", "qemu", "--link", "can", "--json", str(tmp_path / "o.json")],
         "a qemu board has no can link"),
        (["hil", "replay", rec, "--board", "hardware:3", "--json", str(tmp_path / "o.json")], "--bench-config FILE"),
        (["hil", "replay", rec, "--board", "hardware:3", "--bench-config", str(tmp_path / "none.yaml"),
          "--json", str(tmp_path / "o.json")], "none.yaml: cannot read bench config"),
        (["hil", "validate", str(default_binary()), "--board", "qemu"], "only a hardware unit"),
        (["hil", "validate", str(default_binary()), "--bench-config", "x.yaml"], "give --board too"),
        (["calibrate", "download", "--board", "hardware:3", "-o", str(tmp_path / "c.json")], "--bench-config FILE"),
        (["calibrate", "download", "--board", "qemu", "-o", str(tmp_path / "c.json")], "only 'twin' or 'hardware"),
        (["bench", "live", "--board", "hardware:2", "--no-gui"], "--bench-config FILE"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, (argv, err)
    assert not (tmp_path / "o.json").exists()


def test_missing_recording_fails_the_run_unless_skipping_is_allowed(tmp_path, capsys, monkeypatch):
    import xml.etree.ElementTree as ET
    from pyranav.cli import main
    monkeypatch.setenv("PYRANAV_DATASETS", str(tmp_path / "nothing"))
    scn = _write(tmp_path / "walk.yaml", {"stream": {"recording": "${datasets}/openshoe/walk_typo.txt"},
                                          "criteria": {"link": {"max_crc_errors": 0}}})
    assert main(["hil", "run", scn, "--report", str(tmp_path / "r1")]) == 1
    out = capsys.readouterr().out
    assert "ERROR   walk" in out and "walk_typo.txt not found" in out
    assert ET.parse(tmp_path / "r1" / "junit.xml").getroot().find(".//testcase[@name='walk']/error") is not None
    assert main(["hil", "run", scn, "--allow-skip", "--report", str(tmp_path / "r2")]) == 0
    out = capsys.readouterr().out
    assert "SKIPPED walk" in out and "walk_typo.txt not found" in out and "1 skipped" in out
    skipped = ET.parse(tmp_path / "r2" / "junit.xml").getroot().find(".//testcase[@name='walk']/skipped")
    assert "walk_typo.txt not found" in skipped.get("message")
