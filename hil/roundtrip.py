"""HIL scenario kind `calibration_roundtrip`: "calibrate a new unit" end to end on a fresh simulated unit.

    kind: calibration_roundtrip
    board: twin
    link: serial                      # capture + calibration transfer; CAN: see CAN_HOOK
    unit: {unit_id: 11, seed: 11}     # bench.unit spec (written with its truth into the report folder: fresh)
    roundtrip:
      poses: guided                   # guided (an operator following `calibrate capture`'s guidance) | auto
      min_poses: 12                   # the capture session; the fresh verify session needs verify_min_poses
      verify_min_poses: 6
      hold_s: 3.0                     # the guide's hold time (the unit holds ~1 s longer)
      sessions: [1, 2, 3]             # noise/motion seeds of the calibration, the verify session and the walk
      walk: {path: loop170, seed: 5}  # bench.synth walk keys (the motion; the unit's own errors apply)
      params: {nav_output_divider: 10}
      perturb_gyro_scale: 0.01        # the deliberately wrong upload: every gyro matrix scaled by 1 + this
    criteria:
      roundtrip: {max_crb_ratio: 2.0, verify: true, max_e_return_pct: 0.1, max_end_error_m: 0.5,
                  max_e_return_excess_pct: 0.05, max_end_error_excess_m: 0.1, perturbed_caught: true}

Steps, each on the real twin (a new process where the bench engineer would power the unit up again):
1. guided capture over serial in LIVE mode (the real MPU9250/AK8963 driver reads the register fakes at 1 kHz);
2. solve (calibration.session.solve + calfile: what `calibrate solve` runs); accuracy against the unit's truth,
   per class (accelerometer bias, scale, non-orthogonality = misalignment, mounting) as RMS error / RMS CRB of
   this session (calibration.crb: accel_crb, mounting_crb);
3. upload to the unit's A/B storage (checked by host and unit, read back);
4. a fresh session (the unit restarted: it boots with the stored calibration) captured and verified against the
   calibration the unit reports (its calib_id and read-back blob must be the uploaded file's): PASS;
5. the same synthetic walk in LIVE mode three times: uncalibrated, with the truth calibration, with the stored
   one: E_return and 3-D end error against the walk's truth, side by side;
6. the perturbed calibration: verify must FAIL on the fresh session and its walk must fail the navigation limits.
Each criterion is one figure with its limit (hil.criteria.check); the figures hold every number behind them.
"""

from __future__ import annotations

import copy
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable

import numpy as np

from calibration.crb import CLASSES      # the classes held to 2x the CRB (as `calibrate solve --truth`)
from hil import criteria as C

KIND = "calibration_roundtrip"
RT_DEFAULTS: dict[str, Any] = {
    "poses": "guided", "min_poses": 12, "verify_min_poses": 6, "hold_s": 3.0, "sessions": [1, 2, 3],
    "walk": {"path": "loop170", "seed": 5}, "params": {"nav_output_divider": 10}, "perturb_gyro_scale": 0.01,
}
CRITERIA: dict[str, type] = {"max_crb_ratio": float, "verify": bool, "max_e_return_pct": float,
                             "max_end_error_m": float, "max_e_return_excess_pct": float,
                             "max_end_error_excess_m": float, "perturbed_caught": bool}
NAV_CRITERIA = ("max_e_return_pct", "max_end_error_m", "max_e_return_excess_pct", "max_end_error_excess_m")
# Over CAN the capture itself would work (calibration.capture with the scaling given), but 1 kHz LIVE samples do not
# fit classic CAN and the calibration transfer has no CAN mapping: both wait for ISO-TP (the "isotp" work). Then
# `link: can` runs step 1 and 3 over `Session.open(board, "can")` here; the scenario check refuses it until then.
CAN_HOOK = ("link can: a calibration round trip over CAN needs ISO-TP for the calibration transfer and a capture "
            "rate that fits classic CAN (hil.roundtrip.CAN_HOOK); use link serial")


class RoundTripError(Exception):
    """A step of the round trip could not be done (the message says which and why)."""


