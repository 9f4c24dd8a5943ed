"""Running one scenario: stream -> reference + board replay -> criteria -> plots; and a suite of them.

run_scenario(scn, out_dir) never raises for board trouble: a hung/crashed board is reported with its last output,
restarted and the scenario retried up to scn.retries times; what is still failing becomes status "error", what
passes only on a retry "flaky". A missing recording is an "error" ("skipped" only with allow_skip).
run_suite(...) runs scenarios (in parallel worker processes with --jobs) and rewrites the report folder after each
one; SIGTERM / SIGINT stop every board and leave the unfinished scenarios "interrupted".
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable

import numpy as np

from bench.boards.base import BoardError, die_with_parent
from bench.replay import ReplayError
from hil import criteria as C
from hil.scenario import Scenario, ScenarioError, expand, scenario_from_dict

logger = logging.getLogger(__name__)



class StreamMissing(Exception):
    """The scenario's recording is not available (absent dataset): an error, or skipped with --allow-skip."""


# ------------------------------------------------------------------------------------------------ stream

def build_recording(scn: Scenario):
    """The scenario's stream as a bench.recording.Recording (synthetic walk or a recording from disk)."""
    from bench import recording as R
    st = scn.stream
    if "synth" in st:
        from bench import synth
        spec = dict(st["synth"])
        if scn.rate_hz is not None:
            spec.setdefault("rate_hz", scn.rate_hz)
        if st.get("faults"):
            spec.setdefault("faults", st["faults"])
        rec = synth.walk(**spec)
    else:
        path = Path(expand(str(st["recording"])))
        if not path.exists():
            raise StreamMissing(f"recording {path} not found (datasets: set PYRANAV_DATASETS or put them in "
                                "../shared/datasets)")
        fmt = st.get("format", "auto")
        rec = R.load(path, None if fmt in ("auto", None) else fmt)
        if scn.rate_hz is not None and abs(float(rec.meta["rate_hz"]) - scn.rate_hz) > 0.02 * scn.rate_hz:
            raise ScenarioError(f"{scn.path}: rate_hz {scn.rate_hz} but the recording {path} is at "
                                f"{rec.meta['rate_hz']} Hz")
    if st.get("max_duration_s"):
        n = int(round(float(st["max_duration_s"]) * float(rec.meta["rate_hz"])))
        rec = rec.head(n)
    return rec


# ------------------------------------------------------------------------------------------------ reference

def nav_config(scn: Scenario):
    """Reference configuration = parameter defaults + the scenario's params (the same ones sent to the board)."""
    from reference.config import defaults
    cfg = defaults()
    over = {k: v for k, v in scn.params.items() if hasattr(cfg, k)}
    return cfg.replace(**over) if over else cfg


def run_reference(rec, scn: Scenario):
    """Reference pipeline on exactly the stream the board gets (int16 wire counts), mode = scenario geometry.

    Like the board, the reference knows only the stream's scaling and the nominal array geometry of the
    configuration (a single IMU for one-sensor recordings), not the generator's mounting truth. Run in chunks,
    keeping only the per-sample track the comparison needs (bench.navigation.reference_track)."""
    from bench.navigation import reference_track
    wire = rec.requantise() if _needs_requantise(rec) else rec
    return reference_track(wire, nav_config(scn), scn.geometry), wire


def _needs_requantise(rec) -> bool:
    return bool(rec.needs_requantise)


def ref_track(res) -> C.RefTrack:
    from reference.pipeline import sensor_mask as fault_sensor_mask
    sensor_mask = fault_sensor_mask(res.fault)   # the device's fault_mask bits 0-3: FDI on any channel or status
    return C.RefTrack(t=np.asarray(res.t), pos=np.asarray(res.p), vel=np.asarray(res.v), quat=np.asarray(res.q),
                      stance=np.asarray(res.stance, bool), fault_mask=sensor_mask)


