"""Transports over real ptys / TCP sockets / python-can, and the process-board base class with real processes."""

from __future__ import annotations

import os
import socket
import sys
import textwrap
import threading
import time

import pytest

from bench.boards.base import BoardCrashed, BoardTimeout, ProcessBoard
from bench.transport import (CanLink, LinkError, LinkTimeout, SerialLink, parse_can_spec, parse_serial_spec)


# ------------------------------------------------------------------------------------------------ specs

def test_serial_spec_forms():
    s = parse_serial_spec("/dev/ttyUSB0@115200")
    assert (s.url, s.baudrate) == ("/dev/ttyUSB0", 115200)
    s = parse_serial_spec("socket://127.0.0.1:5000")
    assert (s.url, s.baudrate) == ("socket://127.0.0.1:5000", 921600)
    s = parse_serial_spec({"url": "rfc2217://host:4001", "baudrate": 460800, "rtscts": True})
    assert s.options == {"rtscts": True} and s.baudrate == 460800
    with pytest.raises(LinkError, match="missing key 'url'"):
        parse_serial_spec({"baudrate": 9600})
    with pytest.raises(LinkError, match="empty serial port"):
        parse_serial_spec("  ")


def test_can_spec_forms(tmp_path):
    c = parse_can_spec("socketcand:can0,host=127.0.0.1,port=29536,tcp_tune=true")
    assert c.config == {"interface": "socketcand", "channel": "can0", "host": "127.0.0.1", "port": 29536,
                        "tcp_tune": True}
    c = parse_can_spec("slcan:socket://127.0.0.1:7000,bitrate=1000000")
    assert c.config["channel"] == "socket://127.0.0.1:7000" and c.config["bitrate"] == 1000000
    with pytest.raises(LinkError, match="not key=value"):
        parse_can_spec("virtual:x,oops")
    with pytest.raises(LinkError, match="does not exist"):
        parse_can_spec(f"@{tmp_path}/nope.ini").resolved()


# ------------------------------------------------------------------------------------------------ serial

def test_serial_over_pty_both_directions_and_timeouts():
    master, slave = os.openpty()
    path = os.ttyname(slave)
    link = SerialLink(path, write_timeout=0.3)
    try:
        t0 = time.monotonic()
        assert link.read(timeout=0.1) == b""
        assert 0.08 < time.monotonic() - t0 < 1.0
        os.write(master, b"\x01\x02\x00hello")
        got = b""
        while len(got) < 8:
            got += link.read(timeout=1.0)
        assert got == b"\x01\x02\x00hello" and link.bytes_rx == 8
        link.write(b"abc\x00\xff" * 100)
        back = b""
        while len(back) < 500:
            back += os.read(master, 4096)
        assert back == b"abc\x00\xff" * 100 and link.bytes_tx == 500
        # nobody reads the other end: the write must time out, not hang (a hung board)
        with pytest.raises(LinkTimeout, match="timed out|written"):
            for _ in range(200):
                link.write(b"\x55" * 65536)
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_serial_over_socket_url_with_raw_log(tmp_path):
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]

    def echo():
        c, _ = srv.accept()
        while True:
            d = c.recv(65536)
            if not d:
                break
            c.sendall(d[::-1])
        c.close()
    th = threading.Thread(target=echo, daemon=True)
    th.start()
    with open(tmp_path / "rx.bin", "wb") as rx:
        link = SerialLink(f"socket://127.0.0.1:{port}", rx_log=rx)
        link.write(b"0123456789")
        got = b""
        end = time.monotonic() + 3
        while len(got) < 10 and time.monotonic() < end:
            got += link.read(timeout=0.2)
        link.close()
    assert got == b"9876543210"
    assert (tmp_path / "rx.bin").read_bytes() == got
    srv.close()


def test_serial_open_error_names_the_port():
    with pytest.raises(LinkError, match="/dev/does-not-exist"):
        SerialLink("/dev/does-not-exist")


# ------------------------------------------------------------------------------------------------ CAN

