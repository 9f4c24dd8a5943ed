"""A whole labgrid farm on this machine's loopback: a real labgrid-coordinator and one `pyranav farm worker` agent
(boards + a real labgrid-exporter) per worker name, with the places of the farm file. The same steps as
docs/farm.md, with free ports; used by tests/test_farm.py and `pyranav bench farm`.

    with LocalFarm(tmp, workers={"worker-a": {"twins": 1, "qemus": 1}, "worker-b": {"twins": 1}}) as farm:
        farm.address                      # "127.0.0.1:PORT" for --labgrid
        farm.kill_exporter("worker-b")    # SIGKILL that host's labgrid-exporter (its agent then stops its boards)
        farm.pids()                       # every process it started (coordinator, agents, exporters, boards)
"""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

from bench.boards.base import die_with_parent

REPO = Path(__file__).resolve().parents[2]
EXAMPLES = REPO / "farm" / "examples"
EXPORTER_CONFIG = EXAMPLES / "exporter-worker.yaml"
FARM_FILE = EXAMPLES / "farm.yaml"
QEMU_PORT_OFFSET = 100      # exporter-worker.yaml: qemu-j serial = base + 100 + (j - 1)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _bindable(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


def free_base(twins: int, qemus: int, rng: random.Random, taken: set[int]) -> int:
    """A port base for exporter-worker.yaml's layout whose ports are all free (below the ephemeral range)."""
    for _ in range(200):
        base = rng.randrange(20000, 32000, 2)
        ports = [base + i for i in range(2 * twins)] + [base + QEMU_PORT_OFFSET + j for j in range(qemus)]
        if not taken.intersection(ports) and all(_bindable(p) for p in ports):
            taken.update(ports)
            return base
    raise RuntimeError("no free block of TCP ports for the worker boards")


def _bin(name: str) -> str:
    local = Path(sys.executable).parent / name
    return str(local) if local.exists() else name


class _Proc:
    """A child process whose output is kept (last lines) and scanned for announcements."""

    def __init__(self, argv: list[str], *, cwd: Path, env: dict[str, str] | None, log: Path):
        self.argv = argv
        self.log_path = log
        self.lines: list[str] = []
        self.cond = threading.Condition()
        self.proc = subprocess.Popen(argv, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, start_new_session=True, preexec_fn=die_with_parent)
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        with open(self.log_path, "a", encoding="utf-8") as f:
            for raw in iter(self.proc.stdout.readline, b""):
                line = raw.decode("utf-8", "replace").rstrip()
                f.write(line + "\n")
                f.flush()
                with self.cond:
                    self.lines.append(line)
                    del self.lines[:-2000]
                    self.cond.notify_all()
        with self.cond:
            self.cond.notify_all()

    def wait_line(self, pred: Callable[[str], bool], timeout: float) -> str:
        deadline = time.monotonic() + timeout
        seen = 0
        with self.cond:
            while True:
                for ln in self.lines[seen:]:
                    if pred(ln):
                        return ln
                seen = len(self.lines)
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._t.is_alive()):
                    tail = "\n".join(self.lines[-30:])
                    raise RuntimeError(f"{self.argv[:4]}: expected line not seen (exit {self.proc.poll()}); "
                                       f"last output:\n{tail}")
                self.cond.wait(min(left, 0.5))

    def stop(self, timeout: float = 10.0) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                pass
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            self.proc.wait(5.0)
        except subprocess.TimeoutExpired:
            pass


