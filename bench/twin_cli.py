"""`pyranav twin` (run the host twin) and `pyranav bench firmware` (cost and accuracy of the C core).

`pyranav bench firmware --json FILE` writes
    {"host": {"ns_per_sample": {block: ns}, "instructions_per_sample": {block: Ir}, "machine": ...},
     "accuracy": {"loop170_triad": {...}, "loop170_paper": {...}},        (twin vs reference, unless --no-accuracy)
     "qemu": {...}}                                                       (see below)
Exit status 1 when a goal of the QEMU budget fails (navigating mean <= 16,000 M4F instructions per sample, worst
sample <= 24,000: bench.boards.qemu_bench), naming each failed goal on stderr; the JSON is written first.
Blocks: fusion (gyro + accel channels with FDI), ins (strapdown step), detector (GLRT step), ekf_predict,
ekf_update (one ZUPT), pipeline (a whole sample, nav_step, still/moving mix). ns are the best of several runs of
build/bench/bench_blocks on this host; instructions are counted by valgrind --tool=callgrind with collection
toggled on the block's loop only, so they are repeatable.
Extension: a module `bench.boards.qemu_bench` (the STM32 port's) with `measure(progress) -> dict` is called if present and
its result stored under "qemu" (Cortex-M4F instructions per sample under QEMU -icount).
"""

from __future__ import annotations

import importlib
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

from common.errors import UsageError
from common.files import write_json

if TYPE_CHECKING:
    from protocols.spec import GeometryName

REPO = Path(__file__).resolve().parents[1]
BENCH_BIN = REPO / "build" / "bench" / "bench_blocks"
BLOCKS = ("fusion", "ins", "detector", "ekf_predict", "ekf_update", "pipeline")


def _progress(msg: str) -> None:
    print(f"[bench firmware] {msg}", file=sys.stderr, flush=True)


def _build(targets: list[str]) -> None:
    r = subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), *targets], capture_output=True, text=True)
    if r.returncode != 0:
        raise UsageError(f"building {' '.join(targets)} failed:\n{r.stdout[-2000:]}{r.stderr[-2000:]}")


def host_ns(n: int = 20000, reps: int = 5) -> dict[str, float]:
    r = subprocess.run([str(BENCH_BIN), "--n", str(n), "--reps", str(reps)], capture_output=True, text=True,
                       timeout=600)
    if r.returncode != 0:
        raise UsageError(f"{BENCH_BIN} failed: {r.stderr.strip()}")
    return {k: round(v, 1) for k, v in json.loads(r.stdout)["ns_per_call"].items()}


def host_instructions(n: int = 2000, progress=_progress) -> dict[str, float]:
    if shutil.which("valgrind") is None:
        raise UsageError("valgrind not found (apt package valgrind, installed by `make setup`)")
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as td:
        for b in BLOCKS:
            progress(f"callgrind: {b}")
            cg = Path(td) / f"cg.{b}"
            r = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={cg}", "--collect-atstart=no",
                                f"--toggle-collect=bench_run_{b}", str(BENCH_BIN), "--n", str(n), "--reps", "1",
                                "--block", b], capture_output=True, text=True, timeout=900)
            m = re.search(r"Collected : (\d+)", r.stderr)
            if r.returncode != 0 or not m:
                raise UsageError(f"callgrind run of {b} failed: {r.stderr[-1000:]}")
            out[b] = round(int(m.group(1)) / n, 1)
    return out


def accuracy(geometry: GeometryName, path: str = "loop170", seed: int = 1, progress=_progress) -> dict:
    """The twin vs the reference pipeline on a synthetic walk: max position difference over every output sample,
    stance agreement, end points; the replay goes through the real twin over its pty."""
    import numpy as np
    from bench.boards.twin import TwinBoard
    from bench.navigation import run_recording
    from bench.replay import Session, replay
    from bench.synth.walk import walk
    progress(f"{path} {geometry}: synthesising the walk (seed {seed})")
    rec = walk(path=path, seed=seed)
    progress(f"{path} {geometry}: reference pipeline")
    ref = run_recording(rec, mode=geometry)
    progress(f"{path} {geometry}: replay into the twin ({rec.n_samples} samples)")
    with TwinBoard(serial="pty") as board:
        sess = Session.open(board, "serial")
        res = replay(sess, rec, geometry=geometry)
        sess.close()
    nav = res.capture.nav_log(rec.n_samples)
    seq = nav.sample_seq
    d = np.linalg.norm(nav.pos - ref.p[seq], axis=1)
    agree = float(np.mean((nav.stance != 0) == ref.stance[seq]))
    steps = np.linalg.norm(np.diff(ref.p[:, :2], axis=0), axis=1).sum()
    return {"path": path, "geometry": geometry, "seed": seed, "samples": int(rec.n_samples),
            "nav_outputs": int(seq.size), "reference_path_length_m": round(float(steps), 2),
            "max_pos_diff_m": float(d.max()), "max_pos_diff_at_sample": int(seq[int(d.argmax())]),
            "end_pos_diff_m": float(d[-1]), "stance_agreement": agree,
            "replay_samples_per_s": round(res.samples_per_s, 1)}


