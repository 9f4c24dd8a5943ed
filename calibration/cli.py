"""`pyranav calibrate ...` and `pyranav bench calibration` (see pyranav/cli.py).

    pyranav calibrate solve RECORDING [-o CAL.json] [--report DIR]   estimate from any recording (incl. raw CSV)
    pyranav calibrate report CAL.json --out DIR                      HTML + PNG report from a calibration file
    pyranav calibrate capture --port URL | --can SPEC | --board twin -o REC   guided capture of a static session
    pyranav calibrate upload CAL.json --port URL | --can SPEC | --board twin   send to a unit (validated, A/B stored)
    pyranav calibrate download --port URL | --can SPEC -o OUT        read the unit's calibration blob back
    pyranav calibrate verify CAL.json RECORDING                      check a fresh session against a calibration
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from calibration.errors import CalibrationError
from common.errors import InternalError, UserError
from common.argtypes import float_range, int_list, int_range, scale_or_unknown

EPILOG_SOLVE = """Poses: put the unit down still in many orientations (>= 12, covering all faces up and down and
some corners), each held for the hold time, after an initial still period of --init seconds that sets the still
threshold. Raw counts of unknown scale (e.g. an ADC CSV without a scale line) are accepted: give
--accel-scale unknown / --gyro-scale unknown (the default when the CSV lacks the scale); the scales are then found
from the poses and the turns. Turn about every axis between poses (> 20 deg each).

