"""Where the shared real datasets live: $PYRANAV_DATASETS, else <repo>/../shared/datasets."""

from __future__ import annotations

from common.errors import UserError

import os
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
ENV_VAR = "PYRANAV_DATASETS"


class DatasetsMissing(UserError, FileNotFoundError):
    """The shared datasets (or a part of them) are not on this machine."""


def datasets_root(required: bool = True) -> Path | None:
    """The datasets directory; raises DatasetsMissing (or returns None if not required) when absent."""
    env = os.environ.get(ENV_VAR)
    root = Path(env) if env else REPO.parent / "shared" / "datasets"
    if root.is_dir():
        return root
    if required:
        how = f"${ENV_VAR}={env}" if env else f"default {root} (set ${ENV_VAR} to override)"
        raise DatasetsMissing(f"shared datasets not found: {how} is not a directory")
    return None


def openshoe_walks(required: bool = True) -> list[Path]:
    """The OpenShoe closed-loop walks (walk_*.txt), sorted by name."""
    root = datasets_root(required)
    if root is None:
        return []
    walks = sorted((root / "openshoe").glob("walk_*.txt"))
    if not walks and required:
        raise DatasetsMissing(f"no OpenShoe walks (walk_*.txt) in {root / 'openshoe'}")
    return walks
