"""The board farm on labgrid, for real on one machine (docs/farm.md with free ports): a real labgrid-coordinator,
two worker hosts (`pyranav farm worker` = twin + QEMU boards behind a real labgrid-exporter), the places of
farm/examples/farm.yaml, and `pyranav hil run --labgrid` through the real CLI. One worker's exporter is killed
mid-run: its scenario must be an error on the lost place, re-queued once on the other worker and reported as
such, every place released, no process left behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

from bench.boards.hardware import BenchConfigError, load_bench_config, load_places
from bench.farm.client import FarmClient, PlaceBusy
from bench.farm.local import EXAMPLES, LocalFarm
from bench.farm.places import Need, PlaceMatchError, candidates, need_for
from bench.farm.worker import WorkerConfigError, board_groups, render_exporter_config

REPO = Path(__file__).resolve().parents[1]
PYRANAV = [sys.executable, "-m", "pyranav"]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _session_left(sid: int, wait_s: float = 10.0) -> list[int]:
    """The session's live processes after giving them wait_s to exit (a child reaped a moment after its parent's
    exit code is back is not an orphan)."""
    import time
    end = time.monotonic() + wait_s
    while True:
        left = _session_members(sid)
        if not left or time.monotonic() > end:
            return left
        time.sleep(0.1)


def _session_members(sid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
                if int(fields[3]) == sid and fields[0] != "Z":
                    out.append(int(d))
            except (FileNotFoundError, ProcessLookupError, IndexError):
                pass
    return out


@pytest.fixture(scope="module")
def images():
    from tests.stm32_build import QEMU_APP, build_images, build_twin
    build_twin()
    build_images()
    assert QEMU_APP.exists()


@pytest.fixture(scope="module")
def farm(tmp_path_factory, images):
    with LocalFarm(tmp_path_factory.mktemp("farm"), {"worker-a": {"twins": 1, "qemus": 1},
                                                     "worker-b": {"twins": 1, "qemus": 1}}) as f:
        yield f
    for pid in f.pids():   # coordinator, agents, exporters and every board they started
        assert not _alive(pid), f"process {pid} outlived the farm"


def _suite(tmp_path: Path) -> Path:
    """The quick suite plus a short QEMU scenario (quick has none)."""
    q = yaml.safe_load((REPO / "hil/scenarios/qemu_quick_serial.yaml").read_text())
    q["stream"]["max_duration_s"] = 6
    (tmp_path / "farm_qemu_short.yaml").write_text(yaml.safe_dump(q))
    quick = yaml.safe_load((REPO / "hil/suites/quick.yaml").read_text())["scenarios"]
    suite = tmp_path / "farm_quick.yaml"
    suite.write_text(yaml.safe_dump({"scenarios": quick + [str(tmp_path / "farm_qemu_short.yaml")]}))
    return suite


@pytest.mark.slow
@pytest.mark.timeout(1500)
def test_suite_across_two_workers_survives_a_lost_exporter(farm, tmp_path):
    rep = tmp_path / "rep"
    proc = subprocess.Popen([*PYRANAV, "hil", "run", str(_suite(tmp_path)), "--labgrid", farm.address,
                             "--report", str(rep), "--place-timeout", "600"], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines: list[str] = []
    killed: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        for ln in proc.stdout:
            lines.append(ln.rstrip())
            if not killed and ln.strip().startswith("start ") and " on worker-b-" in ln:
                killed.append(ln.split()[1])      # the scenario that was running on worker-b
                farm.kill_exporter("worker-b")
    t = threading.Thread(target=read, daemon=True)
    t.start()
    try:
        proc.wait(1100)
    except subprocess.TimeoutExpired:
        pass
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    t.join(10)
    log = "\n".join(lines)
    assert proc.returncode is not None and proc.returncode >= 0, f"the farm run hung:\n{log}"
    assert killed, f"no scenario started on worker-b:\n{log}"
    assert proc.returncode == 0, log
    assert _session_left(proc.pid) == [], "the run left worker processes behind"

    summary = json.loads((rep / "summary.json").read_text())
    by = {r["name"]: r for r in summary["scenarios"]}
    assert sorted(by) == ["farm_qemu_short", "quick_can_paper", "quick_crc_injection", "quick_serial_triad"]
    assert summary["counts"]["total"] == 4 and summary["counts"]["passed"] == 3 and summary["counts"]["flaky"] == 1
    lost = by[killed[0]]
    assert lost["status"] == "flaky" and lost["requeued"]["place"].startswith("worker-b-")
    assert lost["requeued"]["host"] == "worker-b" and "lost" in lost["requeued"]["error"]
    assert lost["where"]["host"] == "worker-a" and lost["where"]["place"].startswith("worker-a-")
    assert f"after place {lost['requeued']['place']} was lost" in lost["flaky"]
    assert [q["scenario"] for q in summary["meta"]["farm"]["requeued"]] == [killed[0]]
    for r in by.values():     # every scenario says where it ran, on a place of its board kind
        kind = "qemu" if r["board"] == "qemu" else "twin"
        assert r["where"]["place"].split("-")[2] == kind and r["where"]["host"] in ("worker-a", "worker-b")
        assert r["where"]["acquire_s"] > 0 and r["where"]["release_s"] > 0
    assert by["quick_crc_injection"]["figures"]["link_counters"]["crc_errors"] == 20
    assert by["quick_serial_triad"]["figures"]["link_counters"]["nav_outputs"] == 2000
    f = summary["meta"]["farm"]
    assert f["acquire_s"]["n"] == 5 and f["release_s"]["n"] == 5   # 4 scenarios + the lost attempt
    assert 0 < f["overhead_s_per_scenario"] < 5.0

    root = ET.parse(rep / "junit.xml").getroot()
    tc = root.find(f".//testcase[@name='{killed[0]}']")
    props = {p.get("name"): p.get("value") for p in tc.iter("property")}
    assert props["host"] == "worker-a" and props["requeued_from"].endswith("@worker-b") and "flaky" in props
    html = (rep / "index.html").read_text()
    assert "<th>where</th>" in html and "(re-queued)" in html and lost["where"]["place"] in html

    # the lost host is gone for good (its agent stopped its boards); the farm has every place released
    b_pids = [pid for pid in farm.pids() if pid not in (farm.coordinator.proc.pid,)
              and pid in {farm.workers["worker-b"].proc.pid, farm.exporter_pid["worker-b"],
                          *farm.board_pids["worker-b"].values()}]
    deadline = time.monotonic() + 20
    while any(_alive(p) for p in b_pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(_alive(p) for p in b_pids), "worker-b's boards outlived its exporter"
    with FarmClient(farm.address) as fc:
        assert {n: p.acquired for n, p in fc.places().items() if p.acquired} == {}
        assert "no resource matches" in fc.ready("worker-b-twin-1")


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_two_runs_share_a_place_without_clashing_and_validate_reports_where(farm, tmp_path):
    """A suite run and a release validation at once on the farm's one remaining twin place: labgrid's acquire is
    the lock, so they take turns; a place held by a run cannot be acquired by another client; the validation
    checks that the place's board runs the given build and says where each scenario ran."""
    from bench.boards.twin import default_binary
    d = yaml.safe_load((REPO / "hil/scenarios/quick_serial_triad.yaml").read_text())
    d["stream"]["max_duration_s"] = 4
    for i in (1, 2):
        (tmp_path / f"share_{i}.yaml").write_text(yaml.safe_dump(d))
    common = ["--labgrid", farm.address, "--places", "worker-a-*", "--place-timeout", "600"]
    procs = [subprocess.Popen([*PYRANAV, "hil", "run", str(tmp_path / "share_1.yaml"), "--report",
                               str(tmp_path / "r1"), *common], cwd=REPO, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True),
             subprocess.Popen([*PYRANAV, "hil", "validate", str(default_binary()), "--suite",
                               str(tmp_path / "share_2.yaml"), "--report", str(tmp_path / "r2"), *common], cwd=REPO,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)]
    with FarmClient(farm.address) as fc:
        deadline = time.monotonic() + 300
        while not fc.places()["worker-a-twin-1"].acquired and time.monotonic() < deadline:
            time.sleep(0.05)
        if fc.places()["worker-a-twin-1"].acquired:
            with pytest.raises(PlaceBusy, match="already acquired"):
                fc.acquire("worker-a-twin-1")
        outs = [p.communicate(timeout=900)[0] for p in procs]
        assert [p.returncode for p in procs] == [0, 0], "\n".join(outs)
        w = [json.loads((tmp_path / f"r{i}" / "summary.json").read_text())["scenarios"][0]["where"] for i in (1, 2)]
        assert [x["place"] for x in w] == ["worker-a-twin-1"] * 2
        first, second = sorted(w, key=lambda x: x["acquired_at"])
        assert first["released_at"] <= second["acquired_at"] + 0.05, w   # one after the other, never together
        assert fc.places()["worker-a-twin-1"].acquired is None
    val = json.loads((tmp_path / "r2" / "validation.json").read_text())
    assert val["result"] == "PASS" and val["build_mismatch"] == [] and val["labgrid"]["coordinator"] == farm.address
    assert "(place worker-a-twin-1 on worker-a)" in (tmp_path / "r2" / "VALIDATION.md").read_text()


