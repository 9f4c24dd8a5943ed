"""Runner robustness with the real twin: a board that hangs is detected, reported with its last output, restarted,
and the run goes on; hardware map from a bench config file."""

from __future__ import annotations

import os
import signal
import stat
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

from bench.boards.hardware import BenchConfigError, HardwareBoard, load_bench_config, make_board
from bench.boards.twin import TwinBoard, default_binary
from hil.run import exit_code, run_scenario, run_suite
from hil.scenario import scenario_from_dict

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module", autouse=True)
def twin_built():
    assert default_binary().exists(), f"twin not built ({default_binary()}): run `make build` (make test does)"


def _scn(name: str, **over):
    d = yaml.safe_load((REPO / "hil/scenarios/quick_serial_triad.yaml").read_text())
    d["stream"]["max_duration_s"] = 6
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


def test_hung_board_is_restarted_and_the_scenario_retried(tmp_path):
    scn = _scn("hang_once", retries=1)
    res = run_scenario(scn, tmp_path, board_factory=lambda s: HangOnceTwin())
    assert res["status"] == "passed", res.get("error")
    assert res["attempts"] == 2
    assert "no flow credit for 1.5 s" in res["recovered_from"][0] or "ACK" in res["recovered_from"][0]
    assert res["figures"]["board_health"]["restarts"] == 1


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