Every solution is checked (accelerometer |a| - g, matrix conditioning, gyro rotation coverage per axis, how well the
calibrated gyro predicts each turn, gyro scale search): if a check fails, solve writes no calibration file, names
the check and exits 2; --json and --report are written either way."""


def _err(exc: Exception):
    from common.errors import UsageError
    return UsageError(str(exc))


def _progress(quiet: bool):
    return (lambda msg: None) if quiet else (lambda msg: print(f"calibrate: {msg}", file=sys.stderr, flush=True))


def _load_recording(path: str, accel_scale: str | None, gyro_scale: str | None):
    """Load any recording; a raw-count CSV without a scale is read with scale 1 and flagged unknown."""
    from bench.recording import RecordingError, load
    opts: dict = {}
    known_a = known_g = True
    for key, val, flag in (("accel_counts_per_mps2", accel_scale, "a"), ("gyro_counts_per_radps", gyro_scale, "g")):
        if val is None:
            continue
        if val == "unknown":
            opts[key] = 1.0
            if flag == "a":
                known_a = False
            else:
                known_g = False
        else:
            opts[key] = float(val)
    for _ in range(3):
        try:
            rec = load(path, **opts) if opts and str(path).lower().endswith((".csv", ".txt")) else load(path)
            break
        except RecordingError as exc:
            msg = str(exc)
            missing = [k for k in ("accel_counts_per_mps2", "gyro_counts_per_radps") if f"'{k}'" in msg and "need" in msg]
            if not missing:
                raise _err(exc) from None
            for k in missing:
                opts[k] = 1.0
                if k.startswith("accel"):
                    known_a = False
                else:
                    known_g = False
    else:
        raise _err(CalibrationError(f"{path}: cannot be read"))
    return rec, known_a, known_g


def _solve_opts(args, known_a: bool, known_g: bool):
    from calibration.session import SolveOptions
    from calibration.static import StaticParams
    sp = StaticParams(init_s=args.init, window_s=args.window, k=args.k, hold_s=args.hold, bump_s=args.bump)
    sensors = list(args.sensors) if args.sensors else None
    return SolveOptions(model=args.model, gravity=args.gravity, min_poses=args.min_poses, static=sp, sensors=sensors,
                        accel_scale_known=known_a, gyro_scale_known=known_g, field_uT=args.field,
                        progress=_progress(args.quiet), limits=_limits(getattr(args, "limit", None) or []),
                        gyro_scale_range=_scale_range(getattr(args, "gyro_scale_range", None)))


def _scale_range(text: str | None) -> tuple[float, float]:
    from calibration.gyro import SCALE_RANGE
    if not text:
        return SCALE_RANGE
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError:
        raise _err(CalibrationError(f"--gyro-scale-range {text}: expected LO,HI in rad/s per count, e.g. "
                                    "1e-6,1e-1")) from None
    if not 0 < lo < hi:
        raise _err(CalibrationError(f"--gyro-scale-range {text}: expected 0 < LO < HI"))
    return lo, hi


def _limits(items: list[str]):
    """--limit NAME=VALUE (repeatable) over the AcceptanceLimits defaults."""
    from calibration.acceptance import AcceptanceLimits
    lim = AcceptanceLimits()
    names = AcceptanceLimits.names()
    for item in items:
        name, sep, val = item.partition("=")
        if not sep or name not in names:
            raise _err(CalibrationError(f"--limit {item}: expected NAME=VALUE with NAME one of {', '.join(names)}"))
        try:
            setattr(lim, name, float(val))
        except ValueError:
            raise _err(CalibrationError(f"--limit {item}: {val!r} is not a number")) from None
    return lim


def _add_static_args(p):
    g = p.add_argument_group("still detection (all in seconds)")
    g.add_argument("--init", type=float, default=2.0, help="initial still period that sets the threshold (default 2)")
    g.add_argument("--hold", type=float, default=3.0, help="minimum still time of a pose (default 3)")
    g.add_argument("--window", type=float, default=0.5, help="moving-variance window (default 0.5)")
    g.add_argument("--bump", type=float, default=0.3, help="gaps shorter than this inside a pose are bumps (default 0.3)")
    g.add_argument("--k", type=float, default=6.0, help="still if variance < k x initial variance (default 6)")


def _add_model_args(p):
    p.add_argument("--model", choices=("imutk", "full"), default="imutk",
                   help="accelerometer model: imutk = T K (r - b), T upper-unitriangular (default); full = symmetric "
                        "cross-coupling matrix (its rotation part goes into the mounting rotation)")
    p.add_argument("--gravity", type=float, default=9.80665, help="local gravity magnitude in m/s^2 (default 9.80665)")
    p.add_argument("--min-poses", type=int_range(1), default=12, help="poses required (default 12)")
    p.add_argument("--sensors", type=int_list(0, 15, unique=True),
                   help="comma-separated sensor indices to calibrate (default all)")
    p.add_argument("--accel-scale", type=scale_or_unknown, help="counts per m/s^2 of raw accel columns, or 'unknown' (raw ADC counts)")
    p.add_argument("--gyro-scale", type=scale_or_unknown, help="counts per rad/s of raw gyro columns, or 'unknown'")
    p.add_argument("--field", type=float, help="local magnetic field magnitude in uT (default: fitted)")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def cmd_solve(args) -> int:
    from calibration import calfile
    from calibration.acceptance import failure_message
    from calibration.session import solve
    from common import __version__
    try:
        rec, ka, kg = _load_recording(args.recording, args.accel_scale, args.gyro_scale)
        truth = _read_truth(args.truth, rec) if args.truth else None     # refused before the solve
        opts = _solve_opts(args, ka, kg)
        if args.noise:
            opts.noise_recording, _, _ = _load_recording(args.noise, args.accel_scale, args.gyro_scale)
        res = solve(rec, opts)
        doc = calfile.build_document(res, unit_id=args.unit_id, software=f"pyranav {__version__}")
    except CalibrationError as exc:
        raise _err(exc) from None
    out = Path(args.output or (Path(args.recording).with_suffix("").name + ".cal.json"))
    acc = res.acceptance
    if acc is None:   # solve() always judges what it solved
        raise InternalError("calibration solve returned no acceptance checks")
    if acc["pass"]:
        calfile.save(doc, out)
    for w in res.warnings:
        print(f"calibrate: warning: {w}", file=sys.stderr)
    if not args.quiet:
        for k, iv in enumerate(res.intervals):
            print(f"  still {iv.t0:8.2f} - {iv.t1:8.2f} s ({iv.duration:5.2f} s): "
                  f"{'pose accepted' if iv.accepted else 'rejected: ' + iv.reason}", file=sys.stderr)
    stream = sys.stdout if acc["pass"] else sys.stderr
    print(f"calibration {doc['calib_id']:#010x} of unit {doc['unit_id']}: {len(res.poses)} poses, "
          f"{len(res.sensors)} sensor(s), solved in {res.solve_time_s:.2f} s -> "
          f"{out if acc['pass'] else 'not written (acceptance failed)'}", file=stream)
    for line in _residual_lines(doc):
        print(line, file=stream)
    if args.report:
        from calibration.report import write_report
        print(f"report: {write_report(doc, args.report)}", file=stream)
    truth = _truth_check(args, res, rec, truth) if truth is not None else None
    if args.json:
        summary = _solve_summary(res, doc, out if acc["pass"] else None)
        if truth is not None:
            summary["truth"] = truth
        _write_json(args.json, summary)
    if not acc["pass"]:
        raise _err(CalibrationError(failure_message(acc) + ". No calibration file written; every check with its "
                                    "limit is in --json / --report (limits: --limit NAME=VALUE)"))
    if truth is not None and not truth["pass"]:
        print(f"calibrate: FAIL against the truth: {', '.join(truth['failed'])} beyond {args.max_crb_ratio:g}x "
              "the CRB of this session", file=sys.stderr)
        return 1
    return 0


def _read_truth(path: str, rec) -> dict:
    """The calibration truth of a unit: a simulated unit's SPEC.truth.json (bench.unit), or a synthetic
    recording's meta (calibrate synth), checked against the recording's sensors."""
    import json
    if path == "meta":
        tr = rec.meta.get("calibration_truth")
        if tr is None:
            raise _err(CalibrationError("--truth meta: the recording has no calibration_truth in its meta.json "
                                        "(only `calibrate synth` sessions do; give a unit's SPEC.truth.json)"))
        return tr
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise _err(CalibrationError(f"--truth {path}: cannot read: {exc}")) from None
    except json.JSONDecodeError as exc:
        raise _err(CalibrationError(f"--truth {path}:{exc.lineno}:{exc.colno}: not valid JSON: {exc.msg}")) from None
    tr = data.get("calibration_truth") if isinstance(data, dict) else None
    if not isinstance(tr, dict) or not isinstance(tr.get("sensors"), list):
        raise _err(CalibrationError(f"--truth {path}: expected a unit truth file (bench.unit: SPEC.truth.json) with "
                                    "calibration_truth.sensors"))
    n = len(rec.meta.get("sensors") or [])
    if len(tr["sensors"]) != n:
        raise _err(CalibrationError(f"--truth {path}: {len(tr['sensors'])} sensors in the truth, {n} in the "
                                    "recording: not this unit's truth"))
    return tr


def _truth_check(args, res, rec, tr: dict) -> dict:
    """Accuracy against the unit's truth per class, each within --max-crb-ratio x the CRB of this session."""
    from calibration.crb import accuracy
    acc = accuracy(res, tr, rec.meta["sensors"])
    failed = [k for k, v in acc.items() if isinstance(v, dict) and not v["ratio"] <= args.max_crb_ratio]
    print(f"against the truth ({args.truth}), limit {args.max_crb_ratio:g}x CRB:", file=sys.stderr)
    for k, v in acc.items():
        if isinstance(v, dict):
            print(f"  {v['name']}: rms error {v['rms_error']:.4g} {v['unit']}, CRB {v['rms_crb']:.4g} {v['unit']}, "
                  f"x{v['ratio']:.2f} -> {'FAIL' if k in failed else 'pass'}", file=sys.stderr)
    return {"file": args.truth, "max_crb_ratio": args.max_crb_ratio, "accuracy": acc, "failed": failed,
            "pass": not failed}