def test_cli_refuses_impossible_farm_runs(farm, tmp_path):
    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([*PYRANAV, *args], cwd=REPO, capture_output=True, text=True, timeout=300)
    p = run("hil", "run", "quick", "--labgrid", farm.address, "--places", "nosuch-*", "--report", str(tmp_path / "x"))
    assert p.returncode == 2 and "no place of the farm" in p.stderr and "matching --places nosuch-*" in p.stderr
    assert not (tmp_path / "x").exists()      # nothing was started
    p = run("hil", "run", "quick", "--labgrid", "127.0.0.1:1", "--report", str(tmp_path / "y"))
    assert p.returncode == 2 and "labgrid coordinator 127.0.0.1:1" in p.stderr
    p = run("hil", "run", "quick", "--labgrid", "host:port")
    assert p.returncode == 2 and "is not a number" in p.stderr
    p = run("farm", "status", "--labgrid", farm.address)
    assert p.returncode == 0 and "worker-a-twin-1" in p.stdout and "board=hardware,unit=7" in p.stdout


# ------------------------------------------------------------------------------------------------ data (fast)

def test_example_farm_file_is_one_hardware_map_with_places():
    units = load_bench_config(EXAMPLES / "farm.yaml")
    assert units[7]["place"] == "bench-a-disco7" and units[7]["calibration"].endswith("cal/unit7.cal.json")
    places = {p["name"]: p for p in load_places(EXAMPLES / "farm.yaml")}
    assert places["bench-a-disco7"]["tags"] == {"board": "hardware", "unit": "7"}
    assert places["worker-b-qemu-1"] == {"name": "worker-b-qemu-1", "match": ["worker-b/qemu-1/*"],
                                         "tags": {"board": "qemu"}, "comment": ""}
    assert need_for({"kind": "hardware", "unit_id": 7}, str(EXAMPLES / "farm.yaml")) == \
        Need("hardware", 7, "bench-a-disco7")
    views = {n: type("P", (), {"tags": p["tags"]})() for n, p in places.items()}
    assert candidates(Need("twin"), views) == ["worker-a-twin-1", "worker-a-twin-2", "worker-b-twin-1",
                                               "worker-b-twin-2"]
    assert candidates(Need("twin"), views, ["worker-b-*"]) == ["worker-b-twin-1", "worker-b-twin-2"]
    assert candidates(Need("hardware", 7, "bench-a-disco7"), views) == ["bench-a-disco7"]