def test_can_virtual_bus_and_config_file_context(tmp_path):
    ini = tmp_path / "can.ini"
    ini.write_text("[default]\ninterface = virtual\nchannel = other\n\n[bench2]\ninterface = virtual\n"
                   "channel = hil-test-bus\nreceive_own_messages = False\n")
    a = CanLink(f"@{ini}#bench2")
    b = CanLink({"interface": "virtual", "channel": "hil-test-bus"})
    c = CanLink(f"@{ini}")       # [default] section: another channel, must not see the traffic
    try:
        assert a.config["channel"] == "hil-test-bus"
        a.send(0x123, b"\x01\x02\x03", False)
        a.send(0x108, bytes(range(8)), False)
        msgs = b.recv_all(timeout=1.0)
        assert [(m.arbitration_id, bytes(m.data)) for m in msgs] == [(0x123, b"\x01\x02\x03"),
                                                                     (0x108, bytes(range(8)))]
        assert a.frames_tx == 2 and b.frames_rx == 2
        assert c.recv(0.05) is None
    finally:
        a.close()
        b.close()
        c.close()


def test_can_config_without_interface_is_a_clear_error(tmp_path, monkeypatch):
    ini = tmp_path / "can.ini"
    ini.write_text("[x]\nchannel = can0\n")
    for k in list(os.environ):
        if k.startswith("CAN_"):
            monkeypatch.delenv(k)
    monkeypatch.setenv("HOME", str(tmp_path))
    with pytest.raises(LinkError, match="interface"):
        CanLink(f"@{ini}#x")


# ------------------------------------------------------------------------------------------------ boards

class ScriptBoard(ProcessBoard):
    """A real child process that behaves like a board on stdout (python -c SCRIPT)."""

    kind = "script"

    def __init__(self, script: str, **kw):
        super().__init__(**kw)
        self.script = textwrap.dedent(script)
        self.announced = None

    def command(self):
        return [sys.executable, "-u", "-c", self.script]

    def on_line(self, line):
        if line.startswith("SERIAL "):
            self.announced = line.split()[2]


def test_process_board_ready_health_and_clean_stop():
    b = ScriptBoard("""
        import sys, time, signal
        signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))
        print("booting"); print("SERIAL pty /dev/pts/999"); print("READY")
        while True: time.sleep(0.1)
    """, start_timeout=10)
    with b:
        assert b.announced == "/dev/pts/999"
        h = b.health()
        assert h.alive and h.exit_code is None and "booting" in h.last_output
        b.check_alive()
    assert not b.is_alive() and b.exit_code() == 0


def test_process_board_crash_before_ready_reports_last_output():
    b = ScriptBoard("""
        import sys
        print("init sensors"); print("fatal: no storage", file=sys.stderr); sys.exit(3)
    """, start_timeout=10)
    with pytest.raises(BoardCrashed) as ei:
        b.start()
    assert "exited with code 3" in str(ei.value)
    assert "fatal: no storage" in ei.value.last_output and "init sensors" in ei.value.last_output


def test_process_board_hang_is_a_timeout_and_sigterm_ignorer_is_killed():
    b = ScriptBoard("""
        import signal, time
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        print("stuck in boot loader")
        while True: time.sleep(0.1)
    """, start_timeout=1.0, stop_timeout=0.5)
    t0 = time.monotonic()
    with pytest.raises(BoardTimeout) as ei:
        b.start()
    assert "no READY within 1.0 s" in str(ei.value)
    assert "stuck in boot loader" in ei.value.last_output
    assert not b.is_alive()              # stop() after the timeout killed it despite SIG_IGN
    assert time.monotonic() - t0 < 6.0


def test_process_board_crash_while_running_is_detected_and_reset_restarts():
    b = ScriptBoard("""
        import time
        print("READY"); time.sleep(0.3); print("HardFault!"); raise SystemExit(7)
    """, start_timeout=10)
    b.start()
    time.sleep(1.0)
    with pytest.raises(BoardCrashed) as ei:
        b.check_alive()
    assert "exit code 7" in str(ei.value) and "HardFault!" in ei.value.last_output
    b.reset()
    assert b.is_alive() and b.restarts == 1
    b.stop()
