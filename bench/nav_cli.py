"""`pyranav nav` (reference pipeline on a recording) and `pyranav bench nav` (accuracy, speed and memory benchmark).

A thin CLI over bench.navigation (the library: chunked runs, gaps, the one metrics adaptor). See pyranav/cli.py for
how subcommands are registered and docs/reference.md for the user documentation."""

from __future__ import annotations

import json
import resource
import subprocess
import tempfile
import sys
import time
from pathlib import Path

import numpy as np

from common.errors import UsageError
from common.files import atomic_path, is_stdout, write_json

TRAJ_RATE_HZ = 100.0   # default rate of the trajectory file (a 2-hour 1 kHz walk: ~50 MB at every sample, 5 at 100 Hz)


def peak_rss_mb() -> float:
    """This process's peak resident set size (MB; Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ------------------------------------------------------------------------------------------------------ CLI: nav

def parse_sensors(text: str | None) -> list[int] | None:
    """--sensors "0,1,2" -> [0, 1, 2]; non-integers are a UsageError (range and duplicates: reference.geometry)."""
    if text is None:
        return None
    items = [x.strip() for x in text.split(",")]
    out = []
    for x in items:
        try:
            out.append(int(x))
        except ValueError:
            raise UsageError(f"--sensors: expected comma-separated sensor indices such as 0,1,2; got {x!r} in "
                             f"{text!r}") from None
    return out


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


class TrajectoryWriter:
    """The trajectory as Parquet, streamed chunk by chunk (one row group each): every `every`-th sample, every sample
    flagged GAP or RELEVEL, and the last; columns t_s, px py pz (m, ENU, the solution's own frame), vx vy vz, qw qx qy qz, stance, status (ST_*
    bits), det_T. keep=True also keeps the rows in memory (for plots)."""

    COLUMNS = ("t_s", "px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "stance", "status", "det_T")

    def __init__(self, path: Path | None, every: int, n_samples: int, keep: bool = False):
        self.every = max(1, int(every))
        self.n_samples = n_samples
        self.path = path
        self.rows = 0
        self.keep = keep
        self.kept: list[dict] = []
        self._writer = None
        self._k = 0
        self._ctx = None
        self._tmp = None

    def __enter__(self):
        if self.path is not None:
            self._ctx = atomic_path(self.path, suffix=".parquet")
            self._tmp = self._ctx.__enter__()
        return self

    def __exit__(self, *exc):
        if self._writer is not None:
            self._writer.close()
        elif self._tmp is not None and exc[0] is None:
            self._write_table(self._table({c: [] for c in self.COLUMNS}))
            self._writer.close()
        if self._ctx is not None:
            return self._ctx.__exit__(*exc)
        return False

    def _table(self, cols):
        import pyarrow as pa
        f4, f8 = pa.float32(), pa.float64()
        types = {"t_s": f8, "px": f8, "py": f8, "pz": f8, "stance": pa.bool_(), "status": pa.uint8()}
        return pa.table({c: pa.array(np.asarray(cols[c]), type=types.get(c, f4)) for c in self.COLUMNS})

    def _write_table(self, tab):
        import pyarrow.parquet as pq
        if self._writer is None:
            self._writer = pq.ParquetWriter(self._tmp, tab.schema, compression="zstd")
        self._writer.write_table(tab)

    def write(self, part) -> None:
        from reference.pipeline import ST_GAP, ST_RELEVEL
        K = len(part.t)
        k = np.arange(self._k, self._k + K)
        flagged = (part.status & (ST_GAP | ST_RELEVEL)) != 0       # every gap and re-levelling is in the file
        sel = np.flatnonzero((k % self.every == 0) | (k == self.n_samples - 1) | flagged)
        self._k += K
        if not sel.size:
            return
        cols = {"t_s": part.t[sel], "stance": part.stance[sel], "status": part.status[sel].astype(np.uint8),
                "det_T": part.det_T[sel]}
        for i, a in enumerate("xyz"):
            cols[f"p{a}"] = part.p[sel, i]
            cols[f"v{a}"] = part.v[sel, i]
        for i, a in enumerate("wxyz"):
            cols[f"q{a}"] = part.q[sel, i]
        self.rows += sel.size
        if self.keep:
            self.kept.append({"t": part.t[sel], "p": part.p[sel], "v": part.v[sel], "q": part.q[sel],
                              "stance": part.stance[sel],
                              "det_T": part.det_T[sel], "det_gamma": part.det_gamma[sel], "fault": part.fault[sel]})
        if self._tmp is not None:
            self._write_table(self._table(cols))

    def kept_arrays(self) -> dict:
        if not self.kept:
            return {}
        return {k: np.concatenate([d[k] for d in self.kept]) for k in self.kept[0]}


def _cmd_nav(args) -> int:
    from bench.navigation import (CHUNK, check_gaps, navigate, open_source, run_metrics, scan_gaps)
    from reference.gaps import gap_summary
    path = Path(args.recording)
    if not path.exists():
        raise UsageError(f"{path}: no such file or directory")
    if args.plot and Path(args.plot).exists() and not Path(args.plot).is_dir():
        raise UsageError(f"--plot {args.plot}: exists and is not a directory (plots go into a folder)")
    if args.max_gap is not None and not args.max_gap > 0:
        raise UsageError(f"--max-gap: expected a positive number of seconds, got {args.max_gap}")
    if args.trajectory_rate < 0:
        raise UsageError(f"--trajectory-rate: expected >= 0 Hz (0 = every sample), got {args.trajectory_rate}")
    sensors = parse_sensors(args.sensors)
    cfg = _parse_sets(args.set)
    t0 = time.perf_counter()
    src = open_source(path, args.format)
    n = src.n_samples
    gaps = scan_gaps(src, cfg.gap_max_periods)
    max_gap = args.max_gap if args.max_gap is not None else 1.0
    if not args.allow_gaps:
        check_gaps(gaps, max_gap, str(path))
    # The trajectory: streamed to Parquet in bounded memory (every column), or, for the export formats (TUM, CSV,
    # GeoJSON/GPX/KML, Parquet with geographic columns), kept at --trajectory-rate and written at the end.
    traj_path, export_path = None, None
    if args.trajectory:
        from bench.exporters import trajectory as traj_export
        if traj_export.check_request(args.trajectory, args.origin) == "parquet" and args.origin is None:
            traj_path = Path(args.trajectory)
        else:
            export_path = Path(args.trajectory)
    elif args.json and not is_stdout(args.json):
        traj_path = Path(args.json).with_suffix(".trajectory.parquet")
    rate = src.rate
    every = 1 if args.trajectory_rate == 0 else max(1, int(round(rate / args.trajectory_rate)))
    bar = None
    if n > 200_000 and not args.quiet:
        from tqdm import tqdm
        bar = tqdm(total=n, desc="nav", unit="sample", unit_scale=True, file=sys.stderr)

    def progress(done: int, total: int) -> None:
        if bar is not None:
            bar.update(done - bar.n)
    with TrajectoryWriter(traj_path, every, n, keep=bool(args.plot or export_path)) as traj:
        run = navigate(src, cfg, args.mode, use_mag=not args.no_mag, sensors=sensors, chunk=CHUNK, sink=traj.write,
                       progress=progress, gaps=gaps)
    if bar is not None:
        bar.close()
    elapsed = time.perf_counter() - t0
    closed = True if args.closed_loop else None
    tm = run_metrics(src, run, closed)
    wm = tm.metrics
    gsum = dict(gap_summary(gaps), max_periods=cfg.gap_max_periods, limit_s=max_gap, allowed=bool(args.allow_gaps),
                flagged_samples=run.n_gap_flags, relevelled=run.n_relevel)
    out = {
        "recording": str(path), "format": args.format or "auto", "n_samples": n, "n_sensors": src.n_sensors,
        "sensors": run.sensors, "rate_hz": rate, "mode": run.mode,
        "config": run.cfg.as_dict(), "elapsed_s": elapsed, "samples_per_s": n / elapsed if elapsed > 0 else None,
        "n_align": run.n_align, "aligned": run.aligned, "stance_fraction": run.stance_fraction,
        "end_position_m": run.end_position.tolist(),
        "metrics": wm.as_dict() if wm else None,
        "metrics_note": (None if wm is None else
                         "L is the solution's own path length (no truth or given length)" if wm.L_source == "solution"
                         else f"L from the {wm.L_source} path length"),
        "gaps": gsum,
        "trajectory": {"file": str(traj_path) if traj_path else None, "rows": traj.rows,
                       "every_n_samples": every, "rate_hz": rate / every, "columns": list(TrajectoryWriter.COLUMNS),
                       "frame": "the solution's own (origin and heading at the end of the alignment)"},
    }
    if tm.error_at_points_m is not None and tm.error_at_points_m.size:
        out["error_along_path_max_m"] = float(np.max(tm.error_at_points_m))
        out["error_along_path_final_m"] = float(tm.error_at_points_m[-1])
        out["error_along_path_note"] = "horizontal error vs truth at the path points (stance ends, SPEC 9)"
    if args.smooth:
        out["smoothed"] = smoothed_figures(path, args.format, cfg, args.mode, not args.no_mag, sensors, closed)
        out["causal_error_along_path_mean_m"] = (float(np.mean(tm.error_at_points_m))
                                                 if tm.error_at_points_m is not None and tm.error_at_points_m.size
                                                 else None)
    if args.plot:
        _plots(Path(args.plot), src, traj.kept_arrays(), tm, path.name)
    if export_path is not None:   # the solution's own frame, on the source's clock (a ROS import: its stamps)
        kept = traj.kept_arrays()
        t_src = src.t0_us * 1e-6 + traj_export.time_origin_s(src.meta)
        out["trajectory"].update(file=str(export_path), rows=int(len(kept.get("t", ()))), columns=None,
                                 **traj_export.write(export_path, kept["t"] + t_src, kept["p"], kept["q"],
                                                     kept["stance"], origin=args.origin, heading_deg=args.heading,
                                                     name=path.name))
    out["peak_rss_mb"] = peak_rss_mb()
    if args.json:
        write_json(args.json, out)
    if not args.quiet:
        _print_summary(path, out, wm, gsum, run, to_stderr=is_stdout(args.json))
    return 0


SMOOTH_MAX_SAMPLES = 150_000   # the smoother's forward record is 3.8 kB per sample: ~570 MB at this length


def smoothed_figures(path, fmt, cfg, mode, use_mag, sensors, closed) -> dict:
    """nav --smooth: the whole recording in memory with the forward record, the RTS pass (reference.smoother), and
    the same metrics as the causal run (stance-to-stance path points, the truth's frame)."""
    from bench.navigation import run_recording, track_metrics_of
    from bench.recording import load
    from reference.smoother import as_result, smooth
    rec = load(path, fmt)
    if rec.n_samples > SMOOTH_MAX_SAMPLES:
        raise UsageError(f"--smooth: {path} has {rec.n_samples} samples; the smoother keeps 3.8 kB per sample in "
                         f"memory and accepts at most {SMOOTH_MAX_SAMPLES} (cut the recording or drop --smooth)")
    t0 = time.perf_counter()
    res = run_recording(rec, cfg, mode, use_mag, sensors, record=True)
    sm = smooth(res)
    tm = track_metrics_of(rec, as_result(res, sm), closed)
    e = tm.error_at_points_m
    return {"metrics": tm.metrics.as_dict() if tm.metrics else None, "n_smoothed_samples": sm.n_smoothed,
            "elapsed_s": time.perf_counter() - t0,
            "error_along_path_mean_m": float(np.mean(e)) if e is not None and e.size else None,
            "error_along_path_max_m": float(np.max(e)) if e is not None and e.size else None,
            "note": "RTS smoother over the causal filter's record (SPEC 10); its last sample is the filter's, so "
                    "the end errors differ only through the placement and the path length"}


def _print_summary(path, out, wm, gsum, run, to_stderr: bool) -> None:
    def pr(*a):
        print(*a, file=sys.stderr if to_stderr else sys.stdout)
    pr(f"{path.name}: {out['n_samples']} samples, {out['n_sensors']} sensor(s), {out['elapsed_s']:.2f} s wall time "
       f"(incl. reading, conversion and JIT cache load; `pyranav bench nav` measures speed), "
       f"peak RSS {out['peak_rss_mb']:.0f} MB")
    pr(f"  stance {out['stance_fraction'] * 100:.1f} %, end position {np.round(run.end_position, 3).tolist()} m")
    if not run.aligned:
        pr("  the record ended during the still-start alignment: nothing was navigated (the foot never moved)")
    if gsum["count"]:
        pr(f"  GAPS: {gsum['count']} (total {gsum['total_s']:.3f} s, longest {gsum['longest_s']:.3f} s): the state "
           "was held across them (not integrated); the path walked during a gap is missing from the result")
    if wm:
        ed = f", e_dist {wm.e_dist_pct:.3f} %" if wm.e_dist_pct is not None else ""
        er = f"E_return {wm.E_return_pct:.3f} %" if wm.E_return_pct is not None else "E_return undefined (L = 0)"
        pr(f"  return error {wm.return_error_m:.3f} m (3D {wm.end_error_3d_m:.3f} m, height {wm.height_error_m:+.3f} "
           f"m), L = {wm.L_m:.2f} m ({out['metrics_note']}), {er}{ed}")
    else:
        pr("  no truth and not a closed loop: no accuracy metrics (use --closed-loop for a closed path)")
    sm = out.get("smoothed")
    if sm and sm["metrics"]:
        m = sm["metrics"]
        ea = "" if sm["error_along_path_mean_m"] is None else (
            f"; error along the path mean {sm['error_along_path_mean_m']:.3f} m (causal "
            f"{out['causal_error_along_path_mean_m']:.3f} m)")
        er = "undefined" if m["E_return_pct"] is None else f"{m['E_return_pct']:.3f} %"
        pr(f"  smoothed: return error {m['return_error_m']:.3f} m (3D {m['end_error_3d_m']:.3f} m, height "
           f"{m['height_error_m']:+.3f} m), E_return {er}{ea}")


def _plots(outdir: Path, src, kept: dict, tm, title: str) -> None:
    """nav --plot: bench.plots' navigation figures (PNGs + a self-contained zoomable index.html) from the kept
    trajectory rows (the trajectory file's decimation), drawn in the truth's frame; the error along the path at the
    stance points (SPEC 9)."""
    from types import SimpleNamespace
    from bench.plots import write_nav_plots
    truth, t_us = None, np.array([src.t0_us], np.int64)
    if src.has_truth:
        tb = list(src.truth_batches(1 << 20))
        tu = np.concatenate([b[0] for b in tb]).astype(np.int64)
        tp = np.vstack([b[1] for b in tb]) - tb[0][1][0]        # the metrics' frame: truth start at the origin
        tv = np.gradient(tp, tu * 1e-6, axis=0) if len(tu) > 1 else np.zeros_like(tp)
        truth = SimpleNamespace(t_us=tu, p=tp, v=tv, stance=np.concatenate([b[3] for b in tb]), fault_mask=None)
        t_us = np.array([src.t0_us, tu[-1]], np.int64)
    rec = SimpleNamespace(meta=src.meta, n_sensors=src.n_sensors, truth=truth, t_us=t_us)
    if not kept:
        kept = {"t": tm.points_t, "p": tm.points_p, "v": np.zeros_like(tm.points_p),
                "stance": np.ones(len(tm.points_t), bool), "fault": np.zeros(len(tm.points_t), np.int32)}
        aligned = tm.points_p
    else:
        aligned = tm.to_frame(kept["p"])
    res = SimpleNamespace(**kept)
    write_nav_plots(outdir, rec, res, tm.error_at_points_m, aligned, title, err_t=tm.points_t)


# ---------------------------------------------------------------------------------------------- CLI: bench nav

def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


OPENSHOE_LIKE = dict(ekf_bias_states=0, ekf_zupt_yaw_lock=0, ekf_aru=0, init_gyro_bias=0, init_row_offsets=0,
                     ekf_sigma_acc=0.0316, ekf_sigma_gyro=5.5e-4)  # OpenShoe's 9-state filter in this pipeline
SENSITIVITY = ("ekf_sigma_gyro", "ekf_sigma_acc", "ekf_init_sigma_gyro_bias", "ekf_sigma_zupt", "detector_gamma")


def _openshoe_E(recs, cfg) -> list[float]:
    from bench.navigation import metrics_of, run_recording
    return [metrics_of(rec, run_recording(rec, cfg), True).E_return_pct for rec in recs]


def bench_openshoe(cfg=None, progress=_progress, sensitivity: bool = True, smoother: bool = True,
                   lowo: bool = True, n_synth: int = 2, evidence: bool = True) -> dict:
    from bench.datasets import openshoe_walks
    from bench.navigation import metrics_of, run_recording
    from bench.recording import load
    from reference.config import defaults
    cfg = cfg or defaults()
    from bench.tune import shared_walks
    walks = openshoe_walks()
    recs = [load(w) for w in walks]
    shared = shared_walks(recs)     # the same recordings for LOWO and the evidence: loaded once
    rows = []
    for w, rec in zip(walks, recs):
        res = run_recording(rec, cfg, record=smoother)
        m = metrics_of(rec, res, True)
        rows.append({"walk": w.name, "E_return_pct": m.E_return_pct, "return_error_m": m.return_error_m,
                     "end_error_3d_m": m.end_error_3d_m, "height_error_m": m.height_error_m,
                     "L_m": m.L_m, "L_source": m.L_source, "grid": m.grid})
        progress(f"  openshoe {w.name}: E_return {m.E_return_pct:.3f} % ({m.return_error_m:.3f} m of {m.L_m:.1f} m; "
                 f"3D {m.end_error_3d_m:.3f} m, height {m.height_error_m:+.3f} m)")
        if smoother:
            from reference.smoother import as_result, smooth
            ms = metrics_of(rec, as_result(res, smooth(res)), True)
            rows[-1].update(smoothed_E_return_pct=ms.E_return_pct, smoothed_end_error_3d_m=ms.end_error_3d_m,
                            smoothed_height_error_m=ms.height_error_m)
            progress(f"    smoothed: E_return {ms.E_return_pct:.3f} %, 3D {ms.end_error_3d_m:.3f} m, height "
                     f"{ms.height_error_m:+.3f} m")
    E = [r["E_return_pct"] for r in rows]
    out = {"walks": rows, "mean_E_return_pct": float(np.mean(E)), "max_E_return_pct": float(np.max(E)),
           "mean_end_error_3d_m": float(np.mean([r["end_error_3d_m"] for r in rows])),
           "mean_height_error_m": float(np.mean([r["height_error_m"] for r in rows])),
           "note": "closed loops: true end = start; L = the solution's own path length on its stance-to-stance "
                   "path points (no true length known)",
           "targets": {"mean_le": 0.25, "each_le": 0.40,
                       "note": "the metres of the former 0.22 / 0.35 % with L on the 0.1 s grid (SPEC 9, v7)"},
           "pass": bool(np.mean(E) <= 0.25 and np.max(E) <= 0.40)}
    if smoother:
        out["smoothed_mean_end_error_3d_m"] = float(np.mean([r["smoothed_end_error_3d_m"] for r in rows]))
        out["smoother_note"] = ("RTS smoother (SPEC 10): its last sample is the causal filter's, so the end errors "
                                "can differ only through the placement and L; the 30 % target is not reachable at "
                                "the end point by a smoother")
    if lowo:
        from bench.tune import GRID, lowo_shared
        progress(f"  leave-one-walk-out over the shared walks + {n_synth} synthetic (bench.tune, grid "
                 f"{', '.join(GRID)}) ...")
        tu = lowo_shared(cfg, n_synth=n_synth, shared=shared)
        by = {f["held_out"]: f for f in tu["lowo"]["folds"]}
        for r in rows:
            f = by.get(r["walk"].split(".")[0])
            if f is not None:
                r.update(lowo_E_return_pct=f["held_out_E_return_pct"], lowo_end_error_3d_m=f["held_out_end_error_3d_m"],
                         lowo_height_error_m=f["held_out_height_error_m"], lowo_chosen=f["chosen"])
                progress(f"    LOWO {r['walk']}: held out E_return {f['held_out_E_return_pct']:.3f} %, 3D "
                         f"{f['held_out_end_error_3d_m']:.3f} m, height {f['held_out_height_error_m']:+.3f} m")
        out["lowo"] = {"headline": tu["lowo"]["headline"], "max_held_out_E_return_pct":
                       tu["lowo"]["max_held_out_E_return_pct"], "grid": tu["grid"], "proposal": tu["proposal"],
                       "synthetic_walks": [w["name"] for w in tu["walks"] if not w["shared"]],
                       "targets": {"mean_E_return_le": 0.17, "each_E_return_le": 0.28, "mean_end_error_3d_le": 0.25}}
        h = tu["lowo"]["headline"]
        out["lowo"]["pass"] = bool(h["mean_held_out_E_return_pct"] <= 0.17 and
                                   tu["lowo"]["max_held_out_E_return_pct"] <= 0.28 and
                                   h["mean_held_out_end_error_3d_m"] <= 0.25)
    if evidence:
        from bench.nav_evidence import bias_evidence, height_evidence, mag_evidence
        out["height_evidence"] = height_evidence(shared, cfg, progress)
        progress(f"  finding: {out['height_evidence']['finding']}")
        out["mag_evidence"] = mag_evidence(shared, cfg, progress)
        progress(f"  magnetometer: {out['mag_evidence']['verdict']}")
        out["bias_evidence"] = bias_evidence(shared, cfg, progress)
        progress(f"  accelerometer bias: {out['bias_evidence']['finding']}")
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
    from bench.navigation import metrics_of, run_recording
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
                    {"seed": seed, "return_error_m": m.return_error_m, "end_error_3d_m": m.end_error_3d_m,
                     "height_error_m": m.height_error_m, "L_m": m.L_m, "L_meas_m": m.L_meas_m})
        progress(f"  table1 seed {seed}: " + ", ".join(
            f"{k} {v[-1]['return_error_m'] / v[-1]['L_m'] * 100:.2f}%" for k, v in per.items()))
    table = {}
    for k, rows in per.items():
        r = np.array([x["return_error_m"] for x in rows])
        L = np.array([x["L_m"] for x in rows])
        Lm = np.array([x["L_meas_m"] for x in rows])
        table[k] = {"E_return_pct": e_return(r, L), "e_dist_pct": e_dist(L, Lm),
                    "mean_end_error_3d_m": float(np.mean([x["end_error_3d_m"] for x in rows])),
                    "mean_height_error_m": float(np.mean([x["height_error_m"] for x in rows])),
                    "n": len(rows), "runs": rows}
    ratio = table["array_triad"]["E_return_pct"] / table["single"]["E_return_pct"]
    return {"path": path, "seeds": seeds, "errors": errors, "table": table, "triad_over_single": ratio,
            "paper_over_single": table["array_paper"]["E_return_pct"] / table["single"]["E_return_pct"],
            "target": {"triad_over_single_le": 0.6}, "pass": bool(ratio <= 0.6)}


