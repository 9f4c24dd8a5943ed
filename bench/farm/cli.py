"""`pyranav farm ...` (labgrid board farm tools; docs/farm.md) and `pyranav bench farm`.

    pyranav farm worker EXPORTER_CONFIG --coordinator HOST[:PORT] [--name NAME] [--hostname H] [--isolated]
                                              a worker host's agent: its twin/QEMU boards + labgrid-exporter
    pyranav farm places FARM_FILE --labgrid HOST[:PORT] [--dry-run]
                                              create / update the farm file's places (match, tags)
    pyranav farm status --labgrid HOST[:PORT] [--json OUT]
                                              places, tags, who holds them, whether they are ready
    pyranav farm release --labgrid HOST[:PORT] [PLACE ...]
                                              release places this host/user holds (after a run killed by SIGKILL)
(`pyranav bench farm`, which runs suites, is hil's: hil/farm.py run_farm_benchmark, registered by hil/cli.py.)
"""

from __future__ import annotations

import argparse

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
