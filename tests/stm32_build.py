"""Shared by tests/test_stm32_*.py and tests/test_qemu_*.py: the ARM images, rebuilt if the sources changed.

A stale image is the classic way to test yesterday's firmware (the core changes under it), so the first test that
needs an image runs `make -C firmware stm32 stm32-budget` (a no-op when everything is up to date)."""

from __future__ import annotations

import fcntl
import shutil
import subprocess
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "build" / "stm32"
QEMU_APP = OUT / "qemu" / "pyranav.elf"
QEMU_ECHO = OUT / "qemu" / "echo.elf"
QEMU_BUDGET = OUT / "qemu" / "budget.elf"
DISCO_APP = OUT / "disco" / "pyranav.elf"
TTEST_STORAGE = OUT / "qemu" / "ttest" / "test_storage.elf"
STM32 = REPO / "firmware" / "ports" / "stm32"


@contextmanager
def _build_lock():
    """One `make` at a time across pytest-xdist workers: two makes writing the same objects race."""
    (REPO / "build").mkdir(exist_ok=True)
    with open(REPO / "build" / ".tests-make.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        yield


@lru_cache(maxsize=1)
def build_images() -> None:
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        assert shutil.which(tool), f"{tool} not installed: run `make setup`"
    with _build_lock():
        r = subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), "stm32", "stm32-budget",
                            str(TTEST_STORAGE)], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, f"ARM build failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"


@lru_cache(maxsize=1)
def build_twin() -> None:
    """The host twin from the same core sources (for QEMU-vs-twin comparisons; a stale twin would compare two
    different cores)."""
    with _build_lock():
        r = subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), "twin"], capture_output=True, text=True,
                           timeout=900)
    assert r.returncode == 0, f"twin build failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
