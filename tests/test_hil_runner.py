"""Runner robustness with the real twin: a board that hangs is detected, reported with its last output, restarted,
and the run goes on; hardware map from a bench config file."""

from __future__ import annotations

import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

from bench.boards.hardware import BenchConfigError, HardwareBoard, load_bench_config, make_board
from bench.boards.twin import TwinBoard, default_binary
from bench.boards.base import Board
from hil.report import write_report
from hil.run import exit_code, run_scenario, run_suite
from hil.scenario import scenario_from_dict

REPO = Path(__file__).resolve().parents[1]


pytestmark = pytest.mark.usefixtures("twin_binary")   # tests/conftest.py


def _scn(name: str, **over):
    d = yaml.safe_load((REPO / "hil/scenarios/quick_serial_triad.yaml").read_text())
    d["stream"] = {"synth": {"path": "straight", "length_m": 4, "seed": 11, "errors": "residual"},
                   "max_duration_s": 6}
    d.update({"name": name, "stall_s": 1.5, **over})
    return scenario_from_dict(d, f"{name}.yaml")


class HangOnceTwin(TwinBoard):
    """The real twin, frozen (SIGSTOP) as the first stream chunk reaches it on its first run: a hung board."""

    def open_link(self, kind, **kw):
        link = super().open_link(kind, **kw)
        if self.restarts == 0:
            board, write = self, link.write

            def freezing_write(data):
                write(data)
                if len(data) > 1000 and board.restarts == 0:   # a stream chunk, not a command
                    board.stop_timeout = 1.0
                    os.kill(board.proc.pid, signal.SIGSTOP)
            link.write = freezing_write
        return link


def test_hung_board_is_restarted_and_a_pass_on_retry_is_flaky(tmp_path):
    scn = _scn("hang_once", retries=1)
    res = run_scenario(scn, tmp_path, board_factory=lambda s: HangOnceTwin())
    assert res["status"] == "flaky", res.get("error")
    assert res["attempts"] == 2
    assert "no flow credit for 1.5 s" in res["recovered_from"][0] or "ACK" in res["recovered_from"][0]
    assert res["flaky"].startswith("passed on attempt 2 of 2 after: ")
    assert res["figures"]["board_health"]["restarts"] == 1
    assert all(c["passed"] for c in res["criteria"])
    write_report(tmp_path / "rep", "mini", [res], {"suite": "mini"})
    case = ET.parse(tmp_path / "rep" / "junit.xml").getroot().find(".//testcase[@name='hang_once']")
    assert case.find("failure") is None and case.find("error") is None
    assert case.find("properties/property[@name='flaky']") is not None


def test_flow_rule_boundary_works_on_the_twin(tmp_path):
    # 1 kHz + 100 Hz magnetometer: 8 frames hold 6 samples; a credit every 6 is the largest that can work
    scn = _scn("flow_edge", params={"nav_output_divider": 10, "flow_window": 8, "flow_credit_every": 6},
               retries=0)
    res = run_scenario(scn, tmp_path)
    assert res["status"] == "passed", res.get("error")
    assert res["figures"]["link_counters"]["seq_gaps"] == 0


def test_always_hanging_board_is_an_error_and_the_suite_goes_on(tmp_path):
    wrapper = tmp_path / "hanging-twin"
    # the real twin, frozen the moment it announces READY (booted, then stuck): every attempt hangs
    wrapper.write_text(f"#!{sys.executable}\nimport os, signal, subprocess, sys\n"
                       f"p = subprocess.Popen([{str(default_binary())!r}] + sys.argv[1:], stdout=subprocess.PIPE, "
                       "text=True)\nfor line in p.stdout:\n    print(line, end='', flush=True)\n"
                       "    if line.strip() == 'READY':\n        os.kill(p.pid, signal.SIGSTOP)\np.wait()\n")
    wrapper.chmod(wrapper.stat().st_mode | stat.S_IEXEC)
    bad = _scn("a_hangs", retries=1, board={"kind": "twin", "binary": str(wrapper), "stop_timeout": 1.0})
    good = _scn("b_fine")
    summary = run_suite("mini", [bad, good], tmp_path / "rep", jobs=1)
    by = {r["name"]: r for r in summary["scenarios"]}
    assert by["a_hangs"]["status"] == "error" and by["a_hangs"]["attempts"] == 2
    assert "attempt 2:" in by["a_hangs"]["error"]
    assert "READY" in by["a_hangs"]["last_output"]
    assert by["b_fine"]["status"] == "passed"
    assert exit_code(summary) == 1
    err = ET.parse(tmp_path / "rep" / "junit.xml").getroot().find(".//testcase[@name='a_hangs']/error")
    assert "last board output" in err.text


