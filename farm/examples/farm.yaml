# The lab's hardware map and its labgrid places: one file (docs/farm.md), the same format as a bench config
# (bench/boards/hardware.py). `hil run|validate --bench-config`, `calibrate --board hardware:UNIT --bench-config`
# and `bench live --board hardware:UNIT --bench-config` read `units:`; `pyranav farm places farm.yaml --labgrid
# COORD` creates / updates the places (labgrid-client create, add-match, set-tags).
defaults:
  serial: {baudrate: 921600}

units:
  # A Discovery on bench-a (docs/farm.md, "bench host"). With --labgrid its links come from its acquired place
  # (labgrid's ser2net port, the socketcand NetworkService); `serial` / `can` here are for working at bench-a
  # itself without the farm (calibrate capture, bench live): the FTDI by id and bench-a's own socketcand.
  - unit_id: 7
    name: disco-7
    serial: /dev/serial/by-id/usb-FTDI_FT232R_USB_UART_A50285BI-if00-port0
    can: "socketcand:can0,host=127.0.0.1,port=29536"
    calibration: cal/unit7.cal.json
    place: bench-a-disco7
    notes: "FTDI on USART6 (PC6/PC7); ST-LINK/V2 for OpenOCD; CAN through bench-a's PCAN-USB + socketcand"

places:
  # bench host: the unit above (exporter-bench.yaml, group disco7)
  - {name: bench-a-disco7, match: ["bench-a/disco7/*"], board: hardware, unit: 7,
     comment: "STM32F4-Discovery unit 7 on bench-a"}
  # worker hosts (exporter-worker.yaml): one place per group, named EXPORTER-GROUP
  - {name: worker-a-twin-1, match: ["worker-a/twin-1/*"], board: twin}
  - {name: worker-a-twin-2, match: ["worker-a/twin-2/*"], board: twin}
  - {name: worker-a-qemu-1, match: ["worker-a/qemu-1/*"], board: qemu}
  - {name: worker-b-twin-1, match: ["worker-b/twin-1/*"], board: twin}
  - {name: worker-b-twin-2, match: ["worker-b/twin-2/*"], board: twin}
  - {name: worker-b-qemu-1, match: ["worker-b/qemu-1/*"], board: qemu}
