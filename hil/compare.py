"""`pyranav hil compare A B`: the figure-by-figure difference between two runs or two firmware releases.

A and B are each a report folder (summary.json), a summary.json, a release record (validation.json of `hil
validate`, which carries every scenario's figures), or a history entry (hil/history.py). Every figure of every
scenario in either is compared with the band of hil/baselines.RULES (the same bands the baselines use): "moved"
figures are printed (regressed / improved / changed / new / missing, old and new value), all of them written with
--json. Trend-only figures (wall time, throughput, latency) are listed with their difference, never as moved.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from common.errors import UserError
from hil import baselines as B


class CompareError(UserError, ValueError):
    pass


def _read(p: Path) -> Any:
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CompareError(f"{p}: not a readable JSON file: {exc}") from None


def load_run(path: str | Path) -> dict[str, Any]:
    """{"path", "kind", "meta", "label", "results": {name: result}, "figures": {name: flat figures}}."""
    p = Path(path)
    if p.is_dir():
        for name in ("summary.json", "validation.json"):
            if (p / name).exists():
                return load_run(p / name)
        raise CompareError(f"{p}: no summary.json or validation.json (not a `hil run` / `hil validate` report)")
    if not p.exists():
        raise CompareError(f"{p}: does not exist (give a report folder, summary.json, validation.json or a "
                           "history entry)")
    d = _read(p)
    if not isinstance(d, dict):
        raise CompareError(f"{p}: expected a JSON object")
    if d.get("schema") == "pyranav-validation":
        results, figures = {}, {}
        for s in d.get("scenarios") or []:
            results[s["scenario"]] = {"name": s["scenario"], "status": s["status"], "criteria": s.get("criteria", [])}
            if not isinstance(s.get("figures"), dict):
                raise CompareError(f"{p}: scenario {s['scenario']} has no figures (a release record from before "
                                   "baselines; compare the report folders instead)")
            figures[s["scenario"]] = s["figures"]
        fw = d.get("firmware") or {}
        meta = dict(d.get("bench") or {}, firmware={k: fw.get(k) for k in ("file", "sha256", "build_id_hex",
                                                                           "version")})
        label = f"release {fw.get('file')} {str(fw.get('sha256'))[:12]} ({meta.get('date')})"
        return {"path": str(p), "kind": "release", "meta": meta, "label": label, "results": results,
                "figures": figures}
    if d.get("schema") == "pyranav-hil-history":
        results = {n: {"name": n, "status": e.get("status"), "criteria": e.get("criteria", [])}
                   for n, e in (d.get("scenarios") or {}).items()}
        figures = {n: e.get("figures") or {} for n, e in (d.get("scenarios") or {}).items()}
        meta = d.get("meta") or {}
        return {"path": str(p), "kind": "history", "meta": meta, "label": _label(meta), "results": results,
                "figures": figures}
    if isinstance(d.get("scenarios"), list):
        results = {}
        for r in d["scenarios"]:
            if not isinstance(r, dict) or not isinstance(r.get("name"), str):
                raise CompareError(f"{p}: a scenario entry without a name: {str(r)[:100]}")
            results[r["name"]] = r
        meta = dict(d.get("meta") or {})
        meta.setdefault("report", str(p.parent.resolve()))
        return {"path": str(p), "kind": "run", "meta": meta, "label": _label(meta), "results": results,
                "figures": {n: B.flat_figures(r) for n, r in results.items()}}
    raise CompareError(f"{p}: neither a run summary, a release record nor a history entry")


def _label(meta: dict[str, Any]) -> str:
    return f"{meta.get('suite', '?')} git {meta.get('git', '?')} ({meta.get('date', '?')})"


def compare(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Every figure of both runs: A's value is the baseline (band of its rule), B's the new one."""
    rows = []
    only = {"a": sorted(set(a["figures"]) - set(b["figures"])), "b": sorted(set(b["figures"]) - set(a["figures"]))}
    for name in sorted(set(a["figures"]) & set(b["figures"])):
        fa, fb = a["figures"][name], b["figures"][name]
        for k in sorted(set(fa) | set(fb)):
            r = B.rule_for(k)
            if r.trend:
                va, vb = fa.get(k), fb.get(k)
                rows.append({"scenario": name, "figure": k, "verdict": "trend", "a": va, "b": vb,
                             "diff": None if va is None or vb is None else vb - va, "unit": B.unit_of(k)})
                continue
            c = B.check_figure(k, None if k not in fa else {"value": fa[k]}, fb.get(k))
            rows.append({"scenario": name, "figure": k, "verdict": c.verdict, "a": c.old, "b": c.new,
                         "diff": None if c.old is None or c.new is None else c.new - c.old, "unit": c.unit,
                         "band": c.band(), "message": c.message()})
    moved = [r for r in rows if r["verdict"] in B.FAILING]
    counts = {v: sum(1 for r in rows if r["verdict"] == v) for v in ("ok",) + B.FAILING + ("trend",)}
    status = {n: [a["results"][n].get("status"), b["results"][n].get("status")]
              for n in sorted(set(a["results"]) & set(b["results"]))}
    return {"a": {"path": a["path"], "label": a["label"], "meta": a["meta"]},
            "b": {"path": b["path"], "label": b["label"], "meta": b["meta"]},
            "counts": counts, "moved": moved, "rows": rows, "status": status, "only_in": only}


def text(res: dict[str, Any]) -> str:
    lines = [f"A: {res['a']['label']}  [{res['a']['path']}]", f"B: {res['b']['label']}  [{res['b']['path']}]"]
    c = res["counts"]
    lines.append(f"{c['ok']} figures unchanged, {len(res['moved'])} moved ({c['regressed']} regressed, "
                 f"{c['improved']} improved, {c['changed']} changed, {c['new']} new, {c['missing']} missing), "
                 f"{c['trend']} trend-only")
    for n, (sa, sb) in res["status"].items():
        if sa != sb:
            lines.append(f"  {n}: status {sa} -> {sb}")
    for r in res["moved"]:
        lines.append(f"  {r['scenario']}: {r['message']}")
    for side in ("a", "b"):
        if res["only_in"][side]:
            lines.append(f"  only in {side.upper()}: {', '.join(res['only_in'][side])}")
    return "\n".join(lines)


def compare_command(path_a: str, path_b: str, json_out: str | None) -> int:
    """Exit 0 whatever moved (a comparison is information, not a check); the JSON has every row."""
    from common.files import write_json
    res = compare(load_run(path_a), load_run(path_b))
    print(text(res))
    if json_out:
        write_json(json_out, res, indent=1)
        print(f"hil compare: wrote {json_out}")
    return 0