def _residual_lines(doc: dict) -> list[str]:
    lines = []
    for s in doc["sensors"]:
        r = s["accel"]["residuals"]
        line = (f"  {s['id']}: |a|-g rms {r['before_rms_mps2'] / 9.80665 * 1e3:.2f} mg -> "
                f"{r['after_rms_mps2'] / 9.80665 * 1e3:.4f} mg; mounting error vs nominal "
                f"{np.round(s['mounting']['error_from_nominal_mrad'], 2).tolist()} mrad")
        turn = [c for c in doc["acceptance"]["checks"] if c["sensor"] == s["id"] and c["name"] == "gyro_turn_residual"]
        if turn and turn[0]["value"] is not None:
            d = turn[0]["detail"]
            line += (f"; gyro turn residual {d['no_rotation_rms_rad'] * 1e3:.1f} -> {d['after_rms_rad'] * 1e3:.3f} "
                     "mrad rms")
        lines.append(line)
    failed = doc["acceptance"]["failed"]
    n = len(doc["acceptance"]["checks"])
    lines.append(f"  acceptance: {n - len(failed)} of {n} checks pass" + (f"; FAILED: {', '.join(failed)}" if failed
                                                                          else ""))
    return lines


def _solve_summary(res, doc: dict, out) -> dict:
    sensors = []
    for s in doc["sensors"]:
        g = s.get("gyro") or {}
        sensors.append({"id": s["id"], "accel_rms_before_mps2": s["accel"]["residuals"]["before_rms_mps2"],
                        "accel_rms_after_mps2": s["accel"]["residuals"]["after_rms_mps2"],
                        "accel_scale": (s["accel"].get("scale") or {}).get("value"),
                        "gyro_scale": (g.get("scale") or {}).get("value"),
                        "gyro_residuals": g.get("residuals")})
    return {"calibration": None if out is None else str(out), "calib_id": doc["calib_id"],
            "pass": doc["acceptance"]["pass"], "n_poses": len(res.poses), "solve_time_s": res.solve_time_s,
            "warnings": res.warnings, "intervals": [iv.as_dict() for iv in res.intervals], "sensors": sensors,
            "acceptance": doc["acceptance"]}


def _write_json(path, obj) -> None:
    from calibration.benchmark import write_json
    write_json(obj, path)


def cmd_report(args) -> int:
    from calibration import calfile
    from calibration.report import write_report
    try:
        doc = calfile.load(args.calibration)
    except CalibrationError as exc:
        raise _err(exc) from None
    print(f"report: {write_report(doc, args.out)}")
    return 0


def _can(args):
    """The CAN bus the device options name (python-can's -i/-c/-b..., --can-config or --can SPEC), or None."""
    if not hasattr(args, "can_spec"):
        from bench.transport import can_spec_from_args
        args.can_spec = can_spec_from_args(args)
    return args.can_spec


def _open_board(args):
    from bench.boards.base import BoardError
    from bench.boards.hardware import HardwareBoard
    from bench.boards.twin import TwinBoard
    n = sum(x is not None for x in (args.port, _can(args), args.board))
    if n != 1:
        raise _err(CalibrationError("give exactly one of --port URL, a CAN bus (-i/--interface and -c/--channel, "
                                    "--can-config FILE or --can SPEC), --board twin"))
    unit = getattr(args, "unit", None)
    if unit is not None and args.board != "twin":
        raise _err(CalibrationError(f"--unit {unit}: a simulated unit runs on the twin; give --board twin"))
    if args.unit_number is not None and not 0 <= args.unit_number <= 0xFFFFFFFF:
        raise _err(CalibrationError(f"--unit-number {args.unit_number}: expected 0..4294967295 (a u32 unit id)"))
    number = args.unit_number if args.unit_number is not None else 1
    try:
        if args.board:
            from bench.boards import parse_board
            from bench.boards.hardware import make_board
            desc = parse_board("--board", args.board)
            if desc["kind"] == "hardware":   # a unit of the bench config's hardware map
                board = make_board(desc, link="serial", bench_config=args.bench_config)
            elif desc["kind"] != "twin":
                raise CalibrationError(f"--board {args.board}: only 'twin' or 'hardware:UNIT' here; use --port "
                                       "for others")
            else:
                board = TwinBoard(serial="pty", storage=args.storage, unit=unit,
                                  unit_id=args.unit_number if unit is not None else number)
        elif args.port:
            board = HardwareBoard(serial=args.port, unit_id=number)
        else:
            board = HardwareBoard(can=_can(args), unit_id=number)
        board.start()
    except (BoardError, CalibrationError, UserError) as exc:
        raise _err(exc) from None
    return board


