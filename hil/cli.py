"""`pyranav hil ...` and `pyranav bench hil` (see pyranav/cli.py).

    pyranav hil run SUITE [--jobs N] [--shard K/N] [--report DIR] [--allow-skip] [--bench-config FILE]
                          [--labgrid ADDRESS [--places PATTERN]]
                                                   run a suite (quick, nightly, release) or a scenario, locally or
                                                   across a labgrid farm (hil/farm.py, docs/farm.md)
    pyranav hil merge --report OUT DIR [DIR ...]                       merge per-shard report folders
    pyranav hil list [SUITE]                                           suites and scenarios
    pyranav hil replay RECORDING --board twin|qemu|hardware:UNIT [--bench-config FILE] --link serial|can
                       [--closed-loop] --json OUT
    pyranav hil validate FIRMWARE [--board hardware:UNIT --bench-config FILE] [--report DIR]
                     [--accept-regression REASON]                      release suite against that build + gate
    pyranav hil baseline update SUITE --from REPORT                    record hil/baselines/SUITE.json
    pyranav hil compare A B [--json OUT]                               two runs / releases, figure by figure
    pyranav bench hil --json FILE                                      replay throughput and latency
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from common.errors import UsageError


def _load_suite(name: str):
    from hil.scenario import ScenarioError, load_suite
    try:
        return load_suite(name)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None


def cmd_run(args: argparse.Namespace) -> int:
    from hil.run import exit_code, preflight_boards, run_suite
    from hil.scenario import ScenarioError, parse_shard, select_shard
    suite, scenarios = _load_suite(args.suite)
    try:
        k, n = parse_shard(args.shard)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    if args.only:
        want = set(args.only.split(","))
        unknown = want - {s.name for s in scenarios}
        if unknown:
            raise UsageError(f"--only: no scenario(s) {', '.join(sorted(unknown))} in suite {suite}")
        scenarios = [s for s in scenarios if s.name in want]
    picked = select_shard(scenarios, k, n)
    if args.jobs is not None and args.jobs < 1:
        raise UsageError("--jobs must be >= 1")
    _check_farm_args(args)
    report = Path(args.report or f"reports/{suite}" + (f"-shard{k}of{n}" if n > 1 else ""))
    base = _baseline(args, suite)
    if args.labgrid:
        summary = _run_on_farm(args, suite, picked, report)
        if base is not None:   # the farm's runner reports as it goes; the baseline check is applied to its results
            from hil.report import counts
            for r in summary["scenarios"]:
                base.apply(r)
            summary["counts"] = counts(summary["scenarios"])
    else:
        preflight_boards(picked, args.bench_config)
        summary = run_suite(suite, picked, report, jobs=args.jobs or 1, shard=f"{k}/{n}",
                            allow_skip=args.allow_skip, on_result=None if base is None else base.apply)
    _after_run(args, suite, report, summary, base)
    if summary["meta"].get("interrupted"):
        print(f"hil: interrupted by {summary['meta']['interrupted']}: boards stopped, report of the finished "
              f"scenarios in {report}", file=sys.stderr)
    if args.json:
        _write_json(args.json, summary)
    return exit_code(summary)


def _cmd_bench_farm(args: argparse.Namespace) -> int:
    from hil.farm import run_farm_benchmark
    return run_farm_benchmark(args)


def _check_farm_args(args: argparse.Namespace) -> None:
    if not args.labgrid and (args.places is not None or args.place_timeout is not None):
        raise UsageError("--places and --place-timeout select labgrid places: give --labgrid ADDRESS too")
    if args.place_timeout is not None and not args.place_timeout > 0:
        raise UsageError("--place-timeout must be > 0 seconds")


def _run_on_farm(args: argparse.Namespace, suite: str, scenarios: list, report: Path) -> dict[str, Any]:
    """The scenarios across the labgrid farm's places (hil/farm.py); errors before anything runs exit 2."""
    from hil.farm import run_farm_suite
    from hil.scenario import ScenarioError
    try:
        return run_farm_suite(suite, scenarios, report, address=args.labgrid, places=args.places,
                              bench_config=args.bench_config or os.environ.get("PYRANAV_BENCH_CONFIG"),
                              jobs=args.jobs, allow_skip=getattr(args, "allow_skip", False),
                              place_timeout=args.place_timeout or 3600.0)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None


