"""The history store of HIL runs and the trend page of a report.

Store: a directory (default `reports/history`, `--history DIR` or `$PYRANAV_HIL_HISTORY`) with one small JSON file
per run, `SUITE/YYYYmmddTHHMMSS.ffffffZ-GIT.json` (schema pyranav-hil-history): the run's meta (suite, git, host,
date), the report folder it wrote, its counts, and per scenario its status, baseline verdict and every figure
(hil.baselines.flat_figures). Files are only ever added (atomically), so the store survives any number of nightlies,
can be copied or rsynced between machines (names sort by time) and a run on another bench merges by copying files.

Trend page: `trend.html` in the report folder (linked from index.html), for each scenario every figure over the
last N runs of the suite (x = run, labelled with its git revision); a figure with a baseline is drawn as its
difference from the baseline value, with the band around zero (trend-only figures: the values, no band), and a table of those runs linking their reports and history entries.
Drawn with bench.figures (zoomable plotly, inlined once; no PNGs: the page is rebuilt every run).
"""

from __future__ import annotations

import datetime as _dt
import html
import json
import os
from pathlib import Path
from typing import Any

from hil import baselines as B

SCHEMA = "pyranav-hil-history"
DEFAULT_DIR = "reports/history"
DEFAULT_LAST = 30
TREND_CSS = " section .pn-fig{display:inline-block;width:49%;vertical-align:top;margin:4px 0}"


def history_dir(arg: str | None = None) -> Path:
    return Path(arg or os.environ.get("PYRANAV_HIL_HISTORY") or DEFAULT_DIR)


def entry(summary: dict[str, Any], report_dir: Path) -> dict[str, Any]:
    meta = dict(summary.get("meta") or {})
    scen = {}
    for r in summary.get("scenarios") or []:
        b = r.get("baseline") or {}
        scen[r["name"]] = {"status": r["status"], "baseline": b.get("verdict"),
                           "moved": b.get("failed", []), "figures": B.flat_figures(r),
                           "criteria": [{k: c.get(k) for k in ("name", "value", "limit", "op", "passed")}
                                        for c in r.get("criteria", [])]}
    return {"schema": SCHEMA, "schema_version": 1, "meta": meta, "report": str(Path(report_dir).resolve()),
            "counts": summary.get("counts"), "scenarios": scen}


def append(directory: str | Path, summary: dict[str, Any], report_dir: Path) -> Path:
    """Add this run's entry to the store; returns its file."""
    from common.files import write_json
    suite = Path(str(summary.get("meta", {}).get("suite") or "suite")).stem
    d = Path(directory) / suite
    d.mkdir(parents=True, exist_ok=True)
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
    git = str(summary.get("meta", {}).get("git") or "unknown").replace("/", "_")
    path = d / f"{stamp}-{git}.json"
    n = 1
    while path.exists():   # two runs in the same microsecond: never overwrite one
        path = d / f"{stamp}-{git}-{n}.json"
        n += 1
    write_json(path, entry(summary, report_dir), indent=None)
    return path


def load(directory: str | Path, suite: str, last: int = DEFAULT_LAST) -> list[dict[str, Any]]:
    """The last `last` entries of the suite, oldest first (an unreadable file is skipped, with a note)."""
    d = Path(directory) / Path(suite).stem
    out = []
    for p in sorted(d.glob("*.json"))[-max(1, last):] if d.is_dir() else []:
        try:
            e = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if isinstance(e, dict) and e.get("schema") == SCHEMA:
            e["_path"] = str(p.resolve())
            out.append(e)
    return out


def _link(target: str, page_dir: Path) -> str:
    try:
        return os.path.relpath(target, page_dir.resolve())
    except ValueError:
        return Path(target).as_uri()


def trend_keys(name: str, runs: list[dict[str, Any]]) -> list[str]:
    """The scenario's figures in these runs: deterministic ones first, then trend-only."""
    keys: list[str] = []
    for e in runs:
        for k in (e["scenarios"].get(name) or {}).get("figures", {}):
            if k not in keys:
                keys.append(k)
    return sorted(keys, key=lambda k: (B.rule_for(k).trend, k))


