"""Running one scenario: stream -> reference + board replay -> criteria -> plots; and a suite of them.

run_scenario(scn, out_dir) never raises for board trouble: a hung/crashed board is reported with its last output,
restarted and the scenario retried up to scn.retries times; what is still failing becomes status "error".
run_suite(...) runs scenarios in parallel worker processes (--jobs) and writes the report folder.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import math
import os
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable

import numpy as np

from bench.boards.base import BoardError
from bench.replay import ReplayError
from hil import criteria as C
from hil.scenario import Scenario, ScenarioError, expand, scenario_from_dict

MASK_CHANNELS = 3  # SPEC 3: reference fault bit 4c + i = sensor i on channel c (gyro, acc, mag)


class StreamMissing(Exception):
    """The scenario's recording is not available (absent dataset): the scenario is skipped, saying why."""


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
        rec = cut(rec, n)
    return rec


def cut(rec, n: int):
    """First n samples of a recording: Recording.head (every table, truth and fault_mask included)."""
    return rec.head(n)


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
    configuration (a single IMU for one-sensor recordings), not the generator's mounting truth."""
    from reference.pipeline import run
    wire = rec.requantise() if _needs_requantise(rec) else rec
    si = wire.si()
    res = run(si.t, si.gyro, si.accel, si.mag if si.mag.shape[0] else None, None, nav_config(scn),
              rate=float(wire.meta["rate_hz"]), mode=scn.geometry,
              mag_t=si.mag_t if si.mag.shape[0] else None)
    return res, wire


def _needs_requantise(rec) -> bool:
    return bool(rec.needs_requantise)


def ref_track(res) -> C.RefTrack:
    fm = np.asarray(res.fault, np.int64)
    sensor_mask = np.zeros_like(fm)
    for c in range(MASK_CHANNELS):
        sensor_mask |= (fm >> (4 * c)) & 0xF
    return C.RefTrack(t=np.asarray(res.t), pos=np.asarray(res.p), vel=np.asarray(res.v), quat=np.asarray(res.q),
                      stance=np.asarray(res.stance, bool), fault_mask=sensor_mask)


def truth_metrics(rec, t: np.ndarray, p: np.ndarray, closed_loop: bool) -> dict[str, Any] | None:
    """reference.metrics on a trajectory: true end and L from the truth (synthetic), or the start point and the
    solution's own length for a closed loop without truth; None when neither exists."""
    from reference import metrics
    tr = rec.truth
    if tr is not None and tr.p.shape[0] > 1:
        tp = tr.p - tr.p[0]          # nav origin = the still start
        L = metrics.path_length(tp)
        end = np.zeros(3) if closed_loop else tp[-1]
        if L <= 0:   # standing still: no path, only the end-point drift is defined
            e = np.asarray(p[-1], float) - end
            return {"return_error_m": float(np.hypot(e[0], e[1])), "end_error_3d_m": float(np.linalg.norm(e)),
                    "L_m": 0.0, "L_source": "truth", "L_meas_m": metrics.path_length(p), "E_return_pct": None,
                    "e_dist_pct": None}
        m = metrics.walk_metrics(p, end, L, "truth")
    elif closed_loop:
        m = metrics.walk_metrics(p, np.zeros(3), None)
    else:
        return None
    return m.as_dict()


# ------------------------------------------------------------------------------------------------ device

def device_params(scn: Scenario) -> dict[str, Any]:
    from protocols import params as pparams
    out = {}
    for k, v in scn.params.items():
        try:
            pparams.get(k)
        except (KeyError, ValueError):
            raise ScenarioError(f"{scn.path}: params.{k} is not a device parameter (protocols/params.yaml)") from None
        out[k] = v
    out.setdefault("nav_output_divider", 10)
    return out


def run_device(scn: Scenario, rec, board, progress: Callable[[int, int], None] | None = None):
    """Replay into the board over the scenario's link. Over CAN, version/config/status go over the board's serial
    link when it has one (they do not fit the CAN tunnel)."""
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

