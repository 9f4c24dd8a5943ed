"""Real boards from a bench config file (a hardware map with unit ids, like Zephyr twister's --hardware-map).

bench.yaml:

    defaults:                                  # merged into every unit (unit keys win)
      serial: {baudrate: 921600}
      can: {interface: pcan, bitrate: 1000000}
    units:
      - unit_id: 3
        name: proto-a
        serial: /dev/serial/by-id/usb-FTDI_FT232R_A50285BI-if00-port0@921600   # device path or pyserial URL
        can: {channel: PCAN_USBBUS1}            # python-can keys; or "socketcan:can0,bitrate=1000000"
      - unit_id: 4
        serial: rfc2217://bench-pi.local:4001
        can: {config_file: ~/.canrc, context: bench2}   # python-can config file section (INI)
        notes: "FTDI latency timer 16 ms by default: set it to 1 ms (setserial /dev/ttyUSB0 low_latency)"

`HardwareBoard.from_config(path, unit_id)`; a board is "alive" while its links can be opened. reset() reopens;
the protocol-level reset command is sent by the replay driver (Session.command("reset")).
"""

from __future__ import annotations

from common.errors import UserError

import os
from pathlib import Path
from typing import Any

import yaml

from bench.boards.base import Board, BoardCrashed
from bench.transport import CanLink, LinkError, SerialLink, parse_can_spec, parse_serial_spec


class BenchConfigError(UserError, ValueError):
    """The bench config file is malformed; names the file and the entry."""


def _as_dict(value: Any, kind: str) -> dict[str, Any]:
    """A link entry as the mapping of only the keys it states (so defaults are not overridden by parse defaults)."""
    if isinstance(value, dict):
        return dict(value)
    if kind == "serial":
        text = str(value).strip()
        head, sep, tail = text.rpartition("@")
        return {"url": head, "baudrate": int(tail)} if sep and tail.isdigit() and head else {"url": text}
    return parse_can_spec(value).to_dict()


def _merge(default: Any, unit: Any, kind: str) -> Any:
    if unit is None:
        return None
    merged = {**(_as_dict(default, kind) if default else {}), **_as_dict(unit, kind)}
    return parse_serial_spec(merged) if kind == "serial" else parse_can_spec(merged)


def load_bench_config(path: str | Path) -> dict[int, dict[str, Any]]:
    p = Path(os.path.expanduser(str(path)))
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise BenchConfigError(f"{p}: cannot read bench config: {exc}") from None
    except yaml.YAMLError as exc:
        raise BenchConfigError(f"{p}: not valid YAML: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("units"), list):
        raise BenchConfigError(f"{p}: expected a mapping with 'units: [...]' (see bench/boards/hardware.py)")
    defaults = data.get("defaults") or {}
    units: dict[int, dict[str, Any]] = {}
    for i, u in enumerate(data["units"]):
        where = f"{p}: units[{i}]"
        if not isinstance(u, dict) or "unit_id" not in u:
            raise BenchConfigError(f"{where}: each unit needs 'unit_id'")
        uid = u["unit_id"]
        if not isinstance(uid, int) or isinstance(uid, bool):
            raise BenchConfigError(f"{where}: unit_id {uid!r} is not an integer")
        if uid in units:
            raise BenchConfigError(f"{where}: unit_id {uid} appears twice")
        if not u.get("serial") and not u.get("can"):
            raise BenchConfigError(f"{where}: unit {uid} has neither 'serial' nor 'can'")
        try:
            ser = _merge(defaults.get("serial"), u.get("serial"), "serial")
            can = _merge(defaults.get("can"), u.get("can"), "can")
        except LinkError as exc:
            raise BenchConfigError(f"{where}: {exc}") from None
        units[uid] = {"unit_id": uid, "name": str(u.get("name") or f"unit{uid}"), "serial": ser, "can": can,
                      "notes": str(u.get("notes", ""))}
    return units


class HardwareBoard(Board):
    kind = "hardware"

    def __init__(self, *, serial: Any = None, can: Any = None, **kwargs: Any):
        super().__init__(**kwargs)
        self.serial_spec = parse_serial_spec(serial) if serial is not None and not hasattr(serial, "url") else serial
        self.can_spec = parse_can_spec(can) if can is not None and not hasattr(can, "config") else can
        self.links_offered = tuple(k for k, v in (("serial", self.serial_spec), ("can", self.can_spec)) if v)
        self._up = False
        self._error = ""

    @classmethod
    def from_config(cls, path: str | Path, unit_id: int, **kwargs: Any) -> "HardwareBoard":
        units = load_bench_config(path)
        if unit_id not in units:
            raise BenchConfigError(f"{path}: no unit {unit_id} (units: {sorted(units)})")
        u = units[unit_id]
        return cls(serial=u["serial"], can=u["can"], unit_id=unit_id, name=u["name"], **kwargs)

    def _probe(self) -> None:
        try:
            if self.serial_spec is not None:
                SerialLink(self.serial_spec).close()
            if self.can_spec is not None:
                CanLink(self.can_spec).close()
            self._error = ""
        except LinkError as exc:
            self._error = str(exc)
            raise BoardCrashed(f"{self.name}: {exc}") from exc

    def start(self) -> None:
        import time
        self._probe()
        self._up = True
        self._started_at = time.monotonic()

    def stop(self) -> None:
        self._up = False

    def is_alive(self) -> bool:
        if not self._up:
            return False
        if self.serial_spec is not None and self.serial_spec.url.startswith("/dev/"):
            return os.path.exists(self.serial_spec.url)
        return True

    def last_output(self, n: int = 40) -> str:
        return self._error


def make_board(desc: dict[str, Any], *, link: str | None = None, bench_config: str | None = None,
               **kwargs: Any) -> Board:
    """Board from a scenario/CLI description {kind: twin|qemu|hardware, unit_id, ...} (see bench.boards.parse_board).

    Nothing is started. A pair that cannot work (a link the board lacks, a hardware unit without a bench config or
    not in it) raises a UserError here, before anything runs. bench_config: the hardware map (a description's own
    `bench_config` wins, then this argument, then $PYRANAV_BENCH_CONFIG)."""
    from bench.boards import BoardSpecError, check_link
    kind = desc.get("kind", "twin")
    opts = {k: v for k, v in desc.items() if k != "kind"}
    opts.update(kwargs)
    if link is not None:
        check_link("board", desc, link)
    if kind == "twin":
        from bench.boards.twin import TwinBoard
        if link == "can":   # CAN alone: commands, status and stream_config go over ISO-TP (bench.replay.CanChannel)
            opts.setdefault("serial", None)
        return TwinBoard(can=(link == "can") or bool(opts.pop("can", False)), **opts)
    if kind == "qemu":
        from bench.boards.qemu import QemuBoard
        return QemuBoard(**opts)
    if kind == "hardware":
        cfg = opts.pop("bench_config", None) or bench_config or os.environ.get("PYRANAV_BENCH_CONFIG")
        uid = int(opts.pop("unit_id", 1))
        if not cfg:
            raise BenchConfigError(f"board hardware:{uid} needs a bench config file (the hardware map, see "
                                   "bench/boards/hardware.py): give --bench-config FILE or set PYRANAV_BENCH_CONFIG")
        board = HardwareBoard.from_config(cfg, uid, **opts)
        if link is not None and link not in board.links_offered:
            raise BenchConfigError(f"{cfg}: unit {uid} ({board.name}) has no {link} link in the bench config "
                                   f"(it lists {', '.join(board.links_offered) or 'none'})")
        return board
    raise BoardSpecError(f"unknown board kind {kind!r} (twin, qemu, hardware)")