def _session(board, args):
    from bench.replay import Session
    link = "can" if _can(args) else "serial"
    sess = Session.open(board, link)
    sess.ping()
    return sess


def _add_device_args(p):
    from bench.transport import add_can_bus_arguments
    g = p.add_argument_group("device (exactly one: --port, --board or a CAN bus; over CAN, commands, status and the "
                             "calibration transfer go over ISO-TP)")
    g.add_argument("--port", help="serial port or pyserial URL of the unit (e.g. /dev/ttyUSB0, socket://host:port)")
    g.add_argument("--board", help="twin (spawn the host twin, build/twin/pyranav-twin) or hardware:UNIT (a unit "
                                   "of --bench-config)")
    p.add_argument("--bench-config", default=None, metavar="FILE",
                   help="with --board hardware:UNIT: the bench config file (hardware map); default "
                        "$PYRANAV_BENCH_CONFIG")
    p.add_argument("--storage", help="with --board twin: its calibration storage file (kept across restarts; with "
                                     "--unit default SPEC stem + .storage beside the spec: the unit's flash)")
    p.add_argument("--unit", metavar="SPEC", help="with --board twin: a simulated unit (bench.unit: a seeded unit "
                                                   "spec, YAML/JSON; its truth is written beside it as SPEC stem + "
                                                   ".truth.json): four MPU9250/AK8963 behind the real driver")
    p.add_argument("--unit-number", type=int, default=None,
                   help="numeric unit id of the board (0..4294967295, default 1; with --board twin the twin's id; "
                        "with --unit the spec's unit_id)")
    add_can_bus_arguments(p)


def _upload_checked(args, doc, data):
    """Open the board, refuse before sending what the unit would refuse, upload, read back; -> (status, back)."""
    from calibration import device
    board = _open_board(args)
    try:
        sess = _session(board, args)
        device.check_for_unit(data, sess.get_status(), force_unit=args.force_unit, path=args.calibration)
        st = device.upload(sess, data, slot=_slot_arg(args.slot), activate=not args.no_activate,
                           save=not args.no_save, force_unit=args.force_unit,
                           progress=None if args.quiet else lambda a, b: print(f"\rupload {a}/{b} bytes", end="",
                                                                               file=sys.stderr))
        if not args.quiet:
            print(file=sys.stderr)
        back = {}
        if not args.no_activate:
            back["active"] = device.download(sess, slot=device.SLOT_ACTIVE)
        if not args.no_save:
            if int(st.get("saved_slot", device.NO_SLOT)) not in (0, 1):
                raise CalibrationError("the board acknowledged the save but reports no saved slot")
            back[f"slot {'AB'[int(st['saved_slot'])]}"] = device.download(sess, slot=int(st["saved_slot"]))
    finally:
        board.stop()
    return st, back


def _slot_arg(v: str) -> int:
    return {"a": 0, "0": 0, "b": 1, "1": 1, "auto": 2}[str(v).lower()]


def cmd_upload(args) -> int:
    from calibration import calfile, device
    if args.no_activate and args.no_save:
        raise _err(CalibrationError("--no-activate with --no-save would change nothing on the unit"))
    doc = calfile.load(args.calibration)
    data = device.doc_to_blob(doc, args.calibration)       # refused here when the unit would refuse it
    st, back = _upload_checked(args, doc, data)
    for where, blob in back.items():
        diffs = device.compare_blob(data, blob)
        if diffs:
            raise CalibrationError(f"read-back of the {where} calibration differs from the upload: " + "; ".join(diffs))
    saved = int(st.get("saved_slot", device.NO_SLOT))
    where = f"stored in slot {'AB'[saved]}" if not args.no_save else "not saved (RAM only, lost at reset)"
    state = "not active (backup: the unit keeps its active calibration)" if args.no_activate else "active"
    origin = {v: k for k, v in spec_enum("calib_origin").items()}.get(int(st.get("calib_origin", 0)), "?")
    print(f"uploaded calibration {doc['calib_id']:#010x} ({len(data)} bytes): {where}, {state}; read back "
          f"identical ({', '.join(back)}); the unit's active calibration is {st.get('calib_id', 0):#010x} "
          f"(slot {_slot_name(st.get('calib_slot'))}, {origin})")
    if args.json:
        _write_json(args.json, {"calib_id": doc["calib_id"], "bytes": len(data), "saved_slot": None if args.no_save
                                else "AB"[saved], "activated": not args.no_activate, "read_back_identical": list(back),
                                "unit": {k: st.get(k) for k in ("unit_id", "n_sensors", "calib_id", "calib_slot",
                                                                "calib_origin", "saved_slot", "slot_state")}})
    return 0


def spec_enum(name: str) -> dict:
    from protocols import spec
    return spec.ENUMS[name]


def _slot_name(v) -> str:
    v = int(v) if v is not None else 0xFF
    return "AB"[v] if v in (0, 1) else "none"


