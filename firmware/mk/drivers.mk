# drivers.mk - portable device drivers (firmware/drivers): the MPU9250/AK8963 driver, built by the STM32-Discovery
# image (stm32.mk) and the twin (twin.mk), and its register-level fake (the twin's simulated unit and these tests).
# driver-test: cmocka suite of the driver against the fake, plain + ASan/UBSan. Docs: docs/firmware.md, docs/stm32.md.

DRV_DIR  := $(FW)/drivers
DRV_SRC  := $(DRV_DIR)/mpu9250.c $(DRV_DIR)/fake_mpu9250.c
DRV_HDR  := $(DRV_DIR)/mpu9250.h $(DRV_DIR)/fake_mpu9250.h $(FW)/core/port.h $(FW)/core/proto_gen.h
DRV_TOUT := $(BUILD)/drivers
DRV_BINS := $(DRV_TOUT)/plain/test_mpu9250 $(DRV_TOUT)/san/test_mpu9250
ALL       += $(DRV_BINS)
TEST_RUNS += driver-test

$(DRV_TOUT)/plain/test_mpu9250: $(DRV_DIR)/tests/test_mpu9250.c $(DRV_SRC) $(DRV_HDR)
	@mkdir -p $(dir $@)
	$(CC) $(HOST_CFLAGS) $(CMOCKA_CFLAGS) -I$(DRV_DIR) -o $@ $< $(DRV_SRC) $(CMOCKA_LIBS) -lm
$(DRV_TOUT)/san/test_mpu9250: $(DRV_DIR)/tests/test_mpu9250.c $(DRV_SRC) $(DRV_HDR)
	@mkdir -p $(dir $@)
	$(CC) $(SAN_CFLAGS) $(CMOCKA_CFLAGS) -I$(DRV_DIR) -o $@ $< $(DRV_SRC) $(CMOCKA_LIBS) -lm

.PHONY: driver-test
driver-test: $(DRV_BINS)
	@fail=0; for t in $^; do echo "== cmocka $$t"; $$t || fail=1; done; test $$fail = 0
