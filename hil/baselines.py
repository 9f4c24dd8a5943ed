"""Committed per-scenario baselines with tolerance bands: "is it still as good as it was", next to the limits.

The limits of a scenario say "not broken"; a baseline says "unchanged". `hil/baselines/<suite>.json` holds, per
scenario, every figure of its last accepted run (flattened by `flat_figures`) with the band it is held to:

    {"schema": "pyranav-hil-baseline", "schema_version": 1, "suite": "nightly",
     "source": {"git", "date", "host", "report", "firmware"},           # the run the values came from
     "scenarios": {NAME: {"source": {"git", "date", "report"},
                          "figures": {FIGURE: {"value": v, "abs": a, "rel": r, "better": "lower"}}}}}

A figure is within its band when |new - old| <= abs + rel * |old| (numpy.isclose's rule). Outside it, the verdict is
"regressed" or "improved" by the figure's direction (`better`: lower, higher, or closer to zero for a signed error:
"smaller"), or "changed" for a figure without one (a frame count). "new" (no baseline value) and "missing" (no new
value) fail as well, so every move is seen and recorded: `pyranav hil baseline update SUITE --from REPORT`, in the
same commit as the change that moved it (the diff of the JSON shows the move). Bands edited by hand in the file are
kept by an update. Non-deterministic figures (wall time, throughput, real-time latency: `TREND_ONLY`) are not in the
baseline; they are kept in the history (hil/history.py) and drawn on the trend page, never pass/fail.
Band choices per figure: `RULES` (first matching pattern wins), justified in docs/hil.md.
"""

from __future__ import annotations

import fnmatch
import html
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterable

from common.errors import UserError

SCHEMA = "pyranav-hil-baseline"
SCHEMA_VERSION = 1
BASELINE_DIR = Path(__file__).resolve().parent / "baselines"
FAILING = ("regressed", "improved", "changed", "new", "missing")
REGRESSING = ("regressed", "missing")   # what the release gate refuses (an improvement is a note there)


class BaselineError(UserError, ValueError):
    """A baseline file or report that cannot be read; the message names the file and the field."""


@dataclass(frozen=True)
class Rule:
    abs: float = 0.0          # absolute tolerance, in the figure's unit
    rel: float = 0.0          # relative tolerance (fraction of the baseline value)
    better: str | None = None  # lower | higher | smaller (|value|) | None (any move is a change)
    trend: bool = False        # trend-only: history and trend page, never pass/fail


# Twin and QEMU runs are bit-reproducible for a given input (lockstep replay, seeded streams, float32 core with
# -ffp-contract=off); the reference is float64 numpy/numba. The float bands only absorb last-digit differences of
# another machine's libraries (~1e-12 relative); 1e-6 is far below any real change (a ZUPT sigma of 2x moves
# E_return by > 1 %) and far below the limits. Counts are exact. See docs/hil.md "Baselines" for each.
FLOAT = dict(abs=1e-9, rel=1e-6)
RULES: list[tuple[str, Rule]] = [
    ("duration_s", Rule(trend=True)),
    ("replay.*", Rule(trend=True)),
    ("*.L_m", Rule(**FLOAT)),                                       # the truth's length: fixed by the stream
    ("*_vs_truth.E_return_pct", Rule(**FLOAT, better="lower")),
    ("*_vs_truth.e_dist_pct", Rule(**FLOAT, better="lower")),
    ("*_vs_truth.return_error_m", Rule(**FLOAT, better="lower")),
    ("*_vs_truth.end_error_3d_m", Rule(**FLOAT, better="lower")),
    ("*_vs_truth.height_error_m", Rule(**FLOAT, better="smaller")),
    ("*_vs_truth.L_meas_m", Rule(**FLOAT)),
    ("*_vs_truth.n_path_points", Rule()),
    ("device_vs_reference.max_position_m", Rule(abs=1e-12, rel=1e-6, better="lower")),
    ("device_vs_reference.max_velocity_mps", Rule(abs=1e-12, rel=1e-6, better="lower")),
    ("device_vs_reference.max_attitude_deg", Rule(abs=1e-9, rel=1e-6, better="lower")),
    ("device_vs_reference.stance_agreement_pct", Rule(abs=1e-9, better="higher")),   # one sample in 1e6 = 1e-4 %
    ("device_vs_reference.stance_known_pct", Rule(abs=1e-9, better="higher")),
    ("device_vs_reference.outputs_compared", Rule()),
    ("fault.flag_delay_ms", Rule(abs=1e-6, better="lower")),      # on the output grid: 1 or 10 ms steps
    ("fault.excluded_pct", Rule(abs=1e-9, better="higher")),
    ("fault.false_alarms", Rule(better="lower")),
    ("link.crc_errors", Rule(better="lower")),
    ("link.frame_errors", Rule(better="lower")),
    ("link.seq_gaps", Rule(better="lower")),
    ("link.overruns", Rule(better="lower")),
    ("link.dropped", Rule(better="lower")),
    ("link.host_decode_errors", Rule(better="lower")),
    ("link.lost_outputs", Rule(better="lower")),
    ("link.*", Rule()),                                            # frames_ok, nav_outputs, ...: exact counts
    ("*", Rule(**FLOAT)),
]
TREND_ONLY = [p for p, r in RULES if r.trend]
UNITS = {"_pct": "%", "_m": "m", "_mps": "m/s", "_deg": "deg", "_ms": "ms", "_s": "s"}