def truth_metrics(rec, t: np.ndarray, p: np.ndarray, stance: np.ndarray, q: np.ndarray, t_align: float,
                  closed_loop: bool) -> dict[str, Any] | None:
    """The one metrics definition (bench.navigation.track_metrics, SPEC 9) on a track: reference samples or device
    outputs (times t in the reference's time base, positions, stance, attitude). Both are measured on their
    stance-to-stance path points, placed at the truth's position and heading at the end of the alignment (t_align);
    None without truth and not a closed loop."""
    from bench.navigation import track_metrics
    from reference.ins import quat_to_rot, rot_to_euler
    from reference.metrics import path_points
    t0 = float(rec.t_us[0]) * 1e-6
    t = np.asarray(t, float) - t0
    if t.size == 0:
        return None
    k = int(min(np.searchsorted(t, t_align - t0), t.size - 1))   # first output at or after the alignment's end
    yaw = float(rot_to_euler(quat_to_rot(np.asarray(q[k], float)))[2])
    pt, pp = path_points(t, np.asarray(p, float), np.asarray(stance, bool))
    return track_metrics(rec, pt, pp, t_align=t_align - t0, p_align=np.asarray(p[k], float), yaw_align=yaw,
                         closed_loop=closed_loop).as_dict()


def stream_gaps(rec, scn: Scenario) -> dict[str, Any]:
    """The gaps of the stream (reference.gaps, threshold gap_max_periods of the scenario's configuration): the
    board and the reference hold their state across each one (SPEC 8.1)."""
    from reference.gaps import find_gaps, gap_summary
    mp = nav_config(scn).gap_max_periods
    return dict(gap_summary(find_gaps(rec.t_us * 1e-6, float(rec.meta["rate_hz"]), mp)), max_periods=mp)


def alignment_time(res) -> float:
    """The reference's time at the end of its still-start alignment (its first sample if it never aligned)."""
    return float(res.t[min(res.n_align, len(res.t) - 1)] if res.aligned else res.t[0])


# ------------------------------------------------------------------------------------------------ device

def device_params(scn: Scenario) -> dict[str, Any]:
    """The parameters set on the board (checked against protocols/params.yaml when the scenario was loaded)."""
    out = dict(scn.params)
    out.setdefault("nav_output_divider", 10)
    return out


def check_stream_flow(scn: Scenario, wire) -> None:
    """The flow-control rule (bench.replay.flow_plan) for this stream's magnetometer rate, before a board starts:
    settings that cannot work are the scenario's error, not the board's."""
    from bench.replay import FlowConfigError, flow_plan
    from protocols import params as pparams
    window = scn.replay.get("window") or pparams.get("flow_window").max
    credit = scn.params.get("flow_credit_every")
    if credit is None and scn.replay.get("window") is None:
        return   # the bench's defaults, derived from the stream (bench.replay.replay)
    n = int(wire.n_samples)
    mag_ratio = wire.mag_t_us.size / n if wire.mag is not None and n else 0.0
    try:
        flow_plan(int(window), int(credit) if credit is not None else 1, mag_ratio)
    except FlowConfigError as exc:
        raise ScenarioError(f"{scn.path}: {exc}") from None


def run_device(scn: Scenario, rec, board, progress: Callable[[int, int], None] | None = None):
    """Replay into the board over the scenario's link. Over CAN, version/config/status go over ISO-TP on the same
    bus (no serial link needed)."""
    from bench.replay import Session, replay
    sess, ctrl = Session.open_pair(board, scn.link)
    try:
        return replay(sess, rec, geometry=scn.geometry, params=device_params(scn), mode=scn.replay["mode"],
                      stall_s=scn.stall_s, timeout_s=scn.timeout_s, corrupt=int(scn.inject.get("crc_errors", 0)),
                      flow_window=scn.replay.get("window"), progress=progress, ctrl=ctrl,
                      sample_format=scn.replay.get("format", "full"))
    finally:
        sess.close()
        if ctrl is not None:
            ctrl.close()


# ------------------------------------------------------------------------------------------------ scenario

# Boards of this process that are running: an interrupted suite stops them all, whatever it was doing.
LIVE_BOARDS: set[Any] = set()


