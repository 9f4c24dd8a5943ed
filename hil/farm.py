"""A suite across the places of a labgrid board farm (`hil run SUITE --labgrid ADDRESS [--places PATTERN]`).

Discovery and locking are labgrid's: the coordinator knows the places (tags board=twin|qemu|hardware), their
resources and who holds them; acquiring a place is the lock, so two suites on one farm never share a board, and
a place another client holds is skipped until it is free. This module is only a small work queue over acquired
places:

    for each scenario (longest first): find a matching place that is ready (bench.farm.places, FarmClient.ready),
    acquire it (PlaceBusy -> try the next one, or wait), read its endpoints, run the scenario in a worker process
    against a PlaceBoard (hil.run.run_scenario, unchanged), release the place, write the report
    while it runs: if the coordinator says the place's resources are gone (exporter disconnected) or not
    available, the worker is stopped; that, or a scenario error on a place whose endpoints no longer answer, is a
    lost place: the attempt is an ERROR and the scenario is re-queued once, excluding that place. A re-run that
    passes is reported `flaky` ("passed on PLACE after PLACE2 was lost: ..."), every result carries `requeued`
    with the lost attempt (place, host, error) and `where` (host, place, endpoints, acquire/release seconds).

Every place this run acquired is released when its scenario ends, on SIGTERM / SIGINT (exit 128+N, unfinished
scenarios `interrupted`) and on any error of the runner itself. Only a SIGKILL can leave places acquired:
`pyranav farm release --labgrid ADDRESS` (or `labgrid-client -p NAME release`) frees them.
"""

from __future__ import annotations

import queue as _queue
import signal
import socket
import statistics
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable
from urllib.parse import urlsplit

from hil.run import (SuiteInterrupted, _cost, _interruptible, _pending, _print_result, _result_skeleton,
                     run_scenario)
from hil.scenario import Scenario, ScenarioError, scenario_from_dict


@dataclass
class _Job:
    scn: Scenario
    need: Any
    excluded: set[str] = field(default_factory=set)
    requeued: dict[str, Any] | None = None
    waiting_since: float | None = None
    note: str = ""


@dataclass
class _Run:
    job: _Job
    place: str
    run_id: int
    proc: Any
    endpoints: Any
    acquire_s: float
    endpoints_s: float
    started: float
    acquired_at: float = 0.0      # wall clock (time.time) of the acquire: who had the place when
    dead_since: float | None = None


def preflight(scenarios: list[Scenario], places: dict[str, Any], patterns: list[str], address: str,
              bench_config: str | None) -> dict[str, Any]:
    """A Need per scenario, refusing (exit 2, nothing started) a scenario that no place of the farm can run."""
    from bench.boards import check_link
    from bench.farm.places import PlaceMatchError, candidates, need_for
    from common.errors import UserError
    needs = {}
    for s in scenarios:
        try:
            check_link(s.path, s.board, s.link)
            need = need_for(s.board, bench_config, s.path)
        except UserError as exc:
            raise ScenarioError(str(exc)) from None
        if not candidates(need, places, patterns):
            known = ", ".join(f"{n}[{','.join(f'{k}={v}' for k, v in sorted(p.tags.items()))}]"
                              for n, p in sorted(places.items())) or "none"
            pat = f" matching --places {','.join(patterns)}" if patterns else ""
            raise PlaceMatchError(f"{s.path}: no place of the farm {address} is {need.describe()}{pat} "
                                  f"(places: {known})")
        needs[s.name] = need
    return needs


