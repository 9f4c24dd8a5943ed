"""On-target test images in QEMU: the core's cmocka suites run on the emulated Cortex-M4F and QEMU's exit code is
the number of failed tests (SYS_EXIT_EXTENDED); a fault ends the run with 255 instead of hanging."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from stm32_build import STM32, TTEST_STORAGE

ARCH = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-std=c99", "-O2",
        "-ffp-contract=off"]
QEMU = ["qemu-system-arm", "-M", "netduinoplus2", "-nographic", "-monitor", "none", "-serial", "null",
        "-semihosting-config", "enable=on,target=native"]


pytestmark = pytest.mark.usefixtures("stm32_images")   # tests/conftest.py


def run(elf: Path, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(["timeout", "60", *QEMU, "-kernel", str(elf)], capture_output=True, text=True, cwd=cwd,
                          timeout=90)


def build_suite(tmp: Path, body: str) -> Path:
    """A cmocka suite built exactly like the firmware's on-target suites (target_test/cmocka.h, semihost_main)."""
    src = tmp / "suite.c"
    src.write_text("#include <setjmp.h>\n#include <stdarg.h>\n#include <stddef.h>\n#include <stdint.h>\n"
                   "#include <cmocka.h>\n" + body)
    inc = ["-I", str(STM32), "-I", str(STM32 / "target_test")]
    obj = tmp / "suite.o"
    subprocess.run(["arm-none-eabi-gcc", *ARCH, *inc, "-Dmain=pn_suite_main", "-include",
                    str(STM32 / "target_test" / "semihost.h"), "-c", str(src), "-o", str(obj)], check=True)
    elf = tmp / "suite.elf"
    subprocess.run(["arm-none-eabi-gcc", *ARCH, *inc, "-nostartfiles", "-L", str(STM32 / "ld"), "-T",
                    "qemu_semihost.ld", "-Wl,--no-warn-rwx-segments", str(obj), str(STM32 / "startup.c"),
                    str(STM32 / "stm32_sys.c"), str(STM32 / "target_test" / "semihost_main.c"),
                    str(STM32 / "target_test" / "cmocka_target.c"), "--specs=rdimon.specs", "-lc", "-lm",
                    "-lrdimon", "-o", str(elf)], check=True)
    return elf


def test_core_storage_suite_passes_on_target():
    r = run(TTEST_STORAGE, cwd=TTEST_STORAGE.parents[4] / "firmware" / "tests")
    assert r.returncode == 0, r.stdout[-2000:]
    assert "[  PASSED  ] 8 test(s)." in r.stdout   # test_storage.c
    assert r.stdout.count("[       OK ]") == 8


def test_exit_code_is_the_failure_count(tmp_path):
    elf = build_suite(tmp_path, """
static void t_ok(void **s) { (void)s; assert_int_equal(2, 2); }
static void t_int(void **s) { (void)s; assert_int_equal(1, 2); }
static void t_mem(void **s) { (void)s; uint8_t a[3] = {1, 2, 3}, b[3] = {1, 2, 4}; assert_memory_equal(a, b, 3); }
static void t_float(void **s) { (void)s; assert_float_equal(1.0f, 1.5f, 0.1f); }
int main(void) {
    const struct CMUnitTest t[] = {cmocka_unit_test(t_ok), cmocka_unit_test(t_int), cmocka_unit_test(t_mem),
                                   cmocka_unit_test(t_float)};
    return cmocka_run_group_tests_name("neg", t, NULL, NULL);
}
""")
    r = run(elf)
    assert r.returncode == 3, r.stdout
    assert "[  PASSED  ] 1 test(s)." in r.stdout and "[  FAILED  ] 3 test(s)." in r.stdout
    assert "1 (0x1) != 2 (0x2)" in r.stdout
    assert "first difference at 2" in r.stdout


def test_fault_exits_255_instead_of_hanging(tmp_path):
    elf = build_suite(tmp_path, """
static void t_fault(void **s) { (void)s; volatile uint32_t *p = (volatile uint32_t *)0xE0100000u; *p = 1u; (void)*p; }
int main(void) {
    const struct CMUnitTest t[] = {cmocka_unit_test(t_fault)};
    return cmocka_run_group_tests_name("fault", t, NULL, NULL);
}
""")
    r = run(elf)
    assert r.returncode == 255, (r.returncode, r.stdout)
    assert "[  FAULT   ] exception 3" in r.stdout   # HardFault (bus fault escalated)
