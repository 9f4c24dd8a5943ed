description: "make hil: the full regression on the emulated boards (twin over serial and CAN, QEMU STM32F4 over its USART) and the calibration round trip of a simulated unit"
scenarios: [quick_serial_triad, quick_can_paper, quick_crc_injection, loop170_triad_serial, loop170_paper_serial,
            loop170_triad_can, stairs_triad_serial, long_walk_serial, standstill_drift, sensor_fault_triad,
            openshoe_walk2_serial, openshoe_walk44_can,
            qemu_quick_serial, qemu_loop170_triad_serial, qemu_sensor_fault_triad, qemu_openshoe_walk2_serial,
            calibration_roundtrip_serial]
