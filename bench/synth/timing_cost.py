"""What the synth timing and earth models cost the navigation, and what the compensation (reference.timing) wins back:
E_return, 3D and height end error of the reference pipeline on seeded synthetic walks (bench.tune.synthetic_walks:
four gaits, speeds and paths) with each effect on alone and all together, at realistic values.

    .venv/bin/python -m bench.synth.timing_cost [--walks 4] [--json OUT]

Each case is the same walks (same seeds: the same motion, sensor errors and noise) with one model switched on, so a
difference between cases is the effect itself. Compensated cases run the pipeline with the timing_* parameters set
to the modelled (known) values. Progress on stderr; the table on stdout; JSON with every figure.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from common.errors import UserError

OFFSETS = [0.0, 1.5e-4, 3.0e-4, 4.5e-4]      # s: four staggered SPI reads, 150 us apart
DLPF = {"gyro_dlpf_cfg": 3, "accel_dlpf_cfg": 3}   # 41 Hz / 5.9 ms gyro, 44.8 Hz / 4.88 ms accel
CASES = {
    "none": {},
    "earth_rate_lat50": {"latitude_deg": 50.0},
    "dlpf_41_44.8Hz": DLPF,
    "dlpf_184_218Hz": {"gyro_dlpf_cfg": 1, "accel_dlpf_cfg": 1},   # the firmware driver's default (DLPF 1)
    "offsets_0-0.45ms": {"sample_offsets_s": OFFSETS},
    "all": {"latitude_deg": 50.0, **DLPF, "sample_offsets_s": OFFSETS},
}


def compensation(case: dict) -> dict:
    """The timing_* parameters (protocols/params.yaml) that compensate a case's known delays."""
    from bench.synth import timing
    g = timing.GYRO_DLPF[case["gyro_dlpf_cfg"]][1] if case.get("gyro_dlpf_cfg") is not None else 0.0
    a = timing.ACCEL_DLPF[case["accel_dlpf_cfg"]][1] if case.get("accel_dlpf_cfg") is not None else 0.0
    off = case.get("sample_offsets_s") or [0.0] * 4
    return {"timing_align": 1, "timing_gyro_delay_s": g, "timing_accel_delay_s": a,
            **{f"timing_offset{i}_s": float(o) for i, o in enumerate(off)}}


def run(n_walks: int, cases: dict, compensate: bool, progress=None) -> dict:
    from bench.tune import synthetic_walks, walk_figures
    from reference.config import defaults
    base = defaults()
    rows = []
    for name, case in cases.items():
        walks = synthetic_walks(n_walks, **case)
        cfgs = {"causal": base}
        if compensate and case and set(case) != {"latitude_deg"}:
            cfgs["compensated"] = base.replace(**compensation(case))
        for label, cfg in cfgs.items():
            figs = [dict(walk=w.name, **walk_figures(w, cfg)) for w in walks]
            row = {"case": name, "spec": case, "run": label, "walks": figs,
                   **{f"mean_{k}": float(np.mean([f[k] for f in figs]))
                      for k in ("E_return_pct", "end_error_3d_m", "height_error_m")},
                   "mean_abs_height_error_m": float(np.mean([abs(f["height_error_m"]) for f in figs]))}
            rows.append(row)
            if progress:
                progress(f"  {name:18s} {label:11s} E_return {row['mean_E_return_pct']:.3f} %  3D "
                         f"{row['mean_end_error_3d_m']:.3f} m  height {row['mean_height_error_m']:+.3f} m")
    return {"n_walks": n_walks, "offsets_s": OFFSETS, "dlpf": DLPF, "rows": rows,
            "checks": {"all_finite": bool(all(np.isfinite(r["mean_E_return_pct"]) for r in rows))}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.synth.timing_cost", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--walks", type=int, default=4, help="synthetic walks per case (default 4)")
    p.add_argument("--no-compensation", action="store_true", help="causal runs only")
    p.add_argument("--json", metavar="OUT", help="write every figure as JSON")
    a = p.parse_args(argv)
    if a.walks < 1:
        raise UserError(f"--walks: expected >= 1, got {a.walks}")
    out = run(a.walks, CASES, not a.no_compensation, lambda m: print(m, file=sys.stderr, flush=True))
    if a.json:
        from common.files import write_json
        write_json(a.json, out)
    print(f"{'case':18s} {'run':11s} {'E_return %':>10s} {'3D m':>7s} {'height m':>9s}")
    for r in out["rows"]:
        print(f"{r['case']:18s} {r['run']:11s} {r['mean_E_return_pct']:10.3f} {r['mean_end_error_3d_m']:7.3f} "
              f"{r['mean_height_error_m']:+9.3f}")
    if not out["checks"]["all_finite"]:
        print("timing_cost: FAILED check all_finite", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