def _add_farm_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("board farm (labgrid; docs/farm.md)")
    g.add_argument("--labgrid", default=None, metavar="ADDRESS",
                   help="run on the places of this labgrid coordinator (HOST[:PORT], port 20408 by default): "
                        "each scenario acquires a free place tagged board=twin|qemu (hardware:UNIT: the unit's "
                        "place in --bench-config), runs there and releases it; scenarios run in parallel across "
                        "places (--jobs caps it; default: as many as there are places)")
    g.add_argument("--places", default=None, metavar="PATTERN",
                   help="only places whose name matches these shell patterns (comma-separated, e.g. 'worker-*')")
    g.add_argument("--place-timeout", type=float, default=None, metavar="S",
                   help="how long a scenario waits for a free matching place before it is an error (default 3600)")


def _baseline(args: argparse.Namespace, suite: str):
    """The suite's committed baseline (hil/baselines/SUITE.json or --baselines DIR), None with --no-baseline."""
    from hil.baselines import Baseline, BaselineError
    if getattr(args, "no_baseline", False):
        return None
    try:
        base = Baseline.for_suite(suite, args.baselines)
    except BaselineError as exc:
        raise UsageError(str(exc)) from None
    if base.data is None:
        print(f"hil: no baseline {base.path}: figures checked against the limits only "
              f"(record one with `pyranav hil baseline update {suite} --from REPORT`)", file=sys.stderr)
    return base


def _after_run(args: argparse.Namespace, suite: str, report: Path, summary: dict[str, Any], base) -> None:
    """Append the run to the history store and write the report's trend page (index.html then links it)."""
    from hil import history
    from hil.report import write_report
    if getattr(args, "no_history", False) or summary["meta"].get("interrupted"):
        return
    hdir = Path(args.history) if args.history else (Path(os.environ["PYRANAV_HIL_HISTORY"])
                                                    if os.environ.get("PYRANAV_HIL_HISTORY")
                                                    else report.resolve().parent / "history")
    entry = history.append(hdir, summary, report)
    runs = history.load(hdir, suite, args.trend_runs)
    page = history.write_trend(report, suite, runs, None if base is None else base.data)
    write_report(report, suite, summary["scenarios"], summary["meta"])
    print(f"hil: history {entry}; trend page {page} ({len(runs)} runs)")


def cmd_baseline(args: argparse.Namespace) -> int:
    from hil.baselines import BaselineError, update_command
    from hil.compare import CompareError
    try:
        return update_command(args.suite, args.source, args.baselines)
    except (BaselineError, CompareError) as exc:
        raise UsageError(str(exc)) from None


def cmd_compare(args: argparse.Namespace) -> int:
    from hil.compare import CompareError, compare_command
    try:
        return compare_command(args.a, args.b, args.json)
    except CompareError as exc:
        raise UsageError(str(exc)) from None


def cmd_merge(args: argparse.Namespace) -> int:
    from hil.report import MergeError, counts_text, merge_reports
    from hil.run import exit_code
    try:
        summary = merge_reports(Path(args.report), [Path(d) for d in args.inputs])
    except MergeError as exc:
        raise UsageError(str(exc)) from None
    c = summary["counts"]
    print(f"hil merge: {c['total']} scenarios ({counts_text(c)}) -> {args.report}")
    if args.json:
        _write_json(args.json, summary)
    return exit_code(summary)


def cmd_list(args: argparse.Namespace) -> int:
    from hil.scenario import SCENARIO_DIR, SUITE_DIR, load_scenario

    def row(s: Any) -> dict[str, Any]:
        return {"name": s.name, "board": s.board.get("kind"), "link": s.link, "description": s.description}
    if args.suite:
        suite, scenarios = _load_suite(args.suite)
        doc: dict[str, Any] = {"suite": suite, "scenarios": [row(s) for s in scenarios]}
        for s in scenarios:
            print(f"{s.name:32s} {s.board.get('kind'):8s} {s.link:6s} {s.description}")
    else:
        doc = {"suites": {}, "scenarios": []}
        for p in sorted(SUITE_DIR.glob("*.yaml")):
            _, sc = _load_suite(p.stem)
            doc["suites"][p.stem] = [s.name for s in sc]
            print(f"suite {p.stem}: {len(sc)} scenarios")
        for p in sorted(SCENARIO_DIR.glob("*.yaml")):
            s = load_scenario(p)
            doc["scenarios"].append(row(s))
            print(f"  {s.name:32s} {s.link:6s} {s.description}")
    if args.json:
        _write_json(args.json, doc)
    return 0


