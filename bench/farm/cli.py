"""`pyranav farm ...` (labgrid board farm tools; docs/farm.md) and `pyranav bench farm`.

    pyranav farm worker EXPORTER_CONFIG --coordinator HOST[:PORT] [--name NAME] [--hostname H] [--isolated]
                                              a worker host's agent: its twin/QEMU boards + labgrid-exporter
    pyranav farm places FARM_FILE --labgrid HOST[:PORT] [--dry-run]
                                              create / update the farm file's places (match, tags)
    pyranav farm status --labgrid HOST[:PORT] [--json OUT]
                                              places, tags, who holds them, whether they are ready
    pyranav farm release --labgrid HOST[:PORT] [PLACE ...]
                                              release places this host/user holds (after a run killed by SIGKILL)
    pyranav bench farm --json OUT [--suite quick] [--repeat N]
                                              scenarios per minute with 1 and 2 places, coordinator overhead
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from common.errors import UsageError


def cmd_worker(args: argparse.Namespace) -> int:
    from bench.farm.worker import Worker
    w = Worker(args.config, args.coordinator, name=args.name, hostname=args.hostname, isolated=args.isolated,
               twin=args.twin, qemu_elf=args.qemu_elf)
    for g in w.groups:
        print(f"worker {w.name}: {g.group}: {g.kind} on 127.0.0.1:{g.port}"
              + (f", CAN (socketcand) on 127.0.0.1:{g.can_port}" if g.can_port else ""), flush=True)
    if not w.groups:
        print(f"worker {w.name}: {args.config} has no twin-* / qemu-* groups: only labgrid's own exports",
              flush=True)
    return w.run()


def cmd_places(args: argparse.Namespace) -> int:
    from bench.boards.hardware import load_places
    from bench.farm.client import FarmClient
    places = load_places(args.farm_file)
    if args.dry_run:
        for p in places:
            print(f"{p['name']}: match {', '.join(p['match'])}; tags "
                  + ",".join(f"{k}={v}" for k, v in sorted(p["tags"].items())))
        return 0
    with FarmClient(args.labgrid) as fc:
        for p in places:
            changed = fc.ensure_place(p["name"], p["match"], p["tags"], p["comment"])
            print(f"{p['name']}: {', '.join(changed) if changed else 'up to date'}")
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    from bench.farm.client import FarmClient
    with FarmClient(args.labgrid) as fc:
        rows = []
        for name, p in sorted(fc.places().items()):
            why = None if p.acquired else fc.ready(name)
            rows.append({"place": name, "tags": p.tags, "acquired": p.acquired, "reservation": p.reservation,
                         "ready": why is None and not p.acquired, "why_not": why, "matches": p.matches,
                         "resources": ["/".join(r.path) + ("" if r.avail else " (unavailable)")
                                       for r in fc.place_resources(name)]})
    for r in rows:
        state = f"acquired by {r['acquired']}" if r["acquired"] else ("ready" if r["ready"] else r["why_not"])
        tags = ",".join(f"{k}={v}" for k, v in sorted(r["tags"].items()))
        print(f"{r['place']:24s} {tags:24s} {state}")
    if args.json:
        from common.files import write_json
        write_json(args.json, {"coordinator": args.labgrid, "places": rows}, indent=2)
    return 0


def cmd_release(args: argparse.Namespace) -> int:
    from bench.farm.client import FarmClient
    with FarmClient(args.labgrid) as fc:
        if args.places:
            unknown = sorted(set(args.places) - set(fc.places()))
            if unknown:
                raise UsageError(f"no place(s) {', '.join(unknown)} on {fc.address}")
        done = fc.release_mine(args.places or None)
        print(f"farm release: {', '.join(done) if done else 'nothing held by ' + fc.identity}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("farm", help="labgrid board farm: worker agent, places, status (docs/farm.md)",
                       description="Tools for a labgrid board farm: the worker-host agent that runs twin / QEMU "
                                   "boards behind labgrid-exporter, the places of the farm file, their state. Suites "
                                   "run on the farm with `pyranav hil run SUITE --labgrid ADDRESS`.")
    fs = p.add_subparsers(dest="farm_command", metavar="FARM")
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])

    w = fs.add_parser("worker", help="a worker host's agent: its boards and labgrid-exporter",
                      description="Starts the twin / QEMU board of every twin-* / qemu-* group of the labgrid "
                                  "exporter config on the ports it names, then labgrid-exporter with that config; "
                                  "restarts a board that dies; stops every board when the exporter exits or on "
                                  "SIGTERM. Prints BOARD / EXPORTER / READY lines.")
    w.add_argument("config", help="labgrid exporter config (e.g. farm/examples/exporter-worker.yaml)")
    w.add_argument("--coordinator", required=True, metavar="HOST[:PORT]", help="labgrid coordinator address")
    w.add_argument("--name", default=None, help="exporter name (default: the host name); places match on it")
    w.add_argument("--hostname", default=None, help="host name published for the resources (labgrid-exporter's)")
    w.add_argument("--isolated", action="store_true",
                   help="labgrid-exporter --isolated: clients reach the boards through SSH forwarding")
    w.add_argument("--twin", default=None, metavar="PATH", help="twin binary (default build/twin/pyranav-twin)")
    w.add_argument("--qemu-elf", default=None, metavar="PATH",
                   help="QEMU image (default build/stm32/qemu/pyranav.elf)")
    w.set_defaults(func=cmd_worker)

    pl = fs.add_parser("places", help="create / update the places of a farm file on the coordinator",
                       description="For each entry of the farm file's `places:`: labgrid-client create, add-match "
                                   "and set-tags (board=twin|qemu|hardware, unit=N), idempotently.")
    pl.add_argument("farm_file", help="the hardware map / farm file (farm/examples/farm.yaml)")
    pl.add_argument("--labgrid", required=False, default=None, metavar="ADDRESS", help="coordinator HOST[:PORT]")
    pl.add_argument("--dry-run", action="store_true", help="only check the file and print the places")
    pl.set_defaults(func=lambda a: cmd_places(a) if a.dry_run or a.labgrid else _need_labgrid())

    st = fs.add_parser("status", help="the farm's places: tags, holder, ready or why not")
    st.add_argument("--labgrid", required=True, metavar="ADDRESS", help="coordinator HOST[:PORT]")
    st.add_argument("--json", default=None, metavar="OUT")
    st.set_defaults(func=cmd_status)

    rl = fs.add_parser("release", help="release places held by this host/user (after a SIGKILLed run)")
    rl.add_argument("--labgrid", required=True, metavar="ADDRESS", help="coordinator HOST[:PORT]")
    rl.add_argument("places", nargs="*", help="only these places (default: every place this host/user holds)")
    rl.set_defaults(func=cmd_release)


def _need_labgrid() -> int:
    raise UsageError("farm places: give --labgrid ADDRESS (or --dry-run)")


# ------------------------------------------------------------------------------------------------ bench farm

def cmd_bench(args: argparse.Namespace) -> int:
    import tempfile
    from bench.farm.client import FarmClient
    from bench.farm.local import LocalFarm
    from common.files import write_json
    from hil.farm import run_farm_suite
    from hil.scenario import ScenarioError, load_suite
    try:
        suite, scenarios = load_suite(args.suite)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    kinds = {s.board.get("kind") for s in scenarios}
    if kinds != {"twin"}:
        raise UsageError(f"bench farm: suite {suite} must have twin scenarios only (has {sorted(kinds)})")
    if args.repeat < 1:
        raise UsageError("--repeat must be >= 1")
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="pyranav-bench-farm-") as tmp:
        with LocalFarm(Path(tmp), {"worker-a": {"twins": 2, "qemus": 0}}, log=lambda m: print(m, flush=True)) as lf:
            with FarmClient(lf.address) as fc:
                for rep in range(args.repeat):
                    for n_places, pattern in ((1, "worker-a-twin-1"), (2, "worker-a-twin-*")):
                        print(f"bench farm: suite {suite} on {n_places} place(s) (round {rep + 1})", flush=True)
                        out_dir = Path(tmp) / f"r{rep}-p{n_places}"
                        summary = run_farm_suite(suite, [_copy(s) for s in scenarios], out_dir, address=lf.address,
                                                 places=pattern, client=fc, out=sys.stdout)
                        f = summary["meta"]["farm"]
                        c = summary["counts"]
                        runs.append({"places": n_places, "round": rep + 1, "scenarios": c["total"],
                                     "ok": c["passed"] + c["flaky"] == c["total"], "wall_s": f["wall_s"],
                                     "scenarios_per_min": round(60.0 * c["total"] / f["wall_s"], 3),
                                     "acquire_s": f["acquire_s"], "release_s": f["release_s"],
                                     "endpoints_s": f["endpoints_s"],
                                     "overhead_s_per_scenario": f["overhead_s_per_scenario"],
                                     "scenario_s": [round(r.get("duration_s", 0.0), 3) for r in summary["scenarios"]]})
    out = _bench_summary(suite, runs)
    write_json(args.json, out, indent=2)
    for k in ("1", "2"):
        s = out["by_places"].get(k)
        if s:
            print(f"bench farm: {k} place(s): {s['scenarios_per_min']:.2f} scenarios/min (wall {s['wall_s']:.1f} s)")
    print(f"bench farm: speed-up 2 vs 1 place {out['speedup_2_vs_1']}; coordinator overhead per scenario "
          f"{out['overhead_ms_per_scenario']} ms (acquire median {out['acquire_ms_median']} ms, release median "
          f"{out['release_ms_median']} ms); wrote {args.json}")
    return 0 if out["ok"] else 1


def _copy(s: Any) -> Any:
    from hil.scenario import scenario_from_dict
    d = s.to_dict()
    return scenario_from_dict({k: v for k, v in d.items() if k != "path"}, d["path"])


def _bench_summary(suite: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    import os
    import platform
    import statistics
    by: dict[str, dict[str, Any]] = {}
    for k in (1, 2):
        rs = [r for r in runs if r["places"] == k]
        if rs:
            wall = statistics.median(r["wall_s"] for r in rs)
            by[str(k)] = {"rounds": len(rs), "wall_s": round(wall, 3),
                          "scenarios_per_min": round(60.0 * rs[0]["scenarios"] / wall, 3)}
    acq = [r["acquire_s"]["median"] for r in runs if r["acquire_s"]["median"] is not None]
    rel = [r["release_s"]["median"] for r in runs if r["release_s"]["median"] is not None]
    ovh = [r["overhead_s_per_scenario"] for r in runs if r["overhead_s_per_scenario"] is not None]
    sp = (round(by["2"]["scenarios_per_min"] / by["1"]["scenarios_per_min"], 3)
          if "1" in by and "2" in by else None)
    return {"benchmark": "farm", "suite": suite, "host": platform.node(), "cpus": os.cpu_count(),
            "load_avg": [round(x, 2) for x in os.getloadavg()], "runs": runs, "by_places": by,
            "speedup_2_vs_1": sp,
            "acquire_ms_median": round(1000 * statistics.median(acq), 2) if acq else None,
            "release_ms_median": round(1000 * statistics.median(rel), 2) if rel else None,
            "overhead_ms_per_scenario": round(1000 * statistics.median(ovh), 2) if ovh else None,
            "ok": all(r["ok"] for r in runs),
            "note": "one machine: the bench (reference pipeline, plots) and the twins share its cores, so the "
                    "2-place speed-up is bounded by the CPU, not by the farm"}


def register_bench(sub: argparse._SubParsersAction) -> None:
    b = sub.add_parser("farm", help="farm throughput: scenarios/min with 1 and 2 places, coordinator overhead",
                       description="Starts a labgrid farm on loopback (coordinator + one worker with two twin "
                                   "places, farm/examples), runs the suite on 1 place and on 2 places, and reports "
                                   "scenarios per minute and the coordinator's overhead per scenario (acquire + "
                                   "endpoints + release).")
    b.add_argument("--json", required=True, metavar="FILE")
    b.add_argument("--suite", default="quick", help="a twin-only suite (default quick)")
    b.add_argument("--repeat", type=int, default=1, help="rounds of (1 place, 2 places) (default 1)")
    b.set_defaults(func=cmd_bench)