def rule_for(figure: str) -> Rule:
    for pat, r in RULES:
        if fnmatch.fnmatchcase(figure, pat):
            return r
    return Rule(**FLOAT)


def unit_of(figure: str) -> str:
    for suf, u in UNITS.items():
        if figure.endswith(suf):
            return u
    return ""


def _num(v: Any) -> float | None:
    """A finite number (ints stay ints: counts read as counts in the file), else None."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    if isinstance(v, int):
        return v
    return float(v) if math.isfinite(float(v)) else None


def flat_figures(result: dict[str, Any]) -> dict[str, float | None]:
    """Every figure of a scenario result as {"group.key": number or None}: navigation against truth (device and
    reference), device vs reference, fault handling, link counters, and (trend-only) duration and replay speed."""
    figs = result.get("figures") or {}
    out: dict[str, float | None] = {}
    for group, src in (("device_vs_truth", figs.get("device_metrics")),
                       ("reference_vs_truth", figs.get("reference_vs_truth"))):
        if isinstance(src, dict):
            for k in ("E_return_pct", "e_dist_pct", "return_error_m", "end_error_3d_m", "height_error_m", "L_m",
                      "L_meas_m", "n_path_points"):
                if k in src:
                    out[f"{group}.{k}"] = _num(src[k])
    dvr = figs.get("device_vs_reference")
    if isinstance(dvr, dict):
        for k in ("max_position_m", "max_velocity_mps", "max_attitude_deg", "stance_agreement_pct",
                  "outputs_compared"):
            if k in dvr:
                out[f"device_vs_reference.{k}"] = _num(dvr[k])
    fault = figs.get("fault")
    if isinstance(fault, dict):
        for k in ("flag_delay_ms", "excluded_pct", "false_alarms"):
            if k in fault:
                out[f"fault.{k}"] = _num(fault[k])
    link = dict(figs.get("link_counters") or {})
    if isinstance(figs.get("link"), dict) and "lost_outputs" in figs["link"]:
        link["lost_outputs"] = figs["link"]["lost_outputs"]
    for k, v in sorted(link.items()):
        if _num(v) is not None or v is None:
            out[f"link.{k}"] = _num(v)
    if _num(result.get("duration_s")) is not None and result.get("status") not in ("pending", "interrupted"):
        out["duration_s"] = _num(result["duration_s"])
    rep = figs.get("replay") or {}
    for k in ("wall_s", "samples_per_s", "x_realtime"):
        if _num(rep.get(k)) is not None:
            out[f"replay.{k}"] = _num(rep[k])
    for k, v in (rep.get("latency_ms") or {}).items():
        if k in ("p50", "p95", "max") and _num(v) is not None:
            out[f"replay.latency_{k}_ms"] = _num(v)
    return out


def deterministic(figures: dict[str, float | None]) -> dict[str, float | None]:
    return {k: v for k, v in figures.items() if not rule_for(k).trend}


# ------------------------------------------------------------------------------------------------ comparison

@dataclass
class FigureCheck:
    figure: str
    verdict: str               # ok | regressed | improved | changed | new | missing
    old: float | None
    new: float | None
    abs: float = 0.0
    rel: float = 0.0
    better: str | None = None
    unit: str = ""

    @property
    def failed(self) -> bool:
        return self.verdict in FAILING

    def band(self) -> float | None:
        return None if self.old is None else self.abs + self.rel * abs(self.old)

    def message(self) -> str:
        u = f" {self.unit}" if self.unit else ""
        if self.verdict == "new":
            return f"{self.figure}: new figure {self.new!r}{u} (no baseline value)"
        if self.verdict == "missing":
            return f"{self.figure}: not measured (baseline {self.old!r}{u})"
        d = self.new - self.old if self.old is not None and self.new is not None else None
        moved = f", moved {d:+.6g}{u}" if d is not None else ""
        rel = f" ({100.0 * d / abs(self.old):+.4g} %)" if d is not None and self.old else ""
        band = self.band()   # None: no baseline value (a figure not measured in either run)
        return (f"{self.figure}: {self.verdict} from {self.old!r} to {self.new!r}{u}{moved}{rel}"
                + (f" (band +-{band:.3g}{u})" if band is not None else ""))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def check_figure(figure: str, old: dict[str, Any] | None, new: float | None) -> FigureCheck:
    """One figure against its baseline entry ({"value", "abs", "rel", "better"}; None: not in the baseline)."""
    r = rule_for(figure)
    if old is None:
        return FigureCheck(figure, "new" if new is not None else "ok", None, new, r.abs, r.rel, r.better,
                           unit_of(figure))
    a, rl, better = float(old.get("abs", r.abs)), float(old.get("rel", r.rel)), old.get("better", r.better)
    ov = _num(old.get("value"))
    c = FigureCheck(figure, "ok", ov, new, a, rl, better, unit_of(figure))
    if ov is None and new is None:
        return c
    if new is None:
        c.verdict = "missing"
        return c
    if ov is None:
        c.verdict = "new"
        return c
    if abs(new - ov) <= a + rl * abs(ov):
        return c
    if better == "lower":
        c.verdict = "improved" if new < ov else "regressed"
    elif better == "higher":
        c.verdict = "improved" if new > ov else "regressed"
    elif better == "smaller":
        c.verdict = "improved" if abs(new) < abs(ov) else "regressed"
    else:
        c.verdict = "changed"
    return c


def compare_result(result: dict[str, Any], entry: dict[str, Any] | None) -> dict[str, Any]:
    """A scenario result against its baseline entry: {"checks": [...], "verdict": ok | regressed | improved |
    changed | no_baseline | not_run, "failed": [messages]}. A scenario that did not run (error, pending, ...) is
    already failing: its figures are not compared."""
    if result.get("status") not in ("passed", "flaky", "failed"):
        return {"verdict": "not_run", "checks": [], "failed": []}
    if entry is None:
        return {"verdict": "no_baseline", "checks": [], "failed": [
            f"{result['name']}: no baseline for this scenario (record one with `pyranav hil baseline update`)"]}
    new = deterministic(flat_figures(result))
    old = entry.get("figures") or {}
    checks = [check_figure(k, old.get(k), new.get(k)) for k in sorted(set(old) | set(new))]
    bad = [c for c in checks if c.failed]
    kinds = {c.verdict for c in bad}
    # the worst move names the scenario's verdict: a regression anywhere, else an improvement, else a change
    verdict = ("ok" if not bad else "regressed" if kinds & set(REGRESSING) else
               "improved" if "improved" in kinds else "changed")
    return {"verdict": verdict, "checks": [c.to_dict() for c in checks], "failed": [c.message() for c in bad]}


# ------------------------------------------------------------------------------------------------ files

def baseline_path(suite: str, directory: str | Path | None = None) -> Path:
    return Path(directory or BASELINE_DIR) / f"{Path(suite).stem}.json"


def load(path: str | Path) -> dict[str, Any] | None:
    """The baseline file, or None when there is none (a suite without a baseline is not compared)."""
    p = Path(path)
    if not p.exists():
        return None
    try:
        d = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise BaselineError(f"{p}: not a readable baseline JSON file: {exc}") from None
    if not isinstance(d, dict) or d.get("schema") != SCHEMA or not isinstance(d.get("scenarios"), dict):
        raise BaselineError(f"{p}: not a pyranav baseline (expected schema {SCHEMA!r} and a 'scenarios' mapping)")
    for name, e in d["scenarios"].items():
        if not isinstance(e, dict) or not isinstance(e.get("figures"), dict):
            raise BaselineError(f"{p}: scenarios.{name}: expected {{'figures': {{...}}}}")
        for f, v in e["figures"].items():
            if not isinstance(v, dict) or "value" not in v:
                raise BaselineError(f"{p}: scenarios.{name}.figures.{f}: expected {{'value': ..., 'abs': ..., "
                                    "'rel': ...}}")
    return d


class Baseline:
    """A suite's baseline as the runner uses it: `apply(result)` adds result["baseline"] and turns a pass into a
    failure when a figure moved out of its band."""

    def __init__(self, path: Path, data: dict[str, Any] | None):
        self.path = Path(path)
        self.data = data

    @classmethod
    def for_suite(cls, suite: str, directory: str | Path | None = None) -> "Baseline":
        p = baseline_path(suite, directory)
        return cls(p, load(p))

    def entry(self, name: str) -> dict[str, Any] | None:
        return None if self.data is None else self.data["scenarios"].get(name)

    def apply(self, result: dict[str, Any], fail_on: Iterable[str] = FAILING) -> dict[str, Any]:
        if self.data is None:
            return result
        cmp = compare_result(result, self.entry(result["name"]))
        cmp["file"] = str(self.path)
        fail_on = set(fail_on)
        bad = [c for c in cmp["checks"] if c["verdict"] in fail_on]
        if cmp["verdict"] == "no_baseline" and "new" in fail_on:
            bad = [True]
        cmp["failing"] = bool(bad)
        result["baseline"] = cmp
        if bad and result.get("status") in ("passed", "flaky"):
            result["status"] = "failed"
        return result


def _entry_figures(figs: dict[str, float | None], old: dict[str, Any] | None) -> dict[str, Any]:
    out = {}
    for k, v in sorted(deterministic(figs).items()):
        r = rule_for(k)
        prev = (old or {}).get(k) or {}
        out[k] = {"value": v, "abs": prev.get("abs", r.abs), "rel": prev.get("rel", r.rel),
                  "better": prev.get("better", r.better)}
    return out


def update(suite: str, report: str | Path, names: list[str], directory: str | Path | None = None
           ) -> tuple[Path, list[str]]:
    """Write the suite's baseline from a report folder (summary.json) or a release record (validation.json with
    figures): the suite's scenarios that ran and met every absolute limit. Scenarios the report does not have keep
    their old entry. Returns (file, lines saying what moved)."""
    from common.files import atomic_write
    from hil.compare import load_run
    run = load_run(report)
    path = baseline_path(suite, directory)
    old = load(path) or {"scenarios": {}}
    lines: list[str] = []
    scen = dict(old["scenarios"])
    for name in names:
        r = run["results"].get(name)
        if r is None:
            if name in scen:
                lines.append(f"{name}: not in {report}, baseline kept")
            continue
        if r.get("status") not in ("passed", "flaky", "failed"):   # no figures: the old entry (if any) stays
            lines.append(f"{name}: did not run in {report} ({r.get('status')}), "
                         + ("baseline kept" if name in scen else "NO baseline"))
            continue
        crit = [c for c in r.get("criteria", []) if not c.get("passed")]
        if crit:
            raise BaselineError(f"{report}: scenario {name} fails its absolute limit {crit[0]['name']}: fix it "
                                "before recording a baseline")
        prev = (scen.get(name) or {}).get("figures")
        entry = _entry_figures(run["figures"][name], prev)
        if prev is None:
            lines.append(f"{name}: new scenario, {len(entry)} figures")
        for k, e in entry.items() if prev is not None else ():
            c = check_figure(k, (prev or {}).get(k), e["value"])
            if c.verdict != "ok":
                lines.append(f"{name}: {c.message()}")
        for k in sorted(set(prev or {}) - set(entry)):
            lines.append(f"{name}: {k}: dropped (was {prev[k].get('value')!r})")
        meta = run["meta"]
        scen[name] = {"source": {k: meta.get(k) for k in ("git", "date", "report")}, "figures": entry}
    ran = [n for n in names if run["results"].get(n, {}).get("status") in ("passed", "flaky", "failed")]
    if not ran:
        raise BaselineError(f"{report}: none of suite {suite}'s scenarios ran in it (it has "
                            f"{', '.join(sorted(run['results'])) or 'none'})")
    data = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "suite": Path(suite).stem,
            "source": run["meta"], "scenarios": {k: scen[k] for k in sorted(scen)}}
    atomic_write(path, dumps_baseline(data))
    return path, lines


def dumps_baseline(data: dict[str, Any]) -> str:
    """The file's layout: one line per figure, so `git diff` shows exactly the figures that moved."""
    from common.jsonio import dumps
    head = {k: v for k, v in data.items() if k != "scenarios"}
    out = dumps(head, indent=1).rstrip()[:-1].rstrip() + ',\n "scenarios": {\n'
    names = sorted(data["scenarios"])
    for i, n in enumerate(names):
        figs = data["scenarios"][n]["figures"]
        src = data["scenarios"][n].get("source")
        out += f'  {json.dumps(n)}: {{' + (f'"source": {dumps(src, indent=None)},\n   ' if src else "")
        out += '"figures": {\n'
        out += ",\n".join(f"   {json.dumps(k)}: {dumps(v, indent=None)}" for k, v in sorted(figs.items()))
        out += "\n  }}" + ("," if i < len(names) - 1 else "") + "\n"
    return out + " }\n}\n"


