"""QEMU's emulated STM32F4 (machine netduinoplus2, STM32F405) running build/stm32/qemu/pyranav.elf, as a board.

    QemuBoard(elf=None, icount=None, unit_id=1, qemu=None, extra_args=None)

The firmware's USART1 is QEMU's first serial port, put on loopback TCP:
    qemu-system-arm -M netduinoplus2 -kernel ELF -nographic -monitor none
                    -serial tcp:127.0.0.1:PORT,server=on,nodelay=on
QEMU waits (wait=on, the default) until a client connects, so no boot output is lost. start() connects, reads the
boot banner ("pyranav stm32-qemu VERSION GIT unit N"), disconnects, and publishes serial_spec =
socket://127.0.0.1:PORT for the bench (QEMU accepts the next client on the same port). nodelay=on keeps single
replies at ~0.3-2 ms instead of ~46 ms.

elf:    firmware image; default $PYRANAV_QEMU_ELF or <repo>/build/stm32/qemu/pyranav.elf.
icount: None (fast, not deterministic in wall time) or a QEMU -icount value such as "shift=3,sleep=off"
        (~125 MIPS, a stand-in for a 168 MHz Cortex-M4) or "shift=0" (1 instruction = 1 ns, for counting).
qemu:   the binary, default $PYRANAV_QEMU or qemu-system-arm.
usart:  which STM32 USART is the link (1 for the qemu image; 6 runs the Discovery image, whose link is USART6,
        as a smoke test: QEMU's serial ports map to USART1, 2, 3, UART4, 5, USART6 in order).

Limits of the emulated board (../shared/NOTES-platform.md): no CAN, no sensors (replay only), USART input of only
~10-18 kB/s (QEMU hands the USART one byte per event-loop turn), so QEMU scenarios use 200-250 Hz streams.
stop() sends SIGTERM (QEMU exits at once) and SIGKILLs after stop_timeout.
"""

from __future__ import annotations

import os
import shutil
import socket
import time
from pathlib import Path
from typing import Any

from bench.boards.base import BoardCrashed, BoardError, BoardTimeout, ProcessBoard
from bench.transport import parse_serial_spec

REPO = Path(__file__).resolve().parents[2]
BANNER_PREFIX = b"pyranav stm32-"   # stm32-qemu, or stm32-disco when the real-board image runs in QEMU


def default_elf() -> Path:
    env = os.environ.get("PYRANAV_QEMU_ELF")
    return Path(env) if env else REPO / "build" / "stm32" / "qemu" / "pyranav.elf"


def default_qemu() -> str:
    return os.environ.get("PYRANAV_QEMU", "qemu-system-arm")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def qemu_argv(elf: str | Path, *, serial: str, qemu: str | None = None, icount: str | None = None,
              semihosting: bool = False, extra: list[str] | None = None, usart: int = 1) -> list[str]:
    """The qemu-system-arm command line for an image on the netduinoplus2 (shared with the budget runner)."""
    argv = [qemu or default_qemu(), "-M", "netduinoplus2", "-kernel", str(elf), "-nographic", "-monitor", "none"]
    argv += ["-serial", "null"] * (usart - 1) + ["-serial", serial]
    if icount:
        argv += ["-icount", icount]
    if semihosting:
        argv += ["-semihosting-config", "enable=on,target=native"]
    return argv + list(extra or [])


class QemuBoard(ProcessBoard):
    kind = "qemu"
    links_offered = ("serial",)

    def __init__(self, *, elf: str | Path | None = None, icount: str | None = None, qemu: str | None = None,
                 extra_args: list[str] | None = None, banner_timeout: float | None = None, usart: int = 1,
                 **kwargs: Any):
        kwargs.setdefault("start_timeout", 15.0)
        kwargs.setdefault("stop_timeout", 5.0)
        super().__init__(**kwargs)
        self.elf = Path(elf) if elf else default_elf()
        self.icount = icount
        self.qemu = qemu or default_qemu()
        self.extra_args = list(extra_args or [])
        self.port = 0
        self.banner = ""
        self.banner_timeout = banner_timeout
        if usart not in (1, 2, 3, 4, 5, 6):
            raise BoardError(f"usart {usart}: QEMU's netduinoplus2 has USART1..6")
        self.usart = usart

    def command(self) -> list[str]:
        if not self.elf.exists():
            raise BoardError(f"QEMU image {self.elf} does not exist: run `make build` (or set PYRANAV_QEMU_ELF)")
        if shutil.which(self.qemu) is None:
            raise BoardError(f"{self.qemu} not found: install qemu-system-arm (`make setup`)")
        self.port = free_port()
        return qemu_argv(self.elf, serial=f"tcp:127.0.0.1:{self.port},server=on,nodelay=on", qemu=self.qemu,
                         icount=self.icount, extra=self.extra_args, usart=self.usart)

    def _note(self, line: str) -> None:
        with self._lock:
            self._lines.append(line)

    def start(self) -> None:
        self.serial_spec = None
        self.banner = ""
        # The port is picked free just before QEMU binds it; if another process wins the race QEMU exits at
        # once ("Address already in use") and we try a fresh port.
        for attempt in range(3):
            try:
                super().start()
                return
            except BoardCrashed as exc:
                if "in use" not in str(exc) or attempt == 2:
                    raise

    def wait_ready(self, deadline: float) -> None:
        sock = None
        while sock is None:
            if self.proc is None or self.proc.poll() is not None:
                time.sleep(0.05)  # let the reader threads collect QEMU's last words
                raise BoardCrashed(f"{self.name}: qemu exited with code {self.exit_code()} before the banner",
                                   self.last_output())
            try:
                sock = socket.create_connection(("127.0.0.1", self.port), timeout=0.2)
            except OSError:
                if time.monotonic() > deadline:
                    raise BoardTimeout(f"{self.name}: qemu serial port {self.port} not listening after "
                                       f"{self.start_timeout} s", self.last_output()) from None
                time.sleep(0.02)
        buf = b""
        banner_deadline = deadline if self.banner_timeout is None else time.monotonic() + self.banner_timeout
        try:
            sock.settimeout(0.1)
            while True:
                start = buf.find(BANNER_PREFIX)
                if start >= 0 and b"\r\n" in buf[start:]:
                    line = buf[start:buf.index(b"\r\n", start)]
                    self.banner = line.decode("ascii", "replace")
                    self._note(f"[serial] {self.banner}")
                    break
                if self.proc is None or self.proc.poll() is not None:
                    raise BoardCrashed(f"{self.name}: qemu exited with code {self.exit_code()} before the banner",
                                       self.last_output())
                if time.monotonic() > banner_deadline:
                    raise BoardTimeout(f"{self.name}: no boot banner on the serial link within "
                                       f"{self.start_timeout} s (got {buf[-80:]!r})", self.last_output())
                try:
                    chunk = sock.recv(4096)
                except socket.timeout:
                    continue
                if not chunk:
                    raise BoardCrashed(f"{self.name}: qemu closed the serial connection before the banner",
                                       self.last_output())
                buf += chunk
            # The core's hello frame follows the banner; give it a moment so it is not cut in half and then
            # hand the port over (QEMU drops output while no client is connected, the firmware is idle now).
            time.sleep(0.05)
            try:
                sock.setblocking(False)
                sock.recv(65536)
            except (BlockingIOError, socket.timeout, OSError):
                pass
        finally:
            sock.close()
        self.serial_spec = parse_serial_spec(f"socket://127.0.0.1:{self.port}")

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d.update(elf=str(self.elf), icount=self.icount, banner=self.banner)
        return d
