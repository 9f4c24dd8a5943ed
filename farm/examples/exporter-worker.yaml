## labgrid exporter config of a worker host: twin and QEMU places (docs/farm.md).
## Run it with the pyranav agent, which starts the boards these groups describe and then labgrid-exporter:
##     pyranav farm worker farm/examples/exporter-worker.yaml --coordinator COORD:20408 --name worker-a
## Rendered by labgrid (Jinja2; `env` is the environment). Knobs, with their defaults:
##     PYRANAV_FARM_TWINS=2       twin places twin-1..N, each a twin process: serial + socketcand CAN
##     PYRANAV_FARM_QEMUS=1       QEMU places qemu-1..M, each QEMU's emulated STM32F4 (serial only)
##     PYRANAV_FARM_PORT_BASE=47000   twin-i serial = base + 2(i-1), its CAN = base + 2(i-1) + 1;
##                                    qemu-j serial = base + 100 + (j-1)
## Group names say the board kind (twin-*, qemu-*): the agent starts that board, and the farm file's places
## (farm/examples/farm.yaml) match the groups and carry the tag board=twin|qemu.
## The boards listen on 127.0.0.1: a client on another host reaches them through labgrid's SSH proxy
## (run the agent with --isolated, or set LG_PROXY=<worker host> on the client).
# set base = env.get('PYRANAV_FARM_PORT_BASE', '47000') | int
# for i in range(1, (env.get('PYRANAV_FARM_TWINS', '2') | int) + 1)
twin-{{ i }}:
  location: "{{ name }} twin {{ i }}"
  serial:
    cls: NetworkSerialPort
    host: 127.0.0.1
    port: {{ base + 2 * (i - 1) }}
    speed: 921600
    protocol: raw
  can:
    cls: NetworkService
    address: 127.0.0.1
    port: {{ base + 2 * (i - 1) + 1 }}
    username: ""
# endfor
# for j in range(1, (env.get('PYRANAV_FARM_QEMUS', '1') | int) + 1)
qemu-{{ j }}:
  location: "{{ name }} qemu {{ j }}"
  serial:
    cls: NetworkSerialPort
    host: 127.0.0.1
    port: {{ base + 100 + j - 1 }}
    speed: 921600
    protocol: raw
# endfor
