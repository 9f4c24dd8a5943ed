"""The one `pyranav` command. Subcommands are thin shims registered by each package's `cli` module.

Each module in COMMAND_MODULES may define
  register(subparsers)        -> adds top-level subcommands (e.g. `synth`, `nav`, `calibrate`, `hil`)
  register_bench(subparsers)  -> adds benchmarks / bench tools under `pyranav bench ...`
A subcommand's handler is stored as `func` in its parser defaults and returns the process exit code.

This module is also the one place where exceptions become messages and exit codes (library code only raises):
  UserError (and OSError naming a file)  exit 2   "pyranav: error: <file/field: what was expected>"
  DeviceError                            exit 1   "pyranav: device error: <what the board did>"
  anything else (a bug)                  exit 1   one line "pyranav: internal error: ..." + traceback in a log file
  argparse usage errors                  exit 2   (argparse's own message)
  Ctrl-C                                 exit 130, quietly
  stdout closed by the reader (| head)   exit 141 (128 + SIGPIPE), quietly
Logging: every command takes -v (INFO), -vv (DEBUG) or --log-level LEVEL; log records go to stderr through `logging`
(default WARNING, so python-can's and the bench's warnings show and nothing else).
When an output option (--json, -o, ...) is '-', the result goes to stdout and everything else the command prints
goes to stderr, so a pipe reads only the result.
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import logging
import os
import re
import select
import signal
import sys
import tempfile
import traceback
from pathlib import Path
from typing import Iterator

from common import files
from common.errors import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_USAGE, DeviceError, UsageError, UserError
from pyranav import __version__

COMMAND_MODULES = (
    "protocols.cli",     # pyranav protocol ...      (message definitions, codegen, decode)
    "bench.cli",         # pyranav synth / import     (recordings, synthetic walks)
    "bench.nav_cli",     # pyranav nav, bench nav     (reference pipeline on a recording)
    "bench.tune",        # pyranav tune               (parameters by leave-one-walk-out cross-validation)
    "bench.twin_cli",    # pyranav twin, bench firmware
    "bench.live",        # pyranav bench live
    "calibration.cli",   # pyranav calibrate ...
    "hil.cli",           # pyranav hil ..., bench hil
    "bench.faults_cli",  # pyranav bench faults       (fault campaign)
    "bench.farm.cli",    # pyranav farm ..., bench farm (labgrid board farm)
)

EXIT_BROKEN_PIPE = 128 + signal.SIGPIPE

# Output options: the parsed-argument names that name something the command writes. '-' is stdout for a file;
# a directory output (recordings, reports, plot folders) cannot go to stdout and '-' is refused for it.
OUTPUT_DESTS = ("json", "output", "out", "csv", "report", "plot", "plots", "snapshot", "trajectory")
_DIR_DESTS = ("report", "plot", "plots")
_DIR_HINT = re.compile(r"DIR|\.rec\b|director|folder", re.IGNORECASE)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pyranav",
        description="Bench, calibration and HIL suite for the four-MPU9250 pyramid foot navigator.",
        epilog="Run `pyranav COMMAND --help` for a command's options. Exit codes: 0 success, 1 a check failed or a "
               "device/internal error, 2 a usage or input error, 130 interrupted.",
    )
    parser.add_argument("--version", action="version", version=f"pyranav {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    bench = sub.add_parser(
        "bench",
        help="benchmarks (JSON out) and bench tools (live view)",
        description="Benchmarks write JSON with --json FILE; `bench live` shows a board's trajectory.",
    )
    bench_sub = bench.add_subparsers(dest="bench_command", metavar="BENCH")
    bench.set_defaults(func=lambda args: _print_help(bench))
    for name in COMMAND_MODULES:
        module = importlib.import_module(name)
        if hasattr(module, "register"):
            module.register(sub)
        if hasattr(module, "register_bench"):
            module.register_bench(bench_sub)
    for p in _all_parsers(parser):
        if "-" in p.prefix_chars:   # not `pyranav twin`, which hands every option to the twin binary
            _add_logging_options(p)
    return parser


def _print_help(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return EXIT_USAGE


# ------------------------------------------------------------------------------------------------ logging

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


def _all_parsers(parser: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    yield parser
    for act in parser._actions:
        if isinstance(act, argparse._SubParsersAction):
            for child in dict.fromkeys(act.choices.values()):   # aliases share a parser
                yield from _all_parsers(child)


def _add_logging_options(parser: argparse.ArgumentParser) -> None:
    """-v/--log-level on every (sub)command, so they go anywhere on the line; SUPPRESS keeps an outer value."""
    g = parser.add_argument_group("logging")
    g.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                   help="log more on stderr: -v INFO (links, boards, scenarios), -vv DEBUG")
    g.add_argument("--log-level", type=str.upper, choices=LOG_LEVELS, default=argparse.SUPPRESS, metavar="LEVEL",
                   help=f"log level ({', '.join(LOG_LEVELS)}; default WARNING); overrides -v")


def configure_logging(args: argparse.Namespace) -> int:
    """Root logging to stderr at the level the options ask for; returns that level."""
    level_name = getattr(args, "log_level", None)
    verbose = getattr(args, "verbose", 0) or 0
    level = (getattr(logging, level_name) if level_name
             else logging.WARNING if verbose == 0 else logging.INFO if verbose == 1 else logging.DEBUG)
    logging.basicConfig(level=level, stream=sys.stderr, force=True,
                        format="%(asctime)s.%(msecs)03d %(levelname)s %(name)s: %(message)s", datefmt="%H:%M:%S")
    return level


# ------------------------------------------------------------------------------------------ output options

def _leaf_parser(parser: argparse.ArgumentParser, args: argparse.Namespace) -> argparse.ArgumentParser:
    """The (sub)parser that parsed the chosen command, found by following the subcommand names in `args`."""
    while True:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        chosen = getattr(args, subs[0].dest, None) if subs else None
        if not subs or chosen not in subs[0].choices:
            return parser
        parser = subs[0].choices[chosen]


def output_actions(parser: argparse.ArgumentParser) -> Iterator[tuple[argparse.Action, bool]]:
    """(action, is_directory) for each output option of one command's parser."""
    for act in parser._actions:
        if act.dest in OUTPUT_DESTS and act.option_strings:
            text = f"{act.metavar or ''} {act.help or ''}"
            yield act, act.dest in _DIR_DESTS or bool(_DIR_HINT.search(text))