def test_hardware_map_errors_name_the_entry(tmp_path):
    f = tmp_path / "map.yaml"
    f.write_text(yaml.safe_dump({"units": [{"unit_id": 3, "serial": "/dev/x", "plase": "p"}]}))
    with pytest.raises(BenchConfigError, match=r"units\[0\]: unknown key\(s\) plase"):
        load_bench_config(f)
    f.write_text(yaml.safe_dump({"units": [{"unit_id": 3, "place": "p3"}],
                                 "places": [{"name": "p4", "match": "bench/d4/*", "board": "hardware", "unit": 3}]}))
    with pytest.raises(BenchConfigError, match=r"places\[0\]: unit 3 names place 'p3', not 'p4'"):
        load_places(f)
    f.write_text(yaml.safe_dump({"places": [{"name": "w", "match": "nonsense", "board": "twin"}]}))
    with pytest.raises(BenchConfigError, match=r"places\[0\]: match must be labgrid resource pattern"):
        load_places(f)
    f.write_text(yaml.safe_dump({"units": [{"unit_id": 5, "name": "x"}]}))
    with pytest.raises(BenchConfigError, match="neither 'serial' nor 'can' nor a labgrid 'place'"):
        load_bench_config(f)
    f.write_text(yaml.safe_dump({"units": [{"unit_id": 5, "serial": "/dev/x"}]}))
    with pytest.raises(PlaceMatchError, match="unit 5 has no 'place:'"):
        need_for({"kind": "hardware", "unit_id": 5}, str(f))
    f.write_text(yaml.safe_dump({"units": [{"unit_id": 6, "place": "bench-a-d6"}]}))
    from bench.boards.hardware import make_board
    with pytest.raises(BenchConfigError, match="reached only through its labgrid place bench-a-d6: run with "
                                               "--labgrid"):
        make_board({"kind": "hardware", "unit_id": 6}, link="serial", bench_config=str(f))


