"""Reading the text importers' files: compressed or not, BOM or not, and a final line cut mid-write.

- Compression is recognised by its magic bytes (xz, gzip, bzip2), whatever the file is called, and undone in memory:
  ``pyranav nav datasets/openshoe/walk_100521_2.txt.xz`` reads the walk directly.
- A UTF-8 byte-order mark at the start is skipped (spreadsheet exports write one).
- A logger that is stopped leaves its last line unfinished. `data_rows` drops that line, and only that line, when it
  looks like the beginning of a valid row (every complete field parses; only the last, cut field may not, and there
  are no more fields than a row has), and says so: a `RecordingWarning` and an entry in the recording's
  ``meta["import_warnings"]`` naming the file and line. Any other malformed line stays a RecordingError naming the
  file and line. NUL bytes at the very end (a file cut by a crash, pre-allocated by the file system) are dropped with
  the same warning.
"""

from __future__ import annotations

import bz2
import gzip
import lzma
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

BOM = b"\xef\xbb\xbf"
_MAGIC = ((b"\xfd7zXZ\x00", "xz", lzma.decompress), (b"\x1f\x8b", "gzip", gzip.decompress),
          (b"BZh", "bzip2", bz2.decompress))
COMPRESSED_SUFFIXES = (".xz", ".gz", ".bz2")


class RecordingWarning(UserWarning):
    """Something was dropped or doubtful on import (the message names the file and line); the recording's
    meta["import_warnings"] keeps the same text."""


def compression_of(head: bytes) -> str | None:
    """'xz', 'gzip', 'bzip2' or None (plain) from a file's first bytes."""
    return next((name for magic, name, _ in _MAGIC if head.startswith(magic)), None)


def read_bytes(path: Path) -> bytes:
    """The file's content, decompressed when it is xz/gzip/bzip2."""
    from bench.recording import RecordingError
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RecordingError(path, None, f"cannot read ({exc.strerror or exc})") from None
    for magic, name, decompress in _MAGIC:
        if data.startswith(magic):
            try:
                return decompress(data)
            except (OSError, EOFError, ValueError, lzma.LZMAError) as exc:
                raise RecordingError(path, None, f"{name}-compressed, but cannot be decompressed: it is corrupt "
                                                 f"or was cut short ({exc})") from None
    return data


def head_text(path: Path, n_lines: int = 8) -> list[str]:
    """The first lines of a (possibly compressed) text file, for format detection; undecodable bytes replaced."""
    opener = {"xz": lzma.open, "gzip": gzip.open, "bzip2": bz2.open}
    with open(path, "rb") as fh:
        kind = compression_of(fh.read(6))
    try:
        with (opener[kind](path, "rb") if kind else open(path, "rb")) as fh:
            raw = b"".join(fh.readline() for _ in range(n_lines))
    except (OSError, EOFError, lzma.LZMAError):
        raw = b""
    return raw.removeprefix(BOM).decode("utf-8", errors="replace").splitlines()


@dataclass
class TextFile:
    """A text file's lines (no line terminators), whether its last line was terminated, and import warnings."""

    path: Path
    lines: list[str]
    terminated: bool
    warnings: list[str] = field(default_factory=list)
    cut_tail: bool = False  # the file ended inside a character or in NUL bytes: its last line is certainly cut

    def warn(self, message: str) -> None:
        self.warnings.append(message)
        warnings.warn(message, RecordingWarning, stacklevel=3)


def read_text(path) -> TextFile:
    """Lines of a UTF-8 text file (compressed or not, BOM skipped). A file that ends inside a multi-byte character
    or in NUL bytes was cut while being written: its last line is marked cut (data_rows then drops it when it is a
    data row). Undecodable bytes anywhere else are an error naming the line."""
    from bench.recording import RecordingError
    path = Path(path)
    data = read_bytes(path).removeprefix(BOM)
    stripped = data.rstrip(b"\x00")
    n_nul = len(data) - len(stripped)
    data = stripped
    cut = n_nul > 0 and not data.endswith((b"\n", b"\r"))  # the crash came inside the last line
    last_nl = data.rfind(b"\n")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start <= last_nl:
            line = data.count(b"\n", 0, exc.start) + 1
            raise RecordingError(path, f"line {line}", f"not UTF-8 text (byte {exc.start}: {exc.reason})") from None
        text = data[:last_nl + 1].decode("utf-8") + data[last_nl + 1:].decode("utf-8", errors="replace")
        cut = True
    tf = TextFile(path, text.splitlines(), text.endswith(("\n", "\r")), cut_tail=cut)
    if n_nul and not cut:
        tf.warn(f"{path}: {n_nul} NUL bytes after the last line (a crash while writing?) ignored")
    return tf


def data_rows(tf: TextFile, first: int, split: Callable[[str], list[str]], parse: Callable[[int, list[str]], list],
              n_fields: int, complete: Callable[[list[str], list[str]], bool] | None = None):
    """Parse the data lines tf.lines[first:] (0-based index; blank lines skipped): parse(line_no, fields) -> row,
    raising RecordingError for a bad line. Returns (rows, line numbers).

    The last non-blank line is dropped with a warning, instead of raising, when it is the beginning of a row cut
    mid-write: at most n_fields fields and, with its missing or cut last field taken from the line before, it
    parses. An unterminated last line that parses is kept unless `complete(fields, previous_fields)` says it is
    cut (a fixed-format logger's last number with fewer digits than its column has), or the file ended inside a
    character or in NUL bytes.
    """
    lines = tf.lines
    last = next((i for i in range(len(lines) - 1, first - 1, -1) if lines[i].strip()), None)
    rows: list[list] = []
    line_no: list[int] = []
    prev: list[str] | None = None
    for i in range(first, len(lines)):
        if not lines[i].strip():
            continue
        fields = split(lines[i])
        if i == last and prev is not None:
            cut = _is_cut(tf, i, fields, prev, parse, n_fields, complete)
            if cut is not None:
                tf.warn(f"{tf.path}: line {i + 1}: final line cut mid-write ({cut}); dropped")
                break
        rows.append(parse(i + 1, fields))
        line_no.append(i + 1)
        prev = fields
    return rows, line_no


def _is_cut(tf: TextFile, i: int, fields: list[str], prev: list[str], parse, n_fields: int, complete) -> str | None:
    """Why the last line tf.lines[i] is a row cut mid-write, or None when it is to be parsed as usual."""
    from bench.recording import RecordingError
    try:
        parse(i + 1, fields)
        ok = True
    except RecordingError as exc:
        ok, problem = False, exc.problem
    if ok:
        if tf.cut_tail:
            return "the file ends inside a character or in NUL bytes"
        if not tf.terminated and complete is not None and not complete(fields, prev):
            return "its last number has fewer digits than the same column on the line before"
        return None
    if len(fields) > n_fields or len(prev) != n_fields:
        return None
    k = len(fields)
    # the complete fields of this line, the (cut) last one and the missing ones from the line before
    probe = fields[:k - 1] + prev[k - 1:] if k else list(prev)
    try:
        parse(i + 1, probe)
    except RecordingError:
        return None  # a field before the cut is bad: not a cut row, the caller's error stands
    return problem
