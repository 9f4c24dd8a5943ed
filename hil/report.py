"""Report folder of a suite run: junit.xml, summary.json, index.html (+ per-scenario PNGs in NAME/).

A scenario result is a JSON-able dict:
    name, status, duration_s, description, board, link, attempts,
    criteria: [Criterion.to_dict()], figures: {...}, plots: {label: relative png path},
    error: text or None, last_output: board output tail (on error), flaky: note (status flaky)
Statuses: passed; flaky (passed, but only after the board hung or crashed and was restarted: a pass in JUnit with
a `flaky` property and a system-out note, its own status and count in JSON and HTML); failed (a criterion);
error (could not run: board, stream, missing recording); skipped (missing recording with --allow-skip);
interrupted (SIGTERM / SIGINT before it finished); pending (not finished when the report was written: still
running, or the run was killed). Every status but passed / flaky / skipped makes the exit code non-zero.
`write_report(dir, suite, results, meta)` writes all three files atomically; `merge_reports(out, inputs)` joins
per-shard folders into one (plots are copied along).
"""

from __future__ import annotations

import datetime as _dt
import html
import json
import shutil
import socket
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Iterable

from common.errors import UserError
from common.files import atomic_write, write_json

STATUSES = ("passed", "flaky", "failed", "error", "skipped", "interrupted", "pending")
# JUnit has no such statuses: these are <error>s (never green by accident)
NOT_RUN = ("interrupted", "pending")
COLOR = {"passed": "#2a7", "flaky": "#b80", "failed": "#c33", "error": "#e80", "skipped": "#888",
         "interrupted": "#a3a", "pending": "#a3a"}