def stdout_outputs(parser: argparse.ArgumentParser, args: argparse.Namespace) -> list[str]:
    """The output options set to '-' (at most one; never a directory output), as option strings."""
    leaf = _leaf_parser(parser, args)
    chosen = []
    for act, is_dir in output_actions(leaf):
        if files.is_stdout(getattr(args, act.dest, None)):
            opt = "/".join(act.option_strings)
            if is_dir:
                raise UsageError(f"{opt} -: this output is a directory; standard output can only take a file")
            chosen.append(opt)
    if len(chosen) > 1:
        raise UsageError(f"{' and '.join(chosen)} are all '-': only one result can go to standard output")
    return chosen


# ----------------------------------------------------------------------------------------- error reporting

def crash_log_dirs() -> list[Path]:
    """Where internal-error logs go, first writable wins: $XDG_STATE_HOME/pyranav, ~/.local/state/pyranav, tmp."""
    dirs = []
    if os.environ.get("XDG_STATE_HOME"):
        dirs.append(Path(os.environ["XDG_STATE_HOME"]) / "pyranav")
    dirs.append(Path.home() / ".local" / "state" / "pyranav")
    dirs.append(Path(tempfile.gettempdir()) / f"pyranav-{os.getuid()}")
    return dirs


def write_crash_log(exc: BaseException, argv: list[str]) -> Path | None:
    """Write the traceback of an unexpected exception to a new log file; returns its path (None if nowhere)."""
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    text = (f"pyranav {__version__} internal error at {datetime.datetime.now().isoformat(timespec='seconds')}\n"
            f"command: pyranav {' '.join(argv)}\ncwd: {os.getcwd()}\npython: {sys.version.split()[0]}\n\n"
            + "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))
    for d in crash_log_dirs():
        try:
            d.mkdir(parents=True, exist_ok=True)
            fd, name = tempfile.mkstemp(dir=d, prefix=f"crash-{stamp}-{os.getpid()}-", suffix=".log", text=True)
            with os.fdopen(fd, "w") as fh:   # a new file of our own: nothing to replace atomically
                fh.write(text)
            return Path(name)
        except OSError:
            continue
    return None


def _say(msg: str) -> None:
    try:
        print(msg, file=sys.stderr, flush=True)
    except (OSError, ValueError):   # stderr itself is gone: nothing left to tell
        pass


def _type_name(exc: BaseException) -> str:
    """ZeroDivisionError, struct.error, numpy.UFuncTypeError: the package names what a bare 'error' is."""
    mod = type(exc).__module__.split(".")[0]
    return type(exc).__qualname__ if mod == "builtins" else f"{mod}.{type(exc).__qualname__}"


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or "(no message)"


def _stdout_is_broken() -> bool:
    """True when stdout is a pipe or socket whose reader has gone (the `| head` case)."""
    try:
        fd = sys.__stdout__.fileno() if sys.__stdout__ is not None else 1
        poller = select.poll()
        poller.register(fd, 0)
        return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poller.poll(0))
    except (OSError, ValueError, AttributeError):
        return False


