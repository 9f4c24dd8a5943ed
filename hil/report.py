"""Report folder of a suite run: junit.xml, summary.json, index.html (+ per-scenario PNGs and figures.json in NAME/).

index.html is one self-contained page (bench.figures: plotly.js inlined once, no network at view time): the
summary table (columns in SUMMARY_COLUMNS; a result field such as `where` becomes a column when present), then per
scenario its criteria (figure, limit, margin) and zoomable figures with links to the static PNGs. Other pages of
the folder (REPORT_PAGES: a trend page, the release record) are linked from the top of every page when present.

A scenario result is a JSON-able dict:
    name, status, duration_s, description, board, link, attempts,
    criteria: [Criterion.to_dict()], figures: {...}, plots: {label: relative png path},
    error: text or None, last_output: board output tail (on error), flaky: note (status flaky)
    where (farm runs, hil.farm): {host, place, coordinator, serial, can, acquire_s, endpoints_s, release_s};
    requeued: the lost attempt {place, host, status, error} of a scenario re-queued after its place was lost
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
    lines += [f"baseline: {m}" for m in (r.get("baseline") or {}).get("failed", [])]   # hil.baselines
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
    _junit_where(tc, r, notes)
    out = ET.SubElement(tc, "system-out")
    out.text = "\n".join(notes + [criterion_message(c) for c in r.get("criteria", [])])


def where_text(r: dict[str, Any]) -> str:
    """"place@host" of a farm run ("" otherwise)."""
    w = r.get("where") or {}
    return f"{w.get('place')}@{w.get('host')}" if w.get("place") else ""


def _junit_where(tc: ET.Element, r: dict[str, Any], notes: list[str]) -> None:
    """Farm runs: where the scenario ran (and the place it lost) as testcase properties."""
    w, rq = r.get("where") or {}, r.get("requeued")
    if not w and not rq:
        return
    props = tc.find("properties")
    if props is None:
        props = ET.Element("properties")
        tc.insert(0, props)
    for k in ("host", "place"):
        if w.get(k):
            ET.SubElement(props, "property", name=k, value=str(w[k]))
    if rq:
        ET.SubElement(props, "property", name="requeued_from", value=f"{rq.get('place')}@{rq.get('host')}")
        notes.append(f"RE-QUEUED after place {rq.get('place')} on {rq.get('host')} was lost: "
                     + str(rq.get("error") or "").splitlines()[0])
    if w.get("place"):
        notes.append(f"ran on place {w['place']} ({w.get('host')})")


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


def _where_note(r: dict[str, Any]) -> str:
    note = f", ran on {where_text(r)}" if where_text(r) else ""
    if r.get("requeued"):
        note += f", re-queued after place {r['requeued'].get('place')} was lost"
    return html.escape(note)


def _cell(v: Any) -> str:
    return "" if v is None else _fmt(v)


# The summary table's columns: (header, cell of a result, shown only when some result has the key). A field a
# runner adds to its results (e.g. the farm's `where`: the place a hardware board ran) becomes a column here.
SUMMARY_COLUMNS: list[tuple[str, Any, str | None]] = [
    ("scenario", lambda r: f"<a href='#{html.escape(r['name'])}'>{html.escape(r['name'])}</a>", None),
    ("result", lambda r: f"<span style='color:{COLOR[r['status']]};font-weight:bold'>{r['status'].upper()}</span>",
     None),
    ("board", lambda r: _cell(r.get("board")), None),
    ("link", lambda r: _cell(r.get("link")), None),
    ("where", lambda r: html.escape(where_text(r)) + (" (re-queued)" if r.get("requeued") else ""), "where"),
    ("time", lambda r: f"{r.get('duration_s', 0.0):.1f} s", None),
    ("baseline", lambda r: _cell((r.get("baseline") or {}).get("verdict")), "baseline"),
    ("criteria", lambda r: (f"{sum(1 for c in r.get('criteria', []) if c['passed'])}/{len(r.get('criteria', []))}"
                            if r.get("criteria") else ""), None),
]


def _columns(results: list[dict[str, Any]]) -> list[tuple[str, Any]]:
    return [(h, f) for h, f, key in SUMMARY_COLUMNS if key is None or any(r.get(key) for r in results)]


def _margin(x: dict[str, Any]) -> str:
    """How far the figure is inside its limit, as a fraction of the limit (negative = outside)."""
    v, lim = x.get("value"), x.get("limit")
    try:
        v, lim = float(v), float(lim)
    except (TypeError, ValueError):
        return ""
    if lim == 0 or v != v:
        return ""
    m = (lim - v) / abs(lim) if x["op"] == "<=" else (v - lim) / abs(lim)
    return f"{100.0 * m:.1f} %"


def _criteria_table(r: dict[str, Any]) -> str:
    color = COLOR
    crit = "".join(
        f"<tr><td>{html.escape(x['name'])}</td><td class='num'>{_fmt(x['value'])} {html.escape(x.get('unit', ''))}</td>"
        f"<td>{html.escape(x['op'])} {_fmt(x['limit'])}</td><td class='num'>{_margin(x)}</td>"
        f"<td style='color:{color['passed' if x['passed'] else 'failed']}'>{'pass' if x['passed'] else 'FAIL'}"
        f"</td><td>{html.escape(x.get('detail', ''))}</td></tr>" for x in r.get("criteria", []))
    if not crit:
        return ""
    return ("<table><tr><th>criterion</th><th>figure</th><th>limit</th><th>margin</th><th></th><th>detail</th></tr>"
            f"{crit}</table>")


def _figures_html(r: dict[str, Any], out_dir: Path | None) -> str:
    """The scenario's figures: zoomable (from NAME/figures.json) where the folder has them, else the PNGs."""
    from bench.figures import figure_block, read_specs
    specs = read_specs(out_dir / r["name"] / "figures.json") if out_dir is not None else {}
    blocks = []
    for label, png in (r.get("plots") or {}).items():
        spec = (specs.get(label) or {}).get("plotly")
        fid = f"fig-{r['name']}-{(specs.get(label) or {}).get('key', len(blocks))}"
        blocks.append(figure_block(fid, spec, label, png))
    return f"<div class='plots'>{''.join(blocks)}</div>"


