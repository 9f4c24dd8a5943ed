"""Board adapters (see bench.boards.base for the interface): twin, qemu (STM32 issue), hardware.

A board description is a mapping {kind: twin | qemu | hardware, ...keyword options of the adapter}; on a command
line or in a scenario it may be written as a name: "twin", "qemu", "hardware:UNIT". `parse_board` is the one
reading of it (scenario `board:`, `--board` of every CLI); `check_link` refuses a board/link pair that cannot work
before anything is started. `bench.boards.hardware.make_board` builds the adapter.
"""

from __future__ import annotations

import inspect
from typing import Any

from common.errors import UserError

KINDS = ("twin", "qemu", "hardware")
# Links each kind can offer. A hardware unit offers what its bench config entry lists (checked by make_board).
LINKS: dict[str, tuple[str, ...]] = {"twin": ("serial", "can"), "qemu": ("serial",), "hardware": ("serial", "can")}


class BoardSpecError(UserError, ValueError):
    """A board description that cannot work (unknown kind or option, bad unit id, a link the board lacks)."""


def _adapter(kind: str) -> type:
    if kind == "twin":
        from bench.boards.twin import TwinBoard
        return TwinBoard
    if kind == "qemu":
        from bench.boards.qemu import QemuBoard
        return QemuBoard
    from bench.boards.hardware import HardwareBoard
    return HardwareBoard


def board_options(kind: str) -> set[str]:
    """Keyword options a description of this kind may carry: the adapter's constructor arguments (whole MRO)."""
    names = {"bench_config"} if kind == "hardware" else set()
    for cls in _adapter(kind).__mro__:
        init = cls.__dict__.get("__init__")
        if init is None:
            continue
        for p in inspect.signature(init).parameters.values():
            if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD) and p.name != "self":
                names.add(p.name)
    return names


def parse_board(where: str, value: Any) -> dict[str, Any]:
    """A board description (name or mapping) as a checked mapping; `where` prefixes every error message."""
    if isinstance(value, str):
        kind, _, unit = value.partition(":")
        d: dict[str, Any] = {"kind": kind}
        if unit:
            if not unit.isdigit():
                raise BoardSpecError(f"{where}: board {value!r}: unit id after ':' must be a number")
            d["unit_id"] = int(unit)
    elif isinstance(value, dict):
        d = dict(value)
    else:
        raise BoardSpecError(f"{where}: board must be a name (twin, qemu, hardware:UNIT) or a mapping")
    if d.get("kind") not in KINDS:
        raise BoardSpecError(f"{where}: board kind {d.get('kind')!r} is not one of {', '.join(KINDS)}")
    allowed = board_options(d["kind"])
    bad = sorted(set(d) - allowed - {"kind"})
    if bad:
        raise BoardSpecError(f"{where}: board: unknown option(s) {', '.join(bad)} for a {d['kind']} board "
                             f"(allowed: {', '.join(sorted(allowed))})")
    uid = d.get("unit_id", 1)
    if isinstance(uid, bool) or not isinstance(uid, int) or uid < 0:
        raise BoardSpecError(f"{where}: board unit_id {uid!r} must be a non-negative integer")
    return d


def check_link(where: str, desc: dict[str, Any], link: str) -> None:
    """Refuse a link the board kind cannot offer (e.g. QEMU's emulated STM32 has no CAN)."""
    kind = desc.get("kind")
    offered = LINKS.get(str(kind), ())
    if link not in offered:
        raise BoardSpecError(f"{where}: a {kind} board has no {link} link (it offers {', '.join(offered)})")
