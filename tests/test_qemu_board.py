"""The QEMU board adapter against real QEMU: boot banner, protocol round trips over the emulated USART on loopback
TCP, clean stop, hung/crashed images detected, and navigation that agrees with the host twin on the same input."""

from __future__ import annotations

import re
import socket

import numpy as np
import pytest

from bench.boards.base import BoardError
from bench.boards.qemu import QemuBoard
from bench.replay import Session, prepare_stream, replay
from protocols import spec
from stm32_build import TTEST_STORAGE, build_twin


pytestmark = pytest.mark.usefixtures("stm32_images")   # tests/conftest.py


def port_closed(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
        return False
    except OSError:
        return True


def test_banner_ping_version_and_clean_stop():
    b = QemuBoard(unit_id=1)
    b.start()
    try:
        assert re.fullmatch(r"pyranav stm32-qemu \S+ \S+ unit 1", b.banner), b.banner
        assert b.serial_spec.url == f"socket://127.0.0.1:{b.port}"
        s = Session.open(b, "serial")
        try:
            s.ping()
            v = s.get_version()
            assert v["board"] == "stm32-qemu"
            assert v["git_hash"] in b.banner
            st = s.get_status()
            assert st["crc_errors"] == 0
        finally:
            s.close()
        assert b.health().alive
    finally:
        b.stop()
    assert not b.is_alive() and b.exit_code() is not None
    assert port_closed(b.port)
    b.stop()  # idempotent


def test_missing_image_is_a_clear_error(tmp_path):
    b = QemuBoard(elf=tmp_path / "nope.elf")
    with pytest.raises(BoardError, match="nope.elf does not exist"):
        b.start()


def test_image_without_banner_times_out_and_is_killed():
    # the semihosting test image, run without semihosting, never prints a banner on USART1
    b = QemuBoard(elf=TTEST_STORAGE, banner_timeout=2.0)
    with pytest.raises(BoardError, match="banner|exited"):
        b.start()
    assert not b.is_alive()


def test_qemu_agrees_with_twin_on_the_same_stream():
    from bench.boards.twin import TwinBoard
    build_twin()
    from bench.synth import walk
    rec = walk(path="straight", length_m=6.0, seed=3, rate_hz=250.0, mag_rate_hz=50.0, errors="residual")
    st = prepare_stream(rec)
    outs = {}
    for name, board in (("twin", TwinBoard(serial="pty")), ("qemu", QemuBoard())):
        board.start()
        try:
            s = Session.open(board, "serial")
            try:
                r = replay(s, None, stream=st, geometry="triad", params={"nav_output_divider": 1}, mode="lockstep")
            finally:
                s.close()
            outs[name] = [f for _, _, f in r.capture._nav]
        finally:
            board.stop()
    a, q = outs["twin"], outs["qemu"]
    assert len(a) == len(q) == st.n
    moving = sum(1 for f in a if np.any(np.asarray(f["vel"]) != 0))
    assert moving > st.n // 3                       # the comparison covers real walking, not only alignment
    for fa, fq in zip(a, q):
        for k in ("sample_seq", "stance", "stance_bitmap", "stance_count", "fault_mask"):
            assert fa[k] == fq[k], k
        # not bit-identical: newlib's sinf/cosf/asinf differ from glibc's by 1 ulp for ~10 % of arguments
        assert np.max(np.abs(np.asarray(fa["pos"], float) - np.asarray(fq["pos"], float))) < 1e-4
        assert np.max(np.abs(np.asarray(fa["quat"], float) - np.asarray(fq["quat"], float))) < 1e-5


def test_reset_command_keeps_saved_params_and_the_stream_clean():
    """`reset` reboots the emulated MCU (SYSRESETREQ); the A/B slots live in RAM that start-up does not clear, so
    saved parameters survive, and the reboot is announced by hello only (no banner text mid-session)."""
    import time
    b = QemuBoard()
    b.start()
    try:
        s = Session.open(b, "serial")
        try:
            default = s.get_param("detector_gamma")
            s.set_param("detector_gamma", default * 2)
            s.command("save", what=0x01)
            s.command("reset")
            t0 = time.monotonic()
            while not s.capture.hello and time.monotonic() - t0 < 5:
                s.poll(0.05)
            assert s.capture.hello and s.capture.hello[-1]["reset_cause"] == 1   # software
            assert s.capture.host_decode_errors == 0
            assert s.get_param("detector_gamma") == pytest.approx(default * 2)
        finally:
            s.close()
    finally:
        b.stop()
    # a fresh QEMU starts from erased slots: the default again
    b = QemuBoard()
    b.start()
    try:
        s = Session.open(b, "serial")
        try:
            assert s.get_param("detector_gamma") == pytest.approx(default)
        finally:
            s.close()
    finally:
        b.stop()


def test_real_board_image_boots_on_the_emulated_f405():
    """The Discovery image on QEMU, where RCC, flash, CAN and GPIO are stubs and no MPU9250 answers on SPI2: every
    wait is bounded, so it still boots, answers on USART6, reports itself, and refuses to save to the (read-only)
    flash with a NACK instead of hanging."""
    from stm32_build import DISCO_APP
    b = QemuBoard(elf=DISCO_APP, usart=6, banner_timeout=10.0)
    b.start()
    try:
        assert b.banner.startswith("pyranav stm32-disco ")
        s = Session.open(b, "serial")
        try:
            s.ping()
            assert s.get_version()["board"] == "stm32-disco"
            assert s.capture.hello == [] or s.capture.hello[-1]["proto_version"] == spec.PROTOCOL_VERSION
            with pytest.raises(Exception, match="storage_fail"):
                s.command("save", what=0x01, timeout=10.0)
            s.ping()  # still alive after the failed flash write
        finally:
            s.close()
    finally:
        b.stop()


def test_usart_rings_lose_nothing_under_a_full_window():
    """8 KiB through the echo image with 1 KiB in flight: the RXNE-interrupt ring and the TX path return every byte
    in order (measure_serial_throughput raises on the first wrong byte or a timeout)."""
    from bench.boards import qemu_bench
    r = qemu_bench.measure_serial_throughput(n_bytes=8192, chunk=1024, log=lambda s: None)
    assert r["bytes"] == 8192 and r["input_bytes_per_s"] > 0