def _silence_stdout() -> None:
    """Point fd 1 at /dev/null so the interpreter's last flush cannot raise again at exit."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.close(devnull)
    except OSError:
        pass


def _file_error(exc: OSError) -> str:
    where = exc.filename if exc.filename2 is None else f"{exc.filename} -> {exc.filename2}"
    return f"{where}: {exc.strerror or exc}"


def run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """Run the parsed command; with an output option '-', human output goes to stderr."""
    if stdout_outputs(parser, args):
        with files.results_on_stdout() as real:
            code = int(args.func(args) or 0)
            real.flush()
            return code
    code = int(args.func(args) or 0)
    sys.stdout.flush()
    return code


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:   # --help, --version, usage errors: argparse has printed its message
            sys.stdout.flush()
            return exc.code if isinstance(exc.code, int) else EXIT_USAGE
        if not getattr(args, "func", None):
            parser.print_help()
            return EXIT_USAGE
        configure_logging(args)
        return run(args, parser)
    except UserError as exc:
        _say(f"pyranav: error: {exc}")
        return EXIT_USAGE
    except DeviceError as exc:
        _say(f"pyranav: device error: {exc}")
        return EXIT_FAILED
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except BrokenPipeError as exc:
        if _stdout_is_broken():
            _silence_stdout()
            return EXIT_BROKEN_PIPE
        return _internal(exc, argv)
    except OSError as exc:
        if exc.filename is not None:   # a path the user gave: missing, unreadable, a directory, a full disk
            _say(f"pyranav: error: {_file_error(exc)}")
            return EXIT_USAGE
        return _internal(exc, argv)
    except SystemExit:
        raise
    except Exception as exc:   # InternalError and every exception nobody meant to raise
        return _internal(exc, argv)


def _internal(exc: BaseException, argv: list[str]) -> int:
    log = write_crash_log(exc, argv)
    where = f"traceback in {log}" if log else "no writable log directory for the traceback"
    _say(f"pyranav: internal error: {_type_name(exc)}: {_one_line(exc)} ({where})")
    if log is None:
        _say("".join(traceback.format_exception(type(exc), exc, exc.__traceback__)).rstrip())
    return EXIT_FAILED


if __name__ == "__main__":
    raise SystemExit(main())
