## labgrid exporter config of a bench host (docs/farm.md): an STM32F4-Discovery, unit 7 of farm.yaml.
##     labgrid-exporter -c COORD:20408 -n bench-a farm/examples/exporter-bench.yaml
## (plain labgrid-exporter: these are labgrid's own exports, the pyranav worker agent has nothing to start here)
## Needs on bench-a: ser2net (Debian package `ser2net`; labgrid serves USB serial ports through it while a place
## is acquired), openocd (flashing), socketcand (the CAN adapter as a network service), udev rules giving the
## FTDI and the ST-LINK stable serial numbers (ID_SERIAL_SHORT below: `udevadm info /dev/ttyUSB0`).
disco7:
  location: "bench-a, shelf 2, unit 7"
  ## the link: USART6 (PC6 TX / PC7 RX) on an FTDI adapter at 921600 baud. Exported through ser2net, a client
  ## sees it as a NetworkSerialPort (rfc2217) named `serial`.
  serial:
    cls: USBSerialPort
    match:
      ID_SERIAL_SHORT: A50285BI
    speed: 921600
  ## the on-board ST-LINK/V2 (0483:3748): labgrid's OpenOCDDriver flashes through it
  ## (`labgrid-client -c farm/examples/env-bench.yaml -p bench-a-disco7 bootstrap build/stm32/disco/pyranav.elf`)
  debugger:
    cls: USBDebugger
    match:
      ID_SERIAL_SHORT: 066DFF495051717867162539
  ## the CAN adapter (PCAN-USB, SocketCAN can0 at 1 Mbit/s) as a socketcand server: labgrid has no CAN resource,
  ## so it is a NetworkService named `can`; the bench speaks socketcand through python-can. On bench-a:
  ##   ip link set can0 type can bitrate 1000000 && ip link set can0 up
  ##   socketcand -i can0 -l eth0 -p 29536
  can:
    cls: NetworkService
    address: "{{ hostname }}"
    port: 29536
    username: ""
