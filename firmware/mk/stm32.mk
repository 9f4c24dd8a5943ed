# stm32.mk - ARM images for the STM32F4 port (firmware/ports/stm32), their host driver tests and on-target tests.
#
#   build/stm32/qemu/pyranav.elf   the core app on QEMU's netduinoplus2 (replay over USART1)
#   build/stm32/qemu/echo.elf      banner + echo, for bring-up and link throughput
#   build/stm32/qemu/ttest/*.elf   semihosting test images: the core's cmocka suites on target, exit code = failures
#   build/stm32/qemu/budget.elf    semihosting instruction-budget image (pyranav bench firmware, -icount shift=0)
#   build/stm32/disco/pyranav.elf  STM32F4-Discovery image (+ .bin/.hex for flashing)
# Targets: stm32 (the images), stm32-budget, stm32-test-target (the core's suites in QEMU), flash (openocd,
#          installed on demand). The MPU9250 driver is portable (firmware/drivers, its host tests in drivers.mk).
#          Docs: docs/stm32.md.

ARM_PREFIX ?= arm-none-eabi-
ARM_CC     := $(ARM_PREFIX)gcc
ARM_SIZE   := $(ARM_PREFIX)size
ARM_OBJCOPY := $(ARM_PREFIX)objcopy
QEMU_ARM   ?= qemu-system-arm
STM32      := $(FW)/ports/stm32
STM32_OUT  := $(BUILD)/stm32
ARM_ARCH   := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard
GIT_HASH   := $(shell cd $(ROOT) && git rev-parse --short HEAD 2>/dev/null || echo unknown)$(shell cd $(ROOT) && git diff --quiet HEAD -- firmware 2>/dev/null || echo -dirty)
ARM_OPT    ?= -O3
ARM_CFLAGS := $(ARM_ARCH) $(CSTD) $(WARN) $(ARM_OPT) -g -ffunction-sections -fdata-sections -fno-common \
              -I$(FW)/core -I$(FW) -I$(STM32) -I$(FW)/drivers -DPN_GIT_HASH='"$(GIT_HASH)"'
ARM_LDFLAGS := $(ARM_ARCH) -nostartfiles -Wl,--gc-sections -L$(STM32)/ld -Wl,--no-warn-rwx-segments
ARM_LIBS   := --specs=nano.specs -Wl,--start-group -lc -lm -lgcc -Wl,--end-group
# semihosting images: newlib's rdimon routes printf to QEMU's stdout and exit(n) to QEMU's exit code
ARM_SEMI_LIBS := --specs=rdimon.specs -Wl,--start-group -lc -lm -lgcc -lrdimon -Wl,--end-group