def _write_json(path: str, data: Any) -> None:
    from common.files import write_json
    write_json(path, data, indent=2)


def cmd_replay(args: argparse.Namespace) -> int:
    """One recording through board and reference; device/reference metrics and their difference."""
    from hil.run import preflight_boards, run_scenario
    from hil.scenario import scenario_from_dict
    crit: dict[str, Any] = {"device_vs_reference": {"max_position_m": args.max_position_m,
                                                    "max_attitude_deg": args.max_attitude_deg,
                                                    "min_stance_agreement_pct": args.min_stance_pct},
                            "link": {"max_crc_errors": 0, "max_seq_gaps": 0, "max_host_decode_errors": 0}}
    rec_path = Path(args.recording)
    if not rec_path.exists():
        raise UsageError(f"recording {rec_path} does not exist")
    data = {"name": rec_path.stem.replace(".", "_"), "description": f"replay of {rec_path}",
            "stream": {"recording": str(rec_path.resolve()), "format": args.format,
                       **({"max_duration_s": args.max_duration} if args.max_duration else {})},
            "board": args.board, "link": args.link, "geometry": args.geometry, "closed_loop": args.closed_loop,
            "params": {"nav_output_divider": args.divider}, "criteria": crit,
            "replay": {"mode": "realtime" if args.realtime else "lockstep"}}
    scn = scenario_from_dict(data, str(rec_path))
    preflight_boards([scn], args.bench_config)
    out_dir = Path(args.plots or Path(args.json).with_suffix("").as_posix() + "_plots")
    print(f"hil replay: {rec_path} -> {args.board} over {args.link} ({args.geometry})", flush=True)
    on_device = None
    if args.trajectory:   # the board's trajectory, written as soon as it is captured
        from bench.exporters import trajectory as traj_export
        traj_export.check_request(args.trajectory, args.origin)
        on_device = lambda dev, wire: traj_export.write_device(args.trajectory, dev, wire, args.origin,  # noqa: E731
                                                               args.heading)
    res = run_scenario(scn, out_dir, log=lambda m: print(f"  {m}", flush=True), on_device=on_device)
    figs = res.get("figures", {})
    out = {"recording": str(rec_path), "board": args.board, "link": args.link, "geometry": args.geometry,
           "status": res["status"], "error": res.get("error"),
           "device": figs.get("device_metrics"), "reference": figs.get("reference_vs_truth"),
           "difference": figs.get("device_vs_reference"), "gaps": figs.get("gaps"),
           "link_counters": figs.get("link_counters"),
           "replay": figs.get("replay"), "version": figs.get("version"), "criteria": res.get("criteria"),
           "plots": {k: str(out_dir.parent / v) for k, v in res.get("plots", {}).items()}}
    dm, rm = out["device"] or {}, out["reference"] or {}
    out["metrics_difference"] = {k: dm[k] - rm[k] for k in dm
                                 if isinstance(dm.get(k), (int, float)) and isinstance(rm.get(k), (int, float))}
    _write_json(args.json, out)
    for c in res.get("criteria", []):
        from hil.report import criterion_message
        print(f"  {criterion_message(c)}")
    if res.get("error"):
        print(f"hil replay: {res['status']}: {res['error']}", file=sys.stderr)
    print(f"hil replay: {res['status']}; wrote {args.json}")
    return 0 if res["status"] == "passed" else 1


