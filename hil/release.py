"""The release record of `pyranav hil validate`: validation.json and VALIDATION.md in the report folder.

What a field team needs to check which binary was signed off:
- the firmware file: path, size, SHA-256;
- its identity as read from the board over the protocol (version reply: build_id = CRC-32 of the build's id string,
  version, git hash, board name, protocol version), and the id string itself, found in the file by its CRC-32;
- checks that tie the two together: the build id the board reported is a string in the file (the board ran this
  binary: a wrong image flashed to a unit fails here), and every scenario's board reported that same build;
- the suite, and every figure of every scenario against its limit (value, limit, margin, pass/fail);
- the bench that did it (git revision, host, date).
validation.json: schema, result, firmware {path, size_bytes, sha256, build_id, build_id_hex, build_string, version,
git_hash, board, proto_version}, version (the board's reply as read), checks, suite {name, scenarios, counts}, bench,
scenarios [{scenario, status, board, link, where, duration_s, build_id, criteria [{name, value, unit, op, limit,
passed, margin, detail}], error}].
The result is PASS only if every scenario passed and every check passed.
"""

from __future__ import annotations

import hashlib
import platform
import re
import zlib
from pathlib import Path
from typing import Any

SCHEMA = "pyranav-validation"
SCHEMA_VERSION = 1


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def find_build_string(path: Path, build_id: int) -> str | None:
    """The NUL-terminated printable string of the file whose CRC-32 is build_id (the firmware stores
    build_id = CRC-32 of its build id string, firmware/core/app.c), or None."""
    data = Path(path).read_bytes()
    for m in re.finditer(rb"[\x21-\x7e]{4,64}(?=\x00)", data):
        if zlib.crc32(m.group()) == build_id:
            return m.group().decode("ascii")
    return None


def _margin(c: dict[str, Any]) -> float | None:
    """(limit - value) / |limit| for <=, (value - limit) / |limit| for >=: the fraction of the limit left."""
    try:
        v, lim = float(c["value"]), float(c["limit"])
    except (TypeError, ValueError, KeyError):
        return None
    if lim == 0 or v != v:
        return None
    return (lim - v) / abs(lim) if c.get("op") == "<=" else (v - lim) / abs(lim)


def firmware_identity(fw: Path, version: dict[str, Any]) -> dict[str, Any]:
    bid = int(version.get("build_id") or 0)
    return {"path": str(fw), "file": fw.name, "size_bytes": fw.stat().st_size, "sha256": sha256_file(fw),
            "build_id": bid, "build_id_hex": f"{bid:#010x}", "build_string": find_build_string(fw, bid),
            "version": version.get("version"), "git_hash": version.get("git_hash"), "board": version.get("board"),
            "proto_version": version.get("proto_version")}