def _result_skeleton(scn: Scenario) -> dict[str, Any]:
    return {"name": scn.name, "description": scn.description, "board": scn.board.get("kind"), "link": scn.link,
            "geometry": scn.geometry, "status": "error", "criteria": [], "figures": {}, "plots": {}, "error": None,
            "last_output": "", "attempts": 0}


def _prepare(scn: Scenario, res: dict[str, Any], allow_skip: bool):
    """(wire stream, reference track), or None with res telling why (error, or skipped with --allow-skip)."""
    try:
        rec = build_recording(scn)
    except StreamMissing as exc:
        if allow_skip:
            res.update(status="skipped", error=f"skipped (--allow-skip): {exc}")
        else:
            res.update(status="error", error=f"{exc} (an absent recording is an error; `hil run --allow-skip` "
                                             "reports it as skipped instead)")
        return None
    except Exception as exc:  # a broken stream spec is the scenario's error, not the runner's
        res.update(error=f"cannot build the stream: {exc}")
        return None
    try:
        ref_res, wire = run_reference(rec, scn)
        ref = ref_track(ref_res)
        t_align = alignment_time(ref_res)
    except Exception as exc:
        res.update(error=f"reference pipeline failed: {exc}\n{traceback.format_exc(limit=3)}")
        return None
    try:
        check_stream_flow(scn, wire)
    except ScenarioError as exc:
        res.update(error=str(exc))
        return None
    return wire, ref, t_align


def _attempts(scn: Scenario, board, wire, res: dict[str, Any], log: Callable[[str], None]):
    """Replay with retries after a board hang/crash: (ReplayResult or None, the errors of failed attempts)."""
    result = None
    errors: list[str] = []
    for attempt in range(1 + max(0, scn.retries)):
        res["attempts"] = attempt + 1
        try:
            if attempt == 0:
                board.start()
            else:
                log(f"{scn.name}: restarting board after: {errors[-1].splitlines()[0]}")
                board.reset()
            last = [0.0, False]   # time of the last progress line, final line printed

            def prog(i: int, n: int) -> None:
                now = time.monotonic()
                if last[1] or not (now - last[0] > 5.0 or i == n):
                    return
                last[0], last[1] = now, i == n
                log(f"{scn.name}: {100.0 * i / max(1, n):5.1f} % ({i}/{n} samples)")
            result = run_device(scn, wire, board, prog)
            break
        except ReplayError as exc:   # the board refused the set-up: retrying cannot help
            errors.append(str(exc))
            res["last_output"] = exc.last_output or board.last_output()
            break
        except BoardError as exc:
            errors.append(str(exc))
            res["last_output"] = exc.last_output or board.last_output()
        except Exception as exc:
            errors.append(f"{type(exc).__name__}: {exc}")
            res["last_output"] = board.last_output()
            break
    return result, errors


def _evaluate(scn: Scenario, result, wire, ref, t_align: float, res: dict[str, Any], out_dir: Path,
              on_device: Callable[[Any, Any], None] | None = None) -> None:
    nav = result.capture.nav_log(result.n_samples)
    dev = C.DeviceTrack(sample_seq=nav.sample_seq, pos=nav.pos, vel=nav.vel, quat=nav.quat,
                        fault_mask=nav.fault_mask, stance=nav.stance, stance_samples=nav.stance_samples,
                        parity=nav.parity)
    if on_device is not None:
        on_device(dev, wire)
    counters = result.link_counters()
    tm = None
    if dev.n_outputs > 1:
        tm = truth_metrics(wire, ref.t[np.clip(dev.sample_seq, 0, ref.t.size - 1)], dev.pos, dev.stance != 0,
                           dev.quat, t_align, scn.closed_loop)
    crits, figures = C.evaluate(scn.criteria, dev=dev, ref=ref, t_us=wire.t_us, truth_metrics_dev=tm, link=counters,
                                expected_outputs=counters["expected_outputs"])
    figures["device_metrics"] = tm
    figures["gaps"] = stream_gaps(wire, scn)
    figures["link_counters"] = counters
    figures["replay"] = result.stats()
    figures["version"] = result.version
    figures["board_health"] = res["figures"].get("board_health")
    try:
        figures["reference_vs_truth"] = truth_metrics(wire, ref.t, ref.pos, ref.stance, ref.quat, t_align,
                                                      scn.closed_loop)
    except Exception:
        figures["reference_vs_truth"] = None
    res["criteria"] = [c.to_dict() for c in crits]
    res["figures"] = figures
    res["status"] = "passed" if all(c.passed for c in crits) else "failed"
    try:
        from hil import plots
        res["plots"] = plots.scenario_plots(out_dir / scn.name, scn.name, wire, ref, dev, counters,
                                            criteria=scn.criteria)
        res["plots"] = {k: f"{scn.name}/{Path(v).name}" for k, v in res["plots"].items()}
    except Exception as exc:
        res["plot_error"] = f"{type(exc).__name__}: {exc}"