def _child(scn_dict: dict[str, Any], out_dir: str, allow_skip: bool, board: dict[str, Any], run_id: int,
           results: Any) -> None:
    """Worker process: one scenario against the place's board; its result (tagged with run_id) on the queue."""
    from bench.boards.base import die_with_parent
    from bench.farm.board import PlaceBoard
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()
    scn = scenario_from_dict({k: v for k, v in scn_dict.items() if k != "path"}, scn_dict["path"])
    where = board["place"]

    def log(msg: str) -> None:
        print(f"  [{where}] {msg}", flush=True)
    try:
        r = run_scenario(scn, Path(out_dir), board_factory=lambda s: PlaceBoard(**board), log=log,
                         allow_skip=allow_skip)
    except Exception as exc:
        r = _result_skeleton(scn)
        r.update(error=f"runner: {type(exc).__name__}: {exc}\n{traceback.format_exc()}", duration_s=0.0)
    r["_run"] = run_id
    results.put(r)


def _answers(ep: Any) -> str | None:
    """None if the place's serial/CAN endpoints accept a TCP connection, else why not."""
    urls = []
    if ep.serial:
        urls.append(ep.serial["url"])
    if ep.can and ep.can.get("host"):
        urls.append(f"socket://{ep.can['host']}:{ep.can['port']}")
    for url in urls:
        u = urlsplit(url)
        if u.hostname and u.port:
            try:
                socket.create_connection((u.hostname, u.port), timeout=2.0).close()
            except OSError as exc:
                return f"{url} refuses connections ({exc})"
    return None


def _stats(xs: list[float]) -> dict[str, Any]:
    if not xs:
        return {"n": 0, "median": None, "mean": None, "max": None}
    return {"n": len(xs), "median": round(statistics.median(xs), 4), "mean": round(statistics.fmean(xs), 4),
            "max": round(max(xs), 4)}


def run_farm_suite(suite: str, scenarios: list[Scenario], report_dir: Path, *, address: str,
                   places: str | None = None, bench_config: str | None = None, jobs: int | None = None,
                   allow_skip: bool = False, place_timeout: float = 3600.0, out: Any = None,
                   client: Any = None) -> dict[str, Any]:
    """Run the scenarios on the farm's places; the report folder is rewritten after every finished scenario (as
    hil.run.run_suite). `client`: an open bench.farm.client.FarmClient to use (else one is opened on address)."""
    from bench.farm.client import FarmClient
    from bench.farm.places import parse_patterns
    own_client = client is None
    farm = client or FarmClient(address)
    run = _FarmRun(suite, Path(report_dir), farm, parse_patterns(places), allow_skip=allow_skip,
                   place_timeout=place_timeout, out=out or sys.stdout)
    try:
        return run.run(scenarios, places, bench_config, jobs)
    finally:
        run.cleanup()
        if own_client:
            farm.close()


