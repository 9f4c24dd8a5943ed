"""`pyranav tune`: the navigation defaults chosen by leave-one-walk-out (LOWO) cross-validation, not in-sample.

    from bench.tune import Walk, shared_walks, synthetic_walks, evaluate_grid, lowo
    walks = shared_walks() + synthetic_walks(4)             # the four OpenShoe loops + seeded synthetic walks
    table = evaluate_grid(walks, GRID)                      # figure of every grid point on every walk (one run each)
    cv = lowo(table)                                        # per held-out walk: the point the OTHER walks choose

The grid is a small named set of parameters of protocols/params.yaml (ZUPT noise, detector threshold and window,
process noise, the attitude integration order), every combination of their candidate values. Each walk is run once
per grid point; a fold's choice is the grid point with the lowest mean figure over its training walks (all walks but
the held-out one), and the headline is the mean of the held-out figures over the shared (real) walks: an honest
estimate of what the chosen defaults do on a walk nobody tuned on. Library code: errors are UserError subclasses.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from common.errors import UserError

# the named set tuned by default: candidate values around the current defaults (protocols/params.yaml)
GRID = {
    "ekf_sigma_zupt": (0.005, 0.01, 0.02),        # m/s, ZUPT pseudo-measurement noise
    "detector_gamma": (1.5e4, 3.0e4),              # GLRT threshold
    "detector_window": (3, 4),                     # samples
    "ins_order": (0, 1),                           # attitude update: rectangular / trapezoid + coning (SPEC 5)
}
# E_return_3d_pct: the 3D end error over the path length. Chosen on by default because it carries both targets
# (return and height): choosing on the horizontal E_return alone picked points 0.2 m lower at the end (bench nav).
FIGURES = ("E_return_3d_pct", "E_return_pct", "end_error_3d_m")
DEFAULT_FIGURE = "E_return_3d_pct"

# synthetic walks with other gaits, speeds, sensor error draws (the seed) and path shapes
SYNTH_SPECS = (
    dict(path="loop170", length_m=60.0, gait={"speed_mps": 1.3, "cadence_spm": 110.0}),
    dict(path="figure8", length_m=50.0, gait={"speed_mps": 1.0, "cadence_spm": 95.0, "impact_g": 3.0}),
    dict(path="corridor", length_m=50.0, gait={"speed_mps": 1.7, "cadence_spm": 125.0, "impact_g": 5.0}),
    dict(path="loop170", length_m=45.0, gait={"speed_mps": 1.1, "cadence_spm": 100.0, "pitch_toe_off_deg": 45.0,
                                              "clearance_m": 0.14}),
)


@dataclass
class Walk:
    name: str
    rec: object             # bench.recording.Recording (in memory)
    shared: bool            # one of the shared real walks (the headline is over these)
    closed_loop: bool | None


def shared_walks(recs: list | None = None) -> list[Walk]:
    """The OpenShoe closed loops of datasets/openshoe (bench.datasets); recs: those recordings already loaded, in
    openshoe_walks() order (bench nav loads them once for all its sections)."""
    from bench.datasets import logical_name, openshoe_walks
    from bench.recording import load
    paths = openshoe_walks()
    recs = recs if recs is not None else [load(p) for p in paths]
    return [Walk(logical_name(p).replace(".txt", ""), rec, True, True) for p, rec in zip(paths, recs, strict=True)]


def synthetic_walks(n: int, seed0: int = 100, specs=SYNTH_SPECS, **extra) -> list[Walk]:
    """n seeded synthetic walks with truth (bench.synth), cycling through specs; extra: spec keys for all."""
    from bench.synth import walk
    out = []
    for i in range(n):
        spec = dict(specs[i % len(specs)], seed=seed0 + i, **extra)
        rec = walk(**spec)
        out.append(Walk(f"synth_{spec['path']}_s{spec['seed']}", rec, False, None))
    return out


def parse_grid(items: list[str] | None) -> dict:
    """--grid NAME=V1,V2,... (repeatable) -> {name: values}; names and bounds checked against params.yaml."""
    from reference.config import defaults
    if not items:
        return dict(GRID)
    known = defaults().as_dict()
    grid = {}
    for s in items:
        if "=" not in s:
            raise UserError(f"--grid expects NAME=V1,V2,..., got {s!r}")
        k, v = s.split("=", 1)
        if k not in known:
            raise UserError(f"--grid: unknown parameter {k!r}; known: {', '.join(sorted(known))}")
        try:
            vals = tuple(float(x) for x in v.split(",") if x.strip())
        except ValueError:
            raise UserError(f"--grid {k}: expected comma-separated numbers, got {v!r}") from None
        if not vals:
            raise UserError(f"--grid {k}: no values")
        if isinstance(known[k], int):
            vals = tuple(int(x) for x in vals)
        for x in vals:
            try:
                defaults().replace(**{k: x})
            except ValueError as exc:
                raise UserError(f"--grid {k}: {exc}") from None
        grid[k] = vals
    return grid


def grid_points(grid: dict) -> list[dict]:
    names = list(grid)
    return [dict(zip(names, combo)) for combo in itertools.product(*(grid[n] for n in names))]


def walk_figures(w: Walk, cfg) -> dict:
    """E_return, 3D and height end error of one walk under cfg (the metrics of `pyranav nav`)."""
    from bench.navigation import run_recording
    return figures_of(w, run_recording(w.rec, cfg))


def figures_of(w: Walk, res) -> dict:
    """walk_figures of a run already made (res: the NavResult of w.rec)."""
    from bench.navigation import metrics_of
    m = metrics_of(w.rec, res, w.closed_loop)
    return {"E_return_pct": m.E_return_pct, "end_error_3d_m": m.end_error_3d_m, "height_error_m": m.height_error_m,
            "E_return_3d_pct": 100.0 * m.end_error_3d_m / m.L_m if m.L_m else math.nan,
            "return_error_m": m.return_error_m, "L_m": m.L_m}


@dataclass
class Table:
    walks: list[Walk]
    points: list[dict]      # grid points (parameter overrides)
    figs: list[list[dict]]  # figs[point][walk]
    base: dict              # the defaults every point starts from (as_dict)

    def matrix(self, figure: str) -> np.ndarray:
        a = np.array([[f[figure] for f in row] for row in self.figs], float)
        return np.where(np.isfinite(a), a, np.inf)    # a failed figure never wins


def evaluate_grid(walks: list[Walk], grid: dict, cfg=None, progress: Callable[[str], None] | None = None) -> Table:
    from reference.config import defaults
    cfg = cfg or defaults()
    pts = grid_points(grid)
    figs = []
    for i, p in enumerate(pts):
        c = cfg.replace(**p)
        figs.append([walk_figures(w, c) for w in walks])
        if progress:
            E = np.mean([f["E_return_pct"] for f in figs[-1]])
            progress(f"  tune {i + 1}/{len(pts)} {p}: mean E_return {E:.3f} %")
    return Table(walks, pts, figs, cfg.as_dict())


def lowo(table: Table, figure: str = DEFAULT_FIGURE) -> dict:
    """Leave-one-walk-out over the table's walks: per fold the point with the lowest mean training figure, its
    held-out figures; the headline = mean held-out figure over the shared walks (all walks when none is shared)."""
    if figure not in FIGURES:
        raise UserError(f"figure must be one of {FIGURES}, got {figure!r}")
    A = table.matrix(figure)
    n = len(table.walks)
    if n < 2:
        raise UserError(f"leave-one-walk-out needs at least 2 walks, got {n}")
    folds = []
    for j, w in enumerate(table.walks):
        train = [i for i in range(n) if i != j]
        score = A[:, train].mean(axis=1)
        best = int(np.argmin(score))
        folds.append({"held_out": w.name, "shared": w.shared, "chosen": table.points[best],
                      "train_figure": float(score[best]),
                      **{f"held_out_{k}": v for k, v in table.figs[best][j].items()}})
    head = [f for f in folds if f["shared"]] or folds
    insample = int(np.argmin(A.mean(axis=1)))
    keys = tuple(dict.fromkeys(("E_return_pct", "end_error_3d_m", "height_error_m", figure)))
    out = {"figure": figure, "folds": folds,
           "headline": {f"mean_held_out_{k}": float(np.mean([f[f"held_out_{k}"] for f in head])) for k in keys},
           "headline_over": [f["held_out"] for f in head],
           "max_held_out_E_return_pct": float(np.max([f["held_out_E_return_pct"] for f in head])),
           "in_sample_best": {"point": table.points[insample], "mean_figure": float(A[insample].mean())},
           "choice_stable": all(f["chosen"] == folds[0]["chosen"] for f in folds)}
    return out


def defaults_figures(table: Table, walks: list[Walk], cfg=None) -> list[dict]:
    """Each walk under the unchanged defaults (the comparison for the cross-validated choice)."""
    from reference.config import defaults
    cfg = cfg or defaults()
    return [dict(walk=w.name, shared=w.shared, **walk_figures(w, cfg)) for w in walks]


def proposal(cv: dict, base_rows: list[dict], grid: dict) -> dict:
    """The cross-validated choice as proposed defaults: the point chosen by most folds, proposed only if the held-out
    mean over the shared walks is below the defaults' mean (an in-sample figure for the defaults, so a fair bar)."""
    from collections import Counter
    cnt = Counter(tuple(sorted(f["chosen"].items())) for f in cv["folds"])
    point, votes = cnt.most_common(1)[0]
    shared = [r for r in base_rows if r["shared"]] or base_rows
    fig = cv["figure"]
    base_mean = float(np.mean([r[fig] for r in shared]))
    held = cv["headline"][f"mean_held_out_{fig}"]
    return {"point": dict(point), "votes": votes, "folds": len(cv["folds"]), "figure": fig,
            "defaults_mean_E_return_pct": float(np.mean([r["E_return_pct"] for r in shared])),
            "held_out_mean_E_return_pct": cv["headline"]["mean_held_out_E_return_pct"],
            f"defaults_mean_{fig}": base_mean, f"held_out_mean_{fig}": held,
            "better_held_out": bool(held < base_mean),
            "note": "the defaults' figure is in-sample (they were tuned on these walks); the proposal's is held out"}