def _validation_board(args: argparse.Namespace, fw: Path):
    """(board to read the build identity from, scenario board kind): a twin binary, a QEMU image, or with
    --board hardware:UNIT the unit FIRMWARE was flashed to (bench config from --bench-config)."""
    from bench.boards import parse_board
    from bench.boards.hardware import make_board
    if args.board:
        desc = parse_board("--board", args.board)
        if desc["kind"] != "hardware":
            raise UsageError(f"--board {args.board}: only a hardware unit is named here (a twin binary or a QEMU "
                             "image is validated on its own emulated board)")
        return make_board(desc, link=args.link or "serial", bench_config=args.bench_config), desc
    if not fw.exists() or (fw.suffix != ".elf" and not os.access(fw, os.X_OK)):
        raise UsageError(f"firmware {fw} does not exist or is not executable (give build/twin/pyranav-twin or "
                         "an STM32 QEMU image build/stm32/qemu/pyranav.elf)")
    if fw.suffix == ".elf":   # an STM32 image: validated on the emulated board (the release suite's qemu scenarios)
        from bench.boards.qemu import QemuBoard
        os.environ["PYRANAV_QEMU_ELF"] = str(fw)
        return QemuBoard(elf=fw), {"kind": "qemu"}
    from bench.boards.twin import TwinBoard
    os.environ["PYRANAV_TWIN"] = str(fw)   # the worker processes' twin boards use this build
    if args.link == "can":   # a CAN-only twin: the version too is read over CAN (ISO-TP)
        return TwinBoard(binary=fw, serial=None, can=True), {"kind": "twin"}
    return TwinBoard(binary=fw), {"kind": "twin"}


def _read_version(board, fw: Path, link: str = "serial") -> dict[str, Any]:
    from bench.replay import Session
    try:
        board.start()
        sess = Session.open(board, link)
        try:
            sess.ping()
            return sess.get_version()
        finally:
            sess.close()
    except Exception as exc:
        raise UsageError(f"cannot read the version from {fw}: {exc}") from None
    finally:
        board.stop()


def cmd_validate(args: argparse.Namespace) -> int:
    """Release suite against a given build; the release record (hil/release.py) with the file's SHA-256 and the
    build identity read over the protocol, in validation.json and VALIDATION.md."""
    from common.files import atomic_write
    from hil import release
    from hil.report import git_hash, write_report
    from hil.run import exit_code, preflight_boards, run_suite
    fw = Path(args.firmware).resolve()
    if args.bench_config and not args.board:
        raise UsageError("--bench-config is the hardware map for --board hardware:UNIT; give --board too")
    if not fw.is_file():   # the record is the file's SHA-256: a hardware unit's image is needed as well
        raise UsageError(f"firmware {fw} does not exist or is not a file (give build/twin/pyranav-twin, an STM32 "
                         "QEMU image build/stm32/qemu/pyranav.elf, or the image flashed to --board)")
    _check_farm_args(args)
    if args.labgrid and args.board:    # the unit's place provides the board: its version comes from the runs
        from bench.boards import parse_board
        board, desc = None, parse_board("--board", args.board)
        if desc["kind"] != "hardware":
            raise UsageError(f"--board {args.board}: only a hardware unit is named here")
    else:
        board, desc = _validation_board(args, fw)
    suite, scenarios = _load_suite(args.suite)
    kind = desc["kind"]
    scenarios = [s for s in scenarios if s.board.get("kind") == kind and args.link in (None, s.link)]
    if not scenarios:
        raise UsageError(f"suite {suite} has no {kind} scenarios{f' over {args.link}' if args.link else ''} to "
                         f"validate {fw.name} with")
    for s in scenarios:   # the named unit, whatever unit the suite's scenarios were written for
        if kind == "hardware":
            s.board["unit_id"] = desc.get("unit_id", 1)
    report = Path(args.report)
    base = _baseline(args, suite)
    gate = _release_gate(base, args.accept_regression)
    if args.labgrid:   # farm places run their host's builds: every scenario's board must report FIRMWARE's identity
        version = _read_version(board, fw, args.link or "serial") if board is not None else None
        summary = _run_on_farm(args, suite, scenarios, report)
        if gate is not None:
            from hil.report import counts
            for r in summary["scenarios"]:
                gate(r)
            summary["counts"] = counts(summary["scenarios"])
        mismatched = _farm_versions(summary, version)
        version = version or next((r["figures"]["version"] for r in summary["scenarios"]
                                   if (r.get("figures") or {}).get("version")), {})
    else:
        preflight_boards(scenarios, args.bench_config)
        version = _read_version(board, fw, args.link or "serial")
        summary = run_suite(suite, scenarios, report, jobs=args.jobs or 2, on_result=gate)
        mismatched = []
    code = exit_code(summary)
    rec = release.build_record(fw, version, summary, suite, bench_git=git_hash(), suite_ok=code == 0)
    _gate_record(rec, summary, base, args.accept_regression)
    rec["build_mismatch"] = mismatched
    if mismatched:
        rec["result"] = "FAIL"
        rec["checks"].append({"name": "farm_places_run_this_build", "passed": False, "detail": "; ".join(mismatched)})
    if args.labgrid:
        rec["labgrid"] = summary["meta"].get("labgrid")
        if board is None and args.bench_config:
            from bench.boards.hardware import load_bench_config
            u = load_bench_config(args.bench_config).get(desc.get("unit_id", 1), {})
            rec["unit"] = {"unit_id": desc.get("unit_id", 1), "name": u.get("name"), "place": u.get("place"),
                           "calibration": u.get("calibration")}
    _write_json(str(report / "validation.json"), rec)
    if args.json:
        _write_json(args.json, rec)
    atomic_write(report / "VALIDATION.md", release.markdown(rec) + _gate_markdown(rec["baseline_gate"]))
    meta = dict(summary["meta"], release={k: rec["firmware"][k] for k in ("file", "sha256", "build_id_hex",
                                                                          "build_string", "version")},
                release_result=rec["result"])
    write_report(report, suite, summary["scenarios"], meta)   # the index links the record and names the build
    summary["meta"] = meta
    _after_run(args, suite, report, summary, base)
    for m in rec["baseline_gate"]["regressions"]:
        print(f"hil validate: regression{' (accepted)' if args.accept_regression else ''}: {m}", file=sys.stderr)
    for ch in rec["checks"]:
        if not ch["passed"]:
            print(f"hil validate: check {ch['name']} FAILED: {ch['detail']}", file=sys.stderr)
    f = rec["firmware"]
    print(f"hil validate: {rec['result']} {fw.name} sha256 {f['sha256'][:16]}... build {f['build_id_hex']} "
          f"({f['build_string'] or 'id string not found in the file'}), version {f['version']}; "
          f"record {report / 'VALIDATION.md'}")
    if code == 0 and rec["result"] != "PASS":
        return 1
    return code


