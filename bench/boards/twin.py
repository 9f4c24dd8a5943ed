"""The host twin (build/twin/pyranav-twin) as a board: a spawned process with a pty or TCP serial and a
socketcand CAN server on 127.0.0.1.

    TwinBoard(serial="pty", can=True, storage=None, unit_id=1, sensors=None, binary=None, unit=None)

serial: "pty" (default) or "tcp" (loopback TCP, free port picked), or None for no serial link (the board offers
        none: the twin still makes its pty, which nothing opens; over CAN everything goes through ISO-TP).
can:    True -> the twin's socketcand server (free port picked); python-can connects with interface=socketcand.
storage: calibration storage file (default: none, the twin keeps its A/B slots in RAM; kept across reset()).
unit_id (0..2^32-1) and sensors (1..4, default 4): the unit's identity and fitted sensors, which an uploaded
calibration must match (the twin's --unit-id / --sensors).
unit:   a simulated unit (bench.unit): a unit spec file (YAML/JSON) or mapping. The twin then runs with --sim (four
        MPU9250/AK8963 register fakes behind the real driver: LIVE mode works), the bench connects the unit's
        control channel (`board.sim`, a bench.unit.SimUnit) and powers the unit on; unit_id and sensors come from the
        spec, and a spec file's unit keeps its A/B storage beside it (SPEC stem + ".storage") unless `storage`
        says otherwise (unit_storage=False: storage None is RAM, as without a unit). `clock`: "lockstep" (the
        unit's clock follows the bench's samples: deterministic, fast) or "realtime". `sim=True` without a unit:
        the bare --sim endpoint (`board.sim_addr`).
The binary defaults to $PYRANAV_TWIN or <repo>/build/twin/pyranav-twin.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path
from typing import Any

from bench.boards.base import BoardError, ProcessBoard
from bench.transport import parse_can_spec, parse_serial_spec

REPO = Path(__file__).resolve().parents[2]


def default_binary() -> Path:
    env = os.environ.get("PYRANAV_TWIN")
    return Path(env) if env else REPO / "build" / "twin" / "pyranav-twin"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class TwinBoard(ProcessBoard):
    kind = "twin"

    def __init__(self, *, serial: str | None = "pty", can: bool = False, storage: str | None = None,
                 binary: str | Path | None = None, extra_args: list[str] | None = None, sensors: int | None = None,
                 unit: Any = None, clock: str = "lockstep", sim: bool = False, unit_storage: bool = True,
                 **kwargs: Any):
        kwargs.setdefault("start_timeout", 10.0)
        self.unit = None
        if unit is not None:
            from bench.unit.spec import load_unit
            self.unit = load_unit(unit)
            if kwargs.get("unit_id") is None:
                kwargs["unit_id"] = self.unit.unit_id
            sensors = self.unit.n if sensors is None else sensors
            if storage is None and unit_storage and self.unit.path is not None:
                storage = str(self.unit.path.with_name(self.unit.path.name.rsplit(".", 1)[0] + ".storage"))
        if kwargs.get("unit_id") is None:
            kwargs.pop("unit_id", None)
        if clock not in ("lockstep", "realtime"):
            raise BoardError(f"twin clock {clock!r}: expected 'lockstep' or 'realtime'")
        super().__init__(**kwargs)
        self.want_sim = bool(sim) or self.unit is not None
        self.clock = clock
        self.sim = None             # bench.unit.SimUnit once started (with a unit)
        self.sim_addr: tuple[str, int] | None = None
        self.binary = Path(binary) if binary else default_binary()
        self.serial_mode = serial
        self.want_can = can
        self.extra_args = list(extra_args or [])
        self.storage = storage
        self.sensors = sensors
        self.links_offered = tuple(k for k, on in (("serial", serial), ("can", can)) if on)

    def command(self) -> list[str]:
        if not self.binary.exists():
            raise BoardError(f"twin binary {self.binary} does not exist: run `make build` (or set PYRANAV_TWIN)")
        argv = [str(self.binary), "--unit-id", str(self.unit_id)]
        if self.storage is not None:
            argv += ["--storage", str(self.storage)]   # without it the twin keeps storage in RAM
        if self.sensors is not None:
            argv += ["--sensors", str(self.sensors)]
        if self.serial_mode == "pty":
            argv += ["--serial", "pty"]
        elif self.serial_mode == "tcp":
            argv += ["--serial", "tcp:0"]             # 0 = ephemeral port, announced on stdout
        if self.want_can:
            argv += ["--can", "tcp:0"]
        if self.want_sim:
            argv += ["--sim", "tcp:0"]
        return argv + self.extra_args

    def start(self) -> None:
        self.serial_spec = None
        self.can_spec = None
        self.sim_addr = None
        super().start()
        if self.serial_mode and self.serial_spec is None:
            self.stop()
            raise BoardError(f"{self.name}: READY without a SERIAL announcement", self.last_output())
        if self.want_can and self.can_spec is None:
            self.stop()
            raise BoardError(f"{self.name}: READY without a CAN announcement", self.last_output())
        if self.want_sim and self.sim_addr is None:
            self.stop()
            raise BoardError(f"{self.name}: READY without a SIM announcement", self.last_output())
        if self.unit is not None:
            from bench.unit.channel import SimChannelError
            from bench.unit.sim import SimUnit
            try:
                self.sim = SimUnit(self.unit, *self.sim_addr, lockstep=self.clock == "lockstep")
                self.sim.power_on()       # the unit's chips, then the driver's bring-up
            except SimChannelError as exc:
                self.stop()
                raise BoardError(f"{self.name}: simulated unit: {exc}", self.last_output()) from None

    def stop(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None
        super().stop()

    def on_line(self, line: str) -> None:
        parts = line.split()
        if len(parts) >= 3 and parts[0] == "SERIAL" and self.serial_mode:   # serial=None: the twin's pty unused
            if parts[1] == "pty":
                self.serial_spec = parse_serial_spec(parts[2])
            elif parts[1] == "tcp":
                self.serial_spec = parse_serial_spec(f"socket://{parts[2]}")
        elif len(parts) >= 3 and parts[0] == "SIM" and parts[1] == "tcp":
            host, _, port = parts[2].rpartition(":")
            self.sim_addr = (host, int(port))
        elif len(parts) >= 4 and parts[0] == "CAN" and parts[1] == "socketcand":
            host, _, port = parts[2].rpartition(":")
            self.can_spec = parse_can_spec({"interface": "socketcand", "channel": parts[3], "host": host,
                                            "port": int(port), "tcp_tune": True})

