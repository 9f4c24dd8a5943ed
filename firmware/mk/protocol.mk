# protocol.mk - protocol codecs (firmware/core/proto_*, params_gen*; generated from protocols/*.yaml) and their
# cmocka suite over the golden vectors, plain and ASan+UBSan, plus an ARM compile check of the codec sources.
# Owner: protocol. The generated C is committed, so building needs no Python; `pyranav protocol check` (run by
# pytest) fails when it is stale.

PROTO_SRC  := $(addprefix $(FW)/core/,proto_frame.c proto_gen.c proto_can.c proto_can_gen.c params_gen.c)
PROTO_HDR  := $(addprefix $(FW)/core/,proto_frame.h proto_gen.h proto_can.h proto_can_gen.h params_gen.h) \
              $(FW)/tests/proto_vectors.h
PROTO_TDIR := $(BUILD)/protocol
PROTO_ARM_CC    ?= arm-none-eabi-gcc
PROTO_ARM_FLAGS := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard $(CSTD) $(WARN) -O2 -I$(FW)/core

ALL       += $(PROTO_TDIR)/plain/test_protocol $(PROTO_TDIR)/san/test_protocol $(PROTO_TDIR)/arm/proto.stamp \
             $(PROTO_TDIR)/bench_protocol
TEST_RUNS += protocol-test protocol-test-san

$(PROTO_TDIR)/plain/test_protocol: $(FW)/tests/test_protocol.c $(PROTO_SRC) $(PROTO_HDR)
	@mkdir -p $(dir $@)
	$(CC) $(HOST_CFLAGS) $(CMOCKA_CFLAGS) -I$(FW)/tests -o $@ $< $(PROTO_SRC) $(CMOCKA_LIBS)

$(PROTO_TDIR)/san/test_protocol: $(FW)/tests/test_protocol.c $(PROTO_SRC) $(PROTO_HDR)
	@mkdir -p $(dir $@)
	$(CC) $(SAN_CFLAGS) $(CMOCKA_CFLAGS) -I$(FW)/tests -o $@ $< $(PROTO_SRC) $(CMOCKA_LIBS)

# Throughput benchmark binary (run by `pyranav bench protocol`, not part of make test).
$(PROTO_TDIR)/bench_protocol: $(FW)/tests/bench_protocol.c $(PROTO_SRC) $(PROTO_HDR)
	@mkdir -p $(dir $@)
	$(CC) $(HOST_CFLAGS) -o $@ $< $(PROTO_SRC)

# The codec must build for the Cortex-M4F with the same warnings (no libc beyond string.h).
$(PROTO_TDIR)/arm/proto.stamp: $(PROTO_SRC) $(PROTO_HDR)
	@mkdir -p $(dir $@)
	@for s in $(PROTO_SRC); do \
	  $(PROTO_ARM_CC) $(PROTO_ARM_FLAGS) -c $$s -o $(PROTO_TDIR)/arm/$$(basename $$s .c).o || exit 1; done
	@touch $@

.PHONY: protocol-test protocol-test-san
protocol-test: $(PROTO_TDIR)/plain/test_protocol
	@echo "== cmocka test_protocol (plain)"
	$<
protocol-test-san: $(PROTO_TDIR)/san/test_protocol
	@echo "== cmocka test_protocol (asan+ubsan)"
	ASAN_OPTIONS=detect_leaks=1 UBSAN_OPTIONS=print_stacktrace=1 $<

# Regenerate the generated sources when the definition changes (e.g. a new parameter in params.yaml), so the C
# build never compiles a stale table. Unchanged files keep their content; the touch records that they are current.
# Needs the .venv (make setup); a fresh clone with committed, fresh files just touches them once.
PROTO_GEN_IN  := $(addprefix $(ROOT)/protocols/,messages.yaml params.yaml golden/vectors.json spec.py codegen.py \
                   canmap.py params.py)
PROTO_GEN_OUT := $(addprefix $(FW)/core/,proto_gen.h proto_gen.c proto_can_gen.h proto_can_gen.c params_gen.h \
                   params_gen.c) $(FW)/tests/proto_vectors.h $(ROOT)/protocols/pyranav.dbc $(ROOT)/docs/protocol.md
$(PROTO_GEN_OUT) &: $(PROTO_GEN_IN)
	@if [ -x $(PY) ]; then \
	  echo "protocol: regenerating C codecs / params table / DBC from protocols/*.yaml"; \
	  cd $(ROOT) && $(PY) -c "from protocols import codegen; [print('  wrote', p) for p in codegen.write()]" \
	    || exit 1; \
	else echo "protocol: $(PY) missing (run make setup): building with the committed generated files"; fi
	@touch $(PROTO_GEN_OUT)

# On the Cortex-M4F the same suite runs in QEMU through the stm32 fragment's on-target runner: test_protocol is in
# its STM32_TTESTS list (stm32-test-target), so it is not repeated here.