class LocalFarm:
    def __init__(self, workdir: str | Path, workers: dict[str, dict[str, int]], *, farm_file: Path = FARM_FILE,
                 exporter_config: Path = EXPORTER_CONFIG, seed: int = 0, log: Callable[[str], None] = print):
        self.workdir = Path(workdir)
        self.workers_spec = workers
        self.farm_file = Path(farm_file)
        self.exporter_config = Path(exporter_config)
        self.rng = random.Random(seed * 7919 + os.getpid())
        self.log = log
        self.coordinator: _Proc | None = None
        self.workers: dict[str, _Proc] = {}
        self.exporter_pid: dict[str, int] = {}
        self.board_pids: dict[str, dict[str, int]] = {}
        self.address = ""
        self.places: list[dict[str, Any]] = []

    def __enter__(self) -> "LocalFarm":
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self, ready_timeout: float = 120.0) -> None:
        from bench.boards.hardware import load_places
        from bench.farm.client import FarmClient
        self.workdir.mkdir(parents=True, exist_ok=True)
        port = free_port()
        self.address = f"127.0.0.1:{port}"
        cdir = self.workdir / "coordinator"      # it keeps places.yaml in its working directory
        cdir.mkdir(exist_ok=True)
        self.coordinator = _Proc([_bin("labgrid-coordinator"), "-l", self.address], cwd=cdir, env=None,
                                 log=self.workdir / "coordinator.log")
        deadline = time.monotonic() + 60.0
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
                break
            except OSError:
                if time.monotonic() > deadline or self.coordinator.proc.poll() is not None:
                    raise RuntimeError(f"labgrid-coordinator did not listen on {self.address}: "
                                       + "\n".join(self.coordinator.lines[-20:]))
                time.sleep(0.1)
        taken: set[int] = set()
        for name, spec in self.workers_spec.items():
            twins, qemus = int(spec.get("twins", 1)), int(spec.get("qemus", 0))
            base = free_base(twins, qemus, self.rng, taken)
            env = {**os.environ, "PYRANAV_FARM_PORT_BASE": str(base), "PYRANAV_FARM_TWINS": str(twins),
                   "PYRANAV_FARM_QEMUS": str(qemus)}
            argv = [sys.executable, "-m", "pyranav", "farm", "worker", str(self.exporter_config), "--coordinator",
                    self.address, "--name", name, "--hostname", "127.0.0.1"]
            self.workers[name] = _Proc(argv, cwd=REPO, env=env, log=self.workdir / f"{name}.log")
        for name, w in self.workers.items():
            w.wait_line(lambda ln: ln == "READY", ready_timeout)
            with w.cond:
                lines = list(w.lines)
            self.exporter_pid[name] = int(next(ln.split()[1] for ln in reversed(lines) if ln.startswith("EXPORTER ")))
            self.board_pids[name] = {ln.split()[1]: int(ln.split()[3]) for ln in lines if ln.startswith("BOARD ")}
        self.places = load_places(self.farm_file)
        with FarmClient(self.address) as fc:
            for p in self.places:
                fc.ensure_place(p["name"], p["match"], p["tags"], p["comment"])
            expected = [f"{w}-{g}" for w, groups in self.board_pids.items() for g in groups]
            deadline = time.monotonic() + 60.0
            while True:
                missing = {pl: fc.ready(pl) for pl in expected}
                missing = {k: v for k, v in missing.items() if v is not None}
                if not missing:
                    break
                if time.monotonic() > deadline:
                    raise RuntimeError(f"farm places not ready: {missing}")
                time.sleep(0.2)

    def kill_exporter(self, name: str) -> int:
        pid = self.exporter_pid[name]
        os.kill(pid, signal.SIGKILL)
        return pid

    def pids(self) -> list[int]:
        out = [p.proc.pid for p in [self.coordinator, *self.workers.values()] if p is not None]
        for w in self.workers.values():    # every exporter and board it ever started (restarts included)
            with w.cond:
                out += [int(ln.split()[1]) for ln in w.lines if ln.startswith("EXPORTER ")]
                out += [int(ln.split()[3]) for ln in w.lines if ln.startswith("BOARD ")]
        return sorted(set(out))

    def stop(self) -> None:
        for w in self.workers.values():
            w.stop()
        if self.coordinator is not None:
            self.coordinator.stop()
