"""Board adapters: one interface for the twin process, the QEMU board and real hardware.

A `Board` knows how to bring a unit up, which links it offers and how to tell whether it is still alive. Everything
that waits has a timeout; a board that hangs or dies raises a `BoardError` carrying its last output so the HIL
runner can report it, `reset()` it and go on with the next scenario.

Writing an adapter (e.g. bench/boards/qemu.py):

    class QemuBoard(ProcessBoard):
        kind = "qemu"
        links_offered = ("serial",)
        def command(self) -> list[str]:            # argv of the process
            return ["qemu-system-arm", "-M", "netduinoplus2", ..., "-serial", f"tcp:127.0.0.1:{self.port},server=on"]
        def wait_ready(self, deadline: float) -> None:
            # optional override: default waits for a stdout line "READY" (see ready_line);
            # QEMU instead sets self.serial_spec and waits for the boot banner on the serial link
            self.serial_spec = parse_serial_spec(f"socket://127.0.0.1:{self.port}")
            ...

Interface (all times in seconds):
    kind                 "twin" | "qemu" | "hardware"
    links_offered        tuple of "serial" / "can"
    start()              bring the board up; BoardTimeout after start_timeout; afterwards serial_spec / can_spec
                         describe its links (None when absent)
    stop()               shut down cleanly (SIGTERM, then SIGKILL after stop_timeout); idempotent, never raises
    reset()              stop() + start() (hardware: reopen; a protocol reset is the replay driver's job)
    health()             BoardHealth(alive, exit_code, uptime_s, last_output, restarts)
    check_alive()        raise BoardCrashed (with the last output) if the board has died
    last_output(n)       the last n lines the board printed (stdout+stderr of a process; '' for hardware)
    open_link(kind)      a bench.transport.SerialLink / CanLink to it (kind = "serial" | "can")
    unit_id, name        identification (unit id as in the bench config's hardware map)
    A Board is a context manager: `with TwinBoard(...) as b:` starts and always stops it.
"""

from __future__ import annotations

from common.errors import DeviceError

import abc
import collections
import logging
import os
import signal
import subprocess
import threading
import time
from dataclasses import dataclass
from typing import Any

from bench.transport import CanLink, CanSpec, LinkError, SerialLink, SerialSpec
from protocols.spec import LinkKind

logger = logging.getLogger(__name__)


class BoardError(DeviceError):
    """A board failed; `last_output` holds what it printed last (for the report)."""

    def __init__(self, message: str, last_output: str = ""):
        super().__init__(message)
        self.last_output = last_output

    def __str__(self) -> str:
        base = super().__str__()
        if self.last_output:
            tail = "\n".join("    " + ln for ln in self.last_output.rstrip().splitlines()[-15:])
            return f"{base}\n  last output:\n{tail}"
        return base


class BoardTimeout(BoardError):
    """The board did not answer / come up in time (hung)."""


class BoardCrashed(BoardError):
    """The board process exited or the link went away."""


@dataclass
class BoardHealth:
    alive: bool
    exit_code: int | None
    uptime_s: float
    restarts: int
    last_output: str

    def to_dict(self) -> dict[str, Any]:
        return {"alive": self.alive, "exit_code": self.exit_code, "uptime_s": round(self.uptime_s, 3),
                "restarts": self.restarts, "last_output": self.last_output}