def check(path: str, data: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The scenario's unit spec and roundtrip settings, checked (errors are ScenarioErrors naming the field)."""
    from bench.synth.walk import normalise_spec
    from bench.unit.spec import normalise_spec as unit_spec
    from common.errors import UserError
    from hil.scenario import ScenarioError, _check_keys, _number, check_params
    if data.get("link", "serial") != "serial":
        raise ScenarioError(f"{path}: {CAN_HOOK}")
    if "stream" in data:
        raise ScenarioError(f"{path}: stream: a {KIND} scenario makes its own streams (capture sessions and a "
                            "walk of the simulated unit); give roundtrip.walk instead")
    try:
        unit = unit_spec(data.get("unit") or {})
    except UserError as exc:
        raise ScenarioError(f"{path}: unit: {exc}") from None
    rt_in = data.get("roundtrip") or {}
    if not isinstance(rt_in, dict):
        raise ScenarioError(f"{path}: roundtrip must be a mapping")
    _check_keys(f"{path}: roundtrip", rt_in, set(RT_DEFAULTS))
    rt = {**copy.deepcopy(RT_DEFAULTS), **copy.deepcopy(rt_in)}
    if rt["poses"] not in ("guided", "auto"):
        raise ScenarioError(f"{path}: roundtrip.poses {rt['poses']!r}: expected guided or auto")
    for k in ("min_poses", "verify_min_poses"):
        rt[k] = _number(f"{path}: roundtrip.{k}", rt[k], integer=True, minimum=3)
    rt["hold_s"] = _number(f"{path}: roundtrip.hold_s", rt["hold_s"], positive=True)
    rt["perturb_gyro_scale"] = _number(f"{path}: roundtrip.perturb_gyro_scale", rt["perturb_gyro_scale"],
                                       positive=True)
    s = rt["sessions"]
    if not (isinstance(s, list) and len(s) == 3 and len(set(map(str, s))) == 3):
        raise ScenarioError(f"{path}: roundtrip.sessions: expected three different session numbers "
                            "[calibration, verify, walk] (a verify session equal to the calibration's is no check)")
    rt["sessions"] = [_number(f"{path}: roundtrip.sessions[{i}]", v, integer=True, minimum=0) for i, v in
                      enumerate(s)]
    try:
        rt["walk"] = normalise_spec(dict(rt["walk"] or {}))
    except (UserError, TypeError, ValueError) as exc:
        raise ScenarioError(f"{path}: roundtrip.walk: {exc}") from None
    rt["params"] = check_params(f"{path}: roundtrip", rt["params"] or {})
    return unit, rt


# ------------------------------------------------------------------------------------------------ steps

def _twin(spec_path: Path, storage: str | None, **kw):
    from bench.boards.twin import TwinBoard
    from hil.run import LIVE_BOARDS
    # storage None: RAM slots (the walks with no or an unsaved calibration leave the unit's storage alone)
    b = TwinBoard(serial="pty", unit=str(spec_path), storage=storage, unit_storage=False, name="unit", **kw)
    LIVE_BOARDS.add(b)
    return b


def _session(board):
    from bench.replay import Session
    board.start()
    sess = Session.open(board, "serial")
    sess.ping()
    return sess


def _close(board, sess=None) -> None:
    from hil.run import LIVE_BOARDS
    try:
        if sess is not None:
            sess.close()
    finally:
        board.stop()
        LIVE_BOARDS.discard(board)


def capture_session(spec_path: Path, storage: str | None, out: Path, *, session: int, auto: bool, min_poses: int,
                    hold_s: float, log: Callable[[str], None]) -> dict[str, Any]:
    """A guided (or scripted) capture over serial; the recording and how it went."""
    from bench.unit.session import CaptureOperator
    from calibration.capture import capture
    b = _twin(spec_path, storage)
    sess = None
    t0 = time.monotonic()
    try:
        sess = _session(b)
        op = CaptureOperator(b.sim, auto=auto, seed=session, hold_s=hold_s + 1.0)
        events: list[str] = []
        capture(sess, out, min_poses=min_poses, hold_s=hold_s, max_s=1500.0, printer=events.append, operator=op)
        st = b.sim.barrier()
        status = sess.get_status()
    finally:
        _close(b, sess)
    from bench import recording as R
    rec = R.load(out)
    log(f"capture session {session}: {rec.n_samples} samples ({rec.duration_s:.1f} s of unit time) in "
        f"{time.monotonic() - t0:.1f} s, {len([e for e in events if ' pose: ' in e])} poses")
    return {"recording": str(out), "samples": int(rec.n_samples), "duration_s": float(rec.duration_s),
            "wall_s": time.monotonic() - t0, "guide": events, "turns": op.turns_asked, "poses": "auto" if auto else
            "guided", "twin": {k: st[k] for k in ("applied", "late", "powers")},
            "driver": [{k: c[k] for k in ("burst_reads", "int_pulses", "reg_writes", "drv_stale", "drv_stuck")}
                       for c in st["chips"]],
            "sensor_seen": [int(x) for x in status["sensor_seen"]], "unit_id": int(status["unit_id"])}


def solve_session(rec_path: Path, cal_path: Path, truth: dict[str, Any]) -> tuple[dict, dict[str, Any]]:
    """What `calibrate solve` does (solve, acceptance, the file), and the accuracy against the truth."""
    from bench import recording as R
    from calibration import calfile
    from calibration.crb import accuracy
    from calibration.session import SolveOptions, solve
    from common import __version__
    rec = R.load(rec_path)
    res = solve(rec, SolveOptions())
    doc = calfile.build_document(res, software=f"pyranav {__version__}")
    if not res.accepted:
        raise RoundTripError(f"calibrate solve rejected the session: {', '.join(res.acceptance['failed'])}")
    calfile.save(doc, cal_path)
    acc = accuracy(res, truth["calibration_truth"], rec.meta["sensors"])
    acc["solve_s"] = float(res.solve_time_s)
    acc["poses"] = len(res.poses)
    acc["acceptance_checks"] = len(res.acceptance["checks"])
    return doc, acc


def upload(spec_path: Path, storage: str, doc: dict) -> dict[str, Any]:
    """Upload to the unit's A/B storage (host checks, the unit's checks, read back), as `calibrate upload`."""
    from calibration import device
    b = _twin(spec_path, storage)
    sess = None
    try:
        sess = _session(b)
        data = device.doc_to_blob(doc)
        device.check_for_unit(data, sess.get_status())
        st = device.upload(sess, data)
        slot = int(st["saved_slot"])
        if slot not in (0, 1):
            raise RoundTripError("the unit acknowledged the save but reports no saved slot")
        back = {"active": device.download(sess, slot=device.SLOT_ACTIVE), "slot": device.download(sess, slot=slot)}
    finally:
        _close(b, sess)
    diffs = {k: device.compare_blob(data, v) for k, v in back.items()}
    if any(diffs.values()):
        raise RoundTripError(f"read-back differs from the upload: {diffs}")
    return {"calib_id": int(doc["calib_id"]), "saved_slot": "AB"[slot], "bytes": len(data),
            "slot_state": [int(x) for x in st["slot_state"]], "read_back_identical": True}


def unit_calibration(spec_path: Path, storage: str) -> dict[str, Any]:
    """After a restart: what the unit boots with (status) and its active blob."""
    from calibration import device
    b = _twin(spec_path, storage)
    sess = None
    try:
        sess = _session(b)
        st = sess.get_status()
        blob = device.download(sess, slot=device.SLOT_ACTIVE)
    finally:
        _close(b, sess)
    return {"calib_id": int(st["calib_id"]), "calib_origin": int(st["calib_origin"]),
            "calib_slot": int(st["calib_slot"]), "blob": blob}


def verify_session(doc: dict, rec_path: Path) -> dict[str, Any]:
    from bench import recording as R
    from calibration.verify import verify
    return verify(doc, R.load(rec_path))


def live_walk(spec_path: Path, storage: str | None, blob: bytes | None, walk: dict, session: int,
              params: dict[str, Any], log: Callable[[str], None], label: str) -> dict[str, Any]:
    """The walk in LIVE mode on a restarted unit (its storage, or RAM with `blob` uploaded unsaved, or nothing):
    E_return, e_dist and the 3-D end error against the walk's truth."""
    from bench.unit.motion import WalkMotion
    from calibration import device
    from reference import metrics
    b = _twin(spec_path, storage)
    sess = None
    t0 = time.monotonic()
    try:
        sess = _session(b)
        if blob is not None:
            device.upload(sess, blob, save=False)
        for k, v in params.items():
            sess.set_param(k, v)
        motion = WalkMotion(walk)
        pl = b.sim.player(motion, session=session)
        pl.prime()
        sess.command("set_mode", mode=1)
        sess.command("stream_start", streams=0x04)
        th = threading.Thread(target=pl.play, name="walk", daemon=True)
        th.start()
        while th.is_alive():
            sess.poll(0.05)
            b.check_alive()
        th.join()
        pl.check()
        stats = b.sim.barrier(idle=lambda: sess.poll(0.01))
        st = sess.get_status()
        nav = sess.capture.nav_log()
    finally:
        _close(b, sess)
    tr = pl.truth_arrays()
    if nav.n_outputs < 2 or tr is None:
        raise RoundTripError(f"walk ({label}): the unit produced {nav.n_outputs} navigation outputs")
    tp = tr["p"] - tr["p"][0]
    L = metrics.path_length(tp)
    m = metrics.walk_metrics(nav.pos, np.zeros(3) if motion.closed else tp[-1], L, "truth").as_dict()
    fm = nav.fault_mask.astype(int)
    out = {"E_return_pct": m["E_return_pct"], "e_dist_pct": m["e_dist_pct"], "end_error_3d_m": m["end_error_3d_m"],
           "return_error_m": m["return_error_m"], "L_m": L, "samples": int(motion.n), "outputs": nav.n_outputs,
           "calib_id": int(st["calib_id"]), "calib_origin": int(st["calib_origin"]),
           "fault_outputs": int(np.count_nonzero(fm)), "fault_bits": int(np.bitwise_or.reduce(fm)) if fm.size else 0,
           "late": int(stats["late"]), "wall_s": time.monotonic() - t0}
    log(f"walk {label}: E_return {out['E_return_pct']:.3f} %, end error {out['end_error_3d_m']:.3f} m "
        f"({motion.n} samples, {out['wall_s']:.1f} s)")
    return out


def perturbed(doc: dict, scale: float) -> dict:
    """The deliberately wrong calibration: every gyroscope matrix scaled by (1 + scale), calib_id renewed (so host
    and unit accept it: only verify and the navigation can tell)."""
    from calibration import calfile
    p = copy.deepcopy(doc)
    for s in p["sensors"]:
        s["gyro"]["matrix"] = (np.asarray(s["gyro"]["matrix"], float) * (1.0 + scale)).tolist()
    p["calib_id"] = calfile.calib_id(p)
    return p


# ------------------------------------------------------------------------------------------------ criteria

def nav_checks(crit: dict[str, Any], walks: dict[str, dict], name: str) -> list[C.Criterion]:
    """The navigation limits for the walk `name` (the truth walk is the reference of the excess limits)."""
    w, t = walks.get(name), walks.get("truth")
    out = []
    pre = f"roundtrip.{'' if name == 'solved' else name + '.'}"

    def val(d, k):
        return None if d is None else d.get(k)
    if "max_e_return_pct" in crit:
        out.append(C.check(pre + "max_e_return_pct", val(w, "E_return_pct"), crit["max_e_return_pct"], "<=", "%",
                           f"{name} calibration"))
    if "max_end_error_m" in crit:
        out.append(C.check(pre + "max_end_error_m", val(w, "end_error_3d_m"), crit["max_end_error_m"], "<=", "m",
                           f"{name} calibration, 3-D"))
    if "max_e_return_excess_pct" in crit:
        x = None if w is None or t is None else w["E_return_pct"] - t["E_return_pct"]
        out.append(C.check(pre + "max_e_return_excess_pct", x, crit["max_e_return_excess_pct"], "<=", "%",
                           f"{name} minus truth calibration"))
    if "max_end_error_excess_m" in crit:
        x = None if w is None or t is None else w["end_error_3d_m"] - t["end_error_3d_m"]
        out.append(C.check(pre + "max_end_error_excess_m", x, crit["max_end_error_excess_m"], "<=", "m",
                           f"{name} minus truth calibration"))
    return out


def evaluate(crit: dict[str, Any], fig: dict[str, Any]) -> list[C.Criterion]:
    out: list[C.Criterion] = []
    acc = fig.get("accuracy") or {}
    if "max_crb_ratio" in crit:
        for key, _, name, _ in CLASSES:
            r = (acc.get(key) or {}).get("ratio")
            e = acc.get(key) or {}
            out.append(C.check(f"roundtrip.crb_ratio.{key.split('_')[0]}", r, crit["max_crb_ratio"], "<=", "x CRB",
                               f"{name}: rms error {e.get('rms_error', float('nan')):.4g} vs CRB "
                               f"{e.get('rms_crb', float('nan')):.4g} {e.get('unit', '')}" if e else name))
    if crit.get("verify"):
        v = fig.get("verify") or {}
        out.append(C.check("roundtrip.verify", None if not v else float(bool(v.get("pass"))), 1.0, ">=", "",
                           "the stored calibration on a fresh session (1 = PASS)"))
        u = fig.get("unit_calibration") or {}
        out.append(C.check("roundtrip.stored_calibration", None if not u else float(u.get("matches_upload", False)),
                           1.0, ">=", "", "after a restart the unit runs the uploaded calibration (1 = yes)"))
    out += nav_checks(crit, fig.get("walks") or {}, "solved")
    if crit.get("perturbed_caught"):
        pv = fig.get("perturbed_verify") or {}
        out.append(C.check("roundtrip.perturbed_caught_by_verify", None if not pv else float(not pv.get("pass")),
                           1.0, ">=", "", f"perturbed (gyro x {1 + fig.get('perturb_gyro_scale', 0):g}) verify FAILS"
                           " (1 = caught)"))
        pn = nav_checks({k: crit[k] for k in NAV_CRITERIA if k in crit}, fig.get("walks") or {}, "perturbed")
        caught = None if not pn or any(c.value is None for c in pn) else float(any(not c.passed for c in pn))
        failed = [c.name.rsplit(".", 1)[-1] for c in pn if not c.passed]
        out.append(C.check("roundtrip.perturbed_caught_by_navigation", caught, 1.0, ">=", "",
                           f"its walk fails {', '.join(failed) or 'no'} navigation limit (1 = caught)"))
    return out


# ------------------------------------------------------------------------------------------------ runner

def run_roundtrip(scn, out_dir: Path, *, log: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    """One round trip; never raises for board trouble (the result says error, with the board's last output)."""
    import yaml
    from bench.boards.base import BoardError
    from bench.unit.channel import SimChannelError
    from bench.unit.spec import load_unit
    from calibration import device
    from calibration.errors import CalibrationError
    from hil.run import _result_skeleton
    t_start = time.monotonic()
    res = _result_skeleton(scn)
    res.update(attempts=1, status="running")
    d = Path(out_dir) / scn.name
    d.mkdir(parents=True, exist_ok=True)
    for old in d.glob("unit.*"):
        old.unlink()           # a fresh unit: no storage, no session counter from an earlier run
    spec_path = d / "unit.yaml"
    from common.files import atomic_write
    atomic_write(spec_path, yaml.safe_dump(scn.unit, sort_keys=False))
    unit = load_unit(spec_path)
    storage = str(d / "unit.storage")
    rt = scn.roundtrip
    s_cal, s_ver, s_walk = rt["sessions"]
    fig: dict[str, Any] = {"unit": {"spec": str(spec_path), "truth": str(unit.truth_file), "unit_id": unit.unit_id,
                                    "truth_calib_id": unit.truth["truth_calib_id"]},
                           "perturb_gyro_scale": rt["perturb_gyro_scale"]}
    res["figures"] = fig
    step = "capture"
    try:
        fig["capture"] = capture_session(spec_path, storage, d / "calibration.rec", session=s_cal,
                                         auto=rt["poses"] == "auto", min_poses=rt["min_poses"], hold_s=rt["hold_s"],
                                         log=log)
        step = "solve"
        doc, fig["accuracy"] = solve_session(d / "calibration.rec", d / "unit.cal.json", unit.truth)
        log(f"solve: {fig['accuracy']['poses']} poses; CRB ratios " + ", ".join(
            f"{k.split('_')[0]} {fig['accuracy'][k]['ratio']:.2f}" for k, *_ in CLASSES))
        step = "upload"
        fig["upload"] = upload(spec_path, storage, doc)
        step = "restart"
        uc = unit_calibration(spec_path, storage)
        uc["matches_upload"] = uc["calib_id"] == int(doc["calib_id"]) and not device.compare_blob(
            device.doc_to_blob(doc), uc.pop("blob"))
        fig["unit_calibration"] = uc
        step = "verify session"
        fig["verify_capture"] = capture_session(spec_path, storage, d / "verify.rec", session=s_ver,
                                                auto=rt["poses"] == "auto", min_poses=rt["verify_min_poses"],
                                                hold_s=rt["hold_s"], log=log)
        step = "verify"
        fig["verify"] = verify_session(doc, d / "verify.rec")
        bad = perturbed(doc, rt["perturb_gyro_scale"])
        fig["perturbed_verify"] = verify_session(bad, d / "verify.rec")
        log(f"verify: {'PASS' if fig['verify']['pass'] else 'FAIL'}; perturbed: "
            f"{'PASS (not caught!)' if fig['perturbed_verify']['pass'] else 'FAIL (caught)'}")
        walks: dict[str, dict] = {}
        fig["walks"] = walks
        truth_blob = bytes.fromhex(unit.truth["truth_blob_hex"])
        for label, stor, blob in (("uncalibrated", None, None), ("truth", None, truth_blob),
                                  ("solved", storage, None), ("perturbed", None, device.doc_to_blob(bad))):
            step = f"walk ({label})"
            walks[label] = live_walk(spec_path, stor, blob, rt["walk"], s_walk, rt["params"], log, label)
    except (BoardError, SimChannelError) as exc:
        res.update(status="error", error=f"{step}: {exc}", last_output=getattr(exc, "last_output", ""))
    except (RoundTripError, CalibrationError) as exc:
        res.update(status="error", error=f"{step}: {exc}")
    except Exception as exc:  # the runner's bug must not take the suite down: it is this scenario's error
        res.update(status="error", error=f"{step}: {type(exc).__name__}: {exc}\n{traceback.format_exc(limit=4)}")
    crits = evaluate(scn.criteria.get("roundtrip", {}), fig)
    res["criteria"] = [c.to_dict() for c in crits]
    if res["status"] != "error":
        res["status"] = "passed" if all(c.passed for c in crits) else "failed"
    res["duration_s"] = time.monotonic() - t_start
    return res


def side_by_side(fig: dict[str, Any]) -> list[dict[str, Any]]:
    """The walks' rows for the report: calibration, E_return, e_dist, 3-D end error, fault outputs."""
    names = {"uncalibrated": "none (uncalibrated)", "truth": "truth of the unit", "solved": "solved and stored",
             "perturbed": "perturbed (must fail)"}
    rows = []
    for k, w in (fig.get("walks") or {}).items():
        rows.append({"calibration": names.get(k, k), "E_return_pct": w.get("E_return_pct"),
                     "e_dist_pct": w.get("e_dist_pct"), "end_error_3d_m": w.get("end_error_3d_m"),
                     "calib_id": w.get("calib_id"), "fault_outputs": w.get("fault_outputs")})
    return rows

