"""`pyranav nav` (reference pipeline on a recording) and `pyranav bench nav` (accuracy and speed benchmark).

See pyranav/cli.py for how subcommands are registered and docs/reference.md for the user documentation."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from common.errors import UsageError
from common.files import atomic_write, save_figure


# ------------------------------------------------------------------------------------------------ recording -> nav

def geometry_of(rec):
    """reference.geometry.ArrayGeometry from a recording's meta['geometry']: Recording.geometry()."""
    return rec.geometry()


def run_recording(rec, cfg=None, mode: str | None = None, use_mag: bool = True, sensors=None):
    """Run reference.pipeline on a bench.recording.Recording. sensors: subset of sensor indices to use."""
    from reference.pipeline import run
    si = rec.si()
    geom = geometry_of(rec)
    gyro, acc, mag = si.gyro, si.accel, si.mag
    if sensors is not None:
        sensors = list(sensors)
        geom = geom.subset(sensors)
        gyro, acc = gyro[:, sensors], acc[:, sensors]
        mag = mag[:, sensors] if len(si.mag_t) else mag
    t = si.t - si.t[0]
    has_mag = use_mag and len(si.mag_t) > 0
    return run(t, gyro, acc, mag if has_mag else None, geom, cfg, rate=float(rec.meta["rate_hz"]), mode=mode,
               mag_t=(si.mag_t - si.t[0]) if has_mag else None)


def metrics_of(rec, res, closed_loop: bool | None = None):
    """WalkMetrics for a result: the truth end (or the start for closed loops) and the truth/given path length."""
    from reference.metrics import path_length, walk_metrics
    closed = rec.meta.get("closed_loop", False) if closed_loop is None else closed_loop
    L_given = rec.meta.get("path_length_m")
    if rec.truth is not None:
        p0 = rec.truth.p[0]
        true_end = rec.truth.p[-1] - p0
        L, src = path_length(rec.truth.p, (rec.truth.t_us - rec.truth.t_us[0]) * 1e-6), "truth"
    elif closed:
        true_end, L, src = np.zeros(3), L_given, "given"
    else:
        return None
    if closed and rec.truth is None:
        true_end = np.zeros(3)
    p = res.p.copy()
    if rec.truth is not None:
        p = _to_truth_frame(rec, res)
        p = p - rec.truth.p[0]
    return walk_metrics(p, true_end, L, src if L is not None else "solution", res.t)


def _to_truth_frame(rec, res):
    """The solution in the truth's frame: both are ENU, the solution's origin is its position at the end of the
    alignment. It is placed at the truth position and heading at that instant (heading is unobservable without a
    magnetometer, and an initial heading offset is not navigation error)."""
    from reference.ins import quat_to_rot, rot_to_euler
    tt = (rec.truth.t_us - rec.t_us[0]) * 1e-6
    k = min(res.n_align, len(res.t) - 1)
    j = int(np.clip(np.searchsorted(tt, res.t[k]), 0, len(tt) - 1))
    yaw_t = rot_to_euler(quat_to_rot(rec.truth.q[j]))[2]
    yaw_s = rot_to_euler(quat_to_rot(res.q[k]))[2]
    d = yaw_t - yaw_s
    c, s_ = np.cos(d), np.sin(d)
    p = res.p - res.p[k]
    rot = np.c_[c * p[:, 0] - s_ * p[:, 1], s_ * p[:, 0] + c * p[:, 1], p[:, 2]]
    off = np.array([np.interp(res.t[k], tt, rec.truth.p[:, i]) for i in range(3)])
    return rot + off


# ------------------------------------------------------------------------------------------------------ CLI: nav

def _atomic_write_text(path: Path, text: str) -> None:
    atomic_write(path, text)