def run_scenario(scn: Scenario, out_dir: Path, *, board_factory: Callable[[Scenario], Any] | None = None,
                 log: Callable[[str], None] = lambda s: None, allow_skip: bool = False,
                 on_device: Callable[[Any, Any], None] | None = None) -> dict[str, Any]:
    """One scenario; board trouble never raises (see the module docstring). A pass after a retry is "flaky".
    on_device(device_track, wire_recording): called with the board's trajectory once it is captured (e.g. to
    export it: `hil replay --trajectory`)."""
    if scn.kind == "calibration_roundtrip":   # its own runner: capture, solve, upload, verify, walks
        from hil.roundtrip import run_roundtrip
        return run_roundtrip(scn, out_dir, log=log)
    t0 = time.monotonic()
    logger.info("scenario %s: board %s over %s", scn.name, scn.board, scn.link)
    res = _result_skeleton(scn)
    prepared = _prepare(scn, res, allow_skip)
    if prepared is None:
        res["duration_s"] = time.monotonic() - t0
        return res
    wire, ref, t_align = prepared
    if board_factory is None:
        from bench.boards.hardware import make_board
        board_factory = lambda s: make_board(s.board, link=s.link)  # noqa: E731
    board = board_factory(scn)
    LIVE_BOARDS.add(board)
    try:
        result, errors = _attempts(scn, board, wire, res, log)
        res["figures"]["board_health"] = board.health().to_dict()
    finally:
        board.stop()
        LIVE_BOARDS.discard(board)
    if result is None:
        res.update(status="error", error="\n".join(f"attempt {i + 1}: {e}" for i, e in enumerate(errors)),
                   duration_s=time.monotonic() - t0)
        return res
    _evaluate(scn, result, wire, ref, t_align, res, out_dir, on_device)
    if errors:
        res["recovered_from"] = errors
        if res["status"] == "passed":   # it passed, but only after the board hung or crashed: say so
            res["status"] = "flaky"
            res["flaky"] = (f"passed on attempt {res['attempts']} of {1 + scn.retries} after: "
                            + "; ".join(e.splitlines()[0] for e in errors))
    res["duration_s"] = time.monotonic() - t0
    logger.info("scenario %s: %s in %.1f s after %d attempt(s)", scn.name, res["status"], res["duration_s"],
             res["attempts"])
    return res


# ------------------------------------------------------------------------------------------------ suite

def preflight_boards(scenarios: list[Scenario], bench_config: str | None = None) -> None:
    """Build (not start) every scenario's board, so a pair that cannot work (a hardware unit without a bench
    config, a link the unit lacks) is a UserError (exit 2) before anything runs. `bench_config` (--bench-config)
    goes into the hardware descriptions that do not name their own, and so to the worker processes."""
    from bench.boards.hardware import make_board
    from common.errors import UserError
    for s in scenarios:
        if s.board.get("kind") == "hardware" and bench_config and not s.board.get("bench_config"):
            s.board["bench_config"] = str(bench_config)
        try:
            make_board(s.board, link=s.link)
        except UserError as exc:
            raise ScenarioError(f"{s.path}: {exc}") from None


