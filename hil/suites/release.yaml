description: "release validation before a field walk (pyranav hil validate FIRMWARE)"
scenarios: [loop170_triad_serial, loop170_paper_serial, loop170_triad_can, stairs_triad_serial, long_walk_serial,
            standstill_drift, sensor_fault_triad, openshoe_walk2_serial, openshoe_walk44_can, quick_crc_injection,
            qemu_loop170_triad_serial, qemu_sensor_fault_triad, qemu_openshoe_walk2_serial,
            calibration_roundtrip_serial]