def _farm_versions(summary: dict[str, Any], want: dict[str, Any] | None) -> list[str]:
    """Farm places run their host's builds: every scenario's device must report FIRMWARE's identity (build id and
    git hash), or the validation would be of another build."""
    if not want:
        return []
    bad = []
    for r in summary["scenarios"]:
        got = (r.get("figures") or {}).get("version")
        if not got:
            continue
        diff = [k for k in ("build_id", "git_hash", "version") if got.get(k) != want.get(k)]
        if diff:
            w = r.get("where") or {}
            bad.append(f"{r['name']} ran on place {w.get('place')} ({w.get('host')}) whose board reports "
                       + ", ".join(f"{k} {got.get(k)!r}" for k in diff) + " instead of the firmware's "
                       + ", ".join(f"{want.get(k)!r}" for k in diff))
    return bad


def _release_gate(base, accept: str | None):
    """The release gate (hil.baselines): a regression against the baseline of the last validated release fails
    its scenario unless accepted (--accept-regression REASON); improvements are recorded, not failed."""
    from hil.baselines import REGRESSING
    if base is None or base.data is None:
        return None
    if accept is not None and not accept.strip():
        raise UsageError("--accept-regression needs a reason (it goes into VALIDATION.md)")
    return lambda r: base.apply(r, fail_on=() if accept else REGRESSING)


def _gate_record(rec: dict[str, Any], summary: dict[str, Any], base, accept: str | None) -> None:
    """Every scenario's figures (so `hil compare` reads release records) and the gate's outcome into the record."""
    from hil.baselines import REGRESSING, flat_figures
    by = {r["name"]: r for r in summary["scenarios"]}
    regressions, improvements = [], []
    for s in rec["scenarios"]:
        r = by.get(s["scenario"], {})
        s["figures"] = flat_figures(r)
        b = r.get("baseline") or {}
        s["baseline"] = b.get("verdict")
        for c in b.get("checks", []):
            from hil.baselines import FigureCheck
            msg = f"{s['scenario']}: {FigureCheck(**c).message()}"
            if c["verdict"] in REGRESSING:
                regressions.append(msg)
            elif c["verdict"] != "ok":
                improvements.append(msg)
    rec["baseline_gate"] = {"baseline": None if base is None or base.data is None else str(base.path),
                            "source": None if base is None or base.data is None else base.data.get("source"),
                            "regressions": regressions, "other_moves": improvements,
                            "accepted_reason": accept if regressions else None,
                            "passed": not regressions or bool(accept)}
    rec["checks"].append({"name": "no_regression_against_baseline", "passed": rec["baseline_gate"]["passed"],
                          "detail": (f"{len(regressions)} figure(s) regressed" +
                                     (f", accepted: {accept}" if regressions and accept else "")
                                     if base is not None and base.data is not None else
                                     "no baseline for this suite: not gated")})
    if not rec["baseline_gate"]["passed"]:
        rec["result"] = "FAIL"


