"""Generated artefacts (C codecs, params table, DBC, C vector include) and golden vectors are not stale;
the DBC loads in cantools and agrees with the definition; the CLI works."""

import json
import subprocess
import sys

import cantools

from pathlib import Path

from protocols import budget, can as pcan, canmap, cli, codegen, spec

PYRANAV = str(Path(sys.executable).parent / "pyranav")   # the installed console script


def test_generated_files_are_fresh():
    problems = cli.stale_report()
    assert not problems, "\n".join(problems)


def test_pyranav_protocol_check_cli():
    r = subprocess.run([PYRANAV, "protocol", "check"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_dbc_matches_mapping():
    db = cantools.database.load_file(str(pcan.DBC_PATH))
    ids = {m.frame_id for m in db.messages}
    want = {fr.id + i for g in canmap.GROUPS for fr in g.frames for i in range(fr.n_inst)} | \
           {t.id for t in canmap.TUNNELS} | {canmap.ISOTP.request_id, canmap.ISOTP.response_id}
    assert ids == want
    for m in db.messages:
        assert m.length == 8 and not m.is_extended_frame and m.frame_id < 0x800
        for s in m.signals:
            assert s.start % 8 == 0 and s.byte_order == "little_endian"


def test_budget_numbers():
    b = budget.compute()
    assert b["frame_bytes"]["imu_sample"] == 9 + 52 + 2 + 1 + 1
    assert b["can_bits_per_frame"]["worst"] == 135
    rows = {(r["rate_hz"], r["format"], r["mag_100hz"], r["nav_divider"]): r for r in b["serial"]}
    r = rows[(1000, "full", True, 10)]
    assert abs(r["replay_in_Bps"] - (1000 * 65 + 100 * 41)) < 1e-9
    assert rows[(250, "compact", False, 1)]["fits_qemu_input"]
    can_rows = {(r["rate_hz"], r["mag_100hz"], r["nav_divider"]): r for r in b["can"]}
    assert can_rows[(250, True, 2)]["fits_can"] and not can_rows[(1000, False, 10)]["fits_can"]
    # stuffing: an all-zero frame stuffs at least every 5th bit of the data field
    bits, stuff = budget.can_frame_bits(0x100, bytes(8))
    assert stuff >= 12 and bits == 111 + stuff


def test_cli_decode_and_budget(tmp_path):
    from protocols import serial
    log = tmp_path / "log.bin"
    log.write_bytes(serial.encode("ping", 1, 2) + b"\x05bad\x00" + serial.encode("ack", 3, 4, cmd_type=16, cmd_seq=1))
    out = tmp_path / "d.json"
    r = subprocess.run([PYRANAV, "protocol", "decode", str(log), "--json", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "ERROR" in r.stdout and "ack" in r.stdout
    d = json.loads(out.read_text())
    assert d["counts"]["frames"] == 2 and d["counts"]["by_error"] == {"cobs": 1}
    r = subprocess.run([PYRANAV, "protocol", "decode", str(tmp_path / "nope")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "no such file" in r.stderr
    r = subprocess.run([PYRANAV, "protocol", "budget"], capture_output=True, text=True)
    assert r.returncode == 0 and "| 1000 | full |" in r.stdout


def test_generator_rejects_bad_definitions():
    import pytest
    with pytest.raises(spec.SpecError, match="unknown keys"):
        spec._layout([{"name": "a", "type": "u8", "oops": 1}], "x")
    with pytest.raises(spec.SpecError, match="needs a name and a type"):
        spec._layout([{"name": "a", "type": "u64"}], "x")
    assert codegen._c_float(0.1) == "0.1f"
    import numpy as np
    for v in (3.4028234e38, 1.1754944e-38, -2.5, 1e-7):
        assert np.float32(float(codegen._c_float(v)[:-1])) == np.float32(v)


def test_cli_decode_live_pty_and_can_log(tmp_path):
    """decode --port on a real pty, and --can on a python-can log file written by python-can itself."""
    import os

    import can

    from protocols import serial
    master, slave = os.openpty()
    name = os.ttyname(slave)
    proc = subprocess.Popen([PYRANAV, "protocol", "decode", "--port", name, "--count", "3", "--duration", "20",
                             "--json", str(tmp_path / "live.json")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    # wait until the decoder says it has the port open (start-up takes seconds on a loaded machine)
    line = proc.stderr.readline()
    assert "listening on" in line, line
    for i in range(3):
        os.write(master, serial.encode("flow_credit", i, 10 * i, last_seq=i, window=16))
    out, err = proc.communicate(timeout=30)
    os.close(master)
    os.close(slave)
    assert proc.returncode == 0, err
    live = json.loads((tmp_path / "live.json").read_text())
    assert [x["fields"]["last_seq"] for x in live["items"]] == [0, 1, 2]

    log = tmp_path / "bus.log"
    with can.Logger(str(log)) as lg:
        for m in pcan.imu_sample_to_frames(5, 5000, [[1, 2, 3]] * 4, [[4, 5, 6]] * 4, [0] * 4):
            lg.on_message_received(m)
        lg.on_message_received(can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False))
    r = subprocess.run([PYRANAV, "protocol", "decode", "--can", str(log), "--allow-errors"], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    assert "imu_sample" in r.stdout and "can_unknown_id" in r.stdout
    assert "decoded 1 frames, 1 errors" in r.stderr