def build_record(fw: Path, version: dict[str, Any], summary: dict[str, Any], suite: str, *, bench_git: str,
                 suite_ok: bool) -> dict[str, Any]:
    """The validation record (JSON-able) from the build identity read before the suite and the suite's summary."""
    ident = firmware_identity(fw, version)
    checks = [{"name": "build_id_in_firmware_file", "passed": ident["build_string"] is not None,
               "detail": (f"the board's build id {ident['build_id_hex']} is the CRC-32 of {ident['build_string']!r}"
                          f" in {fw.name}" if ident["build_string"] is not None else
                          f"no string in {fw.name} has the CRC-32 {ident['build_id_hex']} the board reported: the "
                          "board did not run this file")}]
    scen = []
    others = []
    for r in summary["scenarios"]:
        v = (r.get("figures") or {}).get("version") or {}
        if v and v.get("build_id") != ident["build_id"]:
            others.append(f"{r['name']}: {int(v.get('build_id') or 0):#010x}")
        scen.append({"scenario": r["name"], "status": r["status"], "board": r.get("board"), "link": r.get("link"),
                     "where": r.get("where"), "duration_s": r.get("duration_s"),
                     "build_id": v.get("build_id"),
                     "criteria": [{"name": c["name"], "value": c["value"], "unit": c.get("unit", ""), "op": c["op"],
                                   "limit": c["limit"], "passed": c["passed"], "margin": _margin(c),
                                   "detail": c.get("detail", "")} for c in r.get("criteria", [])],
                     "error": r.get("error")})
    ran = [s for s in scen if s["build_id"] is not None]
    checks.append({"name": "same_build_in_every_scenario", "passed": not others and bool(ran),
                   "detail": (f"{len(ran)} of {len(scen)} scenarios reported build {ident['build_id_hex']}"
                              if not others else "other builds answered: " + ", ".join(others))})
    ok = suite_ok and all(c["passed"] for c in checks)
    meta = summary.get("meta", {})
    return {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "result": "PASS" if ok else "FAIL",
            "firmware": ident, "version": dict(version), "checks": checks,
            "suite": {"name": suite, "scenarios": len(scen), "counts": summary["counts"]},
            "bench": {"git": bench_git, "host": meta.get("host"), "date": meta.get("date"),
                      "python": platform.python_version()},
            "scenarios": scen}


def _v(x: Any, unit: str = "") -> str:
    if isinstance(x, (int, float)) and not isinstance(x, bool):
        s = f"{x:.4g}"
    else:
        s = str(x)
    return f"{s} {unit}".strip()


def markdown(rec: dict[str, Any]) -> str:
    f = rec["firmware"]
    c = rec["suite"]["counts"]
    lines = [f"# pyranav release validation: {rec['result']}", "",
             "| firmware | |", "|---|---|",
             f"| file | `{f['path']}` |", f"| size | {f['size_bytes']} bytes |", f"| SHA-256 | `{f['sha256']}` |",
             f"| build id (read from the board) | {f['build_id_hex']} ({f['build_id']}) |",
             f"| build id string (in the file) | {('`' + f['build_string'] + '`') if f['build_string'] else 'NOT FOUND'} |",
             f"| version / git / board / protocol | {f['version']} / {f['git_hash']} / {f['board']} / "
             f"{f['proto_version']} |", "",
             f"Suite **{rec['suite']['name']}**: {c['passed'] + c['flaky']}/{c['total']} passed ({c['flaky']} of them "
             f"flaky: passed on retry), {c['failed']} failed, {c['error']} errors, {c['skipped']} skipped. "
             f"Bench git {rec['bench']['git']}, host {rec['bench']['host']}, {rec['bench']['date']}.", "",
             "To check a unit: `sha256sum` the image before flashing it; after flashing, the board's version reply "
             "must carry the build id above (`pyranav hil replay ... --json OUT` writes it as `version.build_id`).",
             "",
             "## Checks", ""]
    for ch in rec["checks"]:
        lines.append(f"- {'pass' if ch['passed'] else 'FAIL'}: {ch['name']}: {ch['detail']}")
    lines.append("")
    for s in rec["scenarios"]:
        where = f", {s['where']}" if s.get("where") else ""
        lines += [f"## {s['scenario']}: {s['status'].upper()}", "",
                  f"board {s['board']}, link {s['link']}{where}, {_v(s['duration_s'] or 0.0, 's')}", ""]
        if s["criteria"]:
            lines += ["| criterion | figure | limit | margin | result |", "|---|---|---|---|---|"]
            for cr in s["criteria"]:
                m = "" if cr["margin"] is None else f"{100.0 * cr['margin']:.1f} %"
                lines.append(f"| {cr['name']} | {_v(cr['value'], cr['unit'])} | {cr['op']} {_v(cr['limit'])} | {m} |"
                             f" {'pass' if cr['passed'] else 'FAIL'} |")
        if s["error"]:
            lines.append(f"- error: {str(s['error']).splitlines()[0]}")
        lines.append("")
    return "\n".join(lines) + "\n"