# The portable core, built for ARM (every firmware/core/*.c).
STM32_CORE_SRC := $(sort $(wildcard $(FW)/core/*.c))
STM32_PORT_SRC := $(STM32)/startup.c $(STM32)/stm32_sys.c $(STM32)/usart.c
STM32_QEMU_SRC := $(STM32_PORT_SRC) $(STM32)/qemu_board.c
STM32_DEPS     := $(wildcard $(STM32)/*.h $(STM32)/boards/*.h $(FW)/core/*.h $(FW)/drivers/*.h) $(STM32)/ld/sections.ld \
                  $(FW)/mk/stm32.mk

STM32_VERSION := $(shell sed -n 's/^version *= *"\(.*\)"/\1/p' $(ROOT)/pyproject.toml)
STM32_APP_DEFS := -DPN_VERSION='"$(STM32_VERSION)"'

STM32_IMAGES := $(STM32_OUT)/qemu/echo.elf
# the app images need the core's application layer (firmware/core/app.c)
ifneq ($(wildcard $(FW)/core/app.c),)
STM32_IMAGES += $(STM32_OUT)/qemu/pyranav.elf $(STM32_OUT)/disco/pyranav.elf
endif
STM32_DISCO_SRC := $(STM32_PORT_SRC) $(STM32)/spi.c $(FW)/drivers/mpu9250.c $(STM32)/bxcan.c $(STM32)/flash.c \
                   $(STM32)/iwdg.c $(STM32)/boards/disco_app.c
ALL += $(STM32_IMAGES)

# size report: text+data is what goes to flash, data+bss what is taken from RAM (stack reserved on top)
define stm32_size
	@$(ARM_SIZE) $(1) | awk -v f=$(2) -v r=$(3) 'NR==2 {printf "  %-34s flash %7d B (%5.1f%% of %d KiB)  RAM %7d B (%5.1f%% of %d KiB)\n", \
	  "$(patsubst $(STM32_OUT)/%,%,$(1))", $$1+$$2, 100*($$1+$$2)/(f*1024), f, $$2+$$3, 100*($$2+$$3)/(r*1024), r}'
endef

$(STM32_OUT)/qemu/echo.elf: $(STM32_QEMU_SRC) $(STM32)/boards/qemu_echo.c $(STM32_DEPS) $(STM32)/ld/stm32f405_qemu.ld
	@mkdir -p $(dir $@)
	$(ARM_CC) $(ARM_CFLAGS) $(ARM_LDFLAGS) -T stm32f405_qemu.ld -Wl,-Map=$(@:.elf=.map) \
	  $(STM32_QEMU_SRC) $(STM32)/boards/qemu_echo.c $(ARM_LIBS) -o $@
	$(call stm32_size,$@,1024,128)

$(STM32_OUT)/qemu/pyranav.elf: $(STM32_QEMU_SRC) $(STM32)/boards/qemu_app.c $(STM32_CORE_SRC) $(STM32_DEPS) \
                               $(STM32)/ld/stm32f405_qemu.ld
	@mkdir -p $(dir $@)
	$(ARM_CC) $(ARM_CFLAGS) $(STM32_APP_DEFS) $(ARM_LDFLAGS) -T stm32f405_qemu.ld -Wl,-Map=$(@:.elf=.map) \
	  $(STM32_QEMU_SRC) $(STM32)/boards/qemu_app.c $(STM32_CORE_SRC) $(ARM_LIBS) -o $@
	$(call stm32_size,$@,1024,128)

$(STM32_OUT)/disco/pyranav.elf: $(STM32_DISCO_SRC) $(STM32_CORE_SRC) $(STM32_DEPS) $(STM32)/ld/stm32f407vg.ld
	@mkdir -p $(dir $@)
	$(ARM_CC) $(ARM_CFLAGS) $(STM32_APP_DEFS) $(ARM_LDFLAGS) -T stm32f407vg.ld -Wl,-Map=$(@:.elf=.map) \
	  $(STM32_DISCO_SRC) $(STM32_CORE_SRC) $(ARM_LIBS) -o $@
	$(ARM_OBJCOPY) -O binary $@ $(@:.elf=.bin)
	$(ARM_OBJCOPY) -O ihex $@ $(@:.elf=.hex)
	$(call stm32_size,$@,768,128)

.PHONY: stm32 stm32-size
stm32: $(STM32_IMAGES)
stm32-size: $(STM32_IMAGES)
	@for f in $(STM32_IMAGES); do $(ARM_SIZE) $$f; done

# ---- on-target tests: the core's cmocka suites, built for the Cortex-M4F against target_test/cmocka.h and run in
# QEMU with semihosting; QEMU's exit code = failed tests. Suites are listed explicitly (a suite must fit the
# emulated RAM and use only the cmocka subset in target_test/cmocka.h).
STM32_TTESTS  ?= test_storage test_protocol test_nav test_golden test_geometry test_trig test_ekf_oracle
STM32_TT_OUT  := $(STM32_OUT)/qemu/ttest
STM32_TT_ELFS := $(addprefix $(STM32_TT_OUT)/,$(addsuffix .elf,$(STM32_TTESTS)))
STM32_TT_CFLAGS := $(ARM_CFLAGS) -I$(STM32)/target_test -I$(FW)/tests -DRP_OUT=65536u -DRP_CAN_MAX=1024u
STM32_SEMI_SRC := $(STM32)/startup.c $(STM32)/stm32_sys.c $(STM32)/target_test/semihost_main.c \
                  $(STM32)/target_test/cmocka_target.c
QEMU_SEMI := $(QEMU_ARM) -M netduinoplus2 -nographic -monitor none -serial null \
             -semihosting-config enable=on,target=native
ALL += $(STM32_TT_ELFS)
TEST_RUNS += stm32-test-target

$(STM32_TT_OUT)/%.suite.o: $(FW)/tests/%.c $(STM32_DEPS) $(wildcard $(FW)/tests/*.h) $(STM32)/target_test/cmocka.h
	@mkdir -p $(dir $@)
	$(ARM_CC) $(STM32_TT_CFLAGS) -Dmain=pn_suite_main -include $(STM32)/target_test/semihost.h -c $< -o $@

$(STM32_TT_OUT)/%.elf: $(STM32_TT_OUT)/%.suite.o $(STM32_SEMI_SRC) $(STM32_CORE_SRC) $(STM32)/ld/qemu_semihost.ld
	$(ARM_CC) $(STM32_TT_CFLAGS) $(ARM_LDFLAGS) -T qemu_semihost.ld -Wl,-Map=$(@:.elf=.map) \
	  $< $(STM32_SEMI_SRC) $(STM32_CORE_SRC) $(ARM_SEMI_LIBS) -o $@
	$(call stm32_size,$@,1024,192)

.PHONY: stm32-test-target
stm32-test-target: $(STM32_TT_ELFS)
	@fail=0; for t in $^; do echo "== on-target (QEMU netduinoplus2, semihosting) $$(basename $$t .elf)"; \
	  (cd $(FW)/tests && timeout 120 $(QEMU_SEMI) -kernel $$t); rc=$$?; \
	  if [ $$rc != 0 ]; then echo "stm32-test-target: $$(basename $$t .elf) failed (exit $$rc: failed tests, 124 timeout, 255 fault)"; fail=1; fi; \
	done; test $$fail = 0

# ---- instruction budget image (QEMU -icount shift=0 + semihosting; run by `pyranav bench firmware`)
STM32_BUDGET := $(STM32_OUT)/qemu/budget.elf
ifneq ($(wildcard $(FW)/core/app.c),)
ALL += $(STM32_BUDGET)
endif
STM32_BUDGET_CFLAGS := $(ARM_CFLAGS) -I$(STM32)/target_test -I$(STM32)/budget '-DPN_NAV_MARK(b)=pn_budget_mark(b)' \
                       -include $(STM32)/budget/budget.h
$(STM32_BUDGET): $(STM32)/budget/budget_main.c $(STM32)/budget/budget.h $(STM32_SEMI_SRC) $(STM32_CORE_SRC) \
                 $(STM32_DEPS) $(STM32)/ld/qemu_semihost.ld
	@mkdir -p $(dir $@)
	$(ARM_CC) $(STM32_BUDGET_CFLAGS) -Dpn_suite_main=pn_suite_main $(ARM_LDFLAGS) -T qemu_semihost.ld \
	  -Wl,-Map=$(@:.elf=.map) $(STM32)/budget/budget_main.c $(STM32)/startup.c $(STM32)/stm32_sys.c \
	  $(STM32)/target_test/semihost_main.c $(STM32_CORE_SRC) $(ARM_SEMI_LIBS) -o $@
	$(call stm32_size,$@,1024,192)
.PHONY: stm32-budget
stm32-budget: $(STM32_BUDGET)

# ---- flash the STM32F4-Discovery over its on-board ST-LINK/V2 with OpenOCD (installed on demand from Debian)
OPENOCD ?= openocd
OPENOCD_CFG ?= -f interface/stlink.cfg -f target/stm32f4x.cfg
.PHONY: flash stm32-openocd
stm32-openocd:
	@command -v $(OPENOCD) >/dev/null 2>&1 || { \
	  echo "flash: installing openocd (Debian package)"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get install -y -q --no-install-recommends openocd || \
	  { $$SUDO apt-get update -q && $$SUDO apt-get install -y -q --no-install-recommends openocd; }; }
flash: $(STM32_OUT)/disco/pyranav.elf stm32-openocd
	$(OPENOCD) $(OPENOCD_CFG) -c "program $< verify reset exit"