def trend_figure(name: str, key: str, runs: list[dict[str, Any]], base: dict[str, Any] | None):
    """One bench.figures.Figure: the figure `key` of scenario `name` over the runs (x labelled with each run's git
    revision), with the baseline value and band when the baseline has one."""
    from bench.figures import PALETTE, Figure, Line, Panel, Span, Trace
    x = list(range(1, len(runs) + 1))
    ticks = (x, [f"{i}: {str(e['meta'].get('git', '?'))[:12]}" for i, e in zip(x, runs)])
    ys = [(e["scenarios"].get(name) or {}).get("figures", {}).get(key) for e in runs]
    ys = [float("nan") if v is None else float(v) for v in ys]
    trend = B.rule_for(key).trend
    unit = B.unit_of(key)
    title = f"{key}" + (" (trend only)" if trend else "")
    b = ((base or {}).get("figures") or {}).get(key)
    lines, spans = [], []
    if b and b.get("value") is not None:
        # drawn as the difference from the baseline: a band of 1e-6 relative is invisible (and below the page's
        # 6 significant digits) on the value itself
        v = float(b["value"])
        w = float(b.get("abs", 0.0)) + float(b.get("rel", 0.0)) * abs(v)
        ys = [y - v for y in ys]
        title = f"{key} minus its baseline {v:.10g} {unit}".rstrip()
        lines.append(Line(0.0, "baseline", color=PALETTE[2]))
        spans.append(Span(0.5, len(runs) + 0.5, -w, w, color=PALETTE[2], opacity=0.25, label=f"band +-{w:.3g}"))
    p = Panel([Trace(x, ys, key, mode="lines+markers", color=PALETTE[7 if trend else 0])], ylabel=unit,
              xticks=ticks, lines=lines, spans=spans)
    return Figure(f"trend-{name}-{key}".replace(".", "-"), title, [p], height_px=300, sharex=False)


def write_trend(report_dir: Path, suite: str, runs: list[dict[str, Any]], baseline: dict[str, Any] | None) -> Path:
    """trend.html in the report folder from the history entries `runs` (oldest first)."""
    from bench.figures import figure_block, to_plotly, write_page
    from hil.report import report_nav
    report_dir = Path(report_dir)
    names: list[str] = []
    for e in runs:
        for n in e["scenarios"]:
            if n not in names:
                names.append(n)
    rows = []
    for i, e in enumerate(runs, 1):
        m = e["meta"]
        c = e.get("counts") or {}
        rep = Path(e.get("report", ""))
        rep_link = (f"<a href='{html.escape(_link(str(rep / 'index.html'), report_dir))}'>report</a>"
                    if (rep / "index.html").exists() else "report gone")
        moved = sum(1 for s in e["scenarios"].values() if s.get("moved"))
        rows.append(f"<tr><td>{i}</td><td>{html.escape(str(m.get('date')))}</td><td>{html.escape(str(m.get('git')))}"
                    f"</td><td>{html.escape(str(m.get('host')))}</td><td>{c.get('passed', 0)}/{c.get('total', 0)}"
                    f" passed</td><td>{moved}</td><td>{rep_link} &middot; <a href='"
                    f"{html.escape(_link(e['_path'], report_dir))}'>entry</a></td></tr>")
    table = ("<table><tr><th>run</th><th>date</th><th>git</th><th>host</th><th>result</th>"
             "<th>scenarios off baseline</th><th>links</th></tr>" + "".join(rows) + "</table>")
    blocks = []
    for n in sorted(names):
        base = (baseline or {}).get("scenarios", {}).get(n)
        figs = [trend_figure(n, k, runs, base) for k in trend_keys(n, runs)]
        blocks.append(f"<section id='{html.escape(n)}'><h2>{html.escape(n)}</h2>"
                      + "".join(figure_block(f.key, to_plotly(f), f"{n}: {f.title}") for f in figs) + "</section>")
    src = (baseline or {}).get("source") or {}
    body = (f"<h1>pyranav HIL trends: suite <i>{html.escape(suite)}</i></h1>"
            f"<p>last {len(runs)} runs from the history store; baseline from git "
            f"{html.escape(str(src.get('git', 'none')))} ({html.escape(str(src.get('date', '')))}). Green: baseline "
            "band around the baseline value (deterministic figures, drawn as the difference from it); grey: trend-only "
            "figures (their values, no band).</p>"
            + table + "<p>" + " &middot; ".join(f"<a href='#{html.escape(n)}'>{html.escape(n)}</a>"
                                                for n in sorted(names)) + "</p>" + "".join(blocks))
    path = report_dir / "trend.html"
    write_page(path, f"pyranav HIL trends {suite}", body, css=TREND_CSS, nav=[x for x in report_nav(report_dir) if x[1] != "trend.html"]
               + [("trend", "trend.html")])
    return path