def run_tune(walks: list[Walk], grid: dict, figure: str = DEFAULT_FIGURE, cfg=None,
             progress: Callable[[str], None] | None = None) -> dict:
    """The whole protocol: grid on every walk, LOWO, the defaults beside it, the proposal. JSON-ready."""
    table = evaluate_grid(walks, grid, cfg, progress)
    cv = lowo(table, figure)
    base = defaults_figures(table, walks, cfg)
    out = {"grid": {k: list(v) for k, v in grid.items()}, "n_points": len(table.points),
           "walks": [{"name": w.name, "shared": w.shared, "n_samples": int(w.rec.n_samples)} for w in walks],
           "lowo": cv, "defaults": base, "proposal": proposal(cv, base, grid),
           "table": [{"point": pt, "figures": row} for pt, row in zip(table.points, table.figs)],
           "checks": {"all_figures_finite": bool(np.all(np.isfinite(table.matrix(figure))))}}
    return out


def lowo_shared(cfg=None, grid=None, n_synth: int = 2, progress=None, shared: list[Walk] | None = None) -> dict:
    """What `bench nav` reports per shared walk: its held-out (LOWO) figures over shared + synthetic walks."""
    walks = (shared if shared is not None else shared_walks()) + synthetic_walks(n_synth)
    res = run_tune(walks, grid or GRID, cfg=cfg, progress=progress)
    return res