def cmd_download(args) -> int:
    from bench.boards.base import BoardError
    from calibration import device
    from protocols import calib_blob as cb
    board = _open_board(args)
    try:
        sess = _session(board, args)
        data = device.download(sess, slot=args.slot)
    except (BoardError, CalibrationError) as exc:
        raise _err(exc) from None
    finally:
        board.stop()
    blob = cb.unpack(data, check=False)
    out = Path(args.output)
    if out.suffix == ".json":
        js = {k: (v if not isinstance(v, list) else None) for k, v in blob.items() if k != "sensors"}
        js["sensors"] = [{k: np.asarray(v, float).tolist() for k, v in s.items()} for s in blob["sensors"]]
        _write_json(out, js)
    else:
        from common.files import atomic_write
        atomic_write(out, data)
    diffs: list[str] = []
    if args.compare:
        from calibration import calfile
        diffs = device.compare_blob(device.doc_to_blob(calfile.load(args.compare)), data)
        print("matches " + args.compare if not diffs else "differs from " + args.compare + ": " + "; ".join(diffs))
    if args.json:
        import hashlib
        _write_json(args.json, {"output": str(out), "slot": args.slot, "bytes": len(data),
                                "sha256": hashlib.sha256(data).hexdigest(), "calib_id": blob["calib_id"],
                                "n_sensors": blob["n_sensors"], "compare": args.compare,
                                "matches": None if not args.compare else not diffs, "differences": diffs})
    if diffs:
        return 1
    print(f"downloaded calib_id {blob['calib_id']:#010x} ({len(data)} bytes, {blob['n_sensors']} sensors) -> {out}")
    return 0


def cmd_verify(args) -> int:
    from calibration import calfile
    from calibration.static import StaticParams
    from calibration.verify import Limits, verify
    doc = calfile.load(args.calibration)
    rec, _, _ = _load_recording(args.recording, args.accel_scale, args.gyro_scale)
    sp = StaticParams(init_s=args.init, window_s=args.window, k=args.k, hold_s=args.hold, bump_s=args.bump)
    lim = Limits(rms_mg=args.tol_rms, max_mg=args.tol_max, align_mrad=args.tol_align,
                 gyro_bias_dps=args.tol_gyro_bias, gyro_turn_mrad=args.tol_gyro_turn,
                 gyro_scale_pct=args.tol_gyro_scale)
    res = verify(doc, rec, sp, limits=lim, gyro=not args.accel_only)
    for line in res["lines"]:
        print(line)
    failed = ([] if res["coverage"]["pass"] else ["sensors"]) + \
        [f"{e['id']} {part}" for e in res["sensors"] for part in ("accel", "gyro") if part in e and not e[part]["pass"]]
    if res["alignment"] is not None and not res["alignment"]["pass"]:
        failed.append("array alignment")
    print("verify: " + ("PASS" if res["pass"] else "FAIL (" + ", ".join(failed) + ")")
          + ("" if res["gyro_checked"] else " - gyroscopes NOT checked (--accel-only)"))
    if args.json:
        _write_json(args.json, {k: v for k, v in res.items() if k != "lines"})
    return 0 if res["pass"] else 1


def _operator(board, args):
    """The simulated person at the bench for a simulated unit (--unit), else None."""
    if getattr(board, "sim", None) is None:
        return None
    from bench.unit.session import CaptureOperator
    from bench.unit.spec import next_session
    seed = args.session if args.session is not None else next_session(board.unit)
    print(f"capture: simulated unit {board.unit.unit_id} ({board.unit.path or 'spec'}), session {seed}, "
          f"{'scripted poses (--auto-poses)' if args.auto_poses else 'an operator following the guidance'}",
          flush=True)
    return CaptureOperator(board.sim, auto=args.auto_poses, seed=seed, hold_s=max(args.hold + 1.0, 3.0),
                           init_s=args.init)


def cmd_capture(args) -> int:
    from bench.boards.base import BoardError
    from calibration.capture import capture, stream_config_from
    if (args.auto_poses or args.session is not None) and getattr(args, "unit", None) is None:
        raise _err(CalibrationError("--auto-poses and --session move a simulated unit: give --board twin --unit SPEC"))
    cfg = None
    if args.accel_lsb or args.gyro_lsb:
        if not (args.accel_lsb and args.gyro_lsb and args.rate):
            raise _err(CalibrationError("give --accel-lsb, --gyro-lsb and --rate together"))
        cfg = stream_config_from(args.n_sensors, args.rate, args.accel_lsb, args.gyro_lsb)
    elif _can(args):
        raise _err(CalibrationError("over CAN the unit cannot send its stream_config (no CAN mapping): give the "
                                    "scaling with --accel-lsb, --gyro-lsb, --rate and --n-sensors"))
    board = _open_board(args)
    try:
        sess = _session(board, args)
        out = capture(sess, args.output, min_poses=args.min_poses, hold_s=args.hold, init_s=args.init,
                      max_s=args.max_time, printer=lambda s: print(s, flush=True), stream_config=cfg,
                      operator=_operator(board, args))
    except (BoardError, CalibrationError) as exc:
        raise _err(exc) from None
    finally:
        board.stop()
    print(f"capture: session saved to {out}")
    return 0


