"""Atomic output files: every result, report, plot and table the tools write goes through here.

A file is written to a temporary name in its own directory and moved into place with os.replace, so a reader
never sees a half-written file and an interrupted run leaves the previous version intact.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterator


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path beside `path` for a writer that wants a file name (pandas, matplotlib);
    it replaces `path` when the block ends without an exception and is removed otherwise."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write(path: str | os.PathLike, data: str | bytes) -> Path:
    """Write text (UTF-8) or bytes to `path` atomically; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    return Path(path)


def json_default(o: Any) -> Any:
    """JSON for numpy scalars and arrays (results are full of them)."""
    import numpy as np
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_json(path: str | os.PathLike, obj: Any, indent: int = 1) -> Path:
    """Write `obj` as JSON (numpy-aware, trailing newline) to `path` atomically."""
    return atomic_write(path, json.dumps(obj, indent=indent, default=json_default) + "\n")


def save_figure(fig, path: str | os.PathLike, **savefig_kw) -> Path:
    """Render a matplotlib figure (PNG unless `format` says otherwise) and write it atomically."""
    buf = io.BytesIO()
    savefig_kw.setdefault("format", Path(path).suffix.lstrip(".") or "png")
    fig.savefig(buf, **savefig_kw)
    return atomic_write(path, buf.getvalue())
