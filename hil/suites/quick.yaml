description: "part of make test: short twin runs over serial and CAN plus CRC injection (about a minute)"
scenarios: [quick_serial_triad, quick_can_paper, quick_crc_injection]