def cmd_bench(args) -> int:
    from calibration.benchmark import run, write_json
    counts = tuple(args.poses)
    progress = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    doc = run(counts, seeds=args.seeds, hold_s=args.hold_s, progress=progress)
    if args.acceptance_study:
        from calibration.benchmark import acceptance_study
        doc["acceptance_study"] = acceptance_study(progress)
        doc["pass"] = doc["pass"] and not doc["acceptance_study"]["failed"]
    write_json(doc, args.json)
    for n, e in doc["results"].items():
        print(f"{n:>3} poses: bias {e['bias_mg']['rms_error']:.4f} mg (CRB {e['bias_mg']['crb']:.4f}, "
              f"x{e['bias_mg']['ratio']:.2f}), scale {e['scale_ppm']['rms_error']:.1f} ppm (CRB "
              f"{e['scale_ppm']['crb']:.1f}, x{e['scale_ppm']['ratio']:.2f}), non-orth "
              f"{e['nonorth_mrad']['rms_error']:.4f} mrad (CRB {e['nonorth_mrad']['crb']:.4f}, "
              f"x{e['nonorth_mrad']['ratio']:.2f}), mounting max {e['mount_mrad']['max']:.3f} mrad, "
              f"solve max {e['solve_s']['cpu_max']:.2f} s CPU ({e['solve_s']['wall_max']:.2f} s wall)")
    for name, e in doc.get("unknown_scale", {}).items():
        print(f"unknown scales ({name} SI per count): gyro scale max {e['gyro']['scale_max_abs_ppm']:.0f} ppm, "
              f"accel scale max {e['accel_scale_max_abs_ppm']:.0f} ppm (target "
              f"{doc['targets']['unknown_scale_max_ppm']:.0f}), accel scale x{e['scale_ppm']['ratio']:.2f} CRB, "
              f"acceptance {'pass' if e['acceptance']['pass'] else 'FAILED ' + ', '.join(e['acceptance']['failed'])}")
    worst = doc["acceptance_study"]["worst"] if "acceptance_study" in doc else None
    for name, w in (worst or {}).items():
        print(f"acceptance study: {name} worst {w['worst']:.4g} (limit {w['relation']} {w['limit']:g}, margin "
              f"{w['margin']:.1f}x)" if w["margin"] else f"acceptance study: {name} worst {w['worst']:.4g}")
    print(f"bench calibration: {'PASS' if doc['pass'] else 'FAIL'} -> {args.json}")
    return 0 if doc["pass"] else 1


def cmd_synth(args) -> int:
    from bench.recording import save
    from bench.synth.calibration import calibration_session
    rec = calibration_session(args.poses, hold_s=args.hold_s, move_s=args.move_s, rate_hz=args.rate, seed=args.seed,
                              unit_seed=args.unit_seed, n_sensors=args.sensors, temp_drift=args.temp_drift,
                              accel_density_g=args.accel_noise_ug * 1e-6)
    out = save(rec, args.output)
    print(f"synthetic calibration session: {args.poses} poses, {rec.duration_s:.0f} s, {rec.n_sensors} sensors "
          f"-> {out} (truth in meta.json calibration_truth)")
    return 0


def cmd_export(args) -> int:
    """A calibration file as Kalibr imu.yaml, imu_tk parameter files or a C header of the blob."""
    from calibration import calfile, export
    try:
        doc = calfile.load(args.calibration)
        files = export.export(doc, args.format, args.output, sensor=args.sensor, rostopic=args.rostopic,
                              accel_random_walk=args.accel_random_walk, gyro_random_walk=args.gyro_random_walk,
                              name=args.name)
    except CalibrationError as exc:
        raise _err(exc) from None
    if args.json != "-":
        for f in files:
            print(f"export: {f['what']} -> {f['path']}")
    if args.json:
        _write_json(args.json, {"calibration": str(args.calibration), "calib_id": doc["calib_id"],
                                "format": args.format, "files": files})
    return 0


def _register_export(cs) -> None:
    e = cs.add_parser("export", help="write a calibration as Kalibr imu.yaml, imu_tk files or a C header",
                      description="Kalibr imu.yaml (noise densities and random walks from the file's Allan figures, "
                                  "in Kalibr's units; one file per sensor), imu_tk CalibratedTriad parameter files "
                                  "(misalignment, scale, bias per accelerometer and gyroscope) or a C99 header of the "
                                  "exact firmware blob bytes (what `calibrate upload` sends). See docs/calibration.md.")
    e.add_argument("calibration", help="calibration file (CAL.json from calibrate solve)")
    e.add_argument("--format", required=True, choices=("kalibr", "imutk", "c-header"))
    e.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="kalibr: imu.yaml for one sensor, else a directory (imu0.yaml, ...); imutk: a directory "
                        "(imu{s}_acc.calib, imu{s}_gyro.calib); c-header: the .h file")
    e.add_argument("--sensor", type=int, metavar="K", help="kalibr / imutk: only sensor K (default: every sensor)")
    e.add_argument("--rostopic", metavar="TOPIC", help="kalibr: the IMU topic (default /imu{s}; with several "
                                                       "sensors the sensor index is appended)")
    e.add_argument("--accel-random-walk", type=float, metavar="V",
                   help="kalibr: accelerometer random walk in m/s^3/sqrt(Hz) when the file has none (short still data)")
    e.add_argument("--gyro-random-walk", type=float, metavar="V",
                   help="kalibr: gyroscope random walk in rad/s^2/sqrt(Hz) when the file has none")
    e.add_argument("--name", default="pyranav_calib_blob", help="c-header: the array's C identifier (macros NAME_LEN, "
                                                                "NAME_ID, NAME_UNIT_ID, NAME_CRC32)")
    e.add_argument("--json", metavar="FILE", help="write what was exported as JSON ('-': stdout, alone)")
    e.set_defaults(func=cmd_export)