def bench_speed(n_samples: int = 200_000, cfg=None) -> dict:
    """Whole pipeline (fusion + INS + detector + EKF) on a four-sensor triad-mode stream, one core."""
    from bench.navigation import geometry_of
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


def _phase_times(rec, stance: bool, after_s: float, n: int) -> list[float]:
    """Middles of the first n truth stance (or swing) phases starting after after_s, one every 10 s."""
    tt = (rec.truth.t_us - rec.t_us[0]) * 1e-6
    s = np.asarray(rec.truth.stance, bool) == stance
    d = np.diff(np.r_[0, s.astype(int), 0])
    a, b = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    out = []
    for i, j in zip(a, b):
        if tt[i] > after_s + 10.0 * len(out) and (stance is False or tt[j - 1] - tt[i] > 0.2):
            out.append(float(tt[(i + j - 1) // 2]))
        if len(out) == n:
            break
    return out


def bench_gaps(seed: int = 1, n_each: int = 5, progress=_progress) -> dict:
    """The gap figure (SPEC 8.1) on synthetic loop170 walks with truth: rows deleted (synth fault 'gap') for 0.1 s
    in swing / in stance and 1 s from swing at n_each places, 1 s and 4 s while standing (a pause) and 4 s while
    walking; the error each gap causes (end point vs the same walk without it), held (the pipeline) and integrated
    through with one dt (gap_max_periods at its maximum: the pipeline before SPEC 8.1)."""
    from bench.navigation import run_recording, track_metrics_of
    from bench.synth import walk
    from reference.config import defaults
    from reference.pipeline import ST_GAP, ST_RELEVEL
    base = dict(path="loop170", seed=seed)
    pause = dict(base, gait={"pauses": [[60.0, 8.0]]})
    through = defaults().replace(gap_max_periods=1e6)
    out: dict = {"walk": "loop170", "seed": seed, "cases": {}}
    for name, spec in (("walking", base), ("pause", pause)):
        rec = walk(**spec)
        res = run_recording(rec)
        tm = track_metrics_of(rec, res)
        out[f"no_gap_{name}"] = {"end_m": tm.points_p[-1].tolist(), "metrics": tm.metrics.as_dict()}
        if name == "walking":
            rec_w, end_w = rec, tm.points_p[-1]
        else:
            rec_p, end_p = rec, tm.points_p[-1]
    tt_p = (rec_p.truth.t_us - rec_p.t_us[0]) * 1e-6
    sp = np.asarray(rec_p.truth.stance, int)
    d = np.diff(np.r_[0, sp, 0])
    a, b = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    k = int(np.argmax(b - a))
    mid_p = float((tt_p[a[k]] + tt_p[b[k] - 1]) / 2)           # the middle of the 8 s pause
    sw = _phase_times(rec_w, False, 20.0, n_each)
    sn = _phase_times(rec_w, True, 20.0, n_each)
    cases = {"0.1 s in swing": ("walking", [(m - 0.05, m + 0.05) for m in sw]),
             "0.1 s in stance": ("walking", [(m - 0.05, m + 0.05) for m in sn]),
             "1 s from mid-swing": ("walking", [(m - 0.1, m + 0.9) for m in sw]),
             "4 s walking": ("walking", [(sw[0], sw[0] + 4.0)]),
             "1 s standing": ("pause", [(mid_p - 0.5, mid_p + 0.5)]),
             "4 s standing": ("pause", [(mid_p - 2.0, mid_p + 2.0)])}
    for name, (which, spans) in cases.items():
        spec, rec0, end0 = (base, rec_w, end_w) if which == "walking" else (pause, rec_p, end_p)
        tt0 = (rec0.truth.t_us - rec0.t_us[0]) * 1e-6
        rows = []
        for t0, t1 in spans:
            rec = walk(**spec, faults=[{"kind": "gap", "start_s": t0, "end_s": t1}])
            p = [np.interp([t0, t1], tt0, rec0.truth.p[:, i]) for i in range(2)]
            row = {"start_s": t0, "duration_s": t1 - t0, "truth_moved_m": float(np.hypot(p[0][1] - p[0][0],
                                                                                         p[1][1] - p[1][0]))}
            for lab, cfg in (("held", None), ("integrated_through", through)):
                res = run_recording(rec, cfg)
                tm = track_metrics_of(rec, res)
                e = tm.points_p[-1] - end0
                row[lab] = {"horizontal_m": float(np.hypot(e[0], e[1])), "height_m": float(e[2]),
                            "end_3d_m": float(np.linalg.norm(e)), "E_return_pct": tm.metrics.E_return_pct,
                            "e_dist_pct": tm.metrics.e_dist_pct, "gap_flags": int(np.count_nonzero(res.status & ST_GAP)),
                            "relevel_flags": int(np.count_nonzero(res.status & ST_RELEVEL))}
            rows.append(row)
        summ = {"n": len(rows), "truth_moved_m_mean": float(np.mean([r["truth_moved_m"] for r in rows]))}
        for lab in ("held", "integrated_through"):
            for k in ("horizontal_m", "end_3d_m"):
                v = [r[lab][k] for r in rows]
                summ[f"{lab}_{k}_mean"], summ[f"{lab}_{k}_max"] = float(np.mean(v)), float(np.max(v))
            summ[f"{lab}_abs_height_m_max"] = float(np.max([abs(r[lab]["height_m"]) for r in rows]))
        out["cases"][name] = {"summary": summ, "runs": rows}
        progress(f"  gaps {name:18s}: held {summ['held_horizontal_m_mean']:.3f} m horizontal (max "
                 f"{summ['held_horizontal_m_max']:.3f}), |height| max {summ['held_abs_height_m_max']:.3f} m; "
                 f"integrated through {summ['integrated_through_end_3d_m_mean']:.2f} m 3D; truth moved "
                 f"{summ['truth_moved_m_mean']:.2f} m")
    return out


def _run_cli(argv: list[str], what: str) -> None:
    from common.errors import InternalError
    r = subprocess.run([sys.executable, "-m", "pyranav", *argv], capture_output=True, text=True)
    if r.returncode != 0:
        raise InternalError(f"bench nav: {what} failed (exit {r.returncode}): {r.stderr.strip()[-800:]}")


def _dir_bytes(p: Path) -> int:
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file()) if p.is_dir() else p.stat().st_size


def bench_memory(laps=(1, 10), path: str = "loop170", progress=_progress) -> dict:
    """Peak RSS of `pyranav nav` (each in its own process) on synthetic four-sensor walks of 1 and 10 laps:
    MB per million samples, the growth per sample between the two, and the sizes of the JSON and trajectory."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="pyranav-bench-mem-") as td:
        for n_laps in laps:
            rec = Path(td) / f"{path}_{n_laps}laps.rec"
            progress(f"  memory: synth --path {path} --laps {n_laps}")
            _run_cli(["synth", "--path", path, "--laps", str(n_laps), "--seed", "1", "--out", str(rec), "-q"],
                     f"synth of {n_laps} laps")
            js = Path(td) / f"nav_{n_laps}.json"
            t0 = time.perf_counter()
            _run_cli(["nav", str(rec), "--json", str(js), "--quiet"], f"nav on {n_laps} laps")
            wall = time.perf_counter() - t0
            d = json.loads(js.read_text())
            traj = Path(d["trajectory"]["file"])
            n = int(d["n_samples"])
            rows.append({"laps": n_laps, "n_samples": n, "peak_rss_mb": d["peak_rss_mb"],
                         "peak_rss_mb_per_million_samples": d["peak_rss_mb"] / (n / 1e6),
                         "wall_s": wall, "recording_mb": _dir_bytes(rec) / 1e6, "json_bytes": js.stat().st_size,
                         "trajectory_mb": traj.stat().st_size / 1e6, "trajectory_rows": d["trajectory"]["rows"],
                         "E_return_pct": (d["metrics"] or {}).get("E_return_pct")})
            progress(f"  memory: {n} samples: peak RSS {d['peak_rss_mb']:.0f} MB, trajectory "
                     f"{rows[-1]['trajectory_mb']:.1f} MB, {wall:.1f} s")
    a, b = rows[0], rows[-1]
    growth = (b["peak_rss_mb"] - a["peak_rss_mb"]) * 1e6 / max(1, b["n_samples"] - a["n_samples"])  # bytes/sample
    big = b["n_samples"] >= 1_000_000
    ok = b["peak_rss_mb"] <= 600 and growth <= 100 and b["trajectory_mb"] <= 30
    return {"runs": rows, "peak_rss_mb_per_million_samples": b["peak_rss_mb_per_million_samples"],
            "growth_bytes_per_sample": growth,
            "targets": {"peak_rss_mb_le": 600, "growth_bytes_per_sample_le": 100, "trajectory_mb_le": 30,
                        "at_samples_ge": 1_300_000},
            "pass": bool(ok and big)}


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
            out["openshoe"] = bench_openshoe(cfg, lowo=not args.skip_lowo, evidence=not args.skip_evidence)
        except FileNotFoundError as exc:
            out["openshoe"] = {"error": str(exc)}
            _progress(f"  skipped: {exc}")
    if not args.skip_memory:
        _progress("bench nav: memory (peak RSS of `pyranav nav` on 1 and 10 laps) ...")
        out["memory"] = bench_memory()
        m = out["memory"]
        _progress(f"  {m['peak_rss_mb_per_million_samples']:.0f} MB per million samples at "
                  f"{m['runs'][-1]['n_samples']:,} samples; growth {m['growth_bytes_per_sample']:.0f} B/sample")
    if not args.skip_gaps:
        _progress("bench nav: gaps (synthetic loop170, rows deleted in swing / stance / for seconds) ...")
        out["gaps"] = bench_gaps()
    if not args.skip_table1:
        _progress(f"bench nav: Table 1 on synthetic {args.path} walks, {args.seeds} seeds, {args.errors} errors ...")
        out["table1"] = bench_table1(args.seeds, args.path, cfg, errors=args.errors)
        t1 = out["table1"]["table"]
        for k, v in t1.items():
            _progress(f"  {k:18s} E_return {v['E_return_pct']:.3f} %  e_dist {v['e_dist_pct']:.3f} %")
        _progress(f"  triad/single = {out['table1']['triad_over_single']:.3f}")
    out["elapsed_s"] = time.time() - t0
    out["checks"] = nav_checks(out)
    if args.json:
        write_json(args.json, out)
        _progress(f"bench nav: wrote {args.json}")
    failed = [k for k, v in out["checks"].items() if not v]
    for k in failed:
        _progress(f"bench nav: FAILED {k}")
    return 1 if failed else 0


def nav_checks(out: dict) -> dict[str, bool]:
    """The goals of one bench nav run, by name (only those of the sections that ran)."""
    checks = {}
    o = out.get("openshoe") or {}
    if "pass" in o:
        checks["openshoe_E_return_targets"] = bool(o["pass"])
    if "lowo" in o:
        checks["openshoe_lowo_targets"] = bool(o["lowo"]["pass"])
    if "mag_evidence" in o:
        checks["mag_default_consistent_with_evidence"] = bool(
            o["mag_evidence"]["checks"]["default_consistent_with_evidence"])
    return checks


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
    p.add_argument("--json", metavar="OUT", help="write metrics, config, gaps and run figures as JSON ('-' = stdout); "
                                                 "without --trajectory the trajectory goes beside it to "
                                                 "OUT.trajectory.parquet")
    p.add_argument("--trajectory-rate", type=float, default=TRAJ_RATE_HZ, metavar="HZ",
                   help=f"rows per second in the trajectory file (default {TRAJ_RATE_HZ:g}; 0 = every sample)")
    p.add_argument("--allow-gaps", action="store_true",
                   help="navigate a recording with gaps longer than --max-gap (the state is held across every gap "
                        "and the output flagged GAP; the path walked during a gap is missing)")
    p.add_argument("--max-gap", type=float, default=None, metavar="S",
                   help="longest gap accepted without --allow-gaps (default 1.0 s: about one stride)")
    p.add_argument("--plot", metavar="DIR", help="write top_view.png, error_along_path.png, stance_timeline.png")
    p.add_argument("--smooth", action="store_true",
                   help="also run the offline RTS smoother (reference.smoother) and report its figures beside the "
                        f"causal ones (the recording in memory, at most {SMOOTH_MAX_SAMPLES} samples)")
    p.add_argument("--quiet", action="store_true", help="no summary / progress output")
    from bench.exporters.trajectory import add_arguments as add_trajectory_arguments
    add_trajectory_arguments(p)
    p.set_defaults(func=_cmd_nav)


def register_bench(sub) -> None:
    p = sub.add_parser(
        "nav", help="navigation accuracy (Table 1, OpenShoe), speed and memory benchmark",
        description="(a) the paper's Table 1 on synthetic closed loops (single IMU vs array paper/triad mode, "
                    "without/with magnetometer), (b) E_return on the OpenShoe walks, (c) pipeline samples/s, "
                    "(d) peak RSS of `pyranav nav` per million samples (1- and 10-lap walks).")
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
    p.add_argument("--skip-lowo", action="store_true",
                   help="skip the leave-one-walk-out figures per OpenShoe walk (bench.tune's grid, a few minutes)")
    p.add_argument("--skip-evidence", action="store_true",
                   help="skip the height-cause, magnetometer-aiding and accel-bias evidence on the OpenShoe walks (~1 min)")
    p.add_argument("--skip-speed", action="store_true")
    p.add_argument("--skip-gaps", action="store_true",
                   help="skip the gap figure (loop170 with rows deleted: held vs integrated through, ~3 min)")
    p.add_argument("--skip-memory", action="store_true",
                   help="skip the peak-RSS measurement of `pyranav nav` on 1- and 10-lap walks (~1.3 M samples)")
    p.set_defaults(func=_cmd_bench_nav)
