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
    ({"criteria": {"device_vs_reference": {"max_position_m": "far"}}}, "max_position_m = 'far' is not a float"),
    ({"criteria": {"fault": {"at_s": 3}}}, "needs 'sensor'"),
    ({"criteria": {}}, "no criteria"),
    ({"board": "hardware:x"}, "unit id"),
    ({"replay": {"mode": "fast"}}, "replay.mode"),
    ({"colour": "red"}, "unknown key\\(s\\) colour"),
])
def test_scenario_errors_name_the_field(patch, message):
    data = {**BASE, **patch}
    with pytest.raises(ScenarioError, match=message):
        scenario_from_dict(data, "hil/scenarios/bad.yaml")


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
    assert summary["counts"] == {"passed": 1, "failed": 1, "error": 1, "skipped": 0, "total": 3}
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
    assert exit_code({"counts": {"passed": 3, "failed": 0, "error": 0, "skipped": 2}}) == 0
    assert exit_code({"counts": {"passed": 3, "failed": 1, "error": 0, "skipped": 0}}) == 1
    assert exit_code({"counts": {"passed": 3, "failed": 0, "error": 1, "skipped": 0}}) == 1


def test_absent_dataset_is_skipped_with_the_reason(tmp_path, monkeypatch):
    from hil.run import run_scenario
    monkeypatch.setenv("PYRANAV_DATASETS", str(tmp_path / "no-datasets"))
    scn = scenario_from_dict({"stream": {"recording": "${datasets}/openshoe/walk_100521_2.txt"},
                              "criteria": {"link": {"max_crc_errors": 0}}}, "absent.yaml")
    res = run_scenario(scn, tmp_path)
    assert res["status"] == "skipped"
    assert "no-datasets/openshoe/walk_100521_2.txt not found" in res["error"]


def test_cli_unknown_suite_is_a_clear_error(capsys):
    from pyranav.cli import main
    assert main(["hil", "run", "no_such_suite"]) == 2
    err = capsys.readouterr().err
    assert "no suite or scenario 'no_such_suite'" in err and "nightly" in err