def test_worker_reads_labgrids_own_exporter_config(monkeypatch, tmp_path):
    monkeypatch.setenv("PYRANAV_FARM_PORT_BASE", "40000")
    monkeypatch.setenv("PYRANAV_FARM_TWINS", "2")
    monkeypatch.setenv("PYRANAV_FARM_QEMUS", "1")
    groups = board_groups(render_exporter_config(EXAMPLES / "exporter-worker.yaml", name="w", hostname="h"))
    assert [(g.group, g.kind, g.port, g.can_port) for g in groups] == [
        ("twin-1", "twin", 40000, 40001), ("twin-2", "twin", 40002, 40003), ("qemu-1", "qemu", 40100, None)]
    bench = render_exporter_config(EXAMPLES / "exporter-bench.yaml", name="bench-a", hostname="bench-a")
    assert board_groups(bench) == []            # a bench host's resources are labgrid's own exports
    assert {r.get("cls", k) for k, r in bench["disco7"].items() if isinstance(r, dict)} == \
        {"USBSerialPort", "USBDebugger", "NetworkService"}
    bad = tmp_path / "bad.yaml"
    bad.write_text("qemu-1:\n  serial: {cls: NetworkSerialPort, host: 127.0.0.1, port: 5000, protocol: raw}\n"
                   "  can: {cls: NetworkService, address: 127.0.0.1, port: 5001, username: ''}\n")
    with pytest.raises(WorkerConfigError, match="group qemu-1: QEMU's emulated STM32 has no CAN"):
        board_groups(render_exporter_config(bad, name="w", hostname="h"), str(bad))
    bad.write_text("twin-1:\n  serial: {cls: NetworkSerialPort, host: 10.0.0.5, port: 5000, protocol: raw}\n")
    with pytest.raises(WorkerConfigError, match="listen on loopback"):
        board_groups(render_exporter_config(bad, name="w", hostname="h"), str(bad))


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_sigterm_and_a_runner_crash_release_the_places(farm, tmp_path):
    d = yaml.safe_load((REPO / "hil/scenarios/quick_serial_triad.yaml").read_text())
    (tmp_path / "term.yaml").write_text(yaml.safe_dump(d))
    proc = subprocess.Popen([*PYRANAV, "hil", "run", str(tmp_path / "term.yaml"), "--labgrid", farm.address,
                             "--places", "worker-a-*", "--report", str(tmp_path / "rt")], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    assert proc.stdout is not None
    lines = []
    for ln in proc.stdout:
        lines.append(ln)
        if ln.strip().startswith("start term on worker-a-twin-1"):
            proc.send_signal(signal.SIGTERM)
            break
    out = "".join(lines) + proc.communicate(timeout=300)[0]
    assert proc.returncode == 143, out
    summary = json.loads((tmp_path / "rt" / "summary.json").read_text())
    assert summary["meta"]["interrupted"] == "SIGTERM" and summary["scenarios"][0]["status"] == "interrupted"
    assert _session_left(proc.pid) == []

    class Crashing(FarmClient):       # the runner itself fails right after an acquire
        def endpoints(self, name, timeout=10.0):
            raise RuntimeError("runner bug")
    from hil.farm import run_farm_suite
    from hil.scenario import load_suite
    _, scns = load_suite(str(tmp_path / "term.yaml"))
    with Crashing(farm.address) as fc:    # one labgrid session per process (grpc shares the connection)
        assert fc.places()["worker-a-twin-1"].acquired is None
        with pytest.raises(RuntimeError, match="runner bug"):
            run_farm_suite("t", scns, tmp_path / "rc", address=farm.address, places="worker-a-*", client=fc,
                           out=open(os.devnull, "w"))
        assert fc.places()["worker-a-twin-1"].acquired is None
