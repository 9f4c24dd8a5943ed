"""Quick, seeded subset of the fault campaign (bench/faults.py) on the real twin: one corruption rate over a short
stream, CAN loss, a kill and a hang, cut saves (both outcomes), one sensor fault, and the CLI's usage errors.
The full campaign with its figures is `pyranav bench faults --json FILE` (minutes, not part of make test)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench import faults
from bench.boards.twin import default_binary
from bench.replay import Session, encode_serial_stream
from protocols import serial as pserial

REPO = Path(__file__).resolve().parents[1]
SHORT = {"path": "straight", "length_m": 12.0, "errors": "residual"}


@pytest.fixture(scope="module")
def rec():
    assert default_binary().exists(), f"{default_binary()} missing: run `make build`"
    return faults._walk(faults.CampaignConfig(walk=SHORT))


@pytest.fixture(scope="module")
def stream(rec):
    return faults._stream_of(rec, 6.0)


def _goals(res):
    return {g["name"]: g for g in res["goals"]}


# ------------------------------------------------------------------ pure parts: corruption and the wire model

@pytest.mark.parametrize("kind", ["random", "burst"])
def test_corruption_does_not_depend_on_chunking(kind):
    data = bytes(np.random.default_rng(5).integers(1, 256, 400_000, dtype=np.uint8))
    a, b = bytearray(data), bytearray(data)
    ca, cb = faults.Corrupter(kind, 0.01, 9), faults.Corrupter(kind, 0.01, 9)
    ch_a = ca.apply(a, 0, len(a))
    ch_b = []
    for lo in range(0, len(b), 777):
        ch_b += cb.apply(b, lo, min(len(b), lo + 777))
    assert a == b and ch_a == ch_b
    diff = np.nonzero(np.frombuffer(bytes(a), np.uint8) != np.frombuffer(data, np.uint8))[0]
    assert diff.tolist() == ch_a                          # exactly the reported bytes changed
    assert 0.008 < len(ch_a) / len(data) < 0.012          # the asked rate (a seeded draw over 400 kB)


def test_wire_model_matches_the_decoder(stream):
    """The injector's prediction (lost frames, damaged segments by error, collisions) is what the protocol's
    streaming decoder really makes of the corrupted bytes."""
    blob, _, _ = encode_serial_stream(stream)
    inj = faults.SerialInjector(faults.Corrupter("burst", 0.02, 3), lambda f: f.seq % 3 != 0)
    out = b"".join(inj.feed(blob[i:i + 4096]) for i in range(0, len(blob), 4096))
    items = pserial.Decoder().feed(out)
    errors = {}
    for it in items:
        if isinstance(it, pserial.FrameError):
            errors[it.name] = errors.get(it.name, 0) + 1
    frames = [(it.name, it.seq) for it in items if isinstance(it, pserial.Frame)]
    assert sum(inj.touched.values()) > 50
    assert errors == dict(inj.bad_segments)
    assert len(frames) == sum(inj.delivered.values()) + len(inj.collisions)
    assert not set(frames) & set(inj.lost) or inj.collisions


def test_seq_gap_count():
    assert faults.seq_gap_count(10, []) == 0
    assert faults.seq_gap_count(10, [2, 3, 4, 7]) == 2
    assert faults.seq_gap_count(10, [8, 9]) == 0          # no sample after the run: the device cannot see it


# ------------------------------------------------------------------ on the real twin

def test_serial_corruption_accounted_for(stream):
    res = faults.serial_case(stream, "random", 0.01, seed=2)
    g = _goals(res)
    assert res["bench_to_board"]["touched"]["imu_sample"] > 500      # the faults really happened
    assert res["device"]["crc_errors"] > 0 and res["host_decode_errors"] > 0
    assert g["serial.random_1pct.corrupt_frames_accepted"]["value"] == 0
    assert res["device"]["crc_errors"] == res["device_expected"]["crc_errors"]
    assert res["device"]["seq_gaps"] == res["device_expected"]["seq_gaps"] > 0
    assert res["nav_lost"] == res["nav_lost_expected"] > 0
    assert all(x["passed"] for x in res["goals"]), res["goals"]


def test_can_loss_counted(rec):
    st = faults._stream_of(faults._walk(faults.CampaignConfig(walk=SHORT), rate_hz=250.0, mag_rate_hz=50.0), 4.0)
    res = faults.can_case(st, 0.02, seed=2)
    assert res["sample_frames_dropped"] > 50 and res["nav_frames_dropped"] > 0
    assert res["device"]["seq_gaps"] == res["device_expected"]["seq_gaps"]
    assert res["device"]["frame_errors"] == res["device_expected"]["frame_errors"] > 0
    assert res["samples_with_sensor_marked_missing"] > 0     # a lost per-sensor frame: the sensor marked missing
    assert all(x["passed"] for x in res["goals"]), res["goals"]


@pytest.mark.parametrize("board,sig,exc", [("twin-tcp", "SIGKILL", "BoardCrashed"),
                                           ("twin-pty", "SIGSTOP", "BoardTimeout")])
def test_board_death_reported_as_error(stream, board, sig, exc):
    res = faults.death_case(board, sig, stream, kill_seq=2000, stall_s=1.0, max_detect_s=30.0)
    assert res["status"] == "ERROR" and res["exception"] == exc
    assert res["killed_at_sample"] >= 2000 and res["exit_code"] == -9
    assert "READY" in res["last_output"]                   # the board's own last lines are in the report
    assert 0 <= res["detect_s"] < 30.0                     # not hung on (timing figures: bench faults, not here)


def test_cut_save_keeps_old_or_new(tmp_path):
    """Both outcomes at the commit write (the record header): cut before its last byte -> the old record; after
    it (killed before the ACK) -> the new one; then a few seeded cuts anywhere in the save."""
    from calibration import device
    shim = faults.build_shim()
    storage = str(tmp_path / "st.bin")
    Path(storage).write_bytes(b"\xff" * 8192)                 # erased A/B slots: the twin need not create them
    blobs, values = faults._calib_blobs(1), (7, 13)

    def run(which=None, kill_at=0, kill_bytes=-1, log_writes=False, read=True):
        """One twin life: read what the previous one left, then save record `which` (cut at kill_at/kill_bytes)."""
        b = faults.ShimTwin(shim=shim, storage=storage, kill_at=kill_at, kill_bytes=kill_bytes, log_writes=log_writes)
        with b:
            s = Session.open(b, "serial")
            s.ping()
            held = faults._read_record(s, blobs, values) if read else None
            if which is not None:
                s.set_param(faults.SAVE_PARAM, values[which])
                device.upload(s, blobs[which], save=False)
                try:
                    s.command("save", what=faults.SAVE_ALL)
                except faults.BoardError:
                    pass
            s.close()
            rc = b.proc.wait(5.0) if kill_at else None
        # after the board has stopped: its reader threads are joined, so every line it wrote is in (under load
        # the stderr reader can lag the save's ACK)
        return held, rc, b.last_output(400)
    _, _, out = run(0, log_writes=True, read=False)
    sizes = [int(ln.rsplit("n=", 1)[1]) for ln in out.splitlines() if "[faultshim] pwrite" in ln]
    assert len(sizes) == 18 and sizes[-1] == 24              # erase 16 x 256, payload, header last
    held, rc, _ = run(1, kill_at=18, kill_bytes=23)          # header one byte short: record 1 never committed
    assert rc == -9 and (held["blob"], held["param"]) == (0, 0)
    held, rc, _ = run(1, kill_at=18, kill_bytes=24)          # header complete, killed before the ACK
    assert rc == -9 and (held["blob"], held["param"]) == (0, 0)
    held, rc, _ = run(0, kill_at=3, kill_bytes=100)          # in the erase of the other slot
    assert rc == -9 and (held["blob"], held["param"]) == (1, 1)
    held, _, _ = run()
    assert (held["blob"], held["param"]) == (1, 1)
    res = faults.save_kills(6, seed=3)
    assert res["killed_by_sigkill"] == 6 and res["neither"] == 0 and res["old"] + res["new"] == 6


def test_stuck_sensor_flagged(rec):
    cfg = faults.CampaignConfig(walk=SHORT, fault_kinds=("stuck",), stance_kinds=(), fault_sensors=(1,),
                                fault_after_s=4.0)
    res = faults.sensor_faults(cfg, free_rec=rec)
    (c,) = res["cases"]
    assert res["fault_free"]["flagged_outputs"] == 0
    assert c["false_alarms"] == 0 and c["flag_ms"] is not None and c["flag_ms"] <= 50.0
    assert c["excluded_after_flag_pct"] > 99.0
    assert c["error_ratio"] < 1.5


# ------------------------------------------------------------------ CLI

def _cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "pyranav", "bench", "faults", *args], capture_output=True, text=True,
                          cwd=REPO, timeout=timeout)


@pytest.mark.parametrize("args,msg", [(["--only", "serial,bogus"], "unknown part"),
                                      (["--kills", "0"], "--kills"),
                                      (["--only", "fuzz", "--fuzz-runs", "0"], "--fuzz-runs")])
def test_cli_usage_errors(tmp_path, capsys, args, msg):
    from pyranav.cli import main
    assert main(["bench", "faults", "--json", str(tmp_path / "x.json"), *args]) == 2
    err = capsys.readouterr().err
    assert msg in err and "Traceback" not in err
    assert not (tmp_path / "x.json").exists()


def test_cli_runs_a_part_and_writes_goals(tmp_path):
    out = tmp_path / "f.json"
    r = _cli("--json", str(out), "--only", "save", "--kills", "3")
    data = json.loads(out.read_text())
    assert r.returncode == 0, r.stderr
    assert data["passed"] and data["save"]["kills"] == 3
    assert {g["name"] for g in data["goals"]} == {"save_kills.old_or_new", "save_kills.killed_in_save"}
    assert "[faults" in r.stderr and "goals met" in r.stderr


def test_fuzz_run_reports_its_figures():
    res = faults.fuzz_run(300, seed=2)
    assert res["executions"] >= 300 and res["crashes"] == 0 and res["exit_code"] == 0   # + one pass over the corpus
    assert res["coverage_edges"] > 100 and res["wall_s"] > 0
    assert all(g["passed"] for g in res["goals"])