def _html_section(r: dict[str, Any], out_dir: Path | None = None) -> str:
    color = COLOR
    err = ""
    if r.get("flaky"):
        err = f"<p class='flaky'>FLAKY: {html.escape(r['flaky'])}</p>"
    if r.get("error"):
        err = f"<pre class='err'>{html.escape(r['error'])}</pre>"
    if r.get("last_output") and r["status"] == "error":
        err += f"<details><summary>last board output</summary><pre>{html.escape(r['last_output'])}</pre></details>"
    err += _roundtrip_html(r.get("figures") or {})
    if r.get("plot_error"):
        err += f"<p class='err'>plots could not be drawn: {html.escape(str(r['plot_error']))}</p>"
    link = r.get("figures", {}).get("link_counters") or {}
    linktxt = ", ".join(f"{k} {v}" for k, v in link.items())
    ver = r.get("figures", {}).get("version") or {}
    vertxt = (f", firmware {ver.get('version')} build {ver.get('build_id')} git {ver.get('git_hash')}"
              if ver else "")
    where = _where_note(r)
    return (f"<section id='{html.escape(r['name'])}'><h2>{html.escape(r['name'])} "
            f"<span style='color:{color[r['status']]}'>{r['status'].upper()}</span></h2>"
            f"<p>{html.escape(r.get('description', ''))}</p><p class='small'>board {html.escape(str(r.get('board')))}"
            f", link {html.escape(str(r.get('link')))}{where}, attempts {r.get('attempts', 1)}"
            f"{html.escape(vertxt)}{', link counters: ' + html.escape(linktxt) if linktxt else ''}</p>{err}"
            f"{_criteria_table(r)}{_baseline_html(r)}{_figures_html(r, out_dir)}</section>")


def _baseline_html(r: dict[str, Any]) -> str:
    from hil.baselines import html_table
    return html_table(r)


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


# Pages of a report folder, linked from every page's top; a page that is not there (yet) is not linked.
REPORT_PAGES = [("summary", "index.html"), ("trend", "trend.html"), ("release record", "VALIDATION.md"),
                ("validation.json", "validation.json"), ("junit.xml", "junit.xml"), ("summary.json", "summary.json")]


def report_nav(out_dir: Path | None) -> list[tuple[str, str]]:
    if out_dir is None:
        return [(t, h) for t, h in REPORT_PAGES if h in ("index.html", "junit.xml", "summary.json")]
    return [(t, h) for t, h in REPORT_PAGES if h in ("index.html", "junit.xml", "summary.json")
            or (Path(out_dir) / h).exists()]


def html_page(suite: str, results: list[dict[str, Any]], meta: dict[str, Any], out_dir: Path | None = None) -> str:
    """The self-contained report page (plotly.js inlined once; figures from out_dir/NAME/figures.json)."""
    from bench.figures import html_document
    c = counts(results)
    cols = _columns(results)
    head = "".join(f"<th>{html.escape(h)}</th>" for h, _ in cols)
    rows = "".join("<tr>" + "".join(f"<td>{f(r)}</td>" for _, f in cols) + "</tr>" for r in results)
    sections = [_html_section(r, out_dir) for r in results]
    interrupted = (f"<p class='err'>run interrupted by {html.escape(str(meta['interrupted']))}</p>"
                   if meta.get("interrupted") else "")
    rel = meta.get("release")
    release = ""
    if isinstance(rel, dict):   # written by `hil validate`: which binary this report signs off
        res = str(meta.get("release_result", ""))
        release = (f"<p class='release'>release validation <b style='color:"
                   f"{COLOR['passed' if res == 'PASS' else 'failed']}'>{html.escape(res)}</b> of "
                   f"<code>{html.escape(str(rel.get('file')))}</code>, SHA-256 <code>{html.escape(str(rel.get('sha256')))}"
                   f"</code>, build id {html.escape(str(rel.get('build_id_hex')))} "
                   f"(<code>{html.escape(str(rel.get('build_string')))}</code>), version "
                   f"{html.escape(str(rel.get('version')))}</p>")
    body = (f"<h1>pyranav HIL suite <i>{html.escape(suite)}</i></h1>{interrupted}{release}"
            f"<p>{html.escape(counts_text(c))} of {c['total']} &middot; git {html.escape(str(meta.get('git')))} "
            f"&middot; {html.escape(str(meta.get('date')))} &middot; host {html.escape(str(meta.get('host')))} "
            f"&middot; shard {html.escape(str(meta.get('shard')))}</p>"
            f"<table id='summary'><tr>{head}</tr>{rows}</table>{''.join(sections)}")
    return html_document(f"pyranav HIL {suite}", body, nav=report_nav(out_dir))


def write_report(out_dir: Path, suite: str, results: list[dict[str, Any]], meta: dict[str, Any]) -> dict[str, Any]:
    out_dir = Path(out_dir)
    results = sorted(results, key=lambda r: r["name"])
    summary = {"meta": meta, "counts": counts(results), "scenarios": results}
    write_json(out_dir / "summary.json", summary, indent=2)
    atomic_write(out_dir / "junit.xml", junit_xml(suite, results, meta))
    atomic_write(out_dir / "index.html", html_page(suite, results, meta, out_dir))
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