def _atomic_json(path: Path, obj) -> None:
    write_json(path, obj, indent=2)


def _cmd_bench_firmware(args) -> int:
    t0 = time.monotonic()
    _progress("building the core benchmark and the twin")
    _build(["bench-blocks", "twin"])
    out: dict = {"host": {"machine": platform.machine(), "cpu_count": os.cpu_count(),
                          "compiler": "gcc -std=c99 -O2 -ffp-contract=off",
                          "note": "per four-sensor sample; fusion = gyro + accel channels with parity FDI; "
                                  "ekf_update = one ZUPT (3-D, Joseph form)"}}
    _progress("host ns/sample")
    out["host"]["ns_per_sample"] = host_ns(args.n)
    if not args.no_callgrind:
        out["host"]["instructions_per_sample"] = host_instructions(max(200, args.n // 10))
    if not args.no_accuracy:
        out["accuracy"] = {f"{args.path}_{g}": accuracy(g, args.path) for g in ("triad", "paper")}
    try:
        q = importlib.import_module("bench.boards.qemu_bench")
    except ModuleNotFoundError:
        q = None
    if q is not None and hasattr(q, "measure") and not args.no_qemu:
        _progress("QEMU (Cortex-M4F) measurements")
        out["qemu"] = q.measure(_progress)
    out["wall_s"] = round(time.monotonic() - t0, 1)
    text = json.dumps(out, indent=2)
    if args.json:
        _atomic_json(Path(args.json), out)
        _progress(f"wrote {args.json}")
    else:
        print(text)
    failed = [g for g in out.get("qemu", {}).get("goals", []) if not g["passed"]]
    for g in failed:
        print(f"pyranav bench firmware: goal failed: {g['name']} = {g['value']:g} {g['unit']} (goal {g['op']} "
              f"{g['limit']}): {g['note']}", file=sys.stderr)
    return 1 if failed else 0


def twin_argv(twin_args: list[str]) -> list[str]:
    """The options for pyranav-twin: everything after `pyranav twin`, with one leading `--` separator dropped
    (`pyranav twin -- --serial pty` and `pyranav twin --serial pty` are the same)."""
    args = list(twin_args)
    return args[1:] if args[:1] == ["--"] else args


def _cmd_twin(args) -> int:
    binary = REPO / "build" / "twin" / "pyranav-twin"
    if not binary.exists():
        _build(["twin"])
    os.execv(str(binary), [str(binary), *twin_argv(args.twin_args)])
    return 0  # not reached


def register(sub) -> None:
    # No options of its own (prefix "+" is never used): every argument, --help included, goes to pyranav-twin.
    p = sub.add_parser("twin", help="run the host twin (the firmware core as a process on a pty/TCP and CAN)",
                       description="Runs build/twin/pyranav-twin with the given options: `pyranav twin --serial "
                                   "tcp:0` or `pyranav twin -- --serial tcp:0` (see `pyranav twin --help`, which "
                                   "is the twin's, and docs/firmware.md).", add_help=False, prefix_chars="+")
    p.add_argument("twin_args", nargs=argparse_remainder(), help="options passed to pyranav-twin")
    p.set_defaults(func=_cmd_twin)


def argparse_remainder():
    import argparse
    return argparse.REMAINDER


def register_bench(sub) -> None:
    p = sub.add_parser(
        "firmware", help="cost per sample of the C core's blocks (ns, callgrind instructions) and twin accuracy",
        description="Host ns/sample and callgrind instructions/sample for fusion, INS, detector, EKF predict, EKF "
                    "update and the whole pipeline; then the twin against the reference pipeline on the synthetic "
                    "~170 m loop (max position difference, stance agreement). JSON layout: see bench/twin_cli.py.")
    p.add_argument("--json", metavar="FILE", help="write the figures as JSON (atomically); default: print")
    p.add_argument("--n", type=int, default=20000, help="block repetitions for the ns timing (default 20000)")
    p.add_argument("--path", default="loop170", help="synthetic path for the accuracy run (default loop170)")
    p.add_argument("--no-callgrind", action="store_true", help="skip the instruction counts")
    p.add_argument("--no-accuracy", action="store_true", help="skip the twin-vs-reference replays")
    p.add_argument("--no-qemu", action="store_true", help="skip bench.qemu_bench even if present")
    p.set_defaults(func=_cmd_bench_firmware)