def git_hash(repo: Path | None = None) -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=repo or Path(__file__).parent,
                             capture_output=True, text=True, timeout=5)
        h = out.stdout.strip() or "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=repo or Path(__file__).parent, capture_output=True, text=True, timeout=5)
        return h + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def run_meta(suite: str, shard: str = "1/1") -> dict[str, Any]:
    return {"suite": suite, "shard": shard, "git": git_hash(), "host": socket.gethostname(),
            "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}


def counts(results: Iterable[dict[str, Any]]) -> dict[str, int]:
    c = {s: 0 for s in STATUSES}
    for r in results:
        c[r["status"]] = c.get(r["status"], 0) + 1
    c["total"] = sum(c[s] for s in STATUSES)
    return c


def counts_text(c: dict[str, int]) -> str:
    """"3 passed, 1 flaky (passed on retry), 0 failed, 0 errors, 0 skipped" (+ interrupted / not finished)."""
    text = (f"{c.get('passed', 0)} passed, {c.get('flaky', 0)} flaky (passed on retry), {c.get('failed', 0)} failed, "
            f"{c.get('error', 0)} errors, {c.get('skipped', 0)} skipped")
    if c.get("interrupted"):
        text += f", {c['interrupted']} interrupted"
    if c.get("pending"):
        text += f", {c['pending']} not finished"
    return text


def summary_line(c: dict[str, int], seconds: float, index: Path) -> str:
    return f"hil: {counts_text(c)} in {seconds:.0f} s; report {index}"


def failure_text(r: dict[str, Any]) -> str:
    lines = []
    for c in r.get("criteria", []):
        if not c["passed"]:
            lines.append(criterion_message(c))
    return "\n".join(lines)


def criterion_message(c: dict[str, Any]) -> str:
    from hil.criteria import Criterion
    v = c["value"]
    if isinstance(v, str):
        v = float(v)
    return Criterion(c["name"], v, c["limit"], c["op"], c.get("unit", ""), c["passed"], c.get("detail", "")).message()


def _junit_case(s: ET.Element, suite: str, r: dict[str, Any]) -> None:
    tc = ET.SubElement(s, "testcase", classname=f"hil.{suite}.{r.get('board', 'board')}.{r.get('link', '')}",
                       name=r["name"], time=f"{r.get('duration_s', 0.0):.3f}")
    status = r["status"]
    notes = []
    if status == "failed":
        text = failure_text(r)
        first = text.splitlines()[0] if text else "failed"
        f = ET.SubElement(tc, "failure", message=first, type="criterion")
        f.text = text
    elif status in ("error",) + NOT_RUN:
        e = ET.SubElement(tc, "error", message=(r.get("error") or status).splitlines()[0],
                          type="board" if status == "error" else status)
        e.text = (r.get("error") or "") + ("\n--- last board output ---\n" + r["last_output"]
                                            if r.get("last_output") else "")
    elif status == "skipped":
        ET.SubElement(tc, "skipped", message=r.get("error") or "skipped")
    elif status == "flaky":   # a pass, marked: property for tools, a note for people
        props = ET.SubElement(tc, "properties")
        ET.SubElement(props, "property", name="flaky", value=r.get("flaky") or "passed on retry")
        ET.SubElement(props, "property", name="attempts", value=str(r.get("attempts", 0)))
        notes.append(f"FLAKY: {r.get('flaky') or 'passed on retry'}")
    out = ET.SubElement(tc, "system-out")
    out.text = "\n".join(notes + [criterion_message(c) for c in r.get("criteria", [])])


def junit_xml(suite: str, results: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    c = counts(results)
    errors = str(c["error"] + sum(c[k] for k in NOT_RUN))
    total_time = f"{sum(r.get('duration_s', 0.0) for r in results):.3f}"
    ts = ET.Element("testsuites", name=f"pyranav-hil-{suite}", tests=str(c["total"]),
                    failures=str(c["failed"]), errors=errors, skipped=str(c["skipped"]), time=total_time)
    s = ET.SubElement(ts, "testsuite", name=suite, tests=str(c["total"]), failures=str(c["failed"]),
                      errors=errors, skipped=str(c["skipped"]), timestamp=meta.get("date", ""),
                      hostname=meta.get("host", ""), time=total_time)
    props = ET.SubElement(s, "properties")
    for k in ("git", "shard", "suite"):
        ET.SubElement(props, "property", name=k, value=str(meta.get(k, "")))
    ET.SubElement(props, "property", name="flaky", value=str(c["flaky"]))
    if meta.get("interrupted"):
        ET.SubElement(props, "property", name="interrupted", value=str(meta["interrupted"]))
    for r in results:
        _junit_case(s, suite, r)
    ET.indent(ts)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(ts, encoding="unicode") + "\n"


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


def _html_section(r: dict[str, Any]) -> str:
    color = COLOR
    crit = "".join(
        f"<tr><td>{html.escape(x['name'])}</td><td>{_fmt(x['value'])} {html.escape(x.get('unit', ''))}</td>"
        f"<td>{html.escape(x['op'])} {_fmt(x['limit'])}</td>"
        f"<td style='color:{color['passed' if x['passed'] else 'failed']}'>{'pass' if x['passed'] else 'FAIL'}"
        f"</td><td>{html.escape(x.get('detail', ''))}</td></tr>" for x in r.get("criteria", []))
    imgs = "".join(f"<figure><img src='{html.escape(p)}' width='480'><figcaption>{html.escape(k)}"
                   "</figcaption></figure>" for k, p in (r.get("plots") or {}).items())
    err = ""
    if r.get("flaky"):
        err = f"<p class='flaky'>FLAKY: {html.escape(r['flaky'])}</p>"
    if r.get("error"):
        err = f"<pre class='err'>{html.escape(r['error'])}</pre>"
    if r.get("last_output") and r["status"] == "error":
        err += f"<details><summary>last board output</summary><pre>{html.escape(r['last_output'])}</pre></details>"
    err += _roundtrip_html(r.get("figures") or {})
    link = r.get("figures", {}).get("link_counters") or {}
    linktxt = ", ".join(f"{k} {v}" for k, v in link.items())
    return (f"<section id='{html.escape(r['name'])}'><h2>{html.escape(r['name'])} "
            f"<span style='color:{color[r['status']]}'>{r['status'].upper()}</span></h2>"
            f"<p>{html.escape(r.get('description', ''))}</p><p class='small'>board {html.escape(str(r.get('board')))}"
            f", link {html.escape(str(r.get('link')))}, attempts {r.get('attempts', 1)}"
            f"{', link counters: ' + html.escape(linktxt) if linktxt else ''}</p>{err}"
            f"<table><tr><th>criterion</th><th>figure</th><th>limit</th><th></th><th>detail</th></tr>{crit}"
            f"</table><div class='plots'>{imgs}</div></section>")


def _roundtrip_html(fig: dict[str, Any]) -> str:
    """A calibration round trip (hil.roundtrip): the accuracy against the CRB and the walks side by side."""
    if not fig.get("walks") and not fig.get("accuracy"):
        return ""
    from hil.roundtrip import CLASSES, side_by_side
    acc = fig.get("accuracy") or {}
    arows = "".join(f"<tr><td>{html.escape(a['name'])}</td><td>{_fmt(a['rms_error'])} {html.escape(a['unit'])}</td>"
                    f"<td>{_fmt(a['rms_crb'])} {html.escape(a['unit'])}</td><td>{_fmt(a['ratio'])}</td></tr>"
                    for a in (acc.get(k) for k, *_ in CLASSES) if a)
    wrows = "".join(f"<tr><td>{html.escape(w['calibration'])}</td><td>{_fmt(w['E_return_pct'])} %</td>"
                    f"<td>{_fmt(w['e_dist_pct'])} %</td><td>{_fmt(w['end_error_3d_m'])} m</td>"
                    f"<td>{w['fault_outputs']}</td></tr>" for w in side_by_side(fig))
    out = ""
    if arows:
        out += ("<table><tr><th>calibrated vs truth</th><th>rms error</th><th>rms CRB</th><th>ratio</th></tr>"
                f"{arows}</table>")
    if wrows:
        out += ("<table><tr><th>live walk, calibration</th><th>E_return</th><th>e_dist</th><th>3-D end error</th>"
                f"<th>outputs with fault bits</th></tr>{wrows}</table>")
    return out


def html_page(suite: str, results: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    c = counts(results)
    rows = []
    for r in results:
        rows.append(f"<tr><td><a href='#{html.escape(r['name'])}'>{html.escape(r['name'])}</a></td>"
                    f"<td style='color:{COLOR[r['status']]};font-weight:bold'>{r['status'].upper()}</td>"
                    f"<td>{html.escape(str(r.get('board', '')))}</td><td>{html.escape(str(r.get('link', '')))}</td>"
                    f"<td>{r.get('duration_s', 0.0):.1f} s</td></tr>")
    sections = [_html_section(r) for r in results]
    interrupted = (f"<p class='err'>run interrupted by {html.escape(str(meta['interrupted']))}</p>"
                   if meta.get("interrupted") else "")
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>pyranav HIL {html.escape(suite)}</title>
<style>body{{font-family:sans-serif;margin:1.5em}} table{{border-collapse:collapse;margin:.5em 0}}
td,th{{border:1px solid #ccc;padding:3px 8px;text-align:left}} .plots{{display:flex;flex-wrap:wrap}}
figure{{margin:4px}} .small{{color:#555;font-size:90%}} pre.err{{background:#fee;padding:6px}}
.flaky{{background:#ffe;padding:6px}}</style></head><body>
<h1>pyranav HIL suite <i>{html.escape(suite)}</i></h1>{interrupted}
<p>{html.escape(counts_text(c))} of {c['total']}
&middot; git {html.escape(str(meta.get('git')))} &middot; {html.escape(str(meta.get('date')))} &middot;
host {html.escape(str(meta.get('host')))} &middot; shard {html.escape(str(meta.get('shard')))}
&middot; <a href="junit.xml">junit.xml</a> &middot; <a href="summary.json">summary.json</a></p>
<table><tr><th>scenario</th><th>result</th><th>board</th><th>link</th><th>time</th></tr>{''.join(rows)}</table>
{''.join(sections)}</body></html>
"""


def write_report(out_dir: Path, suite: str, results: list[dict[str, Any]], meta: dict[str, Any]) -> dict[str, Any]:
    out_dir = Path(out_dir)
    results = sorted(results, key=lambda r: r["name"])
    summary = {"meta": meta, "counts": counts(results), "scenarios": results}
    write_json(out_dir / "summary.json", summary, indent=2)
    atomic_write(out_dir / "junit.xml", junit_xml(suite, results, meta))
    atomic_write(out_dir / "index.html", html_page(suite, results, meta))
    return summary



class MergeError(UserError, ValueError):
    pass


def merge_reports(out_dir: Path, inputs: list[Path]) -> dict[str, Any]:
    """Join shard report folders (each with summary.json) into one report folder."""
    out_dir = Path(out_dir)
    results: dict[str, dict[str, Any]] = {}
    metas = []
    for d in inputs:
        d = Path(d)
        f = d / "summary.json"
        if not f.exists():
            raise MergeError(f"{d}: no summary.json (not a `pyranav hil run` report folder)")
        try:
            s = json.loads(f.read_text())
        except json.JSONDecodeError as exc:
            raise MergeError(f"{f}: not valid JSON: {exc}") from None
        metas.append(s.get("meta", {}))
        for r in s.get("scenarios", []):
            if not isinstance(r, dict) or r.get("status") not in STATUSES or not isinstance(r.get("name"), str):
                raise MergeError(f"{f}: a scenario entry without a name or with a status other than "
                                 f"{', '.join(STATUSES)}: {str(r)[:120]}")
            if r["name"] in results:
                raise MergeError(f"scenario {r['name']!r} appears in more than one input ({d}): "
                                 "shards overlap or a folder was given twice")
            plot_dir = d / r["name"]
            if plot_dir.is_dir() and d.resolve() != out_dir.resolve():
                dst = out_dir / r["name"]
                if dst.exists():
                    shutil.rmtree(dst)
                shutil.copytree(plot_dir, dst)
            results[r["name"]] = r
    suites = sorted({m.get("suite", "?") for m in metas})
    meta = {"suite": "+".join(suites), "shard": "merged " + ",".join(str(m.get("shard")) for m in metas),
            "git": ",".join(sorted({str(m.get("git")) for m in metas})),
            "host": ",".join(sorted({str(m.get("host")) for m in metas})),
            "date": max((str(m.get("date", "")) for m in metas), default="")}
    interrupted = sorted({str(m["interrupted"]) for m in metas if m.get("interrupted")})
    if interrupted:
        meta["interrupted"] = interrupted[0]
    return write_report(out_dir, meta["suite"], list(results.values()), meta)