def fmt_point(p: dict) -> str:
    return ", ".join(f"{k}={v:g}" for k, v in p.items())


def is_finite(x) -> bool:
    return x is not None and math.isfinite(x)


# ------------------------------------------------------------------------------------------------------ CLI

def _cmd_tune(args) -> int:
    import sys
    from common.files import write_json

    def progress(msg: str) -> None:
        if not args.quiet:
            print(msg, file=sys.stderr, flush=True)
    grid = parse_grid(args.grid)
    if args.synth < 0:
        raise UserError(f"--synth: expected >= 0 synthetic walks, got {args.synth}")
    walks = [] if args.no_shared else shared_walks()
    progress(f"tune: {len(walks)} shared walk(s), generating {args.synth} synthetic walk(s) ...")
    walks += synthetic_walks(args.synth, args.seed)
    if len(walks) < 2:
        raise UserError("tune: leave-one-walk-out needs at least 2 walks (shared and/or --synth N)")
    n = len(grid_points(grid))
    progress(f"tune: {n} grid point(s) x {len(walks)} walk(s) = {n * len(walks)} runs")
    out = run_tune(walks, grid, args.figure, progress=progress)
    if args.json:
        write_json(args.json, out)
    cv = out["lowo"]
    pr = (lambda *a: print(*a, file=sys.stderr)) if (args.json and args.json == "-") else print
    if not args.quiet:
        for f in cv["folds"]:
            pr(f"  held out {f['held_out']:24s} E_return {f['held_out_E_return_pct']:.3f} %  3D "
               f"{f['held_out_end_error_3d_m']:.3f} m  height {f['held_out_height_error_m']:+.3f} m  chosen "
               f"{fmt_point(f['chosen'])}")
        h = cv["headline"]
        pr(f"LOWO headline over {len(cv['headline_over'])} walk(s): mean held-out E_return "
           f"{h['mean_held_out_E_return_pct']:.3f} % (max {cv['max_held_out_E_return_pct']:.3f} %), 3D "
           f"{h['mean_held_out_end_error_3d_m']:.3f} m, height {h['mean_held_out_height_error_m']:+.3f} m")
        pp = out["proposal"]
        pr(f"proposal ({pp['votes']}/{pp['folds']} folds): {fmt_point(pp['point'])}; defaults in-sample "
           f"{pp['defaults_mean_E_return_pct']:.3f} %, held out {pp['held_out_mean_E_return_pct']:.3f} %"
           f"{'' if pp['better_held_out'] else ' (not better: keep the defaults)'}")
    if not out["checks"]["all_figures_finite"]:
        print("tune: FAILED check all_figures_finite (a grid point gave no figure on some walk)", file=sys.stderr)
        return 1
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "tune", help="choose navigation parameters by leave-one-walk-out cross-validation",
        description="Run the reference pipeline on every walk (the shared OpenShoe loops of `pyranav datasets` and "
                    "seeded synthetic walks with other gaits, speeds, sensor error draws and paths) for every point "
                    "of a small parameter grid; per held-out walk choose the point with the best mean figure on the "
                    "OTHER walks and report its figure on the held-out one. The headline is the mean held-out "
                    "figure over the shared walks: what a choice does on a walk it was not tuned on.",
        epilog="default grid: " + "; ".join(f"{k}={','.join(f'{v:g}' for v in vs)}" for k, vs in GRID.items())
               + "\nexample: pyranav tune --synth 4 --json tune.json\n"
                 "         pyranav tune --grid ekf_sigma_zupt=0.005,0.01 --grid ins_order=0,1 --synth 0")
    import argparse
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.add_argument("--grid", action="append", metavar="NAME=V1,V2,...",
                   help="a parameter and its candidate values (repeatable; replaces the default grid)")
    p.add_argument("--synth", type=int, default=2, metavar="N", help="synthetic walks added (default 2)")
    p.add_argument("--seed", type=int, default=100, help="seed of the first synthetic walk (default 100)")
    p.add_argument("--no-shared", action="store_true", help="synthetic walks only (no datasets needed)")
    p.add_argument("--figure", choices=FIGURES, default=DEFAULT_FIGURE,
                   help="the figure chosen on (default E_return_3d_pct: 3D end error / path length, which carries "
                        "the height as well as the horizontal return error)")
    p.add_argument("--json", metavar="OUT", help="write folds, grid, defaults and the proposal as JSON ('-' = stdout)")
    p.add_argument("--quiet", action="store_true", help="no progress or summary")
    p.set_defaults(func=_cmd_tune)
