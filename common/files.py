"""Output files: every result, report, plot and table the tools write goes through here.

A regular file is written to a temporary name in its own directory and moved into place with os.replace, so a
reader never sees a half-written file and an interrupted run leaves the previous version intact.

What is not a regular file is never replaced:
- ``-`` means standard output, and so do ``/dev/stdout``, ``/dev/fd/1`` and ``/proc/self/fd/1``; any
  ``/dev/fd/N`` (``/dev/stderr``, or a symlink to one of these) is written to that open descriptor;
- a symlink is followed: its target is written (atomically, when the target is a regular file or does not exist);
- a device, FIFO or socket (``/dev/stdout``, ``/dev/null``, a named pipe) is written through, in place;
- a directory is refused with a UserError.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
import stat
import sys
import tempfile
from pathlib import Path
from typing import Any, Iterator

from common.errors import UserError
from common.jsonio import dumps

STDOUT = "-"

# Where '-' writes go. Normally sys.stdout; while `results_on_stdout()` is active (the CLI does this when an
# output option is '-'), the real stdout is reserved for results and sys.stdout points at stderr instead, so a
# command's human summary and progress cannot mix into the JSON or table a pipe is reading.
_RESULT_STREAMS: list[Any] = []


_FD_LINK = re.compile(r"^/(?:proc/self|dev)/fd/(\d+)$")
_STD_NAMES = {"/dev/stdin": 0, "/dev/stdout": 1, "/dev/stderr": 2}


def fd_of(path: str | os.PathLike | None) -> int | None:
    """The open descriptor a path names (``-`` is 1; /dev/stdout, /dev/stderr, /dev/fd/N, /proc/self/fd/N, or a
    symlink to one of them), else None. Such an output is written to the descriptor itself: resolving the link
    would name the pipe or terminal it holds, beside which no temporary file can be made."""
    if path is None:
        return None
    p = str(path)
    if p == STDOUT:
        return 1
    p = os.path.abspath(p)
    for _ in range(8):   # symlink hops
        if p in _STD_NAMES:
            return _STD_NAMES[p]
        m = _FD_LINK.match(p)
        if m:
            return int(m.group(1))
        if not os.path.islink(p):
            return None
        p = os.path.normpath(os.path.join(os.path.dirname(p), os.readlink(p)))
    return None


def is_stdout(path: str | os.PathLike | None) -> bool:
    """True for '-' and the other names of standard output (/dev/stdout, /dev/fd/1, /proc/self/fd/1)."""
    return fd_of(path) == 1


def result_stream() -> Any:
    """The stream '-' outputs are written to."""
    return _RESULT_STREAMS[-1] if _RESULT_STREAMS else sys.stdout


@contextlib.contextmanager
def results_on_stdout() -> Iterator[Any]:
    """Reserve the real stdout for '-' outputs: inside the block sys.stdout is sys.stderr (human output), and
    atomic_write('-', ...) still reaches the real stdout (yielded)."""
    real = sys.stdout
    _RESULT_STREAMS.append(real)
    sys.stdout = sys.stderr
    try:
        yield real
    finally:
        sys.stdout = real
        _RESULT_STREAMS.pop()


def _target(path: str | os.PathLike) -> tuple[Path, bool]:
    """(where to write, write through in place?) for an output path; refuses directories."""
    p = Path(path)
    real = Path(os.path.realpath(p)) if p.is_symlink() else p
    try:
        st = os.stat(real)
    except FileNotFoundError:
        return real, False
    if stat.S_ISDIR(st.st_mode):
        raise UserError(f"{path}: is a directory; expected a file name to write")
    if stat.S_ISREG(st.st_mode):
        return real, False
    return real, True   # character/block device, FIFO, socket: write through, never replace


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path for a writer that wants a file name (pandas, matplotlib). When the block ends
    without an exception the result replaces `path` (or is copied into stdout / a device); otherwise it is
    removed and `path` is untouched."""
    through = fd_of(path) is not None
    if not through:
        target, through = _target(path)
    if through:
        fd, tmp = tempfile.mkstemp(prefix=".pyranav-out.", suffix=suffix)
        os.close(fd)
        try:
            yield Path(tmp)
            with open(tmp, "rb") as src:
                _write_through(path, src.read())
        finally:
            Path(tmp).unlink(missing_ok=True)
        return
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _write_through(path: str | os.PathLike, data: bytes) -> None:
    fd = fd_of(path)
    if fd in (1, 2):
        stream = result_stream() if fd == 1 else sys.stderr
        stream.flush()                      # text already written must come first
        out = getattr(stream, "buffer", None)
        if out is None:
            stream.write(data.decode())
        else:
            out.write(data)
            out.flush()
        stream.flush()
        return
    if fd is not None:   # another open descriptor (a shell's 3>file): write to it, never reopen or replace
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        return
    with open(path, "wb") as fh:   # a device or pipe: opened for writing, not replaced
        fh.write(data)


def atomic_write(path: str | os.PathLike, data: str | bytes) -> Path:
    """Write text (UTF-8) or bytes to `path` (see the module doc for '-', symlinks and devices); returns the path."""
    raw = data.encode() if isinstance(data, str) else data
    with atomic_path(path) as tmp:
        tmp.write_bytes(raw)
    return Path(path)


def write_json(path: str | os.PathLike, obj: Any, indent: int | None = 1) -> Path:
    """Write `obj` as strict JSON (common.jsonio policy: NaN -> null, numpy-aware) with a trailing newline."""
    return atomic_write(path, dumps(obj, indent=indent) + "\n")


def save_figure(fig: Any, path: str | os.PathLike, **savefig_kw: Any) -> Path:
    """Render a matplotlib figure (PNG unless `format` says otherwise) and write it atomically."""
    buf = io.BytesIO()
    savefig_kw.setdefault("format", Path(path).suffix.lstrip(".") or "png")
    fig.savefig(buf, **savefig_kw)
    return atomic_write(path, buf.getvalue())


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary directory beside `path` that replaces the directory `path` when the block succeeds.
    A symlink to a directory is followed (its target is replaced, the link stays); '-' is refused."""
    if is_stdout(path):
        raise UserError("-: a directory output cannot go to standard output; give a directory name")
    target = Path(path)
    if target.is_symlink():
        target = Path(os.path.realpath(target))
    if target.exists() and not target.is_dir():
        raise UserError(f"{path}: exists and is not a directory")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    try:
        os.chmod(tmp, 0o755)
        yield tmp
        if target.exists():
            old = target.with_name(f".{target.name}.old.{os.getpid()}")
            os.replace(target, old)
            os.replace(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