def _parse_sets(sets):
    from reference.config import defaults
    kw = {}
    known = defaults().as_dict()
    for s in sets or []:
        if "=" not in s:
            raise UsageError(f"--set expects NAME=VALUE, got {s!r}")
        k, v = s.split("=", 1)
        if k not in known:
            raise UsageError(f"--set: unknown parameter {k!r}; known: {', '.join(sorted(known))}")
        try:
            kw[k] = type(known[k])(float(v)) if isinstance(known[k], int) else float(v)
        except ValueError:
            raise UsageError(f"--set {k}: expected a number, got {v!r}") from None
    try:
        return defaults().replace(**kw)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _cmd_nav(args) -> int:
    from bench.recording import RecordingError, load
    path = Path(args.recording)
    if not path.exists():
        raise UsageError(f"{path}: no such file or directory")
    try:
        rec = load(path, args.format)
    except RecordingError as exc:
        raise UsageError(str(exc)) from None
    cfg = _parse_sets(args.set)
    if args.trajectory:
        from bench.exporters import trajectory as traj_export
        traj_export.check_request(args.trajectory, args.origin)
    n = rec.n_samples
    progress = None
    if n > 200_000 and not args.quiet:
        from tqdm import tqdm
        progress = tqdm(total=3, desc="nav", unit="step", file=sys.stderr)
    t0 = time.perf_counter()
    sensors = [int(s) for s in args.sensors.split(",")] if args.sensors else None
    if progress:
        progress.set_description("nav: running pipeline")
    res = run_recording(rec, cfg, args.mode, use_mag=not args.no_mag, sensors=sensors)
    elapsed = time.perf_counter() - t0
    if progress:
        progress.update(1)
    closed = True if args.closed_loop else None
    wm = metrics_of(rec, res, closed)
    out = {
        "recording": str(path), "format": args.format or "auto", "n_samples": n, "n_sensors": rec.n_sensors,
        "rate_hz": rec.meta["rate_hz"], "mode": args.mode or ("paper" if cfg.measurement_mode else "triad"),
        "config": cfg.as_dict(), "elapsed_s": elapsed, "samples_per_s": n / elapsed,
        "n_align": res.n_align, "stance_fraction": float(res.stance.mean()),
        "end_position_m": res.p[-1].tolist(),
        "metrics": wm.as_dict() if wm else None,
        "metrics_note": (None if wm is None else
                         "L is the solution's own path length (no truth or given length)" if wm.L_source == "solution"
                         else f"L from the {wm.L_source} path length"),
    }
    err_along = None
    if rec.truth is not None:
        from reference.metrics import error_along_path
        tt = (rec.truth.t_us - rec.t_us[0]) * 1e-6
        err_along = error_along_path(res.t, _to_truth_frame(rec, res), tt, rec.truth.p)
        out["error_along_path_max_m"] = float(np.max(err_along))
        out["error_along_path_final_m"] = float(err_along[-1])
    if args.json:
        traj = {"t": res.t.tolist(), "p": np.round(res.p, 5).tolist(), "q": np.round(res.q, 7).tolist(),
                "stance": res.stance.astype(int).tolist()}
        out_json = dict(out, trajectory=traj)
        _atomic_write_text(Path(args.json), json.dumps(out_json) + "\n")
    if progress:
        progress.set_description("nav: plotting")
        progress.update(1)
    if args.plot:
        _plots(Path(args.plot), rec, res, err_along)
    if progress:
        progress.update(1)
        progress.close()
    if args.trajectory:   # the solution's own frame, on the source's clock (a ROS import: its stamps)
        traj_export.write(args.trajectory, res.t + rec.t_us[0] * 1e-6 + traj_export.time_origin_s(rec.meta), res.p,
                          res.q, res.stance, origin=args.origin, heading_deg=args.heading, name=path.name)
    if not args.quiet:
        m = out["metrics"]
        print(f"{path.name}: {n} samples, {rec.n_sensors} sensor(s), pipeline {elapsed:.2f} s wall time "
              f"(incl. conversion and JIT cache load; `pyranav bench nav` measures speed)")
        print(f"  stance {out['stance_fraction'] * 100:.1f} %, end position {np.round(res.p[-1], 3).tolist()} m")
        if m:
            print(f"  return error {m['return_error_m']:.3f} m, L = {m['L_m']:.2f} m ({out['metrics_note']}), "
                  f"E_return {m['E_return_pct']:.3f} %" + (f", e_dist {m['e_dist_pct']:.3f} %" if m['e_dist_pct'] is not None else ""))
        else:
            print("  no truth and not a closed loop: no accuracy metrics (use --closed-loop for a closed path)")
    return 0