def _register_solve(cs) -> None:
    s = cs.add_parser("solve", help="estimate a calibration from a recording",
                      description="Detect the still poses of a static multi-pose session and fit every sensor "
                                  "(accel bias/scale/misalignment, gyro bias and scale/misalignment from the turns, "
                                  "magnetometer hard/soft iron) and the array alignment; writes the calibration "
                                  "JSON.", epilog=EPILOG_SOLVE)
    s.add_argument("recording", help="recording: NAME.rec directory, plain CSV (SI or raw counts), OpenShoe, x-io")
    s.add_argument("-o", "--output", help="calibration file to write (default RECORDING.cal.json)")
    s.add_argument("--unit-id", help="unit id to store (default: the recording's)")
    s.add_argument("--noise", help="a separate long still recording for the Allan noise figures")
    s.add_argument("--report", help="also write the HTML report into this directory")
    s.add_argument("--json", help="machine-readable summary: residuals and every acceptance check (written on "
                                  "failure too)")
    s.add_argument("--limit", action="append", metavar="NAME=VALUE",
                   help="change an acceptance limit (repeatable): accel_rms_mg, accel_max_mg, accel_cond_max, "
                        "gyro_coverage_min_deg, gyro_turn_ratio_max, gyro_cond_max, gyro_frame_max_deg, "
                        "gyro_scale_sigma_max (defaults and their reasons: docs/calibration.md)")
    s.add_argument("--truth", metavar="FILE", help="also compare with the unit's truth: a simulated unit's SPEC.truth.json "
                   "(`calibrate capture --unit SPEC`), or 'meta' for a `calibrate synth` recording; accelerometer "
                   "bias, scale, misalignment and mounting must each be within --max-crb-ratio x the Cramer-Rao "
                   "bound of this session (exit 1 naming the class otherwise; figures in --json under truth)")
    s.add_argument("--max-crb-ratio", type=float_range(0.0, lo_open=True), default=2.0,
                   help="with --truth: RMS error / RMS CRB allowed per class (default 2)")
    s.add_argument("--gyro-scale-range", metavar="LO,HI",
                   help="with --gyro-scale unknown: rad/s per count searched (default 1e-7,1: every 16-bit gyro); "
                        "a best fit at an edge fails the gyro_scale_search check")
    _add_model_args(s)
    _add_static_args(s)
    s.set_defaults(func=cmd_solve)


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="calibration: capture, solve, upload, download, verify, report",
                       description="Per-sensor accelerometer / gyroscope / magnetometer calibration and array "
                                   "alignment from static multi-pose sessions; the calibration file; upload/verify.")
    cs = p.add_subparsers(dest="calib_command", metavar="ACTION")
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])

    _register_solve(cs)

    y = cs.add_parser("synth", help="write a synthetic static multi-pose session with truth",
                      description="A four-sensor MPU9250-like session (bench.synth.calibration) with known errors.")
    y.add_argument("-o", "--output", required=True, help="recording to write (NAME.rec)")
    y.add_argument("--poses", type=int_range(1, 1000), default=18)
    y.add_argument("--hold-s", type=float_range(0.0, lo_open=True), default=4.0)
    y.add_argument("--move-s", type=float_range(0.0, lo_open=True), default=2.0)
    y.add_argument("--rate", type=float_range(0.0, 100_000.0, lo_open=True), default=1000.0, help="sample rate in Hz")
    y.add_argument("--sensors", type=int_range(1, 4), default=4, help="sensors on the pyramid (1..4, default 4)")
    y.add_argument("--seed", type=int, default=0, help="poses and noise")
    y.add_argument("--unit-seed", type=int, help="the unit's errors (default: --seed); same unit, new session")
    y.add_argument("--accel-noise-ug", type=float, default=300.0, help="accel noise density in ug/sqrt(Hz)")
    y.add_argument("--temp-drift", action="store_true", help="add a warm-up temperature drift of the biases")
    y.set_defaults(func=cmd_synth)

    r = cs.add_parser("report", help="HTML report with plots from a calibration file")
    r.add_argument("calibration")
    r.add_argument("--out", required=True, help="output directory (index.html + PNGs)")
    r.set_defaults(func=cmd_report)

    c = cs.add_parser("capture", help="record a static multi-pose session with live guidance",
                      description="Streams IMU samples from a unit and guides the operator: pose accepted, count, "
                                  "missing orientations, repeated-pose warnings; stops when the session suffices.")
    _add_device_args(c)
    c.add_argument("-o", "--output", required=True, help="recording to write (NAME.rec)")
    c.add_argument("--min-poses", type=int_range(1), default=12)
    c.add_argument("--hold", type=float, default=3.0, help="hold time per pose in s (default 3)")
    c.add_argument("--init", type=float, default=2.0, help="initial still period in s (default 2)")
    c.add_argument("--max-time", type=float, default=900.0, help="give up after this many seconds (default 900)")
    g = c.add_argument_group("scaling (needed over CAN, where the unit cannot send its stream_config)")
    g.add_argument("--accel-lsb", type=float, help="accelerometer counts per m/s^2 (MPU9250 +-16 g: 208.8)")
    g.add_argument("--gyro-lsb", type=float, help="gyroscope counts per rad/s (MPU9250 +-2000 deg/s: 939.7)")
    g.add_argument("--rate", type=float, help="sample rate in Hz")
    g.add_argument("--n-sensors", type=int, default=4, help="sensors in the stream (default 4)")
    s = c.add_argument_group("simulated unit (--board twin --unit SPEC)")
    s.add_argument("--auto-poses", action="store_true",
                   help="the unit follows a fixed pose script (the six faces, the eight corners, a few more; CI) "
                        "instead of an operator who turns it as the guidance says")
    s.add_argument("--session", type=int_range(0), default=None, metavar="N",
                   help="session number (its noise and hand motion); default the next one of the unit (counted "
                        "beside the spec in SPEC stem + .sessions), so every capture is a fresh session")
    c.set_defaults(func=cmd_capture)

    _register_upload_download_verify(cs)