class Board(abc.ABC):
    """Base class; see the module docstring. Adapters implement start, stop and is_alive."""

    kind = "board"
    links_offered: tuple[LinkKind, ...] = ()

    def __init__(self, *, name: str | None = None, unit_id: int = 1, start_timeout: float = 15.0,
                 stop_timeout: float = 5.0):
        self.name = name or self.kind
        self.unit_id = int(unit_id)
        self.start_timeout = start_timeout
        self.stop_timeout = stop_timeout
        self.serial_spec: SerialSpec | None = None
        self.can_spec: CanSpec | None = None
        self.restarts = 0
        self._started_at: float | None = None

    # -- lifecycle --
    @abc.abstractmethod
    def start(self) -> None:
        """Bring the board up (BoardTimeout / BoardCrashed when it does not come up)."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Shut it down; idempotent, never raises."""

    @abc.abstractmethod
    def is_alive(self) -> bool:
        """Whether the board is still running."""

    def exit_code(self) -> int | None:
        return None

    def last_output(self, n: int = 40) -> str:
        return ""

    def reset(self) -> None:
        self.stop()
        self.restarts += 1
        self.start()

    def health(self) -> BoardHealth:
        up = time.monotonic() - self._started_at if self._started_at is not None else 0.0
        return BoardHealth(self.is_alive(), self.exit_code(), up, self.restarts, self.last_output())

    def check_alive(self) -> None:
        if not self.is_alive():
            raise BoardCrashed(f"{self.name}: board is not running (exit code {self.exit_code()})",
                               self.last_output())

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "name": self.name, "unit_id": self.unit_id,
                "serial": self.serial_spec.to_dict() if self.serial_spec else None,
                "can": self.can_spec.to_dict() if self.can_spec else None}

    # -- links --
    def open_link(self, kind: LinkKind, **kwargs: Any) -> SerialLink | CanLink:
        try:
            if kind == "serial":
                if self.serial_spec is None:
                    raise BoardError(f"{self.name}: no serial link (offers {self.links_offered or 'none'})")
                return SerialLink(self.serial_spec, **kwargs)
            if kind == "can":
                if self.can_spec is None:
                    raise BoardError(f"{self.name}: no CAN link (offers {self.links_offered or 'none'})")
                return CanLink(self.can_spec, **kwargs)
        except LinkError as exc:
            raise BoardCrashed(f"{self.name}: {exc}", self.last_output()) from exc
        raise BoardError(f"unknown link kind {kind!r} (expected 'serial' or 'can')")

    def __enter__(self) -> "Board":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def die_with_parent() -> None:
    """SIGTERM this process when its parent dies (PR_SET_PDEATHSIG), so no orphaned board keeps running: called in
    a board's child before exec, and by the HIL suite's worker processes."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class ProcessBoard(Board):
    """A board that is a local process (twin, QEMU). Subclasses give command() and parse announcement lines.

    stdout and stderr are read by a thread into a ring buffer of the last `keep_lines` lines; `on_line(line)` is
    called for each stdout line until the board is ready (use it to pick up announced ports). wait_ready() waits
    for a line equal to `ready_line`.
    """

    ready_line = "READY"
    keep_lines = 200

    def __init__(self, **kwargs: Any):
        super().__init__(**kwargs)
        self.proc: subprocess.Popen[bytes] | None = None
        self._lines: collections.deque[str] = collections.deque(maxlen=self.keep_lines)
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._threads: list[threading.Thread] = []

    @abc.abstractmethod
    def command(self) -> list[str]:
        """argv of the board process."""

    def env(self) -> dict[str, str] | None:
        return None

    def on_line(self, line: str) -> None:
        """Called for every stdout line before READY; parse link announcements here."""

    def _reader(self, stream: Any, tag: str) -> None:
        for raw in iter(stream.readline, b""):
            line = raw.decode("utf-8", "replace").rstrip("\r\n")
            with self._lock:
                self._lines.append(line if tag == "out" else f"[stderr] {line}")
            if tag == "out" and not self._ready.is_set():
                try:
                    self.on_line(line)
                except Exception as exc:  # a garbled announcement must not kill the reader thread
                    with self._lock:
                        self._lines.append(f"[bench] cannot parse line {line!r}: {exc}")
                if line.strip() == self.ready_line:
                    self._ready.set()
        stream.close()

    def start(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            return
        argv = self.command()
        self._ready.clear()
        self._lines.clear()
        try:
            self.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, env=self.env(), start_new_session=True,
                                         preexec_fn=die_with_parent)
        except OSError as exc:
            raise BoardCrashed(f"{self.name}: cannot start {argv[0]}: {exc}") from exc
        self._started_at = time.monotonic()
        logger.info("%s: started pid %d: %s", self.name, self.proc.pid, " ".join(argv))
        self._threads = [threading.Thread(target=self._reader, args=(self.proc.stdout, "out"), daemon=True),
                         threading.Thread(target=self._reader, args=(self.proc.stderr, "err"), daemon=True)]
        for t in self._threads:
            t.start()
        try:
            self.wait_ready(time.monotonic() + self.start_timeout)
        except BoardError:
            self.stop()
            raise
        logger.info("%s: ready after %.2f s", self.name, time.monotonic() - self._started_at)

    def wait_ready(self, deadline: float) -> None:
        while not self._ready.wait(0.05):
            if self.proc is None or self.proc.poll() is not None:
                raise BoardCrashed(f"{self.name}: exited with code {self.exit_code()} before {self.ready_line}",
                                   self.last_output())
            if time.monotonic() > deadline:
                raise BoardTimeout(f"{self.name}: no {self.ready_line} within {self.start_timeout} s",
                                   self.last_output())

    def stop(self) -> None:
        p = self.proc
        if p is None:
            return
        logger.info("%s: stopping pid %d", self.name, p.pid)
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except (ProcessLookupError, PermissionError):
                p.terminate()
            try:
                p.wait(self.stop_timeout)
            except subprocess.TimeoutExpired:
                with self._lock:
                    self._lines.append(f"[bench] no exit {self.stop_timeout} s after SIGTERM: killed")
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(5.0)
        # the board's own session: also end any child it left behind (e.g. a wrapper's frozen child)
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        for t in self._threads:
            t.join(1.0)
        self._threads = []

    def is_alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def exit_code(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def last_output(self, n: int = 40) -> str:
        with self._lock:
            return "\n".join(list(self._lines)[-n:])
