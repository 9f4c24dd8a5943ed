# twin.mk - the host twin process build/twin/pyranav-twin (core + ports/twin).
TWIN_DIR  := $(FW)/ports/twin
TWIN_SRC  := $(wildcard $(TWIN_DIR)/*.c)
TWIN_BIN  := $(BUILD)/twin/pyranav-twin
PN_VERSION_STR := $(shell sed -n 's/^version *= *"\(.*\)"/\1/p' $(ROOT)/pyproject.toml)
PN_GIT_STR     := $(shell cd $(ROOT) && git rev-parse --short HEAD 2>/dev/null || echo unknown)$(shell cd $(ROOT) && git diff --quiet HEAD -- firmware 2>/dev/null || echo -dirty)
TWIN_DEFS := -DPN_VERSION='"$(PN_VERSION_STR)"' -DPN_GIT_HASH='"$(PN_GIT_STR)"' -DPN_BUILD_ID='"twin-$(PN_GIT_STR)"'

ALL += $(TWIN_BIN)

$(TWIN_BIN): $(TWIN_SRC) $(wildcard $(TWIN_DIR)/*.h) $(CORE_SRC) $(CORE_HDR)
	@mkdir -p $(dir $@)
	$(CC) $(HOST_CFLAGS) -I$(TWIN_DIR) $(TWIN_DEFS) -o $@ $(TWIN_SRC) $(CORE_SRC) $(HOST_LIBS)

.PHONY: twin
twin: $(TWIN_BIN)
