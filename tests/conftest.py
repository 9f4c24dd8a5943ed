"""Fixtures shared by the test modules (one copy each, in place of the per-file ones).

    twin_binary    the host twin's executable (build/twin/pyranav-twin); fails, naming the build command, when
                   it is missing (make test builds it first)
    stm32_images   the ARM images, rebuilt by `make` if their sources changed (tests/stm32_build.py)
"""
from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def twin_binary() -> Path:
    from bench.boards.twin import default_binary
    b = default_binary()
    assert b.exists(), f"twin not built ({b}): `make -C firmware all` builds it (make test does it first)"
    return b


@pytest.fixture(scope="session")
def stm32_images() -> None:
    from stm32_build import build_images      # as the qemu and stm32 tests import it (one lru_cache)
    build_images()
