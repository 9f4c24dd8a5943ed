"""The bottom layer: output files never replace what is not a regular file, one JSON policy, one error root."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from common import errors
from common.files import atomic_write, write_json
from common.jsonio import dumps


def test_json_policy_nan_is_null_and_numpy_is_plain():
    text = dumps({"a": np.float32(1.5), "b": np.array([1.0, np.nan, np.inf]), "c": float("nan"), "d": b"\x01\xff"})
    assert json.loads(text) == {"a": 1.5, "b": [1.0, None, None], "c": None, "d": "01ff"}
    with pytest.raises(TypeError):
        dumps({"x": object()})


def test_atomic_write_replaces_regular_file_and_follows_symlinks(tmp_path):
    target = tmp_path / "real.json"
    target.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    write_json(link, {"v": 1})
    assert link.is_symlink(), "the symlink itself must survive"
    assert json.loads(target.read_text()) == {"v": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.json", "real.json"], "no temporary file left"


def test_atomic_write_writes_through_a_fifo_and_refuses_a_directory(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    reader = subprocess.Popen(["cat", str(fifo)], stdout=subprocess.PIPE)
    atomic_write(fifo, "through the pipe\n")
    out, _ = reader.communicate(timeout=10)
    assert out == b"through the pipe\n"
    assert fifo.exists() and not fifo.is_file(), "the FIFO must not be replaced by a regular file"
    with pytest.raises(errors.UserError, match="is a directory"):
        atomic_write(tmp_path, "x")


def test_dash_means_stdout():
    code = "from common.files import write_json; write_json('-', {'nan': float('nan')})"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and json.loads(r.stdout) == {"nan": None}
    assert not os.path.exists("-")


def test_error_hierarchy_roots():
    from bench.boards.base import BoardError
    from bench.recording import RecordingError
    from hil.scenario import ScenarioError
    assert issubclass(RecordingError, errors.UserError) and issubclass(RecordingError, ValueError)
    assert issubclass(ScenarioError, errors.UserError)
    assert issubclass(BoardError, errors.DeviceError)
    assert issubclass(errors.UsageError, errors.UserError) and issubclass(errors.UserError, errors.PyranavError)


def test_descriptor_paths_are_written_to_the_descriptor_never_replaced(tmp_path):
    """/dev/stdout on a pipe has no directory to hold a temporary file; /dev/fd/N on a file opened for append must
    append, not truncate or replace it; a symlink to /dev/stdout counts as stdout."""
    from common.files import fd_of, is_stdout
    link = tmp_path / "to-stdout"
    link.symlink_to("/dev/stdout")
    assert [fd_of(p) for p in ("-", "/dev/stdout", "/dev/stderr", "/dev/fd/7", "/proc/self/fd/3", link,
                               tmp_path / "plain.json")] == [1, 1, 2, 7, 3, 1, None]
    assert is_stdout(link) and not is_stdout("/dev/fd/2") and not is_stdout(None)

    code = ("import sys; from common.files import write_json; write_json(sys.argv[1], {'v': 1}); "
            "write_json('/dev/fd/3', {'fd': 3})")
    log = tmp_path / "log.txt"
    log.write_text("kept\n")
    with open(log, "a") as fh3:
        r = subprocess.run(f"set -o pipefail; {sys.executable} -c \"{code}\" /dev/stdout 3>&{fh3.fileno()} | cat",
                           shell=True, executable="/bin/bash", capture_output=True, text=True, timeout=60,
                           pass_fds=(fh3.fileno(),))
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == {"v": 1}
    assert log.read_text().startswith("kept\n") and json.loads(log.read_text()[5:]) == {"fd": 3}


def test_atomic_dir_follows_a_symlink_and_refuses_stdout(tmp_path):
    from common.files import atomic_dir
    real = tmp_path / "real"
    real.mkdir()
    (real / "old.txt").write_text("old")
    link = tmp_path / "link"
    link.symlink_to(real)
    with atomic_dir(link) as d:
        (d / "new.txt").write_text("new")
    assert link.is_symlink() and sorted(p.name for p in real.iterdir()) == ["new.txt"]
    with pytest.raises(errors.UserError, match="standard output"):
        with atomic_dir("-"):
            pass
