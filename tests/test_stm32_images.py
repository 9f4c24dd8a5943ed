"""The ARM images: they fit the parts, start where the Cortex-M4 expects, and only the QEMU test images use
semihosting (a bkpt 0xAB on a board without a debugger is a HardFault)."""

from __future__ import annotations

import re
import struct
import subprocess
from pathlib import Path

import pytest

from stm32_build import DISCO_APP, QEMU_APP, QEMU_BUDGET, QEMU_ECHO, TTEST_STORAGE


pytestmark = pytest.mark.usefixtures("stm32_images")   # tests/conftest.py


def sections(elf: Path) -> dict[str, tuple[int, int]]:
    out = subprocess.run(["arm-none-eabi-size", "-A", str(elf)], capture_output=True, text=True, check=True).stdout
    res = {}
    for line in out.splitlines():
        m = re.match(r"^(\.\S+)\s+(\d+)\s+(\d+)", line)
        if m:
            res[m.group(1)] = (int(m.group(2)), int(m.group(3)))
    return res


def symbol(elf: Path, name: str) -> int:
    out = subprocess.run(["arm-none-eabi-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[2] == name:
            return int(parts[0], 16)
    raise AssertionError(f"{name} not in {elf}")


@pytest.mark.parametrize("elf,flash_kib,ram_top", [
    (QEMU_APP, 1024, 0x20020000),     # 128 KiB SRAM as on a real F405 (QEMU maps 192)
    (QEMU_ECHO, 1024, 0x20020000),
    (DISCO_APP, 768, 0x20020000),     # sectors 0-9 (10, 11 = calibration)
])
def test_image_fits_and_vector_table(elf, flash_kib, ram_top):
    s = sections(elf)
    flash = sum(s[k][0] for k in (".isr_vector", ".text", ".ARM.exidx", ".data") if k in s)
    ram = sum(s[k][0] for k in (".data", ".bss", ".noinit") if k in s)
    assert flash <= flash_kib * 1024
    assert ram + 16 * 1024 <= 128 * 1024          # data + bss + 16 KiB stack fit 128 KiB
    assert s[".isr_vector"][1] == 0x08000000      # vector table at the start of flash
    # word 0 = initial stack pointer, word 1 = Reset_Handler with the Thumb bit
    raw = subprocess.run(["arm-none-eabi-objcopy", "-O", "binary", "-j", ".isr_vector", str(elf), "/dev/stdout"],
                         capture_output=True, check=True).stdout
    sp, reset = struct.unpack_from("<II", raw)
    assert sp == ram_top == symbol(elf, "_estack")
    assert reset == symbol(elf, "Reset_Handler") | 1
    assert len(raw) == 4 * (16 + 82)              # every STM32F407 vector present


def has_semihosting(elf: Path) -> bool:
    dis = subprocess.run(["arm-none-eabi-objdump", "-d", str(elf)], capture_output=True, text=True, check=True).stdout
    return re.search(r"\bbkpt\s+0x00ab\b", dis) is not None


def test_flashable_images_have_no_semihosting():
    assert not has_semihosting(DISCO_APP)
    assert not has_semihosting(QEMU_APP)
    # ... and the check would see it: the test images do use it
    assert has_semihosting(TTEST_STORAGE)
    assert has_semihosting(QEMU_BUDGET)


def test_disco_image_binaries_for_flashing():
    b = DISCO_APP.with_suffix(".bin")
    h = DISCO_APP.with_suffix(".hex")
    assert b.exists() and h.exists()
    s = sections(DISCO_APP)
    loadable = sum(s[k][0] for k in (".isr_vector", ".text", ".ARM.exidx", ".data") if k in s)
    assert loadable - 64 <= b.stat().st_size <= loadable + 1024  # alignment padding only
    # the calibration sectors (10, 11 at 0x080C0000) are never part of the image
    assert 0x08000000 + b.stat().st_size <= 0x080C0000
