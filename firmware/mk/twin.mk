# twin.mk - the host twin process build/twin/pyranav-twin (core + ports/twin + the MPU9250 driver and its register
# fake from firmware/drivers: the simulated unit of --sim).
TWIN_DIR  := $(FW)/ports/twin
TWIN_SRC  := $(wildcard $(TWIN_DIR)/*.c) $(FW)/drivers/mpu9250.c $(FW)/drivers/fake_mpu9250.c
TWIN_BIN  := $(BUILD)/twin/pyranav-twin
PN_VERSION_STR := $(shell sed -n 's/^version *= *"\(.*\)"/\1/p' $(ROOT)/pyproject.toml)
PN_GIT_STR     := $(shell cd $(ROOT) && git rev-parse --short HEAD 2>/dev/null || echo unknown)$(shell cd $(ROOT) && git diff --quiet HEAD -- firmware 2>/dev/null || echo -dirty)
TWIN_DEFS := -DPN_VERSION='"$(PN_VERSION_STR)"' -DPN_GIT_HASH='"$(PN_GIT_STR)"' -DPN_BUILD_ID='"twin-$(PN_GIT_STR)"'

ALL += $(TWIN_BIN)

$(TWIN_BIN): $(TWIN_SRC) $(wildcard $(TWIN_DIR)/*.h $(FW)/drivers/*.h) $(CORE_SRC) $(CORE_HDR)
	@mkdir -p $(dir $@)
	$(CC) $(HOST_CFLAGS) -I$(TWIN_DIR) -I$(FW)/drivers $(TWIN_DEFS) -o $@ $(TWIN_SRC) $(CORE_SRC) $(HOST_LIBS)

.PHONY: twin
twin: $(TWIN_BIN)

# cmocka suite of the twin port's POSIX pieces (socketcand parser, FIFO, storage file), plain and sanitized
TWIN_TEST_SRC := $(FW)/tests/test_twin_io.c $(TWIN_DIR)/twin_io.c
TWIN_TESTS := $(BUILD)/core-tests/plain/test_twin_io $(BUILD)/core-tests/san/test_twin_io
ALL += $(TWIN_TESTS)
TEST_RUNS += twin-io-test
$(BUILD)/core-tests/plain/test_twin_io: $(TWIN_TEST_SRC) $(TWIN_DIR)/twin_io.h
	@mkdir -p $(dir $@)
	$(CC) $(HOST_CFLAGS) $(CMOCKA_CFLAGS) -I$(TWIN_DIR) -o $@ $(TWIN_TEST_SRC) $(CMOCKA_LIBS)
$(BUILD)/core-tests/san/test_twin_io: $(TWIN_TEST_SRC) $(TWIN_DIR)/twin_io.h
	@mkdir -p $(dir $@)
	$(CC) $(SAN_CFLAGS) $(CMOCKA_CFLAGS) -I$(TWIN_DIR) -o $@ $(TWIN_TEST_SRC) $(CMOCKA_LIBS)
.PHONY: twin-io-test
twin-io-test: $(TWIN_TESTS)
	@fail=0; for t in $^; do echo "== cmocka $$t"; $$t || fail=1; done; test $$fail = 0