def _register_upload_download_verify(cs) -> None:
    u = cs.add_parser("upload", help="send a calibration file to a unit and read it back",
                      description="Checks the file as the unit will (finite values in range, accel/gyro/mag "
                                  "matrices not singular: Frobenius condition number <= 30, calib_id = CRC-32 of "
                                  "the content, the unit's sensor count and unit id) and refuses before sending; "
                                  "the unit checks again and NACKs with the named code. The save writes the A/B "
                                  "slot not in use; the slot written is reported and read back.")
    u.add_argument("calibration")
    _add_device_args(u)
    u.add_argument("--slot", choices=("auto", "A", "B", "0", "1"), default="auto",
                   help="storage slot to write: auto (default) = the slot A/B saving uses (the one not in use); "
                        "A or B is refused by the unit if it holds the record in use")
    u.add_argument("--no-activate", action="store_true",
                   help="store it in the backup slot without making it the active calibration (the record in use "
                        "stays the newest and is what the unit boots with)")
    u.add_argument("--no-save", action="store_true", help="activate without persisting (RAM only)")
    u.add_argument("--force-unit", action="store_true",
                   help="upload a calibration whose unit id is not the unit's (a deliberate transplant)")
    u.add_argument("--json", help="machine-readable result")
    u.add_argument("--quiet", action="store_true")
    u.set_defaults(func=cmd_upload)

    d = cs.add_parser("download", help="read a unit's calibration blob")
    _add_device_args(d)
    d.add_argument("-o", "--output", required=True, help="FILE.bin (raw blob) or FILE.json (decoded fields)")
    d.add_argument("--slot", type=int, choices=(0, 1, 2), default=2, help="0 = A, 1 = B, 2 = active (default)")
    d.add_argument("--compare", help="calibration file to compare the download with (exit 1 if different)")
    d.add_argument("--json", default=None, metavar="FILE",
                   help="the result (size, SHA-256, calib_id, comparison) as JSON to FILE ('-': stdout)")
    d.set_defaults(func=cmd_download)

    v = cs.add_parser("verify", help="check a fresh session against a calibration: pass or fail",
                      description="Applies the calibration to a fresh static session (poses with turns between "
                                  "them), every figure per sensor with its limit: every recorded sensor has a "
                                  "calibration; accel: calibrated gravity norm per pose (RMS, max); gyro: the "
                                  "calibrated rate in the still poses (bias) and the gravity direction predicted "
                                  "through each turn (residual, best-fit scale factor); the agreement of the "
                                  "sensors' gravity directions in the body frame (mounting rotations). Exit 0 on "
                                  "pass, 1 on fail (the failed checks are named).")
    v.add_argument("calibration")
    v.add_argument("recording")
    v.add_argument("--tol-rms", type=float, default=1.0, help="pass if |a|-g rms <= this many mg (default 1)")
    v.add_argument("--tol-max", type=float, default=3.0, help="and every pose within this many mg (default 3)")
    v.add_argument("--tol-align", type=float, default=1.0,
                   help="and sensors agree on gravity within this many mrad rms (default 1)")
    v.add_argument("--tol-gyro-bias", type=float, default=0.5,
                   help="gyro: calibrated rate in every still pose within this many deg/s (default 0.5)")
    v.add_argument("--tol-gyro-turn", type=float, default=5.0,
                   help="gyro: gravity direction through the turns within this many mrad rms (default 5)")
    v.add_argument("--tol-gyro-scale", type=float, default=0.3,
                   help="gyro: best-fit common scale factor within this many %% of 1 (default 0.3)")
    v.add_argument("--accel-only", action="store_true",
                   help="do not check the gyroscopes (e.g. a session without turns); the report says so")
    v.add_argument("--accel-scale", type=scale_or_unknown)
    v.add_argument("--gyro-scale", type=scale_or_unknown)
    v.add_argument("--json", help="machine-readable result: per-sensor figures with their limits")
    _add_static_args(v)
    v.set_defaults(func=cmd_verify)

    _register_export(cs)


def register_bench(sub) -> None:
    b = sub.add_parser("calibration", help="calibration accuracy vs truth and the Cramer-Rao bound, solve time",
                       description="Synthetic four-sensor sessions at each pose count (MPU9250 noise, 4 s per pose): "
                                   "RMS error of bias, scale, non-orthogonality vs the CRB, mounting-rotation error, "
                                   "gyro and magnetometer errors, solve time; then raw counts of unknown scale at "
                                   "three LSB sizes (scales vs truth, acceptance checks). Exit 1 if a target is "
                                   "missed.")
    b.add_argument("--json", required=True, help="output JSON")
    b.add_argument("--poses", type=int_list(1, 1000), default=[12, 18, 36], help="pose counts (default 12,18,36)")
    b.add_argument("--seeds", type=int_range(1), default=8, help="sessions per pose count (default 8)")
    b.add_argument("--hold-s", type=float, default=4.0, help="hold time per pose (default 4)")
    b.add_argument("--acceptance-study", action="store_true",
                   help="also solve the wider session set the acceptance limits were chosen on (25 four-sensor "
                        "sessions: 200 Hz, warm-up, short holds, five LSB sizes; ~5 min) and report the worst value "
                        "of each check against its limit")
    b.add_argument("--quiet", action="store_true")
    b.set_defaults(func=cmd_bench)