def run_scenario(scn: Scenario, out_dir: Path, *, board_factory: Callable[[Scenario], Any] | None = None,
                 log: Callable[[str], None] = lambda s: None,
                 on_device: Callable[[Any, Any], None] | None = None) -> dict[str, Any]:
    """on_device(device_track, wire_recording): called with the board's trajectory once it is captured (e.g. to
    export it: `hil replay --trajectory`)."""
    t0 = time.monotonic()
    res: dict[str, Any] = {"name": scn.name, "description": scn.description, "board": scn.board.get("kind"),
                           "link": scn.link, "geometry": scn.geometry, "status": "error", "criteria": [],
                           "figures": {}, "plots": {}, "error": None, "last_output": "", "attempts": 0}
    try:
        rec = build_recording(scn)
    except StreamMissing as exc:
        res.update(status="skipped", error=str(exc), duration_s=time.monotonic() - t0)
        return res
    except Exception as exc:  # a broken stream spec is the scenario's error, not the runner's
        res.update(error=f"cannot build the stream: {exc}", duration_s=time.monotonic() - t0)
        return res
    try:
        ref_res, wire = run_reference(rec, scn)
        ref = ref_track(ref_res)
    except Exception as exc:
        res.update(error=f"reference pipeline failed: {exc}\n{traceback.format_exc(limit=3)}",
                   duration_s=time.monotonic() - t0)
        return res
    if board_factory is None:
        from bench.boards.hardware import make_board
        board_factory = lambda s: make_board(s.board, link=s.link)  # noqa: E731
    board = board_factory(scn)
    result = None
    errors = []
    try:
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
        health = board.health().to_dict()
    finally:
        board.stop()
    if result is None:
        res.update(status="error", error="\n".join(f"attempt {i + 1}: {e}" for i, e in enumerate(errors)),
                   duration_s=time.monotonic() - t0, figures={"board_health": health})
        return res
    if errors:
        res["recovered_from"] = errors
    nav = result.capture.nav_log(result.n_samples)
    dev = C.DeviceTrack(sample_seq=nav.sample_seq, pos=nav.pos, vel=nav.vel, quat=nav.quat,
                        fault_mask=nav.fault_mask, stance=nav.stance, stance_samples=nav.stance_samples,
                        parity=nav.parity)
    if on_device is not None:
        on_device(dev, wire)
    counters = result.link_counters()
    tm = None
    if dev.n_outputs > 1:
        tm = truth_metrics(wire, ref.t[np.clip(dev.sample_seq, 0, ref.t.size - 1)], dev.pos, scn.closed_loop)
    crits, figures = C.evaluate(scn.criteria, dev=dev, ref=ref, t_us=wire.t_us, truth_metrics_dev=tm, link=counters,
                                expected_outputs=counters["expected_outputs"])
    figures["device_metrics"] = tm
    figures["link_counters"] = counters
    figures["replay"] = result.stats()
    figures["version"] = result.version
    figures["board_health"] = health
    try:
        figures["reference_vs_truth"] = truth_metrics(wire, ref.t, ref.pos, scn.closed_loop)
    except Exception:
        figures["reference_vs_truth"] = None
    res["criteria"] = [c.to_dict() for c in crits]
    res["figures"] = figures
    res["status"] = "passed" if all(c.passed for c in crits) else "failed"
    try:
        from hil import plots
        res["plots"] = plots.scenario_plots(out_dir / scn.name, scn.name, wire, ref, dev, counters)
        res["plots"] = {k: f"{scn.name}/{Path(v).name}" for k, v in res["plots"].items()}
    except Exception as exc:
        res["plot_error"] = f"{type(exc).__name__}: {exc}"
    res["duration_s"] = time.monotonic() - t0
    return res


def _worker(scn_dict: dict[str, Any], out_dir: str) -> dict[str, Any]:
    import signal
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))   # run finally: blocks (stop the board)
    scn = scenario_from_dict({k: v for k, v in scn_dict.items() if k != "path"}, scn_dict["path"])

    def log(msg: str) -> None:
        print(f"  {msg}", flush=True)
    try:
        return run_scenario(scn, Path(out_dir), log=log)
    except Exception as exc:
        return {"name": scn.name, "status": "error", "board": scn.board.get("kind"), "link": scn.link,
                "criteria": [], "figures": {}, "plots": {}, "error": f"runner: {type(exc).__name__}: {exc}\n"
                f"{traceback.format_exc()}", "last_output": "", "duration_s": 0.0, "attempts": 0}


def run_suite(suite: str, scenarios: list[Scenario], report_dir: Path, *, jobs: int = 1, shard: str = "1/1",
              out=sys.stdout) -> dict[str, Any]:
    from hil.report import run_meta, write_report
    report_dir = Path(report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    meta = run_meta(suite, shard)
    n = len(scenarios)
    print(f"hil: suite {suite}, {n} scenario(s), shard {shard}, jobs {jobs}, report {report_dir}", file=out,
          flush=True)
    results: list[dict[str, Any]] = []
    t0 = time.monotonic()

    def done(r: dict[str, Any]) -> None:
        results.append(r)
        line = f"[{len(results)}/{n}] {r['status'].upper():7s} {r['name']} ({r.get('duration_s', 0.0):.1f} s)"
        print(line, file=out, flush=True)
        if r["status"] == "failed":
            for c in r["criteria"]:
                if not c["passed"]:
                    from hil.report import criterion_message
                    print(f"        {criterion_message(c)}", file=out, flush=True)
        elif r["status"] in ("error", "skipped") and r.get("error"):
            for ln in str(r["error"]).splitlines()[:6]:
                print(f"        {ln}", file=out, flush=True)
    # longest first, so parallel jobs finish together (rough cost: stream seconds x link/board slowness)
    def cost(s: Scenario) -> float:
        secs = float(s.stream.get("max_duration_s") or s.stream.get("synth", {}).get("duration_s") or 150.0)
        return secs * (8.0 if s.board.get("kind") == "qemu" else 1.0) * (3.0 if s.link == "can" else 1.0)
    dicts = [s.to_dict() for s in sorted(scenarios, key=cost, reverse=True)]
    if jobs <= 1 or n <= 1:
        for d in dicts:
            print(f"  start {d['name']}", file=out, flush=True)
            done(_worker(d, str(report_dir)))
    else:
        import multiprocessing as mp
        ctx = mp.get_context("spawn")   # fresh interpreters: no inherited threads, pipes or board processes
        with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as ex:
            futs = {ex.submit(_worker, d, str(report_dir)): d["name"] for d in dicts}
            for f in cf.as_completed(futs):
                done(f.result())
    summary = write_report(report_dir, suite, results, meta)
    c = summary["counts"]
    print(f"hil: {c['passed']} passed, {c['failed']} failed, {c['error']} errors, {c['skipped']} skipped "
          f"in {time.monotonic() - t0:.0f} s; report {report_dir / 'index.html'}", file=out, flush=True)
    return summary


def exit_code(summary: dict[str, Any]) -> int:
    """Non-zero iff a scenario failed (criteria) or errored (board could not run it)."""
    c = summary["counts"]
    return 1 if (c["failed"] or c["error"]) else 0
