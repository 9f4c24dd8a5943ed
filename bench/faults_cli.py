"""`pyranav bench faults`: the fault campaign of bench/faults.py, JSON out, exit 1 when a goal fails.

    pyranav bench faults --json faults.json                 # serial, CAN, board deaths, cut saves, sensor faults
    pyranav bench faults --json f.json --only serial,save   # some parts
    pyranav bench faults --json fuzz.json --only fuzz --fuzz-runs 1e7    # the firmware fuzzer (hours: not in make test)
"""

from __future__ import annotations

import argparse
import sys

PARTS = ("serial", "can", "death", "save", "sensor", "fuzz")


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _value(g: dict) -> str:
    v = g["value"]
    return "not measured" if v is None else f"{v:g}" if isinstance(v, float) else str(v)


def cmd_faults(args) -> int:
    from common.errors import UsageError
    from common.files import write_json
    from bench import faults

    parts = tuple(p.strip() for p in args.only.split(",")) if args.only else PARTS[:-1]
    bad = [p for p in parts if p not in PARTS]
    if bad or not parts:
        raise UsageError(f"--only {args.only!r}: unknown part(s) {bad}; expected a comma list of {', '.join(PARTS)}")
    if args.kills < 1:
        raise UsageError(f"--kills {args.kills}: expected at least 1")
    fuzz_runs = 0
    if "fuzz" in parts or args.fuzz:
        if not args.fuzz_runs >= 1:
            raise UsageError(f"--fuzz-runs {args.fuzz_runs}: expected at least 1")
        fuzz_runs = int(args.fuzz_runs)
    cfg = faults.CampaignConfig(seed=args.seed, parts=tuple(p for p in parts if p != "fuzz"), save_kills=args.kills,
                                stall_s=args.stall)
    result = faults.run_campaign(cfg, log=_progress, fuzz_runs=fuzz_runs)
    write_json(args.json, result)
    n, failed = len(result["goals"]), [g for g in result["goals"] if not g["passed"]]
    for g in failed:
        print(f"pyranav bench faults: goal failed: {g['name']} = {_value(g)} {g['unit']} (goal {g['op']} "
              f"{g['limit']}){': ' + g['note'] if g.get('note') else ''}", file=sys.stderr)
    print(f"pyranav bench faults: {n - len(failed)} of {n} goals met in {result['wall_s']:.0f} s; figures in "
          f"{args.json}", file=sys.stderr)
    return 1 if failed else 0


def register_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "faults", help="fault campaign: corrupted/lost frames, board deaths, cut saves, sensor faults (JSON out)",
        description="Faults injected with real parts between the bench and the real twin / QEMU processes: a TCP "
                    "proxy that flips bytes or overwrites bursts at a seeded rate (serial), a socketcand proxy that "
                    "drops CAN frames, SIGKILL/SIGSTOP of the board mid-stream, SIGKILL inside the twin's storage "
                    "writes during a save (LD_PRELOAD shim), and each synthetic sensor fault in each array "
                    "position. Every figure is written with its goal; the command exits 1 naming each goal that "
                    "fails. Parts: serial, can, death, save, sensor (default: all), fuzz (only when asked: hours).",
        epilog="Goals: 0 corrupt frames accepted and every injected fault in the counters (serial 0.1 % / 1 % "
               "random, 1 % burst; CAN 1 % loss), board death detected within 2 s and reported with its last "
               "output, the old or the new calibration after every cut save, each sensor fault flagged within "
               "50 ms with navigation error <= 1.5x the fault-free run's; fuzz: the asked executions, 0 crashes.")
    p.add_argument("--json", required=True, metavar="FILE", help="figures and goals ('-' = stdout)")
    p.add_argument("--seed", type=int, default=1, help="seed of every fault, walk and kill point (default 1)")
    p.add_argument("--only", metavar="PARTS", help=f"comma list of parts to run ({', '.join(PARTS)})")
    p.add_argument("--kills", type=int, default=100, help="saves cut by SIGKILL (default 100)")
    p.add_argument("--stall", type=float, default=1.0, metavar="S",
                   help="lockstep replay: no flow credit for S seconds = hung board (default 1.0)")
    p.add_argument("--fuzz", action="store_true", help="also run the firmware fuzzer (see --fuzz-runs)")
    p.add_argument("--fuzz-runs", type=float, default=1e7, metavar="N",
                   help="fuzzer executions (default 1e7: hours on a shared 2-core machine)")
    p.set_defaults(func=cmd_faults)
