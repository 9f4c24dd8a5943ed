"""The per-host agent of a worker host: the twin and QEMU boards its labgrid exporter config describes, plus the
exporter itself.

    pyranav farm worker farm/examples/exporter-worker.yaml --coordinator HOST:PORT [--name worker-a]

The exporter config is labgrid's own file (rendered by labgrid's ResourceConfig exactly as labgrid-exporter
renders it: Jinja2 with `env`, `hostname`, `name`, `isolated`). Every group named `twin-*` or `qemu-*` is a board
this agent runs:
    twin-N   resource `serial` (NetworkSerialPort, protocol raw, host 127.0.0.1) -> build/twin/pyranav-twin
             --serial tcp:PORT; optional resource `can` (NetworkService) -> the twin's socketcand server on PORT
    qemu-N   resource `serial` (NetworkSerialPort, protocol raw) -> qemu-system-arm netduinoplus2 with the image,
             USART1 on tcp:127.0.0.1:PORT,server=on (boot banner read, then it waits for clients)
Other groups (a bench host's USB serial ports, debuggers, socketcand for a real CAN adapter) are labgrid's to
export. Boards listen on loopback; clients on other hosts reach them through labgrid's SSH proxy (run the worker
with --isolated, or set LG_PROXY on the client).

The agent starts the boards, then `labgrid-exporter` (with PR_SET_PDEATHSIG, so it dies with the agent), and
supervises: a board that dies is restarted (its place stays); the exporter exiting with 100 (labgrid asks to be
re-executed after losing the coordinator) is restarted; the exporter exiting otherwise, or SIGTERM / SIGINT, stops
every board and ends the agent, so a host without its exporter offers nothing half-alive and leaves no process
behind. Lines it prints (for scripts): `BOARD GROUP KIND PID PORT[,CANPORT]`, `EXPORTER PID`, `READY`.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from bench.boards.base import BoardError, die_with_parent
from bench.boards.qemu import QemuBoard, qemu_argv
from bench.boards.twin import TwinBoard
from common.errors import UserError

BOARD_GROUP = re.compile(r"^(twin|qemu)-[A-Za-z0-9_.-]+$")
LOOPBACK = ("127.0.0.1", "localhost", "::1")
EXPORTER_REEXEC = 100    # labgrid-exporter's exit code asking to be started again


class WorkerConfigError(UserError):
    """The exporter config cannot describe a board this agent can run (names the file and group)."""


@dataclass
class BoardGroup:
    group: str
    kind: str                 # twin | qemu
    port: int
    can_port: int | None = None


def render_exporter_config(path: str | Path, *, name: str, hostname: str, isolated: bool = False) -> dict[str, Any]:
    """The exporter config as labgrid-exporter sees it (labgrid's ResourceConfig, same template variables)."""
    from labgrid.remote.config import ResourceConfig
    p = Path(path)
    if not p.is_file():
        raise WorkerConfigError(f"{p}: exporter config not found")
    env = {"env": os.environ, "isolated": isolated, "hostname": hostname, "name": name}
    try:
        with contextlib.redirect_stdout(io.StringIO()):   # ResourceConfig pprints what it rendered
            data = ResourceConfig(str(p.resolve()), env).data
    except Exception as exc:
        raise WorkerConfigError(f"{p}: cannot render the exporter config: {type(exc).__name__}: {exc}") from None
    if not isinstance(data, dict):
        raise WorkerConfigError(f"{p}: expected a mapping of groups")
    return data


def board_groups(data: dict[str, Any], where: str = "exporter config") -> list[BoardGroup]:
    out = []
    for group, resources in data.items():
        group = str(group)
        m = BOARD_GROUP.match(group)
        if not m or not isinstance(resources, dict):
            continue
        kind = m.group(1)
        ser = resources.get("serial")
        if not isinstance(ser, dict) or ser.get("cls", "serial") != "NetworkSerialPort":
            raise WorkerConfigError(f"{where}: group {group}: a {kind} board needs a resource 'serial' with "
                                    "cls: NetworkSerialPort")
        if str(ser.get("host")) not in LOOPBACK:
            raise WorkerConfigError(f"{where}: group {group}: serial host {ser.get('host')!r}: the boards of this "
                                    "agent listen on loopback (127.0.0.1); remote clients use labgrid's SSH proxy")
        if str(ser.get("protocol", "rfc2217")) != "raw":
            raise WorkerConfigError(f"{where}: group {group}: serial protocol must be 'raw' (a twin or QEMU serial "
                                    "is a plain TCP socket, not RFC 2217)")
        port = _port(ser.get("port"), f"{where}: group {group}: serial port")
        can = resources.get("can")
        can_port = None
        if can is not None:
            if kind == "qemu":
                raise WorkerConfigError(f"{where}: group {group}: QEMU's emulated STM32 has no CAN (remove 'can')")
            if not isinstance(can, dict) or can.get("cls") != "NetworkService":
                raise WorkerConfigError(f"{where}: group {group}: 'can' must be a NetworkService (socketcand)")
            if str(can.get("address")) not in LOOPBACK:
                raise WorkerConfigError(f"{where}: group {group}: can address must be 127.0.0.1")
            can_port = _port(can.get("port"), f"{where}: group {group}: can port")
        out.append(BoardGroup(group, kind, port, can_port))
    ports = [p for g in out for p in (g.port, g.can_port) if p]
    dup = sorted({p for p in ports if ports.count(p) > 1})
    if dup:
        raise WorkerConfigError(f"{where}: port(s) {', '.join(map(str, dup))} used by more than one board")
    return out


def _port(v: Any, where: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 0 < v < 65536:
        raise WorkerConfigError(f"{where}: {v!r} is not a TCP port number")
    return v


class PlaceTwin(TwinBoard):
    """The twin on the fixed TCP ports of its place."""

    def __init__(self, *, port: int, can_port: int | None = None, **kwargs: Any):
        super().__init__(serial="tcp", can=can_port is not None, **kwargs)
        self.port, self.can_port = port, can_port

    def command(self) -> list[str]:
        argv = super().command()
        argv[argv.index("--serial") + 1] = f"tcp:{self.port}"
        if self.can_port is not None:
            argv[argv.index("--can") + 1] = f"tcp:{self.can_port}"
        return argv


class PlaceQemu(QemuBoard):
    """QEMU's STM32F4 with USART1 on the fixed TCP port of its place."""

    def __init__(self, *, port: int, **kwargs: Any):
        super().__init__(**kwargs)
        self.fixed_port = port

    def command(self) -> list[str]:
        super().command()    # checks the image and the QEMU binary
        self.port = self.fixed_port
        return qemu_argv(self.elf, serial=f"tcp:127.0.0.1:{self.port},server=on,nodelay=on", qemu=self.qemu,
                         icount=self.icount, extra=self.extra_args, usart=self.usart)


def _exporter_bin() -> str:
    local = Path(sys.executable).parent / "labgrid-exporter"
    found = str(local) if local.exists() else shutil.which("labgrid-exporter")
    if not found:
        raise UserError("labgrid-exporter not found: install labgrid (`make setup`)")
    return found


class Worker:
    def __init__(self, config: str | Path, coordinator: str, *, name: str | None = None,
                 hostname: str | None = None, isolated: bool = False, twin: str | None = None,
                 qemu_elf: str | None = None, out: Callable[[str], None] | None = None):
        self.config = Path(config)
        self.coordinator = coordinator
        self.name = name or socket.gethostname()
        self.hostname = hostname or socket.gethostname()
        self.isolated = isolated
        self.twin, self.qemu_elf = twin, qemu_elf
        self.out = out or (lambda s: print(s, flush=True))
        self.groups = board_groups(render_exporter_config(self.config, name=self.name, hostname=self.hostname,
                                                          isolated=isolated), str(self.config))
        self.boards: dict[str, Any] = {}
        self.exporter: subprocess.Popen[bytes] | None = None
        self._stop = threading.Event()
        self._ready = threading.Event()

    def _make(self, g: BoardGroup) -> Any:
        if g.kind == "twin":
            return PlaceTwin(port=g.port, can_port=g.can_port, binary=self.twin, name=f"{self.name}/{g.group}")
        return PlaceQemu(port=g.port, elf=self.qemu_elf, name=f"{self.name}/{g.group}")

    def _start_board(self, g: BoardGroup) -> None:
        b = self.boards.get(g.group) or self._make(g)
        self.boards[g.group] = b
        b.start()
        ports = f"{g.port}" + (f",{g.can_port}" if g.can_port else "")
        self.out(f"BOARD {g.group} {g.kind} {b.proc.pid if b.proc else 0} {ports}")

    def _start_exporter(self) -> None:
        argv = [_exporter_bin(), "-c", self.coordinator, "-n", self.name, "--hostname", self.hostname]
        if self.isolated:
            argv.append("--isolated")
        argv.append(str(self.config.resolve()))
        self._ready.clear()
        self.exporter = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                         stderr=subprocess.STDOUT, start_new_session=True,
                                         preexec_fn=die_with_parent)
        self.out(f"EXPORTER {self.exporter.pid}")
        threading.Thread(target=self._pump, args=(self.exporter,), daemon=True).start()

    def _pump(self, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdout is not None
        for raw in iter(proc.stdout.readline, b""):
            line = raw.decode("utf-8", "replace").rstrip()
            if "Exporter ready" in line:
                self._ready.set()
            if line.startswith(("ERROR", "WARNING", "Traceback", "Exporter ready")):
                self.out(f"[exporter] {line}")

    def _stop_exporter(self) -> None:
        p = self.exporter
        if p is None:
            return
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(5.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5.0)

    def stop(self) -> None:
        self._stop_exporter()
        for b in self.boards.values():
            b.stop()

    def run(self) -> int:
        def on_signal(signum: int, frame: Any) -> None:
            self._stop.set()
        old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
        try:
            try:
                for g in self.groups:
                    self._start_board(g)
            except BoardError as exc:
                self.out(f"worker {self.name}: cannot start a board: {exc}")
                return 1
            self._start_exporter()
            announced = False
            while not self._stop.is_set():
                if not announced and self._ready.is_set():
                    self.out("READY")
                    announced = True
                assert self.exporter is not None
                rc = self.exporter.poll()
                if rc is not None:
                    if rc == EXPORTER_REEXEC:
                        self.out("exporter lost the coordinator (exit 100): restarting it")
                        self._start_exporter()
                        announced = False
                        continue
                    self.out(f"worker {self.name}: labgrid-exporter exited with code {rc}: stopping the boards")
                    return 1
                for g in self.groups:
                    b = self.boards[g.group]
                    if not b.is_alive():
                        self.out(f"board {g.group} exited with code {b.exit_code()}: restarting it\n"
                                 + "\n".join("    " + ln for ln in b.last_output(10).splitlines()))
                        try:
                            b.stop()
                            self._start_board(g)
                        except BoardError as exc:
                            self.out(f"board {g.group}: restart failed: {exc}")
                self._stop.wait(0.5)
            self.out(f"worker {self.name}: stopping")
            return 0
        finally:
            self.stop()
            for s, h in old.items():
                signal.signal(s, h)
