"""Where the real datasets live: the repository's datasets/ folder, or $PYRANAV_DATASETS when set (an override,
e.g. ../shared/datasets). Files may be stored compressed (walk.txt.xz): the importers read them directly.

    root, source = location()              # (Path, "repository datasets/" or "$PYRANAV_DATASETS")
    openshoe_walks()                       # [.../openshoe/walk_100521_2.txt.xz, ...]
    resolve("openshoe/walk_100521_2.txt")  # the file, or its compressed copy (.xz/.gz/.bz2) when that is what exists
    verify()                               # SHA-256 of every decompressed file against datasets/SHA256SUMS
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from common.errors import UserError

REPO = Path(__file__).resolve().parent.parent
REPO_DATASETS = REPO / "datasets"
ENV_VAR = "PYRANAV_DATASETS"
COMPRESSED_SUFFIXES = (".xz", ".gz", ".bz2")  # what bench.importers.text decompresses
SUMS = "SHA256SUMS"


class DatasetsMissing(UserError, FileNotFoundError):
    """The datasets (or a part of them) are not where they were looked for."""


def location() -> tuple[Path, str]:
    """(the datasets directory in use, which one it is: '$PYRANAV_DATASETS' or 'repository datasets/')."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env), f"${ENV_VAR}"
    return REPO_DATASETS, "repository datasets/"


def datasets_root(required: bool = True) -> Path | None:
    """The datasets directory; raises DatasetsMissing (or returns None if not required) when absent."""
    root, source = location()
    if root.is_dir():
        return root
    if required:
        how = f"${ENV_VAR}={root}" if source.startswith("$") else f"{root} (the repository's datasets/)"
        raise DatasetsMissing(f"datasets not found: {how} is not a directory")
    return None


def resolve(relpath: str | Path, root: Path | None = None) -> Path:
    """relpath under the datasets root (or any path when root is given as its parent): the file itself when it
    exists, else its compressed copy NAME.xz / .gz / .bz2; the plain path when neither exists (the caller reports
    it missing)."""
    p = Path(relpath)
    if root is not None or not p.is_absolute():
        p = (root or datasets_root(required=False) or location()[0]) / p
    if p.exists():
        return p
    for suf in COMPRESSED_SUFFIXES:
        c = p.with_name(p.name + suf)
        if c.is_file():
            return c
    return p


def logical_name(path: Path) -> str:
    """walk_100521_2.txt for walk_100521_2.txt.xz (the name without the compression suffix)."""
    return path.name[: -len(path.suffix)] if path.suffix in COMPRESSED_SUFFIXES else path.name


def openshoe_walks(required: bool = True) -> list[Path]:
    """The OpenShoe closed-loop walks (walk_*.txt, compressed or not; one file per walk), sorted by name."""
    root = datasets_root(required)
    if root is None:
        return []
    found: dict[str, Path] = {}
    for p in sorted((root / "openshoe").glob("walk_*.txt*")):
        name = logical_name(p)
        if name.endswith(".txt") and (name not in found or p.name == name):  # prefer the plain file when both
            found[name] = p
    if not found and required:
        raise DatasetsMissing(f"no OpenShoe walks (walk_*.txt or walk_*.txt.xz) in {root / 'openshoe'}")
    return [found[k] for k in sorted(found)]


def expected_sums(root: Path = REPO_DATASETS) -> dict[str, str]:
    """{relative path of the original (decompressed) file: SHA-256 hex} from root/SHA256SUMS."""
    sums = {}
    f = root / SUMS
    for i, line in enumerate(f.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 2 or len(parts[0]) != 64:
            raise DatasetsMissing(f"{f}, line {i}: expected '<sha256>  <path>', got {line!r}")
        sums[parts[1].lstrip("*")] = parts[0]
    return sums


def verify(root: Path | None = None) -> list[dict]:
    """Check every file listed in the repository's SHA256SUMS under root (default: the folder in use): one entry per
    file {name, path, sha256, ok}; a missing file has path None and ok False."""
    from bench.importers.text import read_bytes
    root = root or location()[0]
    out = []
    for rel, want in expected_sums().items():
        p = resolve(rel, root)
        if not p.is_file():
            out.append({"name": rel, "path": None, "sha256": None, "expected": want, "ok": False})
            continue
        got = hashlib.sha256(read_bytes(p)).hexdigest()
        out.append({"name": rel, "path": str(p), "sha256": got, "expected": want, "ok": got == want})
    return out