def _plots(outdir: Path, rec, res, err_along) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    outdir.mkdir(parents=True, exist_ok=True)

    def save(fig, name):
        save_figure(fig, outdir / name, dpi=110)
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 7))
    sol = _to_truth_frame(rec, res) if rec.truth is not None else res.p
    ax.plot(sol[:, 0], sol[:, 1], lw=0.8, label="reference pipeline")
    if rec.truth is not None:
        ax.plot(rec.truth.p[:, 0], rec.truth.p[:, 1], "k--", lw=0.8, label="truth")
    ax.plot(sol[0, 0], sol[0, 1], "go", label="start")
    ax.plot(sol[-1, 0], sol[-1, 1], "rx", label="end")
    ax.set_xlabel("East (m)")
    ax.set_ylabel("North (m)")
    ax.axis("equal")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title("Top view (ENU)")
    save(fig, "top_view.png")

    fig, ax = plt.subplots(figsize=(9, 4))
    if err_along is not None:
        ax.plot(res.t, err_along, lw=0.8)
        ax.set_ylabel("horizontal error vs truth (m)")
    else:
        d = np.hypot(res.p[:, 0] - res.p[0, 0], res.p[:, 1] - res.p[0, 1])
        ax.plot(res.t, d, lw=0.8)
        ax.set_ylabel("distance from start (m) [no truth]")
    ax.set_xlabel("time (s)")
    ax.grid(True, alpha=0.3)
    ax.set_title("Error along the path")
    save(fig, "error_along_path.png")

    fig, ax = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    ax[0].semilogy(res.t, np.where(np.isfinite(res.det_T), res.det_T, np.nan), lw=0.5)
    ax[0].plot(res.t, res.det_gamma, "r", lw=0.6, label="threshold")
    ax[0].set_ylabel("detector T")
    ax[0].legend(loc="upper right")
    ax[1].fill_between(res.t, 0, res.stance.astype(float), step="mid", alpha=0.6, label="stance (detected)")
    if rec.truth is not None:
        tt = (rec.truth.t_us - rec.t_us[0]) * 1e-6
        ax[1].plot(tt, rec.truth.stance.astype(float) * 0.5, "k", lw=0.6, label="stance (truth) x0.5")
    ax[1].set_xlabel("time (s)")
    ax[1].legend(loc="upper right")
    save(fig, "stance_timeline.png")


# ---------------------------------------------------------------------------------------------- CLI: bench nav

def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


OPENSHOE_LIKE = dict(ekf_bias_states=0, ekf_zupt_yaw_lock=0, ekf_aru=0, init_gyro_bias=0, init_row_offsets=0,
                     ekf_sigma_acc=0.0316, ekf_sigma_gyro=5.5e-4)  # OpenShoe's 9-state filter in this pipeline
SENSITIVITY = ("ekf_sigma_gyro", "ekf_sigma_acc", "ekf_init_sigma_gyro_bias", "ekf_sigma_zupt", "detector_gamma")


def _openshoe_E(recs, cfg) -> list[float]:
    return [metrics_of(rec, run_recording(rec, cfg), True).E_return_pct for rec in recs]


def bench_openshoe(cfg=None, progress=_progress, sensitivity: bool = True) -> dict:
    from bench.datasets import openshoe_walks
    from bench.recording import load
    from reference.config import defaults
    cfg = cfg or defaults()
    walks = openshoe_walks()
    recs = [load(w) for w in walks]
    rows = []
    for w, rec in zip(walks, recs):
        res = run_recording(rec, cfg)
        m = metrics_of(rec, res, True)
        rows.append({"walk": w.name, "E_return_pct": m.E_return_pct, "return_error_m": m.return_error_m,
                     "L_m": m.L_m, "L_source": m.L_source})
        progress(f"  openshoe {w.name}: E_return {m.E_return_pct:.3f} % ({m.return_error_m:.3f} m of {m.L_m:.1f} m)")
    E = [r["E_return_pct"] for r in rows]
    out = {"walks": rows, "mean_E_return_pct": float(np.mean(E)), "max_E_return_pct": float(np.max(E)),
           "note": "closed loops: true end = start; L = the solution's own path length (no true length known)",
           "targets": {"mean_le": 0.22, "each_le": 0.35},
           "pass": bool(np.mean(E) <= 0.22 and np.max(E) <= 0.35)}
    if sensitivity:
        base = _openshoe_E(recs, cfg.replace(**OPENSHOE_LIKE))
        out["openshoe_like_9state"] = {"config": OPENSHOE_LIKE, "E_return_pct": base, "mean": float(np.mean(base))}
        progress(f"  OpenShoe-like 9-state filter in this pipeline: mean {np.mean(base):.3f} %")
        sens = []
        for name in SENSITIVITY:
            for f in (0.5, 2.0):
                v = getattr(cfg, name) * f
                Ei = _openshoe_E(recs, cfg.replace(**{name: v}))
                sens.append({"param": name, "factor": f, "value": v, "E_return_pct": Ei, "mean": float(np.mean(Ei)),
                             "max": float(np.max(Ei))})
                progress(f"  sensitivity {name} x{f}: mean {np.mean(Ei):.3f} %, max {np.max(Ei):.3f} %")
        out["sensitivity"] = sens
    return out


