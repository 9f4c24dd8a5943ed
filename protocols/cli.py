"""`pyranav protocol ...` subcommands (see pyranav/cli.py):

  generate   regenerate the C codecs, parameter table, DBC and C golden-vector include from the YAML
  check      fail (exit 1) when a generated file is stale or a golden vector no longer decodes as recorded
  vectors    rebuild protocols/golden/vectors.json from the codec (--write), or show what would change
  decode     decode a raw serial byte log (FILE or --port URL) or a CAN log (--can FILE, any python-can format)
  budget     print the serial / CAN link budget computed from the definition
  list       list messages (id, payload bytes, wire bytes, fields)
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, TypeVar

import argparse
import json
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from common.errors import UsageError
from common.files import write_json

if TYPE_CHECKING:
    from protocols.serial import Frame, FrameError

_T = TypeVar("_T")

def _write_json(path: str, obj: Any) -> None:
    write_json(path, obj, indent=1)


def _rel(p: Path) -> str:
    from protocols import codegen
    try:
        return str(p.relative_to(codegen.ROOT))
    except ValueError:
        return str(p)


def cmd_generate(args: argparse.Namespace) -> int:
    from protocols import codegen, golden
    if args.vectors and golden.write():
        print(f"wrote {_rel(golden.VECTORS)}")
    written = codegen.write()
    for p in written:
        print(f"wrote {_rel(p)}")
    if not written:
        print("generated files are up to date")
    return 0


def stale_report() -> list[str]:
    """Human-readable staleness problems (empty = all fresh)."""
    from protocols import codegen, golden
    from protocols import serial
    problems = [f"{_rel(p)} is stale: run `pyranav protocol generate`" for p in codegen.stale()]
    if not golden.VECTORS.exists():
        problems.append(f"{_rel(golden.VECTORS)} missing: run `pyranav protocol vectors --write`")
        return problems
    # The committed vectors are golden: they must still decode as recorded (the full two-way check is in
    # tests/test_protocol_golden.py). Rebuilding them is not compared here: numpy's random streams may differ
    # between versions; `pyranav protocol vectors` does that comparison on demand.
    for v in golden.load()["serial"]:
        item = serial.decode_one(bytes.fromhex(v["frame"])[:-1])
        if not isinstance(item, serial.Frame) or item.name != v["name"] or \
                serial.pack_payload(item.name, **item.fields).hex() != v["payload"]:
            problems.append(f"{_rel(golden.VECTORS)}: vector {v['name']} ({v['desc']}) no longer decodes as "
                            "recorded: the codec changed; if intended run `pyranav protocol generate --vectors`")
    return problems


def cmd_check(args: argparse.Namespace) -> int:
    try:
        problems = stale_report()
    except Exception as exc:   # a broken definition is a check failure with its message, not a traceback
        print(f"pyranav protocol check: definition error: {exc}", file=sys.stderr)
        return 1
    for p in problems:
        print(f"pyranav protocol check: {p}", file=sys.stderr)
    if problems:
        return 1
    print("protocol: generated C, DBC, parameter table and golden vectors match the definition")
    return 0


def cmd_vectors(args: argparse.Namespace) -> int:
    from protocols import golden
    if args.write:
        print(f"{'wrote' if golden.write() else 'unchanged'} {_rel(golden.VECTORS)}")
        return 0
    v = golden.build()
    same = golden.VECTORS.exists() and golden.dumps(v) == golden.VECTORS.read_text()
    print(f"{len(v['serial'])} serial, {len(v['serial_malformed'])} malformed, {len(v['can'])} CAN, "
          f"{len(v['can_malformed'])} CAN malformed, {len(v['calib'])} calib vectors; "
          f"{'matches' if same else 'DIFFERS from'} {_rel(golden.VECTORS)}")
    return 0 if same else 1


def _fmt_fields(fields: dict[str, Any]) -> str:
    import numpy as np
    parts = []
    for k, v in fields.items():
        if isinstance(v, np.ndarray):
            v = np.array2string(v.reshape(-1), separator=",", max_line_width=10**6, precision=6)
        parts.append(f"{k}={v}")
    return " ".join(parts)


def _emit(items: Iterable[Frame | FrameError], args: argparse.Namespace, out: list[Any],
          counts: dict[str, Any]) -> None:
    from protocols.serial import Frame
    for it in items:
        if isinstance(it, Frame):
            counts["frames"] += 1
            counts.setdefault("by_name", {})[it.name] = counts.get("by_name", {}).get(it.name, 0) + 1
            if args.only and it.name not in args.only:
                continue
            if not args.quiet:
                print(f"{it.seq:10d} {it.t_us:12d} {it.name:14s} {_fmt_fields(it.fields)}")
                if args.hex and not args.can:   # a valid frame re-encodes to exactly the bytes received
                    from protocols import serial
                    print(f"{'':24s} {serial.encode(it.name, it.seq, it.t_us, **it.fields).hex(' ')}")
            if args.json:
                out.append({"name": it.name, "type_id": it.type_id, "seq": it.seq, "t_us": it.t_us,
                            "fields": it.fields})
        else:
            counts["errors"] += 1
            counts.setdefault("by_error", {})[it.name] = counts.get("by_error", {}).get(it.name, 0) + 1
            if not args.quiet:
                raw = f" raw={it.raw[:32].hex()}{'...' if len(it.raw) > 32 else ''}" if args.hex and it.raw else ""
                print(f"{'ERROR':>10s} {it.code:12d} {it.name:14s} {it.detail}{raw}")
            if args.json:
                out.append({"error": it.code, "name": it.name, "detail": it.detail})


def _input_file(name: str, what: str) -> Path:
    """An existing regular file (or a device / FIFO to read from), else a UsageError that says what was expected."""
    path = Path(name)
    if not path.exists():
        raise UsageError(f"{path}: no such file; expected a {what}")
    if path.is_dir():
        raise UsageError(f"{path}: is a directory; expected a {what} file")
    return path


def cmd_decode(args: argparse.Namespace) -> int:
    from protocols import serial, spec
    for opt, val, ok in (("--baud", args.baud, args.baud > 0), ("--duration", args.duration, args.duration >= 0),
                         ("--count", args.count, args.count >= 0)):
        if not ok:
            raise UsageError(f"{opt} {val}: expected a {'positive' if opt == '--baud' else 'non-negative'} number")
    if sum(x is not None for x in (args.file, args.port, args.can)) > 1:
        raise UsageError("give one input: a FILE, --port URL or --can FILE")
    bad = [n for n in (args.only or []) if n not in spec.MESSAGES]
    if bad:
        raise UsageError(f"--only: unknown message(s) {bad}; known: {', '.join(spec.MESSAGES)}")
    out: list[Any] = []
    counts = {"frames": 0, "errors": 0}
    if args.can:
        import can
        from protocols import can as pcan
        path = _input_file(args.can, "CAN log")
        asm = pcan.FrameAssembler()
        try:
            reader = can.LogReader(str(path))
        except ValueError as exc:
            raise UsageError(f"{path}: {exc} (use a python-can log format: .asc .blf .csv .log .trc)") from None
        try:
            for msg in reader:
                _emit(asm.feed(msg), args, out, counts)
        except (ValueError, KeyError, IndexError, EOFError) as exc:   # python-can readers' parse errors
            raise UsageError(f"{path}: not a readable {path.suffix or 'CAN'} log after {counts['frames']} frames "
                             f"({type(exc).__name__}: {exc}); use a python-can log format: .asc .blf .csv .log "
                             ".trc") from None
    elif args.port:
        import serial as pyserial
        dec = serial.Decoder()
        try:
            port = pyserial.serial_for_url(args.port, baudrate=args.baud, timeout=0.1)
        except (pyserial.SerialException, ValueError) as exc:
            raise UsageError(f"cannot open {args.port}: {exc}") from None
        print(f"decode: listening on {args.port}", file=sys.stderr, flush=True)
        t_end = time.monotonic() + args.duration if args.duration else None
        try:
            while t_end is None or time.monotonic() < t_end:
                data = port.read(4096)
                if data:
                    _emit(dec.feed(data), args, out, counts)
                if args.count and counts["frames"] >= args.count:
                    break
        except KeyboardInterrupt:
            pass
        finally:
            port.close()
    else:
        if not args.file:
            raise UsageError("give a FILE, --port URL or --can FILE")
        path = _input_file(args.file, "raw serial byte log")
        dec = serial.Decoder()
        with open(path, "rb") as fh:
            while chunk := fh.read(1 << 16):
                _emit(dec.feed(chunk), args, out, counts)
    print(f"decoded {counts['frames']} frames, {counts['errors']} errors"
          + (f" {counts['by_error']}" if counts.get("by_error") else ""), file=sys.stderr)
    if args.json:
        _write_json(args.json, {"counts": counts, "items": out})
    return 0 if counts["errors"] == 0 or args.allow_errors else 1


def cmd_budget(args: argparse.Namespace) -> int:
    from protocols import budget
    b = budget.compute()
    print(budget.table(b), end="")
    if args.json:
        _write_json(args.json, b)
    return 0


def cmd_list(args: argparse.Namespace) -> int:
    from protocols import canmap, serial, spec
    for m in spec.MESSAGES.values():
        link = "serial+CAN" if (m.name in canmap.GROUP_BY_MESSAGE or m.type_id in canmap.TUNNEL_BY_TYPE) else "serial"
        fields = ", ".join(f"{f.name}:{f.type}{list(f.shape) if f.shape else ''}" for f in m.fields) or "-"
        print(f"0x{m.type_id:02X} {m.name:14s} payload {m.payload_len:3d} B, wire {serial.frame_bytes(m.name):3d} B "
              f"[{link}]  {fields}")
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("protocol", help="wire protocol: generate/check codecs, decode logs, link budget",
                       description="The wire protocol defined once in protocols/messages.yaml and params.yaml.")
    ps = p.add_subparsers(dest="protocol_command", metavar="ACTION")

    def usage(_args: argparse.Namespace) -> int:   # `pyranav protocol` with no action: help, exit 2
        p.print_help()
        return 2
    p.set_defaults(func=usage)

    g = ps.add_parser("generate", help="regenerate C codecs, params table, DBC, C vector include",
                      description="Write firmware/core/proto_gen.*, proto_can_gen.*, params_gen.*, "
                                  "protocols/pyranav.dbc and firmware/tests/proto_vectors.h from the YAML "
                                  "(only files whose content changes are written).")
    g.add_argument("--vectors", action="store_true",
                   help="also rebuild protocols/golden/vectors.json from the codec (after an intended change)")
    g.set_defaults(func=cmd_generate)

    c = ps.add_parser("check", help="exit 1 when a generated file is stale or a golden vector broke",
                      description="Compares every generated file with what the definition produces now, and "
                                  "decodes every golden serial vector (the full two-way check is the test suite).")
    c.set_defaults(func=cmd_check)

    v = ps.add_parser("vectors", help="rebuild or compare protocols/golden/vectors.json")
    v.add_argument("--write", action="store_true", help="write the file (otherwise compare; exit 1 if different)")
    v.set_defaults(func=cmd_vectors)

    d = ps.add_parser("decode", help="decode a raw serial byte log, a live port, or a CAN log",
                      description="Prints one line per frame: seq, t_us, name, fields; errors as ERROR lines "
                                  "with their code. Exit 1 if any malformed frame was seen (unless --allow-errors).")
    d.add_argument("file", nargs="?", help="raw serial byte log (bytes as received, COBS frames)")
    d.add_argument("--port", help="pyserial URL or device (e.g. /dev/ttyUSB0, socket://127.0.0.1:5000)")
    d.add_argument("--baud", type=int, default=921600, help="baud rate for --port (default 921600)")
    d.add_argument("--duration", type=float, default=0.0, help="stop --port after SECONDS (default: Ctrl-C)")
    d.add_argument("--count", type=int, default=0, help="stop --port after N frames (default 0: no limit)")
    d.add_argument("--can", metavar="FILE", help="CAN log in a python-can format (.asc .blf .csv .log .trc)")
    d.add_argument("--only", nargs="+", metavar="NAME", help="print only these message names")
    d.add_argument("--hex", action="store_true", help="hex dump of every frame's bytes (and of malformed ones)")
    d.add_argument("--quiet", action="store_true", help="only the summary")
    d.add_argument("--allow-errors", action="store_true", help="exit 0 even if malformed frames were seen")
    d.add_argument("--json", metavar="OUT", help="write decoded frames and counts as JSON")
    d.set_defaults(func=cmd_decode)

    b = ps.add_parser("budget", help="print the link budget (serial 921600 baud, CAN 1 Mbit/s)",
                      description="Bytes per frame and link load for 100/250/500/1000 Hz four-sensor streams, "
                                  "computed from the definition (same table as docs/protocol.md).")
    b.add_argument("--json", metavar="OUT", help="write the budget as JSON")
    b.set_defaults(func=cmd_budget)

    li = ps.add_parser("list", help="list messages with ids and sizes")
    li.set_defaults(func=cmd_list)


def cmd_bench(args: argparse.Namespace) -> int:
    """Throughput of the Python codecs (and the C codec if its bench binary is built)."""
    import subprocess

    import numpy as np

    from protocols import can as pcan, codegen, serial
    if args.samples < 1:
        raise UsageError(f"--samples {args.samples}: expected a positive number of samples")
    rng = np.random.default_rng(1)
    n = args.samples
    acc = rng.integers(-4000, 4000, (n, 4, 3))
    gyr = rng.integers(-2000, 2000, (n, 4, 3))
    st = np.zeros((n, 4), int)
    t_us = np.arange(n) * 1000
    res: dict[str, Any] = {"samples": n}

    def timed(fn: Callable[[], _T], reps: int = 3) -> tuple[float, _T]:
        best = float("inf")
        for _ in range(reps):
            t0 = time.perf_counter()
            out = fn()
            best = min(best, time.perf_counter() - t0)
        return best, out

    print(f"bench protocol: {n} four-sensor samples", file=sys.stderr)
    dt, blob = timed(lambda: serial.encode_batch("imu_sample", 0, t_us, accel=acc, gyro=gyr, status=st))
    res["serial_batch_encode_per_s"] = n / dt
    res["serial_batch_x_realtime_1khz"] = n / dt / 1000.0
    dtc, _ = timed(lambda: serial.encode_batch("imu_compact", 0, t_us, accel=acc[:, :, 2], gyro=gyr[:, :, 2],
                                               status=st))
    res["serial_batch_encode_compact_per_s"] = n / dtc
    k = min(n, 20000)
    dt, _ = timed(lambda: [serial.encode("imu_sample", i, int(t_us[i]), accel=acc[i], gyro=gyr[i], status=st[i])
                           for i in range(k)], reps=1)
    res["serial_single_encode_per_s"] = k / dt
    dt, out = timed(lambda: serial.Decoder().feed(blob), reps=1)
    res["serial_decode_per_s"] = n / dt
    assert len(out) == n
    nav = serial.encode_batch("nav_solution", 0, t_us[:k], sample_seq=np.arange(k), pos=rng.normal(0, 10, (k, 3)))
    dt, _ = timed(lambda: serial.Decoder().feed(nav), reps=1)
    res["serial_decode_nav_per_s"] = k / dt
    dt, bt = timed(lambda: serial.decode_batch(blob))
    res["serial_decode_batch_imu_per_s"] = n / dt
    assert bt.n_frames == n
    dt, _ = timed(lambda: serial.decode_batch(nav))
    res["serial_decode_batch_nav_per_s"] = k / dt
    kc = min(n, 5000)
    dt, frames = timed(lambda: [f for i in range(kc) for f in pcan.imu_sample_to_frames(i, i, acc[i], gyr[i], st[i])],
                       reps=1)
    res["can_encode_samples_per_s"] = kc / dt
    dt, _ = timed(lambda: pcan.encode_batch("imu_sample", 0, t_us[:kc], accel=acc[:kc], gyro=gyr[:kc], status=st[:kc]),
                  reps=1)
    res["can_encode_batch_samples_per_s"] = kc / dt
    asm = pcan.FrameAssembler()
    dt, outc = timed(lambda: [r for f in frames for r in asm.feed(f)], reps=1)
    res["can_assemble_samples_per_s"] = kc / dt
    assert len(outc) == kc
    cbin = codegen.ROOT / "build" / "protocol" / "bench_protocol"
    if cbin.exists():
        r = subprocess.run([str(cbin)], capture_output=True, text=True, timeout=120)
        if r.returncode == 0:
            res["c_host"] = json.loads(r.stdout)
    else:
        res["c_host"] = None
        print(f"bench protocol: {cbin} not built (make -C firmware all); C figures skipped", file=sys.stderr)
    for key, val in res.items():
        if isinstance(val, float):
            print(f"{key:36s} {val:14.0f}" if val >= 100 else f"{key:36s} {val:14.1f}")
    if res.get("c_host"):
        for key, val in res["c_host"].items():
            print(f"c_host.{key:30s} {val:14}")
    if args.json:
        _write_json(args.json, res)
    return 0


def register_bench(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    b = sub.add_parser("protocol", help="throughput of the serial/CAN codecs (Python, and C host if built)",
                       description="Encodes/decodes a seeded four-sensor stream; the bench must replay 1 kHz at "
                                   ">= 50x real time, i.e. encode >= 50k samples/s.")
    b.add_argument("--samples", type=int, default=50000, help="samples to encode (default 50000)")
    b.add_argument("--json", metavar="OUT", help="write the figures as JSON")
    b.set_defaults(func=cmd_bench)
