"""Which farm places can run a scenario.

A scenario's board description (bench.boards.parse_board) becomes a `Need`:
    twin            a place tagged board=twin
    qemu            a place tagged board=qemu
    hardware:UNIT   exactly the place the hardware map names for that unit (its `place:`), tagged board=hardware
and `--places PATTERN` (shell patterns, comma-separated, on the place name, like `labgrid-client -p`) narrows
every need. The scenario's link must be one the place offers (a twin place without a `can` NetworkService cannot
run a CAN scenario); that is checked on the acquired place's endpoints.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass
from typing import Any, Iterable

from common.errors import UserError


class PlaceMatchError(UserError):
    """A scenario no farm place can ever run (nothing is started)."""


@dataclass(frozen=True)
class Need:
    kind: str                       # twin | qemu | hardware
    unit_id: int | None = None
    place: str | None = None        # hardware: the hardware map's place of the unit

    def describe(self) -> str:
        if self.kind == "hardware":
            return f"hardware unit {self.unit_id} (place {self.place})"
        return f"a {self.kind} place (tag board={self.kind})"


def need_for(board: dict[str, Any], bench_config: str | None = None, where: str = "scenario") -> Need:
    kind = board.get("kind")
    if kind in ("twin", "qemu"):
        return Need(kind)
    if kind != "hardware":
        raise PlaceMatchError(f"{where}: board kind {kind!r} cannot run on a farm place")
    from bench.boards.hardware import BenchConfigError, load_bench_config
    cfg = board.get("bench_config") or bench_config
    uid = int(board.get("unit_id", 1))
    if not cfg:
        raise PlaceMatchError(f"{where}: hardware:{uid} on the farm needs the hardware map (--bench-config FILE) "
                              "that names the unit's place")
    units = load_bench_config(cfg)
    if uid not in units:
        raise BenchConfigError(f"{cfg}: no unit {uid} (units: {sorted(units)})")
    place = units[uid]["place"]
    if not place:
        raise PlaceMatchError(f"{cfg}: unit {uid} has no 'place:' (its labgrid place), so it cannot run on the farm")
    return Need("hardware", uid, place)


def parse_patterns(text: str | None) -> list[str]:
    if text is None:
        return []
    pats = [p.strip() for p in str(text).split(",")]
    if not pats or any(not p for p in pats):
        raise PlaceMatchError(f"--places {text!r}: expected place name patterns separated by commas (e.g. "
                              "'worker-*' or 'worker-a-twin-1,worker-b-*')")
    return pats


def matches(need: Need, name: str, tags: dict[str, str], patterns: Iterable[str] = ()) -> bool:
    pats = list(patterns)
    if pats and not any(fnmatch.fnmatchcase(name, p) for p in pats):
        return False
    if tags.get("board") != need.kind:
        return False
    if need.kind == "hardware":
        return name == need.place
    return True


def candidates(need: Need, places: dict[str, Any], patterns: Iterable[str] = ()) -> list[str]:
    """Names of the places (FarmClient.places() views) that match, sorted (deterministic order)."""
    return sorted(n for n, p in places.items() if matches(need, n, p.tags, patterns))