class _FarmRun:
    """One suite on the farm: the queue of jobs, the running workers, every place held, the timing figures."""

    def __init__(self, suite: str, report_dir: Path, farm: Any, patterns: list[str], *, allow_skip: bool,
                 place_timeout: float, out: Any):
        import multiprocessing as mp
        self.suite, self.report_dir, self.farm, self.patterns = suite, report_dir, farm, patterns
        self.allow_skip, self.place_timeout, self.out = allow_skip, place_timeout, out
        self.running: dict[str, _Run] = {}
        self.held: set[str] = set()       # every place acquired and not yet released, whatever happens next
        self.finished: dict[str, dict[str, Any]] = {}
        self.pending: dict[str, dict[str, Any]] = {}
        self.acquire_s: list[float] = []
        self.release_s: list[float] = []
        self.endpoint_s: list[float] = []
        self.requeues: list[dict[str, Any]] = []
        self.unsuitable: set[tuple[str, str]] = set()     # (place, link) it cannot offer
        self.todo: list[_Job] = []
        self.meta: dict[str, Any] = {}
        self.n = 0
        self.cap: int | None = None
        self.t0 = time.monotonic()
        self.ctx = mp.get_context("spawn")
        self.results: Any = None
        self.run_ids = iter(range(1, 1 << 30))

    def _print(self, msg: str) -> None:
        print(msg, file=self.out, flush=True)

    def run(self, scenarios: list[Scenario], places: str | None, bench_config: str | None,
            jobs: int | None) -> dict[str, Any]:
        from hil.report import run_meta, summary_line
        farm = self.farm
        needs = preflight(scenarios, farm.places(), self.patterns, farm.address, bench_config)
        self.report_dir.mkdir(parents=True, exist_ok=True)
        self.meta = run_meta(self.suite)
        self.meta["labgrid"] = {"coordinator": farm.address, "places": places, "client": farm.identity}
        self.n = len(scenarios)
        self.cap = jobs if jobs and jobs > 0 else None
        self._print(f"hil: suite {self.suite}, {self.n} scenario(s) on the labgrid farm {farm.address}"
                    + (f" (places {places})" if places else "")
                    + (f", at most {self.cap} at once" if self.cap else "") + f", report {self.report_dir}")
        self.pending = {s.name: _pending(s) for s in scenarios}
        self.t0 = time.monotonic()
        self.results = self.ctx.Queue()
        self.todo = [_Job(s, needs[s.name]) for s in sorted(scenarios, key=_cost, reverse=True)]
        self.report()
        with _interruptible() as state:
            try:
                while self.todo or self.running:
                    self._schedule()
                    self._collect()
                    self._watch()
            except SuiteInterrupted as exc:
                state["signal"] = exc.signum
        if state["signal"]:
            name = signal.Signals(state["signal"]).name
            self.meta["interrupted"] = name
            _stop_all(self.running, self.release)
            for k, r in self.pending.items():
                if k not in self.finished:
                    r.update(status="interrupted", error=f"interrupted by {name} before this scenario finished")
        summary = self.report()
        self._print(summary_line(summary["counts"], time.monotonic() - self.t0, self.report_dir / "index.html"))
        return summary

    def cleanup(self) -> None:
        _stop_all(self.running, lambda p: None)
        for place in sorted(self.held):    # also a place acquired just before a signal or an error of the runner
            try:
                if self.farm.connected:
                    self.farm.release(place)
            except Exception:
                pass

    def report(self) -> dict[str, Any]:
        from hil.report import write_report
        acq, rel, ep = self.acquire_s, self.release_s, self.endpoint_s
        self.meta["farm"] = {"acquire_s": _stats(acq), "release_s": _stats(rel), "endpoints_s": _stats(ep),
                             "overhead_s_per_scenario": (round((sum(acq) + sum(rel) + sum(ep)) / len(rel), 4)
                                                         if rel else None),
                             "requeued": self.requeues, "wall_s": round(time.monotonic() - self.t0, 3),
                             "places_used": sorted({r.get("where", {}).get("place") for r in self.finished.values()
                                                    if r.get("where")})}
        return write_report(self.report_dir, self.suite,
                            [self.finished.get(k, r) for k, r in self.pending.items()], self.meta)

    def done(self, r: dict[str, Any]) -> None:
        self.finished[r["name"]] = r
        _print_result(r, len(self.finished), self.n, self.out)
        self.report()

    def release(self, place: str) -> float | None:
        from bench.farm.client import FarmError
        self.held.discard(place)
        try:
            dt = self.farm.release(place)
            self.release_s.append(dt)
            return dt
        except FarmError as exc:
            self._print(f"  release {place}: {exc}")
            return None

    def other_places(self, job: _Job) -> list[str]:
        from bench.farm.places import candidates
        return [p for p in candidates(job.need, self.farm.places(), self.patterns)
                if p not in job.excluded and (p, job.scn.link) not in self.unsuitable]

    def try_start(self, job: _Job) -> bool:
        """Acquire a free matching place and start the job's worker on it; False when no place could be had."""
        from bench.farm.client import FarmError, PlaceBusy
        farm = self.farm
        for place in self.other_places(job):
            if place in self.running or farm.ready(place) is not None:
                continue
            try:
                t_acq = farm.acquire(place)
                self.held.add(place)
                acquired_at = time.time()
            except PlaceBusy:
                continue       # another client was quicker: labgrid's lock
            except FarmError as exc:
                self._print(f"  acquire {place}: {exc}")
                continue
            t1 = time.monotonic()
            try:
                ep = farm.endpoints(place)
            except FarmError as exc:
                self._print(f"  {place}: {exc}; released")
                self.release(place)
                continue
            t_ep = time.monotonic() - t1
            if (job.scn.link == "serial" and not ep.serial) or (job.scn.link == "can" and not ep.can):
                self.unsuitable.add((place, job.scn.link))
                self._print(f"  {place} offers no {job.scn.link} link: not used for {job.scn.link} scenarios")
                self.release(place)
                continue
            self.acquire_s.append(t_acq)
            self.endpoint_s.append(t_ep)
            rid = next(self.run_ids)
            board = {"kind": job.scn.board.get("kind"), "place": place, "host": ep.host, "serial": ep.serial,
                     "can": ep.can, "unit_id": int(job.scn.board.get("unit_id", 1))}
            p = self.ctx.Process(target=_child, args=(job.scn.to_dict(), str(self.report_dir), self.allow_skip,
                                                      board, rid, self.results), name=f"hil-{job.scn.name}")
            p.start()
            self.running[place] = _Run(job, place, rid, p, ep, t_acq, t_ep, time.monotonic(), acquired_at)
            self._print(f"  start {job.scn.name} on {place} ({ep.host})" + (" [re-queued]" if job.requeued else ""))
            return True
        return False

    def finish(self, run: _Run, r: dict[str, Any], lost: str | None) -> None:
        """Release the run's place and record its result; a lost place re-queues the job once elsewhere."""
        job = run.job
        if lost is None and r["status"] == "error":    # before the release: ours no longer, it looks lost
            lost = self.farm.lost(run.place) or _answers(run.endpoints)
            if lost is not None:
                lost = f"{lost} (scenario error: {str(r.get('error') or '').splitlines()[0][:200]})"
        rel = self.release(run.place)
        r.pop("_run", None)
        r["where"] = {"host": run.endpoints.host, "place": run.place, "coordinator": self.farm.address,
                      "serial": (run.endpoints.serial or {}).get("url"),
                      "can": (f"socketcand {run.endpoints.can['host']}:{run.endpoints.can['port']}"
                              if run.endpoints.can else None),
                      "acquire_s": round(run.acquire_s, 4), "endpoints_s": round(run.endpoints_s, 4),
                      "release_s": None if rel is None else round(rel, 4),
                      "acquired_at": round(run.acquired_at, 3), "released_at": round(time.time(), 3)}
        if lost is not None:
            r.update(status="error", error=f"place {run.place} on {run.endpoints.host} lost: {lost}"
                     + (f"\n{r['error']}" if r.get("error") and lost not in str(r["error"]) else ""))
            if job.requeued is None:
                job.requeued = {"place": run.place, "host": run.endpoints.host, "status": "error",
                                "error": r["error"], "duration_s": r.get("duration_s")}
                job.excluded.add(run.place)
                job.waiting_since = None
                self.requeues.append({"scenario": job.scn.name, "lost_place": run.place, "reason": lost})
                self._print(f"  LOST    {run.place}: {lost}; re-queueing {job.scn.name} on another place")
                if self.other_places(job):
                    self.todo.insert(0, job)
                    return
                r["error"] += "\nnot re-queued: no other place matches"
            else:
                r["error"] += (f"\nalready re-queued once (after {job.requeued['place']} was lost): "
                               "not re-queued again")
        if job.requeued is not None:
            r["requeued"] = job.requeued
            if r["status"] == "passed":
                r["status"] = "flaky"
                r["flaky"] = (f"passed on {run.place} after place {job.requeued['place']} was lost: "
                              + str(job.requeued["error"]).splitlines()[0])
        self.done(r)

    def no_place(self, job: _Job, why: str) -> None:
        r = _result_skeleton(job.scn)
        r.update(status="error", duration_s=0.0, error=why)
        if job.requeued is not None:
            r["requeued"] = job.requeued
        self.done(r)

    def _schedule(self) -> None:
        """Start what can start; give up on a job no place can take, or that waited longer than place_timeout."""
        now = time.monotonic()
        for job in list(self.todo):
            if self.cap is not None and len(self.running) >= self.cap:
                break
            if self.try_start(job):
                self.todo.remove(job)
                continue
            if not self.other_places(job):
                self.todo.remove(job)
                self.no_place(job, f"no place left that is {job.need.describe()} and offers a "
                                   f"{job.scn.link} link" + (f" (excluded: {', '.join(sorted(job.excluded))})"
                                                             if job.excluded else ""))
                continue
            job.waiting_since = job.waiting_since or now
            if now - job.waiting_since > self.place_timeout:
                self.todo.remove(job)
                busy = {p: self.farm.ready(p) for p in self.other_places(job)}
                self.no_place(job, f"no free place that is {job.need.describe()} within {self.place_timeout:.0f} "
                                   "s: " + "; ".join(f"{p}: {w}" for p, w in sorted(busy.items())))

    def _collect(self) -> None:
        """One worker result (if any within 0.2 s) to its run."""
        try:
            r = self.results.get(timeout=0.2)
        except _queue.Empty:
            return
        run = next((x for x in self.running.values() if x.run_id == r.get("_run")), None)
        if run is not None:
            del self.running[run.place]
            run.proc.join(5.0)
            self.finish(run, r, None)

    def _watch(self) -> None:
        """A worker that died without a result, or whose place the coordinator says is gone, ends its run."""
        for place, run in list(self.running.items()):
            why = self.farm.lost(place)
            if why is None and not run.proc.is_alive():
                run.dead_since = run.dead_since or time.monotonic()
                if time.monotonic() - run.dead_since < 2.0:   # its result may be on the way
                    continue
                why_dead = f"worker process died (exit code {run.proc.exitcode}) without a result"
                del self.running[place]
                r = _result_skeleton(run.job.scn)
                r.update(error=why_dead, duration_s=time.monotonic() - run.started)
                self.finish(run, r, None)
                continue
            if why is not None:
                del self.running[place]
                run.proc.terminate()
                run.proc.join(10.0)
                if run.proc.is_alive():
                    run.proc.kill()
                    run.proc.join(5.0)
                r = _result_skeleton(run.job.scn)
                r.update(error=f"stopped: {why}", duration_s=time.monotonic() - run.started)
                self.finish(run, r, why)


def _stop_all(running: dict[str, _Run], release: Callable[[str], Any]) -> None:
    """Stop every worker (its board session ends) and release its place; never raises."""
    for run in running.values():
        try:
            run.proc.terminate()
        except Exception:
            pass
    for place, run in list(running.items()):
        try:
            run.proc.join(10.0)
            if run.proc.is_alive():
                run.proc.kill()
                run.proc.join(5.0)
        except Exception:
            pass
        try:
            release(place)
        except Exception:
            pass
        running.pop(place, None)


# ------------------------------------------------------------------------------------------------ bench farm

def run_farm_benchmark(args: Any) -> int:
    import tempfile
    from bench.farm.client import FarmClient
    from bench.farm.local import LocalFarm
    from common.errors import UserError
    from common.files import write_json
    from hil.scenario import load_suite
    try:
        suite, scenarios = load_suite(args.suite)
    except ScenarioError as exc:
        raise UserError(str(exc)) from None
    kinds = {s.board.get("kind") for s in scenarios}
    if kinds != {"twin"}:
        raise UserError(f"bench farm: suite {suite} must have twin scenarios only (has {sorted(kinds)})")
    if args.repeat < 1:
        raise UserError("--repeat must be >= 1")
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
