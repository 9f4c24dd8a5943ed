"""`pyranav bench hil`: replay throughput into the twin and per-sample latency (see hil/cli.py).

Lockstep throughput = stream duration / wall time of the replay (from the first sample written to the credit for
the last one), for a four-sensor synthetic walk: 1 kHz over serial (pty), 250 Hz over CAN (socketcand).
Latency (real-time mode, nav_output_divider 1): arrival of a sample's nav_solution minus the time its frame was
written, over every sample.
"""

from __future__ import annotations

import platform
import time
from typing import TYPE_CHECKING, Any, Callable

if TYPE_CHECKING:
    from protocols.spec import LinkKind


TARGET_SERIAL_X = 50.0
TARGET_CAN_X = 5.0


def _stream(seconds: float, rate_hz: float, seed: int):
    from bench import synth
    from bench.replay import prepare_stream
    rec = synth.walk(path="loop170", seed=seed, rate_hz=rate_hz, duration_s=seconds,
                     mag_rate_hz=100.0 if rate_hz % 100 == 0 else 50.0)
    return prepare_stream(rec.head(int(round(seconds * rate_hz))))


def _one(link: LinkKind, stream, *, mode: str, divider: int, log: Callable[[str], None]) -> dict[str, Any]:
    from bench.boards.twin import TwinBoard
    from bench.replay import Session, replay
    board = TwinBoard(serial="pty", can=(link == "can"))
    board.start()
    try:
        sess, ctrl = Session.open_pair(board, link)
        try:
            t0 = time.monotonic()

            def prog(i: int, n: int) -> None:
                if i and i < n:
                    el = time.monotonic() - t0
                    log(f"  {link} {mode}: {i}/{n} samples, {i / max(el, 1e-9):.0f} samples/s")
            res = replay(sess, None, stream=stream, geometry="triad", params={"nav_output_divider": divider},
                         mode=mode, stall_s=15.0, progress=prog, ctrl=ctrl)
        finally:
            sess.close()
            if ctrl is not None:
                ctrl.close()
    finally:
        board.stop()
    st = res.stats()
    st["rate_hz"] = stream.rate_hz
    st["n_sensors"] = stream.n_sensors
    st["nav_output_divider"] = divider
    return st


def run_benchmark(serial_seconds: float = 120.0, can_seconds: float = 60.0, latency_seconds: float = 10.0,
                  log: Callable[[str], None] = print) -> dict[str, Any]:
    out: dict[str, Any] = {"host": platform.node(), "python": platform.python_version(),
                           "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    log(f"bench hil: serial lockstep, 1 kHz x 4 sensors, {serial_seconds:.0f} s stream")
    s = _stream(serial_seconds, 1000.0, 1)
    out["serial_lockstep_1khz"] = _one("serial", s, mode="lockstep", divider=10, log=log)
    log(f"  -> {out['serial_lockstep_1khz']['samples_per_s']:.0f} samples/s, "
        f"{out['serial_lockstep_1khz']['x_realtime']:.1f}x real time (target >= {TARGET_SERIAL_X:g}x)")
    log(f"bench hil: CAN lockstep (socketcand), 250 Hz x 4 sensors, {can_seconds:.0f} s stream")
    c = _stream(can_seconds, 250.0, 2)
    out["can_lockstep_250hz"] = _one("can", c, mode="lockstep", divider=10, log=log)
    log(f"  -> {out['can_lockstep_250hz']['samples_per_s']:.0f} samples/s, "
        f"{out['can_lockstep_250hz']['x_realtime']:.1f}x real time (target >= {TARGET_CAN_X:g}x)")
    latency_runs: tuple[tuple[LinkKind, float], ...] = (("serial", 1000.0), ("can", 250.0))
    for link, rate in latency_runs:
        log(f"bench hil: {link} real-time latency, {rate:.0f} Hz, {latency_seconds:.0f} s, every sample answered")
        r = _stream(latency_seconds, rate, 3)
        key = f"{link}_realtime_latency_{int(rate)}hz"
        out[key] = _one(link, r, mode="realtime", divider=1, log=log)
        lat = out[key].get("latency_ms", {})
        log(f"  -> latency mean {lat.get('mean', float('nan')):.3f} ms, p95 {lat.get('p95', float('nan')):.3f} ms, "
            f"max {lat.get('max', float('nan')):.3f} ms")
    out["targets"] = {"serial_x_realtime": TARGET_SERIAL_X, "can_x_realtime": TARGET_CAN_X}
    out["ok"] = bool(out["serial_lockstep_1khz"]["x_realtime"] >= TARGET_SERIAL_X
                     and out["can_lockstep_250hz"]["x_realtime"] >= TARGET_CAN_X)
    return out
