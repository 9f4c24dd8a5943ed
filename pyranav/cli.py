"""The one `pyranav` command. Subcommands are thin shims registered by each package's `cli` module.

Each module in COMMAND_MODULES may define
  register(subparsers)        -> adds top-level subcommands (e.g. `synth`, `nav`, `calibrate`, `hil`)
  register_bench(subparsers)  -> adds benchmarks / bench tools under `pyranav bench ...`
A subcommand's handler is stored as `func` in its parser defaults and returns the process exit code.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from common.errors import DeviceError, UserError
from pyranav import __version__

COMMAND_MODULES = (
    "protocols.cli",     # pyranav protocol ...      (message definitions, codegen, decode)
    "bench.cli",         # pyranav synth / import     (recordings, synthetic walks)
    "bench.nav_cli",     # pyranav nav, bench nav     (reference pipeline on a recording)
    "bench.twin_cli",    # pyranav twin, bench firmware
    "bench.live",        # pyranav bench live
    "calibration.cli",   # pyranav calibrate ...
    "hil.cli",           # pyranav hil ..., bench hil
    "bench.faults_cli",  # pyranav bench faults       (fault campaign)
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pyranav",
        description="Bench, calibration and HIL suite for the four-MPU9250 pyramid foot navigator.",
        epilog="Run `pyranav COMMAND --help` for a command's options.",
    )
    parser.add_argument("--version", action="version", version=f"pyranav {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    bench = sub.add_parser(
        "bench",
        help="benchmarks (JSON out) and bench tools (live view)",
        description="Benchmarks write JSON with --json FILE; `bench live` shows a board's trajectory.",
    )
    bench_sub = bench.add_subparsers(dest="bench_command", metavar="BENCH")
    bench.set_defaults(func=lambda args: (bench.print_help(), 2)[1])
    for name in COMMAND_MODULES:
        module = importlib.import_module(name)
        if hasattr(module, "register"):
            module.register(sub)
        if hasattr(module, "register_bench"):
            module.register_bench(bench_sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"pyranav: error: {exc}", file=sys.stderr)
        return 2
    except DeviceError as exc:
        print(f"pyranav: device error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("pyranav: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
