"""Real boards from a bench config file, the lab's hardware map (like Zephyr twister's --hardware-map).

One file names each unit: its links for direct use at a bench (calibrate, bench live, hil without a farm), its
calibration file and its labgrid place; on a farm it also lists the places (docs/farm.md). bench.yaml / farm.yaml:

    defaults:                                  # merged into every unit (unit keys win)
      serial: {baudrate: 921600}
      can: {interface: pcan, bitrate: 1000000}
    units:
      - unit_id: 3
        name: proto-a
        serial: /dev/serial/by-id/usb-FTDI_FT232R_A50285BI-if00-port0@921600   # device path or pyserial URL
        can: {channel: PCAN_USBBUS1}            # python-can keys; or "socketcan:can0,bitrate=1000000"
        calibration: cal/unit3.cal.json         # its calibration file (relative to this file)
        place: bench-a-disco3                   # its labgrid place (hil run/validate --labgrid)
      - unit_id: 4
        serial: rfc2217://bench-pi.local:4001
        can: {config_file: ~/.canrc, context: bench2}   # python-can config file section (INI)
        notes: "FTDI latency timer 16 ms by default: set it to 1 ms (setserial /dev/ttyUSB0 low_latency)"
      - unit_id: 7
        place: bench-b-disco7                   # only on the farm: links come from the acquired place
    places:                                     # the farm's labgrid places (`pyranav farm places FILE`)
      - {name: bench-a-disco3, match: [bench-a/disco3/*], board: hardware, unit: 3}
      - {name: worker-a-twin-1, match: [worker-a/twin-1/*], board: twin}

Unit keys: unit_id (required), name, serial, can, calibration, place, notes; a unit needs serial, can or place.
Place keys: name, match (labgrid resource match pattern(s) exporter/group/cls[/name]), board (twin | qemu |
hardware: the place tag `board`), unit (the unit id of a hardware place: tag `unit`), tags (more labgrid tags),
comment. Unknown keys are refused, naming the file and the entry.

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
from protocols.spec import LINK_KINDS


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


UNIT_KEYS = ("unit_id", "name", "serial", "can", "calibration", "place", "notes")
PLACE_KEYS = ("name", "match", "board", "unit", "tags", "comment")
TOP_KEYS = ("defaults", "units", "places")
PLACE_BOARDS = ("twin", "qemu", "hardware")


def _read_map(path: str | Path) -> tuple[Path, dict[str, Any]]:
    p = Path(os.path.expanduser(str(path)))
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise BenchConfigError(f"{p}: cannot read bench config: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{p}:{mark.line + 1}:{mark.column + 1}" if mark is not None else str(p)
        raise BenchConfigError(f"{where}: not valid YAML: {getattr(exc, 'problem', None) or exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("units", []), list):
        raise BenchConfigError(f"{p}: expected a mapping with 'units: [...]' (see bench/boards/hardware.py)")
    bad = sorted(set(data) - set(TOP_KEYS))
    if bad:
        raise BenchConfigError(f"{p}: unknown key(s) {', '.join(map(str, bad))} (expected {', '.join(TOP_KEYS)})")
    if "units" not in data and "places" not in data:
        raise BenchConfigError(f"{p}: expected 'units: [...]' and/or 'places: [...]' (see bench/boards/hardware.py)")
    return p, data


def load_bench_config(path: str | Path) -> dict[int, dict[str, Any]]:
    """The units of a hardware map: {unit_id: {unit_id, name, serial, can, calibration, place, notes}}."""
    p, data = _read_map(path)
    defaults = data.get("defaults") or {}
    units: dict[int, dict[str, Any]] = {}
    for i, u in enumerate(data.get("units") or []):
        where = f"{p}: units[{i}]"
        if not isinstance(u, dict) or "unit_id" not in u:
            raise BenchConfigError(f"{where}: each unit needs 'unit_id'")
        uid = u["unit_id"]
        if not isinstance(uid, int) or isinstance(uid, bool):
            raise BenchConfigError(f"{where}: unit_id {uid!r} is not an integer")
        bad = sorted(set(u) - set(UNIT_KEYS))
        if bad:
            raise BenchConfigError(f"{where}: unknown key(s) {', '.join(map(str, bad))} (expected "
                                   f"{', '.join(UNIT_KEYS)})")
        if uid in units:
            raise BenchConfigError(f"{where}: unit_id {uid} appears twice")
        if not u.get("serial") and not u.get("can") and not u.get("place"):
            raise BenchConfigError(f"{where}: unit {uid} has neither 'serial' nor 'can' nor a labgrid 'place'")
        for key in ("place", "calibration", "name"):
            if u.get(key) is not None and not isinstance(u[key], str):
                raise BenchConfigError(f"{where}: {key} must be a string, not {u[key]!r}")
        try:
            ser = _merge(defaults.get("serial"), u.get("serial"), "serial")
            can = _merge(defaults.get("can"), u.get("can"), "can")
        except LinkError as exc:
            raise BenchConfigError(f"{where}: {exc}") from None
        cal = u.get("calibration")
        if cal:
            cal = str((p.parent / os.path.expanduser(cal)).resolve())
        units[uid] = {"unit_id": uid, "name": str(u.get("name") or f"unit{uid}"), "serial": ser, "can": can,
                      "calibration": cal, "place": u.get("place"), "notes": str(u.get("notes", ""))}
    return units


def load_places(path: str | Path) -> list[dict[str, Any]]:
    """The `places:` section: [{name, match: [patterns], tags: {board: ..., unit: ...}, comment}], checked (labgrid
    match patterns exporter/group/cls[/name]; a hardware place names a unit of the map, and that unit's `place`
    is this place)."""
    p, data = _read_map(path)
    units = load_bench_config(p) if data.get("units") else {}
    out: list[dict[str, Any]] = []
    seen: set[str] = set()
    raw = data.get("places") or []
    if not isinstance(raw, list):
        raise BenchConfigError(f"{p}: places must be a list")
    for i, e in enumerate(raw):
        where = f"{p}: places[{i}]"
        if not isinstance(e, dict) or not isinstance(e.get("name"), str) or not e["name"]:
            raise BenchConfigError(f"{where}: each place needs a 'name'")
        bad = sorted(set(e) - set(PLACE_KEYS))
        if bad:
            raise BenchConfigError(f"{where}: unknown key(s) {', '.join(map(str, bad))} (expected "
                                   f"{', '.join(PLACE_KEYS)})")
        name = e["name"]
        if name in seen:
            raise BenchConfigError(f"{where}: place {name} appears twice")
        seen.add(name)
        match = e.get("match")
        match = [match] if isinstance(match, str) else match
        if not match or not all(isinstance(m, str) and 2 <= m.count("/") <= 3 for m in match):
            raise BenchConfigError(f"{where}: match must be labgrid resource pattern(s) 'exporter/group/cls' or "
                                   f"'exporter/group/cls/name', not {e.get('match')!r}")
        tags = e.get("tags") or {}
        if not isinstance(tags, dict):
            raise BenchConfigError(f"{where}: tags must be a mapping")
        tags = {str(k): str(v) for k, v in tags.items()}
        board = e.get("board", tags.get("board"))
        if board not in PLACE_BOARDS:
            raise BenchConfigError(f"{where}: board {board!r} is not one of {', '.join(PLACE_BOARDS)}")
        tags["board"] = board
        if board == "hardware":
            uid = e.get("unit", tags.get("unit"))
            try:
                uid = int(uid)
            except (TypeError, ValueError):
                raise BenchConfigError(f"{where}: a hardware place needs 'unit: N' (a unit id of the map)") from None
            if units and uid not in units:
                raise BenchConfigError(f"{where}: unit {uid} is not in the map's units ({sorted(units)})")
            if units and units[uid]["place"] != name:
                raise BenchConfigError(f"{where}: unit {uid} names place {units[uid]['place']!r}, not {name!r}")
            tags["unit"] = str(uid)
        elif "unit" in e:
            raise BenchConfigError(f"{where}: 'unit' is for hardware places only")
        out.append({"name": name, "match": list(match), "tags": tags, "comment": str(e.get("comment") or "")})
    return out


class HardwareBoard(Board):
    kind = "hardware"

    def __init__(self, *, serial: Any = None, can: Any = None, **kwargs: Any):
        super().__init__(**kwargs)
        self.serial_spec = parse_serial_spec(serial) if serial is not None and not hasattr(serial, "url") else serial
        self.can_spec = parse_can_spec(can) if can is not None and not hasattr(can, "config") else can
        self.links_offered = tuple(k for k, v in zip(LINK_KINDS, (self.serial_spec, self.can_spec)) if v)
        self._up = False
        self._error = ""
        self.calibration: str | None = None   # the unit's calibration file (hardware map)
        self.place: str | None = None         # the unit's labgrid place (hardware map)

    @classmethod
    def from_config(cls, path: str | Path, unit_id: int, **kwargs: Any) -> "HardwareBoard":
        units = load_bench_config(path)
        if unit_id not in units:
            raise BenchConfigError(f"{path}: no unit {unit_id} (units: {sorted(units)})")
        u = units[unit_id]
        board = cls(serial=u["serial"], can=u["can"], unit_id=unit_id, name=u["name"], **kwargs)
        board.calibration = u["calibration"]
        board.place = u["place"]
        return board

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
        if link is not None and link not in board.links_offered and board.place and not board.links_offered:
            raise BenchConfigError(f"{cfg}: unit {uid} ({board.name}) is reached only through its labgrid place "
                                   f"{board.place}: run with --labgrid ADDRESS (or give the unit a {link} link)")
        if link is not None and link not in board.links_offered:
            raise BenchConfigError(f"{cfg}: unit {uid} ({board.name}) has no {link} link in the bench config "
                                   f"(it lists {', '.join(board.links_offered) or 'none'})")
        return board
    raise BoardSpecError(f"unknown board kind {kind!r} (twin, qemu, hardware)")