def _gate_markdown(g: dict[str, Any]) -> str:
    lines = ["## Baseline gate", ""]
    if g["baseline"] is None:
        return "\n".join(lines + ["No baseline for this suite: not gated.", ""]) + "\n"
    src = g.get("source") or {}
    lines.append(f"Against `{g['baseline']}` (recorded from git {src.get('git')}, {src.get('date')}"
                 + (f", firmware {src['firmware'].get('file')} {str(src['firmware'].get('sha256'))[:16]}"
                    if isinstance(src.get("firmware"), dict) else "") + "): "
                 + ("PASS" if g["passed"] else "FAIL") + f", {len(g['regressions'])} regression(s).")
    lines.append("")
    if g["regressions"]:
        if g["accepted_reason"]:
            lines += [f"**Regressions accepted** (`--accept-regression`): {g['accepted_reason']}", ""]
        lines += [f"- {m}" for m in g["regressions"]] + [""]
    if g["other_moves"]:
        lines += ["Other moves (not regressions; record them with `pyranav hil baseline update`):", ""]
        lines += [f"- {m}" for m in g["other_moves"]] + [""]
    return "\n".join(lines) + "\n"


def cmd_bench(args: argparse.Namespace) -> int:
    from hil.bench import run_benchmark
    out = run_benchmark(serial_seconds=args.serial_seconds, can_seconds=args.can_seconds,
                        latency_seconds=args.latency_seconds, log=lambda m: print(m, flush=True))
    _write_json(args.json, out)
    print(f"bench hil: wrote {args.json}")
    return 0 if out.get("ok") else 1


BENCH_CONFIG_HELP = ("bench config file (hardware map with unit ids, see bench/boards/hardware.py) for hardware "
                     "boards; default $PYRANAV_BENCH_CONFIG")


def _register_run(hs: argparse._SubParsersAction) -> None:
    r = hs.add_parser("run", help="run a suite (quick | nightly | release) or one scenario",
                      description="Run a suite; writes junit.xml, summary.json and index.html (+ PNGs) to --report, "
                                  "rewritten after every finished scenario (a killed run keeps them). Exit code 1 "
                                  "iff a scenario failed, errored (a missing recording too) or did not finish; "
                                  "128+N when stopped by signal N (SIGTERM: boards stopped, the unfinished "
                                  "scenarios reported as interrupted). A pass on a retry is reported as flaky.")
    r.add_argument("suite", help="suite name (hil/suites/NAME.yaml), suite file, or scenario name/file")
    r.add_argument("--jobs", type=int, default=None,
                   help="scenarios run in parallel (default 1; with --labgrid: as many as there are places)")
    r.add_argument("--shard", default=None, metavar="K/N",
                   help="run only shard K of N (scenarios sorted by name, every N-th); merge with `hil merge`")
    r.add_argument("--report", default=None, metavar="DIR", help="report folder (default reports/SUITE)")
    r.add_argument("--json", default=None, metavar="FILE",
                   help="also write the suite's summary (summary.json's content) to FILE ('-': stdout)")
    r.add_argument("--only", default=None, metavar="A,B", help="only these scenarios of the suite")
    r.add_argument("--allow-skip", action="store_true",
                   help="a scenario whose recording is missing is SKIPPED (saying why) instead of an ERROR")
    r.add_argument("--bench-config", default=None, metavar="FILE", help=BENCH_CONFIG_HELP)
    _add_farm_args(r)
    _baseline_options(r)
    r.set_defaults(func=cmd_run)