def bench_table1(seeds: int = 30, path: str = "loop170", cfg=None, progress=_progress, errors: str = "datasheet") -> dict:
    """The paper's Table 1 on synthetic walks: single orthogonal IMU vs array paper/triad, without/with mag."""
    from bench.synth import walk
    from reference.metrics import e_dist, e_return
    from reference.config import defaults
    cfg = cfg or defaults()
    systems = {"single": dict(mode="single"), "array_paper": dict(mode="array"), "array_triad": dict(mode="array")}
    per = {f"{s}{'_mag' if mg else ''}": [] for s in systems for mg in (False, True)}
    for seed in range(seeds):
        recs = {"single": walk(path=path, mode="single", seed=seed, errors=errors),
                "array": walk(path=path, mode="array", seed=seed, errors=errors)}
        for sname, spec in systems.items():
            rec = recs[spec["mode"]]
            mode = "paper" if sname == "array_paper" else "triad"
            for mg in (False, True):
                c = cfg.replace(mag_enable=1 if mg else 0, init_use_mag=1 if mg else 0)
                res = run_recording(rec, c, mode, use_mag=mg)
                m = metrics_of(rec, res)
                per[f"{sname}{'_mag' if mg else ''}"].append(
                    {"seed": seed, "return_error_m": m.return_error_m, "L_m": m.L_m, "L_meas_m": m.L_meas_m})
        progress(f"  table1 seed {seed}: " + ", ".join(
            f"{k} {v[-1]['return_error_m'] / v[-1]['L_m'] * 100:.2f}%" for k, v in per.items()))
    table = {}
    for k, rows in per.items():
        r = np.array([x["return_error_m"] for x in rows])
        L = np.array([x["L_m"] for x in rows])
        Lm = np.array([x["L_meas_m"] for x in rows])
        table[k] = {"E_return_pct": e_return(r, L), "e_dist_pct": e_dist(L, Lm), "n": len(rows), "runs": rows}
    ratio = table["array_triad"]["E_return_pct"] / table["single"]["E_return_pct"]
    return {"path": path, "seeds": seeds, "errors": errors, "table": table, "triad_over_single": ratio,
            "paper_over_single": table["array_paper"]["E_return_pct"] / table["single"]["E_return_pct"],
            "target": {"triad_over_single_le": 0.6}, "pass": bool(ratio <= 0.6)}


def bench_speed(n_samples: int = 200_000, cfg=None) -> dict:
    """Whole pipeline (fusion + INS + detector + EKF) on a four-sensor triad-mode stream, one core."""
    from bench.synth import walk
    from reference.pipeline import run
    rec = walk(path="loop170", mode="array", seed=0)
    si = rec.si()
    t = si.t - si.t[0]
    k = min(n_samples, len(t))
    geom = geometry_of(rec)
    run(t[:2000], si.gyro[:2000], si.accel[:2000], None, geom, cfg, rate=rec.meta["rate_hz"])  # compile/warm-up
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        run(t[:k], si.gyro[:k], si.accel[:k], None, geom, cfg, rate=rec.meta["rate_hz"], mode="triad")
        best = min(best, time.perf_counter() - t0)
    return {"n_samples": k, "n_sensors": 4, "mode": "triad", "seconds": best, "samples_per_s": k / best,
            "target_samples_per_s": 20000, "pass": bool(k / best >= 20000)}