def update_command(suite: str, report: str, directory: str | None) -> int:
    from hil.scenario import ScenarioError, load_suite
    try:
        name, scenarios = load_suite(suite)
    except ScenarioError as exc:
        raise UserError(str(exc)) from None
    path, lines = update(name, report, [s.name for s in scenarios], directory)
    for ln in lines:
        print(f"  {ln}")
    print(f"hil baseline: {len(lines)} change(s); wrote {path}")
    return 0


# ------------------------------------------------------------------------------------------------ report

def html_table(result: dict[str, Any]) -> str:
    """The baseline section of a scenario in index.html: the figures that moved, then a fold with all of them."""
    b = result.get("baseline")
    if not b:
        return ""
    color = {"ok": "#2a7", "regressed": "#c33", "improved": "#b80", "changed": "#b80", "new": "#b80",
             "missing": "#c33"}
    if b["verdict"] in ("no_baseline", "not_run"):
        return f"<p class='small'>baseline: {html.escape(b['verdict'].replace('_', ' '))}</p>"

    def row(c: dict[str, Any]) -> str:
        old, new = c["old"], c["new"]
        d = "" if old is None or new is None else f"{new - old:+.6g}"
        return (f"<tr><td>{html.escape(c['figure'])}</td><td class='num'>{old!r}</td><td class='num'>{new!r}</td>"
                f"<td class='num'>{d}</td><td>+-{c['abs'] + c['rel'] * abs(old or 0.0):.3g} {html.escape(c['unit'])}"
                f"</td><td style='color:{color.get(c['verdict'], '#222')}'>{c['verdict']}</td></tr>")
    head = ("<tr><th>figure</th><th>baseline</th><th>this run</th><th>moved</th><th>band</th><th></th></tr>")
    moved = [c for c in b["checks"] if c["verdict"] != "ok"]
    txt = (f"<p><b>baseline</b> ({html.escape(Path(b.get('file', '')).name)}): "
           f"<span style='color:{color.get(b['verdict'], '#b80')}'>{html.escape(b['verdict'])}</span>, "
           f"{len(moved)} of {len(b['checks'])} figures outside their band</p>")
    if moved:
        txt += f"<table>{head}{''.join(row(c) for c in moved)}</table>"
    return (txt + f"<details><summary>all {len(b['checks'])} baseline figures</summary><table>{head}"
            f"{''.join(row(c) for c in b['checks'])}</table></details>")