def _baseline_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--baselines", default=None, metavar="DIR",
                   help="baseline folder (default hil/baselines): every figure is held to SUITE.json's band, a move "
                        "either way fails the scenario as regressed / improved until `hil baseline update`")
    p.add_argument("--no-baseline", action="store_true", help="check the absolute limits only")
    p.add_argument("--history", default=None, metavar="DIR",
                   help="history store the run is appended to (default $PYRANAV_HIL_HISTORY, else history/ beside "
                        "the report folder: reports/history)")
    p.add_argument("--no-history", action="store_true", help="do not append this run to the history")
    p.add_argument("--trend-runs", type=int, default=30, metavar="N", help="runs on the trend page (default 30)")


def _register_replay(hs: argparse._SubParsersAction) -> None:
    rp = hs.add_parser("replay", help="replay one recording into a board and compare with the reference",
                       description="Replays RECORDING (pyranav .rec, OpenShoe, x-io or CSV) into the board and writes "
                                   "device and reference metrics and their difference as JSON.")
    rp.add_argument("recording")
    rp.add_argument("--board", default="twin", help="twin | qemu | hardware:UNIT (default twin)")
    rp.add_argument("--bench-config", default=None, metavar="FILE", help=BENCH_CONFIG_HELP)
    rp.add_argument("--link", choices=("serial", "can"), default="serial")
    rp.add_argument("--geometry", choices=("paper", "triad"), default="triad")
    rp.add_argument("--format", default="auto", help="recording format (default: detect)")
    rp.add_argument("--closed-loop", action="store_true", help="the walk ends at its start (E_return vs start)")
    rp.add_argument("--realtime", action="store_true", help="pace samples in real time instead of lockstep")
    rp.add_argument("--divider", type=int, default=10, help="nav_output_divider (default 10)")
    rp.add_argument("--max-duration", type=float, default=None, metavar="S", help="replay only the first S seconds")
    rp.add_argument("--max-position-m", type=float, default=0.05)
    rp.add_argument("--max-attitude-deg", type=float, default=0.5)
    rp.add_argument("--min-stance-pct", type=float, default=99.5)
    rp.add_argument("--plots", default=None, metavar="DIR", help="plot folder (default next to --json)")
    rp.add_argument("--json", required=True, metavar="OUT")
    from bench.exporters.trajectory import add_arguments as add_trajectory_arguments
    add_trajectory_arguments(rp)   # the device's trajectory
    rp.set_defaults(func=cmd_replay)