def test_bench_config_hardware_map(tmp_path):
    master, slave = os.openpty()
    path = os.ttyname(slave)
    cfg = tmp_path / "bench.yaml"
    cfg.write_text(yaml.safe_dump({
        "defaults": {"serial": {"baudrate": 460800}, "can": {"interface": "virtual", "bitrate": 1000000}},
        "units": [{"unit_id": 3, "name": "proto-a", "serial": path, "can": {"channel": "bench-map"}},
                  {"unit_id": 4, "can": "virtual:other"}]}))
    units = load_bench_config(cfg)
    assert units[3]["serial"].url == path and units[3]["serial"].baudrate == 460800
    assert units[3]["can"].config == {"interface": "virtual", "bitrate": 1000000, "channel": "bench-map"}
    assert units[4]["serial"] is None and units[4]["can"].config["channel"] == "other"
    b = make_board({"kind": "hardware", "unit_id": 3}, bench_config=str(cfg))
    assert isinstance(b, HardwareBoard) and b.name == "proto-a" and b.links_offered == ("serial", "can")
    b.start()
    assert b.is_alive()
    link = b.open_link("serial")
    link.write(b"\x00ping\x00")
    assert os.read(master, 64) == b"\x00ping\x00"
    link.close()
    b.stop()
    os.close(master)
    os.close(slave)
    with pytest.raises(BenchConfigError, match="no unit 9"):
        HardwareBoard.from_config(cfg, 9)
    cfg.write_text(yaml.safe_dump({"units": [{"unit_id": 1, "serial": "/dev/x"}, {"unit_id": 1, "serial": "/dev/y"}]}))
    with pytest.raises(BenchConfigError, match="unit_id 1 appears twice"):
        load_bench_config(cfg)
    gone = HardwareBoard(serial="/dev/does-not-exist-h7", name="gone")
    with pytest.raises(Exception, match="does-not-exist-h7"):
        gone.start()


def test_board_is_an_abstract_base_class():
    with pytest.raises(TypeError, match="abstract"):
        Board()

    class NoAlive(Board):
        def start(self):
            pass

        def stop(self):
            pass
    with pytest.raises(TypeError, match="is_alive"):
        NoAlive()


# ------------------------------------------------------------------------------------------------ kill mid-suite

