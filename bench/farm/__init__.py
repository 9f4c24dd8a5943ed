"""The board farm on labgrid (docs/farm.md): discovery and locking are labgrid's, the bench only maps places to
boards.

    client.py   FarmClient: one labgrid coordinator session (gRPC) in a background thread: places, resources,
                acquire / release, the endpoints of an acquired place, whether it was lost
    places.py   which places can run a scenario (board kind tag, --places pattern, the hardware map's place of a
                unit) and the farm file's `places:` section (created with `pyranav farm places`)
    board.py    PlaceBoard: a board that already runs on a farm place, reached over its exported endpoints and
                reset through the protocol between scenarios
    worker.py   the per-host agent of a worker host: starts the twin / QEMU boards its labgrid exporter config
                describes, runs labgrid-exporter, restarts a board that dies, stops them all with the exporter
    local.py    a whole farm on loopback (coordinator + worker agents), for the tests and `pyranav bench farm`
    cli.py      `pyranav farm worker|places|status|release`, `pyranav bench farm`

The mapping onto labgrid's resource types (labgrid has no CAN resource and no "board" resource):
    serial link  NetworkSerialPort (host, port, speed, protocol raw | rfc2217): a twin's or QEMU's TCP serial on a
                 worker; on a bench host a USBSerialPort, which labgrid's exporter serves through ser2net and
                 publishes as a NetworkSerialPort
    CAN link     NetworkService named `can` (address, port; username unused, ""): a socketcand server, which
                 python-can's `socketcand` interface speaks; the bus name is the place tag `can_bus` (default can0)
    flashing     USBDebugger (exported as NetworkUSBDebugger) for labgrid's OpenOCDDriver (`labgrid-client
                 bootstrap`); the bench does not flash
    board kind   the place tag `board` = twin | qemu | hardware; a hardware place also carries `unit` = unit id
"""
