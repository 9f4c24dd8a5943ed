"""The bench's half of a simulated unit on the twin: power-on with the unit's chips, and players that stream a motion
through the unit's physics into the twin's register fakes.

    sim = SimUnit(unit, "127.0.0.1", port)       # the twin's `SIM tcp ...` endpoint (TwinBoard(unit=...) does this)
    sim.power_on()                               # chips (identity, fuse ROM, boot faults), power cycle, barrier
    p = sim.player(WalkMotion(spec), session=3)  # fresh noise per session, the unit's timed faults
    p.prime(); ...; p.play(); sim.barrier()      # or p.start_feeder(limit) to stay a little ahead of a consumer

Lockstep (the default): the twin's clock follows the samples, so a session is deterministic and runs as fast as the
host drains the twin's output. Realtime: the twin plays the samples at their pace (bench live on a LIVE board).
"""

from __future__ import annotations

import threading
import time
from typing import Callable

import numpy as np

from bench.unit.channel import DRDY_MODES, SimChannel, SimChannelError
from bench.unit.physics import Physics
from bench.unit.spec import WHO_AM_I_9250, Unit


class SimUnit:
    def __init__(self, unit: Unit, host: str, port: int, *, lockstep: bool = True):
        self.unit = unit
        self.ch = SimChannel(host, port)
        self.lockstep = lockstep
        self.sessions = 0

    def power_on(self) -> dict:
        """The unit's chips (present, WHO_AM_I, AK8963 fuse ROM) and a power cycle: the driver's bring-up runs and
        the core restarts. Returns the twin's statistics after it (a barrier)."""
        self.ch.clock(self.lockstep)
        who = {f["sensor"]: f["value"] for f in self.unit.boot_faults()}
        for i in range(4):
            present = i < self.unit.n
            asa = tuple(int(a) for a in self.unit.asa[i]) if present else (128, 128, 128)
            self.ch.chip(i, present=present, who_am_i=who.get(i, WHO_AM_I_9250), asa=asa)
        self.ch.power()
        return self.ch.query()

    def set_clock(self, lockstep: bool) -> None:
        self.lockstep = lockstep
        self.ch.clock(lockstep)

    def barrier(self, idle=None, timeout: float | None = None) -> dict:
        """Every sample sent has been played (lockstep): the twin's statistics. idle(): see SimChannel.query (give
        the session's poll when the board streams outputs)."""
        return self.ch.query(0, idle=idle, timeout=timeout)

    def register_log(self, chip: int) -> list[tuple[int, int, int]]:
        """The register writes the driver made to a chip since power-on: (register, value, unit time us)."""
        return self.ch.query(1 + int(chip))["writes"]

    def player(self, motion, session: int | None = None) -> "Player":
        self.sessions += 1
        return Player(self, motion, self.sessions if session is None else int(session))

    def close(self) -> None:
        self.ch.close()


class Player:
    """Streams one motion: physics per chunk, the unit's timed faults (FAULT messages before their sample)."""

    CHUNK = 1000       # samples per chunk: the physics costs ~1 ms per chunk plus ~10 us per sample

    def __init__(self, sim: SimUnit, motion, session: int):
        self.sim = sim
        self.motion = motion
        self.phys = Physics(sim.unit, session)
        self.phys_session = session
        self.k = 0
        self.lock = threading.Lock()      # the motion (an operator may turn it) and the stream position
        self.truth: list = []             # walk chunks' (t, p, v, q)
        rate = self.phys.rate
        ev = []
        for f in sim.unit.timed_faults():
            on = DRDY_MODES[f["mode"]] if f["kind"] == "drdy" else 1
            ev.append((int(round(f["at_s"] * rate)), f["sensor"], f["kind"], on))
            if f.get("end_s") is not None:
                ev.append((int(round(f["end_s"] * rate)), f["sensor"], f["kind"], 0))
        self.events = sorted(ev)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.error: BaseException | None = None

    def _faults_due(self) -> int:
        """Send the faults due at this sample; the number of samples until the next one."""
        while self.events and self.events[0][0] <= self.k:
            _, s, kind, v = self.events.pop(0)
            self.sim.ch.fault(s, kind, v)
        return self.events[0][0] - self.k if self.events else 1 << 30

    def send(self, n: int) -> int:
        """Generate and send up to n samples; returns how many (0 when the motion is over)."""
        with self.lock:
            if getattr(self.motion, "done", False):
                return 0
            n = min(int(n), self._faults_due())
            ch = self.motion.chunk(n)
            acc, gyr, temp, mag, mv = self.phys.registers(ch)
            if ch.p is not None:
                self.truth.append((ch.t, ch.p, ch.v, ch.q))
            self.sim.ch.samples(acc, gyr, temp, mag, mv, dt_us=int(round(1e6 / self.phys.rate)))
            self.k += len(ch)
            return len(ch)

    def prime(self) -> None:
        """The first sample: the chips' registers hold the unit's real state before LIVE mode reads them."""
        self.send(1)

    def play(self, n: int | None = None, progress: Callable[[int, int], None] | None = None) -> int:
        """Stream the motion to its end (or n more samples); blocks while the twin applies backpressure."""
        total = n if n is not None else getattr(self.motion, "n", None)
        end = None if n is None else self.k + n
        while end is None or self.k < end:
            got = self.send(self.CHUNK if end is None else min(self.CHUNK, end - self.k))
            if not got:
                break
            if progress and total and self.k % 10000 < self.CHUNK:
                progress(self.k, total)
        return self.k

    def start_feeder(self, limit: Callable[[], int]) -> None:
        """A thread that keeps the stream at `limit()` samples (a consumer's position plus its lead)."""
        def run() -> None:
            try:
                while not self._stop.is_set():
                    lim = int(limit())
                    if self.k < lim:
                        if not self.send(min(self.CHUNK, lim - self.k)):
                            return
                    else:
                        time.sleep(0.002)
            except BaseException as exc:     # reported by check() / stop() in the caller's thread
                self.error = exc
        self._thread = threading.Thread(target=run, name="simunit-feeder", daemon=True)
        self._thread.start()

    def check(self) -> None:
        if self.error is not None:
            err, self.error = self.error, None
            if isinstance(err, SimChannelError):
                raise err
            raise SimChannelError(f"simulated unit feeder failed: {type(err).__name__}: {err}") from err

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        self.check()

    def truth_arrays(self) -> dict[str, np.ndarray] | None:
        """The walk truth streamed so far: t (s from the motion start), p, v, q."""
        if not self.truth:
            return None
        t, p, v, q = (np.concatenate(x) for x in zip(*self.truth))
        return {"t": t, "p": p, "v": v, "q": q}