def _register_validate(hs: argparse._SubParsersAction) -> None:
    v = hs.add_parser("validate", help="release validation of a firmware build",
                      description="Runs the release suite against FIRMWARE and writes the release record, "
                                  "validation.json and VALIDATION.md: the file's SHA-256, the build id read from the "
                                  "board (checked to be a string of the file), version, git hash, date, and every "
                                  "criterion with its figure, limit and margin. Exit 0 only if all of it passed. A twin binary is validated with the "
                                  "suite's twin scenarios, a QEMU image (.elf) with its qemu ones, and with --board "
                                  "hardware:UNIT the unit FIRMWARE was flashed to, with the suite's hardware "
                                  "scenarios.")
    v.add_argument("firmware", help="the build: a twin binary (build/twin/pyranav-twin), a QEMU image (.elf), or "
                                    "the image flashed to --board")
    v.add_argument("--board", default=None, metavar="hardware:UNIT", help="validate this real unit")
    v.add_argument("--bench-config", default=None, metavar="FILE", help=BENCH_CONFIG_HELP)
    v.add_argument("--suite", default="release")
    v.add_argument("--link", choices=("serial", "can"), default=None,
                   help="only the suite's scenarios over this link; can: the version is read over CAN too and the "
                        "twins run with no serial link at all (commands, status and stream_config over ISO-TP)")
    v.add_argument("--jobs", type=int, default=None,
                   help="scenarios in parallel (default 2; with --labgrid: as many as there are places)")
    v.add_argument("--report", default="reports/release")
    v.add_argument("--json", default=None, metavar="FILE",
                   help="also write the release record (validation.json's content) to FILE ('-': stdout)")
    _add_farm_args(v)
    v.add_argument("--accept-regression", default=None, metavar="REASON",
                   help="accept figures that regressed against the suite's baseline (the last validated release); "
                        "the reason and every regressed figure go into VALIDATION.md")
    _baseline_options(v)
    v.set_defaults(func=cmd_validate)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("hil", help="HIL regression suites on twin / QEMU / real boards",
                       description="Scenarios (hil/scenarios/*.yaml) replay streams into boards and check device vs "
                                   "reference, device vs truth, link health and fault handling. See docs/hil.md.")
    hs = p.add_subparsers(dest="hil_command", metavar="HIL")
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])
    _register_run(hs)

    m = hs.add_parser("merge", help="merge per-shard report folders into one report",
                      description="Reads summary.json of every input folder; writes the joint JUnit/JSON/HTML.")
    m.add_argument("inputs", nargs="+", metavar="DIR", help="shard report folders")
    m.add_argument("--report", required=True, metavar="OUT", help="merged report folder")
    m.add_argument("--json", default=None, metavar="FILE", help="also write the merged summary to FILE ('-': stdout)")
    m.set_defaults(func=cmd_merge)

    ls = hs.add_parser("list", help="list suites and scenarios")
    ls.add_argument("suite", nargs="?", default=None)
    ls.add_argument("--json", default=None, metavar="FILE", help="the list as JSON to FILE ('-': stdout)")
    ls.set_defaults(func=cmd_list)
    _register_replay(hs)
    _register_validate(hs)

    bl = hs.add_parser("baseline", help="the committed per-scenario baselines (hil/baselines/SUITE.json)")
    bls = bl.add_subparsers(dest="baseline_command", metavar="CMD")
    bl.set_defaults(func=lambda a: (bl.print_help(), 2)[1])
    bu = bls.add_parser("update", help="record a run's figures as the suite's baseline",
                        description="Writes hil/baselines/SUITE.json from a report folder (or validation.json) of "
                                    "that suite: every scenario of the suite the report has, if it met its absolute "
                                    "limits; prints every figure that moved. Commit it with the change that moved "
                                    "them. Bands edited in the file are kept.")
    bu.add_argument("suite")
    bu.add_argument("--from", dest="source", required=True, metavar="REPORT",
                    help="report folder, summary.json or validation.json")
    bu.add_argument("--baselines", default=None, metavar="DIR", help="baseline folder (default hil/baselines)")
    bu.set_defaults(func=cmd_baseline)

    c = hs.add_parser("compare", help="figure-by-figure difference of two runs or two releases",
                      description="A and B: report folders, summary.json, validation.json (release records) or "
                                  "history entries. Prints the figures of B that moved out of the baseline band "
                                  "around A's value (regressed / improved / changed / new / missing) and, with "
                                  "--json, every figure of both. Exit 0 (differences are information).")
    c.add_argument("a", metavar="A")
    c.add_argument("b", metavar="B")
    c.add_argument("--json", default=None, metavar="OUT")
    c.set_defaults(func=cmd_compare)


def register_bench(sub: argparse._SubParsersAction) -> None:
    b = sub.add_parser("hil", help="replay throughput into the twin (serial 1 kHz, CAN 250 Hz) and latency",
                       description="Lockstep replay of a four-sensor synthetic stream into the twin: samples/s and x "
                                   "real time over serial (1 kHz) and CAN/socketcand (250 Hz); per-sample latency in "
                                   "real-time mode. Targets: serial >= 50x, CAN >= 5x.")
    b.add_argument("--json", required=True, metavar="FILE")
    b.add_argument("--serial-seconds", type=float, default=120.0, help="stream length for the serial run")
    b.add_argument("--can-seconds", type=float, default=60.0, help="stream length for the CAN run")
    b.add_argument("--latency-seconds", type=float, default=10.0, help="real-time run length per link")
    b.set_defaults(func=cmd_bench)
    b = sub.add_parser("farm", help="farm throughput: scenarios/min with 1 and 2 places, coordinator overhead",
                       description="Starts a labgrid farm on loopback (coordinator + one worker with two twin "
                                   "places, farm/examples), runs the suite on 1 place and on 2 places, and reports "
                                   "scenarios per minute and the coordinator's overhead per scenario (acquire + "
                                   "endpoints + release).")
    b.add_argument("--json", required=True, metavar="FILE")
    b.add_argument("--suite", default="quick", help="a twin-only suite (default quick)")
    b.add_argument("--repeat", type=int, default=1, help="rounds of (1 place, 2 places) (default 1)")
    b.set_defaults(func=_cmd_bench_farm)

