# labgrid environment config for working with the Discovery place by hand (docs/farm.md): console and flashing.
#   labgrid-client -c farm/examples/env-bench.yaml -p bench-a-disco7 acquire
#   labgrid-client -c farm/examples/env-bench.yaml -p bench-a-disco7 bootstrap build/stm32/disco/pyranav.elf
#   labgrid-client -c farm/examples/env-bench.yaml -p bench-a-disco7 release
# The HIL runner does not need this file: `hil run --labgrid` reads the place's resources itself.
targets:
  main:
    resources:
      RemotePlace:
        name: bench-a-disco7
    drivers:
      SerialDriver: {}
      OpenOCDDriver:
        board_config: stm32f4discovery.cfg
        load_commands:
          - "init"
          - "reset halt"
          - "program {filename} verify"
          - "reset run"
          - "shutdown"
tools:
  openocd: openocd