def _twin_pids(binary: Path) -> list[int]:
    """Live processes running exactly this twin binary (zombies have no exe and do not count)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if os.readlink(d / "exe") == str(binary):
                    pids.append(int(d.name))
            except OSError:
                pass
    return pids


@pytest.mark.parametrize("sig, jobs", [(signal.SIGTERM, 1), (signal.SIGKILL, 1), (signal.SIGTERM, 2)])
def test_killed_suite_keeps_the_report_of_what_finished(tmp_path, sig, jobs):
    # a private copy of the twin, so its processes can be told from other runs on this machine
    twin = tmp_path / "twin-under-test"
    shutil.copy2(default_binary(), twin)
    short = _scenario_dict("a_first", max_duration_s=3)
    # real time: still streaming when the first has finished, even when both run at once (--jobs 2)
    long = _scenario_dict("b_second", max_duration_s=40, replay={"mode": "realtime"}, timeout_s=300)
    files = []
    for d in (short, long):
        files.append(tmp_path / f"{d['name']}.yaml")
        files[-1].write_text(yaml.safe_dump(d))
    suite = tmp_path / "two.yaml"
    suite.write_text(yaml.safe_dump({"scenarios": [str(f) for f in files]}))
    rep = tmp_path / "rep"
    proc = subprocess.Popen([sys.executable, "-m", "pyranav", "hil", "run", str(suite), "--jobs", str(jobs),
                             "--report", str(rep)], cwd=REPO, env=dict(os.environ, PYRANAV_TWIN=str(twin)),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = []
    try:
        for line in proc.stdout:   # kill once the first finished and the second is streaming into its twin
            out.append(line)
            if any(x.startswith("[1/2] PASSED  a_first") for x in out) and any("b_second:" in x for x in out):
                assert _twin_pids(twin), "the second scenario's twin should be running"
                proc.send_signal(sig)
                break
        rest, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
    text = "".join(out) + (rest or "")
    assert proc.returncode == (143 if sig == signal.SIGTERM else -9), text
    root = ET.parse(rep / "junit.xml").getroot()    # a valid JUnit file, whatever the kill
    cases = {c.get("name"): c for c in root.iter("testcase")}
    assert set(cases) == {"a_first", "b_second"}, text
    first = cases["a_first"]
    assert first.find("failure") is None and first.find("error") is None
    assert "device_vs_reference.max_position_m" in first.find("system-out").text
    err = cases["b_second"].find("error")
    assert err.get("type") == ("interrupted" if sig == signal.SIGTERM else "pending")
    summary = json.loads((rep / "summary.json").read_text())
    assert {r["name"]: r["status"] for r in summary["scenarios"]}["a_first"] == "passed"
    assert (rep / "index.html").read_text().count("a_first") >= 2
    if sig == signal.SIGTERM:
        assert "interrupted by SIGTERM" in text and summary["meta"]["interrupted"] == "SIGTERM"
    deadline = time.monotonic() + 10.0
    while _twin_pids(twin) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _twin_pids(twin) == [], "a twin process outlived the killed suite"


def _scenario_dict(name: str, max_duration_s: float, **over) -> dict:
    d = yaml.safe_load((REPO / "hil/scenarios/quick_serial_triad.yaml").read_text())
    d["stream"] = {"synth": {"path": "straight", "length_m": 4 if max_duration_s < 10 else 60, "seed": 11,
                             "errors": "residual"}, "max_duration_s": max_duration_s}
    d.update(name=name, **over)
    return d


# ------------------------------------------------------------------------------------------------ --bench-config

def test_bench_config_reaches_a_real_link_in_hil_replay_and_calibrate(tmp_path):
    """A hardware unit of a bench config: here the real twin behind its TCP serial port, as a networked board."""
    from bench import recording, synth
    rec = recording.save(synth.walk(path="straight", length_m=3, seed=2, errors="residual"), tmp_path / "w.rec")
    unit = TwinBoard(serial="tcp")
    unit.start()
    try:
        cfg = tmp_path / "bench.yaml"
        cfg.write_text(yaml.safe_dump({"units": [{"unit_id": 3, "name": "proto-a", "serial": unit.serial_spec.url}]}))
        out = tmp_path / "r.json"
        p = subprocess.run([sys.executable, "-m", "pyranav", "hil", "replay", str(rec), "--board", "hardware:3",
                            "--bench-config", str(cfg), "--max-duration", "4", "--json", str(out)], cwd=REPO, capture_output=True,
                           text=True, timeout=300)
        assert p.returncode == 0, p.stdout + p.stderr
        d = json.loads(out.read_text())
        assert d["status"] == "passed" and d["difference"]["max_position_m"] < 0.05
        assert d["version"]["board"] == "twin"
        p = subprocess.run([sys.executable, "-m", "pyranav", "calibrate", "download", "--board", "hardware:3",
                            "--bench-config", str(cfg), "-o", str(tmp_path / "cal.json")], cwd=REPO,
                           capture_output=True, text=True, timeout=120)
        assert "holds no calibration" in p.stderr, p.stdout + p.stderr   # the unit answered over the mapped link
        assert unit.is_alive()
    finally:
        unit.stop()
