"""The top-level handler of `pyranav`: exceptions to exit codes and one-line messages, the internal-error log, a
reader that closes the pipe, and '-' outputs that own stdout while the human output goes to stderr."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import protocols.cli
from bench.boards.base import BoardCrashed
from bench.recording import RecordingError
from common.errors import InternalError
from protocols import serial
from pyranav.cli import EXIT_BROKEN_PIPE, build_parser, main, output_actions

PYRANAV = [sys.executable, "-m", "pyranav"]
INTERNAL = re.compile(r"^pyranav: internal error: ([\w.]+): (.*) \(traceback in (.+)\)$")


def _raising(exc: BaseException):
    def cmd(args):
        raise exc
    return cmd


@pytest.fixture
def state_home(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    return tmp_path / "state" / "pyranav"


def test_user_device_and_file_errors_are_one_line_with_their_exit_codes(monkeypatch, capsys, tmp_path):
    cases = [
        (RecordingError(tmp_path / "walk.csv", "line 3 column 2 (ax0)", "expected a number, got 'x'"), 2,
         f"pyranav: error: {tmp_path / 'walk.csv'}, line 3 column 2 (ax0): expected a number, got 'x'"),
        (BoardCrashed("twin: board died (exit code -11)"), 1,
         "pyranav: device error: twin: board died (exit code -11)"),
        (FileNotFoundError(2, "No such file or directory", str(tmp_path / "cfg.yaml")), 2,
         f"pyranav: error: {tmp_path / 'cfg.yaml'}: No such file or directory"),
        (KeyboardInterrupt(), 130, ""),
    ]
    for exc, code, message in cases:
        monkeypatch.setattr(protocols.cli, "cmd_list", _raising(exc))
        assert main(["protocol", "list"]) == code, exc
        out, err = capsys.readouterr()
        assert out == "" and err.rstrip("\n") == message, (exc, err)


@pytest.mark.parametrize("exc", [ZeroDivisionError("float division by zero"),
                                 InternalError("capture holds 3 rows\nbut 4 timestamps")])
def test_internal_error_is_one_line_and_the_traceback_goes_to_a_log(monkeypatch, capsys, state_home, exc):
    monkeypatch.setattr(protocols.cli, "cmd_list", _raising(exc))
    assert main(["protocol", "list"]) == 1
    out, err = capsys.readouterr()
    assert out == "" and len(err.splitlines()) == 1 and "Traceback" not in err, err
    m = INTERNAL.match(err.strip())
    assert m, err
    name = type(exc).__name__ if isinstance(exc, ZeroDivisionError) else f"common.{type(exc).__name__}"
    assert m.group(1) == name and m.group(2) == " ".join(str(exc).split())
    log = Path(m.group(3))
    assert log.parent == state_home
    text = log.read_text()
    assert "command: pyranav protocol list" in text and "Traceback (most recent call last)" in text
    assert f"{type(exc).__name__}: {exc}" in text and "in cmd" in text, "the traceback reaches the raising frame"


def test_internal_error_log_falls_back_to_tmp_when_state_dirs_are_not_writable(monkeypatch, capsys, tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("XDG_STATE_HOME", str(blocker / "state"))   # below a regular file: cannot be made
    monkeypatch.setenv("HOME", str(blocker / "home"))
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(protocols.cli, "cmd_list", _raising(RuntimeError("boom")))
    assert main(["protocol", "list"]) == 1
    m = INTERNAL.match(capsys.readouterr().err.strip())
    assert m and Path(m.group(3)).parent == tmp_path / "tmp" / f"pyranav-{os.getuid()}"
    assert "RuntimeError: boom" in Path(m.group(3)).read_text()


def test_internal_error_through_the_real_entry_point(tmp_path):
    code = ("import sys, protocols.cli as p\n"
            "def boom(args): return {}['missing']\n"
            "p.cmd_list = boom\n"
            "from pyranav.cli import main\nsys.exit(main(['protocol', 'list']))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "XDG_STATE_HOME": str(tmp_path)})
    assert r.returncode == 1 and r.stdout == ""
    m = INTERNAL.match(r.stderr.strip())
    assert m and m.group(1) == "KeyError" and "Traceback" not in r.stderr, r.stderr
    assert "in boom" in Path(m.group(3)).read_text()


def test_argparse_usage_errors_stay_exit_2_and_help_is_0(capsys):
    assert main(["protocol", "decode", "--baud", "fast"]) == 2
    assert "invalid int value: 'fast'" in capsys.readouterr().err
    assert main(["--help"]) == 0
    assert "Exit codes" in capsys.readouterr().out
    assert main([]) == 2


# --------------------------------------------------------------------------------------- closed stdout (| head)

def _closed_pipe_run(argv: list[str]) -> subprocess.CompletedProcess:
    """Run pyranav with a stdout pipe whose reader has already gone: the first write gets EPIPE."""
    r_fd, w_fd = os.pipe()
    os.close(r_fd)
    try:
        return subprocess.run(PYRANAV + argv, stdout=w_fd, stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(w_fd)


# argparse itself swallows the EPIPE of --help (and exits 0); everything else reaches the handler
@pytest.mark.parametrize("argv, code", [(["protocol", "list"], EXIT_BROKEN_PIPE), (["--help"], 0)])
def test_a_closed_stdout_exits_quietly(argv, code):
    r = _closed_pipe_run(argv)
    assert r.returncode == code and r.stderr == "", r.stderr


def test_a_closed_stdout_with_json_dash_keeps_the_human_output_on_stderr():
    r = _closed_pipe_run(["protocol", "budget", "--json", "-"])
    assert r.returncode == EXIT_BROKEN_PIPE, r.stderr
    assert "| rate Hz |" in r.stderr and "Traceback" not in r.stderr and "error" not in r.stderr


def test_pipe_into_head_is_quiet(tmp_path):
    """`pyranav protocol decode LOG | head -n 2` with far more output than a pipe buffer holds."""
    log = tmp_path / "raw.bin"
    log.write_bytes(b"".join(serial.encode("flow_credit", i, i, last_seq=i, window=16) for i in range(20000)))
    r = subprocess.run(f"set -o pipefail; {' '.join(PYRANAV)} protocol decode {log} | head -n 2", shell=True,
                       executable="/bin/bash", capture_output=True, text=True, timeout=120)
    assert r.stdout.count("\n") == 2 and "flow_credit" in r.stdout
    assert r.stderr == "" and r.returncode == EXIT_BROKEN_PIPE, r.stderr


# ------------------------------------------------------------------------------------------------ '-' is stdout

def test_json_dash_owns_stdout_and_the_human_output_goes_to_stderr(capsys, tmp_path):
    assert main(["protocol", "budget", "--json", "-"]) == 0
    out, err = capsys.readouterr()
    doc = json.loads(out)                      # nothing but the JSON on stdout
    assert doc["serial_baud"] == 921600 and "| rate Hz |" in err
    assert not Path("-").exists()

    log = tmp_path / "raw.bin"
    log.write_bytes(b"".join(serial.encode("flow_credit", i, 10 * i, last_seq=i, window=16) for i in range(3)))
    assert main(["protocol", "decode", str(log), "--json", "-"]) == 0
    out, err = capsys.readouterr()
    assert [x["fields"]["last_seq"] for x in json.loads(out)["items"]] == [0, 1, 2]
    assert err.count("flow_credit") == 3 and "decoded 3 frames, 0 errors" in err


def test_json_dash_through_a_real_pipe(tmp_path):
    r = subprocess.run(PYRANAV + ["protocol", "budget", "--json", "-"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and json.loads(r.stdout)["serial_baud"] == 921600 and "| rate Hz |" in r.stderr
    r = subprocess.run(PYRANAV + ["protocol", "budget", "--json", "/dev/stdout"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and json.loads(r.stdout)["serial_baud"] == 921600
    assert os.path.islink("/dev/stdout"), "/dev/stdout must stay a symlink"


def test_dash_for_a_directory_output_is_refused(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["synth", "--path", "straight", "--length", "2", "--out", "-", "-q"]) == 2
    assert "--out -: this output is a directory" in capsys.readouterr().err
    assert main(["nav", "x.rec", "--plot", "-", "--json", "-"]) == 2
    assert not any(tmp_path.iterdir()), "nothing written"


def test_two_outputs_on_stdout_are_refused(capsys, tmp_path):
    assert main(["calibrate", "verify", "cal.json", "rec", "--json", "-"]) != 0   # one '-' is fine (fails later)
    capsys.readouterr()
    assert main(["calibrate", "solve", "x.rec", "-o", "-", "--json", "-"]) == 2
    assert "only one result can go to standard output" in capsys.readouterr().err


def test_every_output_option_is_classified():
    """Each command's output options are known as file ('-' = stdout) or directory ('-' refused): this lists
    them, so a new option is looked at once."""
    parser = build_parser()
    found = {}

    def walk(p, name):
        for act in p._actions:
            if act.__class__.__name__ == "_SubParsersAction":
                for sub, sp in act.choices.items():
                    walk(sp, f"{name} {sub}".strip())
        for act, is_dir in output_actions(p):
            found[f"{name} {act.option_strings[-1]}"] = "dir" if is_dir else "file"
    walk(parser, "")
    dirs = {k for k, v in found.items() if v == "dir"}
    assert dirs == {"synth --out", "import --out", "nav --plot", "calibrate solve --report", "calibrate synth --output",
                    "calibrate report --out", "calibrate capture --output", "hil run --report", "hil merge --report",
                    "hil replay --plots", "hil validate --report", "bench live --out",
                    "calibrate export --output"}, sorted(dirs)   # export: a directory of files for some formats
    files = {k for k, v in found.items() if v == "file"}
    assert {"protocol decode --json", "protocol budget --json", "calibrate solve --output", "calibrate download "
            "--output", "export --csv", "bench live --snapshot", "hil replay --json"} <= files, sorted(files)


def test_every_command_takes_the_logging_options_anywhere(capsys):
    """-v/--log-level on every (sub)command but `twin` (whose options all go to the twin binary), before or after
    the command, and they set the root logger's level; a bad level is a usage error."""
    import logging
    from pyranav.cli import _all_parsers, configure_logging
    parser = build_parser()
    root = logging.getLogger()
    saved = (root.level, root.handlers[:])
    missing = [p.prog for p in _all_parsers(parser) if "-" in p.prefix_chars
               and not {"-v", "--log-level"} <= {o for a in p._actions for o in a.option_strings}]
    assert missing == []
    for argv, level in ((["nav", "x.rec"], logging.WARNING), (["-v", "nav", "x.rec"], logging.INFO),
                        (["nav", "x.rec", "-vv"], logging.DEBUG), (["-vv", "nav", "x.rec", "--log-level", "error"],
                                                                   logging.ERROR),
                        (["hil", "run", "quick", "--log-level", "DEBUG"], logging.DEBUG)):
        args = parser.parse_args(argv)
        assert configure_logging(args) == level and root.level == level, argv
    root.setLevel(saved[0])
    root.handlers[:] = saved[1]
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(["nav", "x.rec", "--log-level", "loud"])
    assert exc.value.code == 2 and "invalid choice: 'LOUD'" in capsys.readouterr().err