def _cmd_bench_nav(args) -> int:
    from reference.config import defaults
    cfg = _parse_sets(args.set) if args.set else defaults()
    out = {"config": cfg.as_dict()}
    t0 = time.time()
    if not args.skip_speed:
        _progress("bench nav: speed ...")
        out["speed"] = bench_speed(cfg=cfg)
        _progress(f"  {out['speed']['samples_per_s']:,.0f} four-sensor samples/s")
    if not args.skip_openshoe:
        _progress("bench nav: OpenShoe walks ...")
        try:
            out["openshoe"] = bench_openshoe(cfg)
        except FileNotFoundError as exc:
            out["openshoe"] = {"error": str(exc)}
            _progress(f"  skipped: {exc}")
    if not args.skip_table1:
        _progress(f"bench nav: Table 1 on synthetic {args.path} walks, {args.seeds} seeds, {args.errors} errors ...")
        out["table1"] = bench_table1(args.seeds, args.path, cfg, errors=args.errors)
        t1 = out["table1"]["table"]
        for k, v in t1.items():
            _progress(f"  {k:18s} E_return {v['E_return_pct']:.3f} %  e_dist {v['e_dist_pct']:.3f} %")
        _progress(f"  triad/single = {out['table1']['triad_over_single']:.3f}")
    out["elapsed_s"] = time.time() - t0
    if args.json:
        _atomic_write_text(Path(args.json), json.dumps(out, indent=1) + "\n")
        _progress(f"bench nav: wrote {args.json}")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "nav", help="run the reference navigation pipeline on a recording",
        description="Run the reference pipeline (fusion, INS, stance detector, EKF; reference/SPEC.md) on a recording "
                    "(native NAME.rec, OpenShoe data_inert.txt, x-io CSV or plain CSV) and report the trajectory, "
                    "accuracy metrics (E_return, e_dist; with truth or --closed-loop) and plots.")
    p.add_argument("recording", help="recording path (NAME.rec directory or a supported foreign file)")
    p.add_argument("--format", default=None, help="input format (default: detected): native, openshoe, xio, csv")
    p.add_argument("--closed-loop", action="store_true", help="the walk ends where it started: true end = start")
    p.add_argument("--mode", choices=("triad", "paper"), default=None,
                   help="array measurement mode (default: parameter measurement_mode)")
    p.add_argument("--sensors", default=None, help="use only these sensor indices, e.g. 0,1,2")
    p.add_argument("--no-mag", action="store_true", help="ignore the magnetometer")
    p.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="override a parameter of protocols/params.yaml (repeatable), e.g. detector_gamma=2e4")
    p.add_argument("--json", metavar="OUT", help="write metrics, config and the trajectory as JSON")
    p.add_argument("--plot", metavar="DIR", help="write top_view.png, error_along_path.png, stance_timeline.png")
    p.add_argument("--quiet", action="store_true", help="no summary / progress output")
    from bench.exporters.trajectory import add_arguments as add_trajectory_arguments
    add_trajectory_arguments(p)
    p.set_defaults(func=_cmd_nav)


def register_bench(sub) -> None:
    p = sub.add_parser(
        "nav", help="navigation accuracy (Table 1, OpenShoe) and speed benchmark",
        description="(a) the paper's Table 1 on synthetic closed loops (single IMU vs array paper/triad mode, "
                    "without/with magnetometer), (b) E_return on the OpenShoe walks, (c) pipeline samples/s.")
    p.add_argument("--json", metavar="FILE", help="write all figures as JSON (atomically)")
    p.add_argument("--seeds", type=int, default=30,
                   help="synthetic walks per system (default 30: the single-IMU E_return scatters 0.1-2.7 %% between "
                        "seeds, so 10 seeds leave the triad/single ratio uncertain by about +-0.1)")
    p.add_argument("--path", default="loop170", help="synthetic path preset (default loop170, the paper's ~170 m loop)")
    p.add_argument("--errors", default="datasheet", choices=("datasheet", "residual", "ideal"),
                   help="sensor error profile of the synthetic walks (default datasheet = uncalibrated MPU9250s; "
                        "residual = after calibration)")
    p.add_argument("--set", action="append", metavar="NAME=VALUE", help="override a parameter (repeatable)")
    p.add_argument("--skip-table1", action="store_true")
    p.add_argument("--skip-openshoe", action="store_true")
    p.add_argument("--skip-speed", action="store_true")
    p.set_defaults(func=_cmd_bench_nav)