class SuiteInterrupted(BaseException):
    """SIGTERM / SIGINT during a suite (a BaseException, so no `except Exception` of a scenario swallows it)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def stop_live_boards() -> None:
    for b in list(LIVE_BOARDS):
        try:
            b.stop()
        except Exception:
            pass
        LIVE_BOARDS.discard(b)


def _worker(scn_dict: dict[str, Any], out_dir: str, allow_skip: bool = False) -> dict[str, Any]:
    scn = scenario_from_dict({k: v for k, v in scn_dict.items() if k != "path"}, scn_dict["path"])

    def log(msg: str) -> None:
        print(f"  {msg}", flush=True)
    try:
        return run_scenario(scn, Path(out_dir), log=log, allow_skip=allow_skip)
    except Exception as exc:
        res = _result_skeleton(scn)
        res.update(error=f"runner: {type(exc).__name__}: {exc}\n{traceback.format_exc()}", duration_s=0.0)
        return res


def _child(scn_dict: dict[str, Any], out_dir: str, allow_skip: bool, results: Any) -> None:
    """Entry of a --jobs worker process: one scenario, its result on the queue."""
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))   # run finally: blocks (stop the board)
    signal.signal(signal.SIGINT, signal.SIG_IGN)               # the suite process decides and sends SIGTERM
    die_with_parent()   # SIGTERM (so the board is stopped) when the suite process dies, even by SIGKILL
    results.put(_worker(scn_dict, out_dir, allow_skip))


def _run_parallel(dicts: list[dict[str, Any]], out_dir: str, jobs: int, allow_skip: bool,
                  done: Callable[[dict[str, Any]], None]) -> None:
    """At most `jobs` worker processes (fresh `spawn` interpreters: no inherited threads, pipes or boards). On an
    interrupt every running worker gets SIGTERM and stops its board; a worker that dies without a result is an
    error of its scenario."""
    import multiprocessing as mp
    import queue
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    todo = list(dicts)
    running: dict[str, Any] = {}
    try:
        while todo or running:
            while todo and len(running) < jobs:
                d = todo.pop(0)
                p = ctx.Process(target=_child, args=(d, out_dir, allow_skip, results), name=f"hil-{d['name']}")
                p.start()
                running[d["name"]] = (p, d)
            try:
                r = results.get(timeout=0.5)
            except queue.Empty:
                for name, (p, d) in list(running.items()):
                    if not p.is_alive():
                        try:    # its result may still be on the way
                            r = results.get(timeout=1.0)
                        except queue.Empty:
                            res = scenario_from_dict({k: v for k, v in d.items() if k != "path"}, d["path"])
                            r = _result_skeleton(res)
                            r.update(error=f"worker process died (exit code {p.exitcode}) without a result",
                                     duration_s=0.0)
                        break
                else:
                    continue
            running.pop(r["name"])[0].join(5.0)
            done(r)
    finally:
        for p, _ in running.values():
            p.terminate()
        for p, _ in running.values():
            p.join(15.0)
            if p.is_alive():
                p.kill()
                p.join(5.0)


def _pending(scn: Scenario) -> dict[str, Any]:
    r = _result_skeleton(scn)
    r.update(status="pending", duration_s=0.0,
             error="not finished: the suite run stopped before this scenario completed (or is still running)")
    return r


def _cost(s: Scenario) -> float:
    """Rough run time, to start the longest first so parallel jobs finish together."""
    if s.kind != "replay":
        return 1e6        # a round trip takes minutes: start it first
    secs = float(s.stream.get("max_duration_s") or s.stream.get("synth", {}).get("duration_s") or 150.0)
    if s.replay.get("mode") == "realtime":
        secs *= 50.0
    return secs * (8.0 if s.board.get("kind") == "qemu" else 1.0) * (3.0 if s.link == "can" else 1.0)


def _print_result(r: dict[str, Any], i: int, n: int, out) -> None:
    from hil.report import criterion_message
    print(f"[{i}/{n}] {r['status'].upper():7s} {r['name']} ({r.get('duration_s', 0.0):.1f} s)", file=out, flush=True)
    if r["status"] == "failed":
        for c in r["criteria"]:
            if not c["passed"]:
                print(f"        {criterion_message(c)}", file=out, flush=True)
        for m in (r.get("baseline") or {}).get("failed", [])[:12]:   # hil.baselines: moved out of its band
            print(f"        baseline: {m}", file=out, flush=True)
    elif r["status"] == "flaky":
        print(f"        {r['flaky']}", file=out, flush=True)
    elif r["status"] in ("error", "skipped") and r.get("error"):
        for ln in str(r["error"]).splitlines()[:6]:
            print(f"        {ln}", file=out, flush=True)


def run_suite(suite: str, scenarios: list[Scenario], report_dir: Path, *, jobs: int = 1, shard: str = "1/1",
              out=None, allow_skip: bool = False,
              on_result: Callable[[dict[str, Any]], Any] | None = None) -> dict[str, Any]:
    """Run the scenarios; the report folder is rewritten (atomically) after every finished scenario, so a killed
    run keeps what finished (unfinished scenarios stay listed as "pending"). SIGTERM / SIGINT stop the boards,
    mark the unfinished scenarios "interrupted" and return (summary["meta"]["interrupted"] names the signal).
    on_result(result) sees each finished result before it is printed and reported (the baseline check)."""
    from hil.report import run_meta, summary_line, write_report
    out = out or sys.stdout
    report_dir = Path(report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    meta = run_meta(suite, shard)
    n = len(scenarios)
    print(f"hil: suite {suite}, {n} scenario(s), shard {shard}, jobs {jobs}, report {report_dir}", file=out,
          flush=True)
    finished: dict[str, dict[str, Any]] = {}
    pending = {s.name: _pending(s) for s in scenarios}
    t0 = time.monotonic()

    def report() -> dict[str, Any]:
        return write_report(report_dir, suite, [finished.get(k, r) for k, r in pending.items()], meta)

    def done(r: dict[str, Any]) -> None:
        if on_result is not None:
            on_result(r)
        finished[r["name"]] = r
        _print_result(r, len(finished), n, out)
        report()
    # serially in suite order; in parallel the longest first, so the jobs finish together
    ordered = scenarios if jobs <= 1 or n <= 1 else sorted(scenarios, key=_cost, reverse=True)
    dicts = [s.to_dict() for s in ordered]
    report()
    with _interruptible() as state:
        try:
            if jobs <= 1 or n <= 1:
                for d in dicts:
                    print(f"  start {d['name']}", file=out, flush=True)
                    done(_worker(d, str(report_dir), allow_skip))
            else:
                _run_parallel(dicts, str(report_dir), jobs, allow_skip, done)
        except SuiteInterrupted as exc:
            state["signal"] = exc.signum
            stop_live_boards()
    if state["signal"]:
        name = signal.Signals(state["signal"]).name
        meta["interrupted"] = name
        for k, r in pending.items():
            if k not in finished:
                r.update(status="interrupted", error=f"interrupted by {name} before this scenario finished")
    summary = report()
    print(summary_line(summary["counts"], time.monotonic() - t0, report_dir / "index.html"), file=out, flush=True)
    return summary


class _interruptible:
    """SIGTERM / SIGINT raise SuiteInterrupted once in the main thread; later ones are ignored while the suite
    cleans up (stopping boards, writing the report). The previous handlers come back afterwards."""

    def __enter__(self) -> dict[str, Any]:
        self.state: dict[str, Any] = {"signal": 0}
        self.old = {}

        def handler(signum: int, frame: Any) -> None:
            if self.state.get("raised"):
                return
            self.state["raised"] = True
            raise SuiteInterrupted(signum)
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGTERM, signal.SIGINT):
                self.old[s] = signal.signal(s, handler)
        return self.state

    def __exit__(self, *exc: Any) -> None:
        self.state["raised"] = True
        for s, h in self.old.items():
            signal.signal(s, h)


def exit_code(summary: dict[str, Any]) -> int:
    """Non-zero iff a scenario failed (criteria), errored (could not run) or did not finish; 128 + the signal when
    the run was interrupted."""
    sig = summary.get("meta", {}).get("interrupted")
    if sig:
        return 128 + int(getattr(signal.Signals, sig, signal.SIGTERM))
    c = summary["counts"]
    return 1 if any(c.get(k) for k in ("failed", "error", "interrupted", "pending")) else 0
