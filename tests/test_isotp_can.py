"""ISO-TP (ISO 15765-2) over CAN against the REAL twin process on its socketcand server, with no serial link at all:
version, status, parameters, stream_config and a replay over CAN alone (can-isotp on the host, firmware/core/isotp.c
on the board); the board's transport refuses what it must (a message too long: FC overflow; a message whose length
is not its type's: counted, no answer) and recovers from a sender that vanished mid-message (N_Cr); `hil validate
--link can` signs a build off over CAN alone. The calibration upload / download round trip over CAN is in
test_calibration_twin.py (it needs that module's solved unit)."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import can
import pytest

from bench import synth
from bench.boards.twin import TwinBoard
from bench.replay import Session, replay
from protocols import can as pcan
from protocols import canmap, spec

PYRANAV = [sys.executable, "-m", "pyranav"]
REQ, RSP = canmap.ISOTP.request_id, canmap.ISOTP.response_id


@pytest.fixture
def can_twin(twin_binary):
    with TwinBoard(serial=None, can=True, unit_id=4242) as b:
        assert b.serial_spec is None and b.can_spec is not None
        yield b


def test_isotp_message_layout():
    m = pcan.isotp_encode("get_param", 300, param_id=11)
    assert m[0] == spec.message("get_param").type_id and m[1] == 300 & 0xFF
    assert len(m) == 2 + spec.message("get_param").payload_len
    fr = pcan.isotp_decode(m)
    assert (fr.name, fr.seq, fr.fields["param_id"]) == ("get_param", 44, 11)
    assert pcan.isotp_decode(m[:-1]).name == "bad_length"
    assert pcan.isotp_decode(bytes([0xEE, 0])).name == "unknown_type"
    assert pcan.isotp_decode(b"\x10").name == "bad_length"
    # the longest message of the protocol fits the board's buffer (PROTO_ISOTP_MAX_MSG in proto_can_gen.h)
    assert canmap.ISOTP.max_message == 2 + max(x.payload_len for x in spec.MESSAGES.values())
    assert canmap.ISOTP.max_message > 8          # so multi-frame transfers happen


def _walk(n: int):
    return synth.walk(path="loop170", seed=5, errors="residual", rate_hz=250, mag_rate_hz=50).head(n)


def test_can_only_board_answers_everything(can_twin):
    sess = Session.open(can_twin, "can")
    try:
        sess.ping()
        v = sess.get_version()                    # 80-odd bytes: FF + CFs from the board, flow control from us
        assert v["board"] == "twin" and v["build_id"] != 0 and v["proto_version"] == spec.PROTOCOL_VERSION
        st = sess.get_status()
        assert st["unit_id"] == 4242
        sess.set_param("nav_output_divider", 7)
        assert sess.get_param("nav_output_divider") == 7
        res = replay(sess, _walk(600), geometry="triad", params={"nav_output_divider": 10})
        assert res.n_samples == 600
        assert len(res.capture.nav_log().sample_seq) >= 55
        assert res.status_before and res.status_after         # status over ISO-TP before and after the stream
        assert res.status_after["frame_errors"] == 0 and res.status_after["crc_errors"] == 0
        assert sess.capture.errors == {} and sess.ch.isotp_errors == {}
    finally:
        sess.close()


def _bus(board):
    return can.Bus(**board.can_spec.resolved())


def _drain(bus):
    while bus.recv(0.2) is not None:   # the answers to the session's commands, which every client sees
        pass


def _wait_frame(bus, cid, timeout=2.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = bus.recv(0.05)
        if m is not None and m.arbitration_id == cid:
            return m
    return None


def test_board_transport_refuses_and_recovers(can_twin):
    bus = _bus(can_twin)
    sess = Session.open(can_twin, "can")
    try:
        sess.ping()
        before = sess.get_status()["frame_errors"]
        _drain(bus)
        # a first frame announcing 4000 bytes: more than any message of the protocol -> FC overflow (0x32)
        bus.send(can.Message(arbitration_id=REQ, data=bytes([0x1F, 0xA0, 1, 2, 3, 4, 5, 6]), is_extended_id=False))
        fc = _wait_frame(bus, RSP)
        assert fc is not None and fc.data[0] == 0x32
        # a whole ISO-TP message whose length is not its type's (ping with 3 payload bytes): counted, not answered
        bus.send(can.Message(arbitration_id=REQ, data=bytes([0x05, spec.message("ping").type_id, 9, 0, 0, 0]),
                             is_extended_id=False))
        assert _wait_frame(bus, RSP, 0.5) is None
        assert sess.get_status()["frame_errors"] == before + 1
        # a sender that vanishes after its first frame: the board drops the reception after N_Cr and goes on
        bus.send(can.Message(arbitration_id=REQ, data=bytes([0x10, 30, 0x1A, 1, 0, 0, 0, 0]), is_extended_id=False))
        time.sleep(canmap.ISOTP.n_cr_ms / 1000.0 + 0.3)
        sess.ping()
        assert sess.get_version()["board"] == "twin"
    finally:
        bus.shutdown()
        sess.close()


def test_hil_validate_over_can_alone(twin_binary, tmp_path):
    scn = tmp_path / "can_short.yaml"
    scn.write_text("""description: "a 4 s synthetic walk at 250 Hz into a CAN-only twin"
stream:
  synth: {path: loop170, seed: 12, errors: residual, mag_rate_hz: 50}
  max_duration_s: 4
board: twin
link: can
rate_hz: 250
geometry: paper
params: {nav_output_divider: 10}
timeout_s: 120
criteria:
  device_vs_reference: {max_position_m: 0.05, max_attitude_deg: 0.5}
  link: {max_seq_gaps: 0, max_host_decode_errors: 0, max_lost_outputs: 0}
""")
    out = tmp_path / "val"
    r = subprocess.run(PYRANAV + ["hil", "validate", str(twin_binary), "--suite", str(scn), "--link", "can",
                                  "--jobs", "1", "--report", str(out)], capture_output=True, text=True, timeout=400)
    assert r.returncode == 0, r.stdout + r.stderr
    val = json.loads((out / "validation.json").read_text())
    assert val["result"] == "PASS" and val["version"]["board"] == "twin" and val["version"]["build_id"] != 0
    assert [s["status"] for s in val["scenarios"]] == ["passed"]
    crit = {c["name"]: c for c in val["scenarios"][0]["criteria"]}
    assert crit["link.max_seq_gaps"]["value"] == 0 and crit["device_vs_reference.max_position_m"]["passed"]
    # no serial scenario in that suite over CAN: a usage error, not a silent pass
    r2 = subprocess.run(PYRANAV + ["hil", "validate", str(twin_binary), "--suite", str(scn), "--link", "serial",
                                   "--report", str(tmp_path / "v2")], capture_output=True, text=True, timeout=120)
    assert r2.returncode == 2 and "no twin scenarios over serial" in r2.stderr
