# Firmware build. Common flags live here; each area adds its rules in mk/*.mk and appends to
#   ALL          artefacts built by `make all`
#   TEST_RUNS    phony targets that run a test suite (cmocka, sanitized, on-target) in `make test`
#   FUZZ_SHORT   bounded fuzz runs inside `make test`;  FUZZ_LONG  long runs for `make fuzz`
# Output goes to ../build (repo root build/).

ROOT      := $(abspath ..)
FW        := $(ROOT)/firmware
BUILD     := $(ROOT)/build
PY        := $(ROOT)/.venv/bin/python

CC        ?= gcc
# C99, float32, warnings that catch float/int slips; same contraction as the ARM build so bits can match.
WARN      := -Wall -Wextra -Werror -Wdouble-promotion -Wfloat-conversion -Wshadow -Wstrict-prototypes \
             -Wmissing-prototypes -Wcast-qual -Wundef -Wpointer-arith -Wvla -Wformat=2
CSTD      := -std=c99 -ffp-contract=off
HOST_CFLAGS := $(CSTD) $(WARN) -O2 -g -I$(FW)/core -I$(FW)
SAN_CFLAGS  := $(CSTD) $(WARN) -O1 -g -fno-omit-frame-pointer -fsanitize=address,undefined \
               -fno-sanitize-recover=all -I$(FW)/core -I$(FW)
CMOCKA_CFLAGS := $(shell pkg-config --cflags cmocka 2>/dev/null)
CMOCKA_LIBS   := $(shell pkg-config --libs cmocka 2>/dev/null || echo -lcmocka)

ALL        :=
TEST_RUNS  :=
FUZZ_SHORT :=
FUZZ_LONG  :=

.PHONY: all test fuzz-short fuzz-long flash clean
all: real-all
include $(sort $(wildcard $(FW)/mk/*.mk))

real-all: $(ALL)
test: $(ALL) $(TEST_RUNS) $(FUZZ_SHORT)
	@echo "firmware: all C test suites passed"
fuzz-short: $(FUZZ_SHORT)
fuzz-long: $(FUZZ_LONG)

clean:
	rm -rf $(BUILD)
