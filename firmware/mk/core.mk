# core.mk - the portable navigation core (firmware/core) built for the host, its cmocka suites (plain and
# ASan+UBSan), golden fixtures, libFuzzer harnesses and the per-block benchmark binary.
# Owner: firmware-core. Protocol files (proto_*, params_gen*) come from protocols/ (generated, not edited here).

CORE_DIR   := $(FW)/core
CORE_SRC   := $(sort $(wildcard $(CORE_DIR)/*.c))
CORE_HDR   := $(wildcard $(CORE_DIR)/*.h)
CORE_TESTS := $(filter-out test_protocol% test_twin_io,$(notdir $(basename $(wildcard $(FW)/tests/test_*.c))))
CORE_TDIR  := $(BUILD)/core-tests
# Only the host build links libm; the core itself uses float builtins (sqrtf, sinf ...) available on both targets.
HOST_LIBS  := -lm

CORE_PLAIN_BINS := $(addprefix $(CORE_TDIR)/plain/,$(CORE_TESTS))
CORE_SAN_BINS   := $(addprefix $(CORE_TDIR)/san/,$(CORE_TESTS))

ALL       += $(CORE_PLAIN_BINS) $(CORE_SAN_BINS)
TEST_RUNS += core-test core-test-san

$(CORE_TDIR)/plain/%: $(FW)/tests/%.c $(CORE_SRC) $(CORE_HDR) $(wildcard $(FW)/tests/*.h)
	@mkdir -p $(dir $@)
	$(CC) $(HOST_CFLAGS) $(CMOCKA_CFLAGS) -I$(FW)/tests -o $@ $< $(CORE_SRC) $(CMOCKA_LIBS) $(HOST_LIBS)

$(CORE_TDIR)/san/%: $(FW)/tests/%.c $(CORE_SRC) $(CORE_HDR) $(wildcard $(FW)/tests/*.h)
	@mkdir -p $(dir $@)
	$(CC) $(SAN_CFLAGS) $(CMOCKA_CFLAGS) -I$(FW)/tests -o $@ $< $(CORE_SRC) $(CMOCKA_LIBS) $(HOST_LIBS)

.PHONY: core-test core-test-san
# cmocka's exit code = number of failed tests; run every suite, fail at the end if any failed.
core-test: $(CORE_PLAIN_BINS)
	@fail=0; for t in $^; do echo "== cmocka $$(basename $$t) (plain)"; (cd $(FW)/tests && $$t) || fail=1; done; \
	  test $$fail = 0
core-test-san: $(CORE_SAN_BINS)
	@fail=0; for t in $^; do echo "== cmocka $$(basename $$t) (asan+ubsan)"; \
	  (cd $(FW)/tests && ASAN_OPTIONS=detect_leaks=1 UBSAN_OPTIONS=print_stacktrace=1 $$t) || fail=1; done; \
	  test $$fail = 0

# ctypes shim over the pipeline blocks for the golden generator and the Python comparisons (host only)
SHIM_SO := $(CORE_TDIR)/libpnshim.so
ALL += $(SHIM_SO)
$(SHIM_SO): $(FW)/tests/golden/shim.c $(CORE_SRC) $(CORE_HDR)
	@mkdir -p $(dir $@)
	$(CC) $(HOST_CFLAGS) -fPIC -shared -o $@ $< $(CORE_SRC) $(HOST_LIBS)
.PHONY: shim
shim: $(SHIM_SO)

# golden fixtures from the reference pipeline (committed; tests/test_golden_fixtures.py checks staleness)
.PHONY: golden
golden:
	$(PY) $(FW)/tests/golden/gen.py --out $(FW)/tests/golden/fixtures.h

# libFuzzer over the frame parser + command handler (clang); short bounded run in make test, long in make fuzz.
# The core is compiled per file: comparison tracing (trace-cmp, how libFuzzer learns CRCs, magic values and ids)
# stays on the input side (frame parser and codecs, command handlers, parameters, calibration checks), and is off in
# the navigation math, the sample and output paths, the record store (it reads back only what the core wrote) and the
# harness, whose compares are loop bounds, floats and self-made CRCs the fuzzer cannot steer (~30 % of the time).
# Edge coverage and ASan + UBSan stay on everywhere. Each input starts from a copy of the post-app_init state.
FUZZ_CC   ?= clang
FUZZ_DIR  := $(BUILD)/fuzz
FUZZ_BIN  := $(FUZZ_DIR)/fuzz_app
FUZZ_SEED := $(FUZZ_DIR)/seed_gen
FUZZ_CFLAGS := -std=c99 -ffp-contract=off -g -O1 -Wall -Wextra -Werror -I$(FW)/core -I$(FW)/tests -DRP_OUT=16384u -DRP_CAN_MAX=256u
FUZZ_SAN  := -fsanitize=address,undefined -fno-sanitize-recover=undefined
FUZZ_NOCMP := app app_out app_run app_store storage detector ekf fdi fusion ins nav pn_trig proto_can proto_can_gen
FUZZ_OBJ  := $(patsubst $(CORE_DIR)/%.c,$(FUZZ_DIR)/obj/%.o,$(CORE_SRC))
FUZZ_SHORT += fuzz-core-short
FUZZ_LONG  += fuzz-core-long
# short run: a fixed number of inputs from a fixed seed, so make test does the same work on every machine
FUZZ_SHORT_RUNS ?= 60000
# long run (make fuzz): FUZZ_LONG_RUNS inputs (the issue's 1e7 figure), capped at FUZZ_LONG_S seconds
FUZZ_LONG_RUNS ?= 10000000
FUZZ_LONG_S  ?= 21600

$(FUZZ_DIR)/obj/%.o: $(CORE_DIR)/%.c $(CORE_HDR)
	@mkdir -p $(dir $@)
	$(FUZZ_CC) $(FUZZ_CFLAGS) -fsanitize=fuzzer-no-link $(FUZZ_SAN) \
	  $(if $(filter $*,$(FUZZ_NOCMP)),-fno-sanitize-coverage=trace-cmp) -c $< -o $@

$(FUZZ_BIN): $(FW)/tests/fuzz/fuzz_app.c $(FUZZ_OBJ) $(CORE_HDR) $(FW)/tests/ramport.h
	@mkdir -p $(dir $@)
	$(FUZZ_CC) $(FUZZ_CFLAGS) -fsanitize=fuzzer $(FUZZ_SAN) -fno-sanitize-coverage=trace-cmp -o $@ $< $(FUZZ_OBJ) -lm

$(FUZZ_SEED): $(FW)/tests/fuzz/fuzz_app.c $(CORE_SRC) $(CORE_HDR) $(FW)/tests/ramport.h
	@mkdir -p $(dir $@)
	$(CC) $(CSTD) -O1 -I$(FW)/core -I$(FW)/tests -DFUZZ_SEED_MAIN -o $@ $< $(CORE_SRC) -lm

$(FUZZ_DIR)/corpus/.seeded: $(FUZZ_SEED)
	@mkdir -p $(dir $@)
	$(FUZZ_SEED) $(dir $@) && touch $@

.PHONY: fuzz-core-short fuzz-core-long
# crash inputs found by earlier runs, each executed once before the seeded run (a fixed bug must stay fixed)
FUZZ_REGRESSIONS := $(sort $(wildcard $(FW)/tests/fuzz/regressions/*.bin))
fuzz-core-short: $(FUZZ_BIN) $(FUZZ_DIR)/corpus/.seeded
	@echo "== libFuzzer fuzz_app: $(words $(FUZZ_REGRESSIONS)) regression input(s) (firmware/tests/fuzz/regressions)"
	@cd $(FUZZ_DIR) && ./fuzz_app $(FUZZ_REGRESSIONS) > fuzz_regressions.log 2>&1 || \
	  { cat fuzz_regressions.log; echo "fuzz: a regression input fails again"; exit 1; }
	@echo "== libFuzzer fuzz_app: $(FUZZ_SHORT_RUNS) inputs, seed 1"
	@cd $(FUZZ_DIR) && rc=0; ./fuzz_app -runs=$(FUZZ_SHORT_RUNS) -seed=1 -print_final_stats=1 \
	  -artifact_prefix=$(FUZZ_DIR)/ corpus > fuzz_short.log 2>&1 || rc=$$?; \
	  grep -E "stat::number_of_executed_units|Done|ERROR|SUMMARY|crash-|Test unit written" fuzz_short.log; exit $$rc
fuzz-core-long: $(FUZZ_BIN) $(FUZZ_DIR)/corpus/.seeded
	@echo "== libFuzzer fuzz_app: $(FUZZ_LONG_RUNS) inputs (at most $(FUZZ_LONG_S) s); log $(FUZZ_DIR)/fuzz_long.log"
	@cd $(FUZZ_DIR) && rc=0; ./fuzz_app -runs=$(FUZZ_LONG_RUNS) -max_total_time=$(FUZZ_LONG_S) -print_final_stats=1 \
	  -artifact_prefix=$(FUZZ_DIR)/ corpus > fuzz_long.log 2>&1 || rc=$$?; \
	  grep -E "stat::|Done|ERROR|SUMMARY|crash-|Test unit written" fuzz_long.log; exit $$rc

# per-block cost benchmark binary (pyranav bench firmware runs it natively and under callgrind)
BENCH_BLOCKS := $(BUILD)/bench/bench_blocks
ALL += $(BENCH_BLOCKS)
$(BENCH_BLOCKS): $(FW)/tests/bench/bench_blocks.c $(CORE_SRC) $(CORE_HDR)
	@mkdir -p $(dir $@)
	$(CC) $(CSTD) $(WARN) -O2 -g -I$(FW)/core -o $@ $< $(CORE_SRC) $(HOST_LIBS)
.PHONY: bench-blocks
bench-blocks: $(BENCH_BLOCKS)
