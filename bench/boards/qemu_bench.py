"""Instruction budget of the navigation core on the emulated Cortex-M4F (the "qemu" section of
`pyranav bench firmware --json FILE`).

build/stm32/qemu/budget.elf (firmware/ports/stm32/budget/budget_main.c) runs the core under
`qemu-system-arm -M netduinoplus2 -icount shift=0` with semihosting: one instruction = 1 ns of virtual time and the
STM32 timers run at 1 GHz of virtual time, so TIM2 counts executed instructions exactly (deterministic: the same
input gives the same counts on every run and machine). The input is the byte stream the bench would send in a
replay: configuration commands, then a seeded synthetic four-sensor walk at 1 kHz (triad mode, magnetometer at
100 Hz). The image attributes instructions per block of nav_step (fusion + FDI, INS, detector, EKF predict, EKF
update) and per sample for the whole pipeline (frame decode, calibration, nav_step, output encoding).

"% of core" assumes one instruction per cycle at 168 MHz and 1 kHz samples: instructions / 168,000 x 100. A real
Cortex-M4F needs more cycles than instructions (loads 2 cycles, VDIV/VSQRT 14, flash wait states partly hidden
by the ART accelerator), so the budget target (<= 20,000 instructions/sample = 11.9 %) leaves room for that.

Goals (issue 13, item 6), each a `goals` entry {name, value, op, limit, passed}; `ok` is all of them:
  navigating_instr_mean <= 16,000  mean over the samples after the alignment (the INS runs): what the device
                                   sustains while walking; the cheaper alignment samples are not averaged in;
  worst_sample_instr    <= 24,000  the costliest single sample of either phase (`worst_sample` names the phase).
`phases` gives navigating, aligning and all samples apart (exact sums; means from them), `breakdown_navigating`
the navigating mean split into the nav_step blocks, frame decode and calibration + app (it adds up to the mean),
and `mag_frame` the magnetometer frames, which arrive between samples (100 Hz) and are in no sample's figure.
"""

from __future__ import annotations

import json
import math
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

from bench.boards.qemu import REPO, default_qemu, qemu_argv

CORE_HZ = 168_000_000
SAMPLE_HZ = 1000
TARGET_INSTR_PER_SAMPLE = 20_000
GOAL_NAVIGATING_MEAN = 16_000
GOAL_WORST_SAMPLE = 24_000
BLOCKS = ("fusion", "ins", "detector", "ekf_predict", "ekf_update")


def default_budget_elf() -> Path:
    return REPO / "build" / "stm32" / "qemu" / "budget.elf"


def budget_input(seconds: float = 12.0, seed: int = 5, divider: int = 10) -> tuple[bytes, dict[str, Any]]:
    """The serial bytes of a replay: idle, parameters, replay mode, stream_config, stream_start, samples."""
    from bench.replay import MODE, STREAM, encode_serial_stream, prepare_stream, stream_config_fields
    from bench.synth import walk
    from protocols import params as pparams
    from protocols import serial as pserial

    rec = walk(path="straight", length_m=20.0, seed=seed, rate_hz=float(SAMPLE_HZ), mag_rate_hz=100.0,
               errors="residual")
    st = prepare_stream(rec.head(int(seconds * SAMPLE_HZ)))
    seq = iter(range(1, 1000))
    cmds = [pserial.encode("set_mode", next(seq), 0, mode=MODE["idle"]),
            pserial.encode("set_param", next(seq), 0, param_id=pparams.get("nav_output_divider").id,
                           value=pparams.to_bits("nav_output_divider", divider)),
            pserial.encode("set_mode", next(seq), 0, mode=MODE["replay"]),
            pserial.encode("stream_config", next(seq), 0, **stream_config_fields(st, "triad")),
            pserial.encode("stream_start", next(seq), 0, streams=STREAM["nav"])]
    samples, _, _ = encode_serial_stream(st)
    info = {"stream": "synthetic straight walk 20 m, seed %d, first %.1f s" % (seed, st.n / SAMPLE_HZ),
            "samples": int(st.n), "rate_hz": SAMPLE_HZ, "n_sensors": int(st.n_sensors), "geometry": "triad",
            "mag_rate_hz": float(st.mag_rate_hz), "nav_output_divider": divider}
    return b"".join(cmds) + samples, info


def run_budget(elf: str | Path | None = None, *, seconds: float = 12.0, seed: int = 5, timeout_s: float = 600.0,
               log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the budget image on a synthetic walk; returns the JSON section (raises RuntimeError on failure)."""
    elf = Path(elf) if elf else default_budget_elf()
    if not elf.exists():
        raise RuntimeError(f"{elf} does not exist: run `make build` (target stm32-budget)")
    data, info = budget_input(seconds, seed)
    log(f"bench firmware (qemu): {info['samples']} samples, {len(data)} input bytes, "
        f"icount shift=0 on {elf.name}")
    with tempfile.TemporaryDirectory(prefix="pyranav-budget-") as tmp:
        Path(tmp, "budget_input.bin").write_bytes(data)
        argv = qemu_argv(elf, serial="null", icount="shift=0", semihosting=True)
        t0 = time.monotonic()
        try:
            proc = subprocess.run(argv, cwd=tmp, capture_output=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"budget image did not finish within {timeout_s:.0f} s (QEMU killed)") from None
        wall = time.monotonic() - t0
    out = proc.stdout.decode("utf-8", "replace").strip().splitlines()
    if proc.returncode != 0 or not out:
        raise RuntimeError(f"budget image failed (exit {proc.returncode}): "
                           f"{(out[-1] if out else '') or proc.stderr.decode(errors='replace')[-300:]}")
    try:
        raw = json.loads(out[-1])
    except json.JSONDecodeError as exc:
        raise RuntimeError(f"budget image printed no JSON: {out[-1][:200]!r} ({exc})") from None
    if "error" in raw:
        raise RuntimeError(f"budget image: {raw['error']}")
    return summarise(raw, info, wall, argv)


def pct_of_core(instr: float) -> float:
    return 100.0 * instr * SAMPLE_HZ / CORE_HZ


def summarise(raw: dict[str, Any], info: dict[str, Any], wall_s: float, argv: list[str]) -> dict[str, Any]:
    nav_n = raw["nav_step"]["n"]
    blocks: dict[str, Any] = {}
    for b in BLOCKS:
        r = raw["blocks"][b]
        # mean over the samples where the block ran, and its share averaged over all navigating samples
        per_sample = r["mean"] * r["n"] / nav_n if nav_n else 0.0
        blocks[b] = {"instr_mean_when_run": round(r["mean"], 1), "instr_max": r["max"], "runs": r["n"],
                     "instr_per_sample": round(per_sample, 1), "pct_168mhz_1khz": round(pct_of_core(per_sample), 3)}
    pipe = raw["pipeline"]
    worst = float(pipe["max"])
    out = {
        "method": "QEMU netduinoplus2 Cortex-M4F, -icount shift=0 (1 instruction = 1 ns), TIM2 at 1 GHz virtual "
                  "= instruction counter; % of core = instructions x 1 kHz / 168 MHz (1 instruction/cycle)",
        "qemu": default_qemu(), "argv": [str(a) for a in argv], "wall_s": round(wall_s, 2), "input": info,
        "samples_processed": raw["samples"], "aligning_samples": raw["aligning_samples"],
        "navigating_samples": nav_n, "mark_overhead_instr": raw["mark_overhead"],
        "blocks": blocks,
        "nav_output": {"instr_mean": raw["blocks"]["output"]["mean"], "instr_max": raw["blocks"]["output"]["max"]},
        "nav_step": {"instr_mean": raw["nav_step"]["mean"], "instr_max": raw["nav_step"]["max"]},
        "pipeline": {"instr_mean": pipe["mean"], "instr_p50": pipe["p50"], "instr_p99": pipe["p99"],
                     "instr_max": pipe["max"], "pct_168mhz_1khz_mean": round(pct_of_core(pipe["mean"]), 2),
                     "pct_168mhz_1khz_max": round(pct_of_core(worst), 2),
                     "aligning_instr_mean": raw["pipeline_aligning"]["mean"],
                     "app_on_serial_rx_instr_mean": raw["app_on_serial_rx"]["mean"],
                     "app_poll_instr_mean": raw["app_poll"]["mean"],
                     "frame_decode_instr_mean": raw["frame_decode"]["mean"],
                     "other_instr_mean": round(pipe["mean"] - raw["nav_step"]["mean"] - raw["frame_decode"]["mean"],
                                               1)},
        "target_instr_per_sample": TARGET_INSTR_PER_SAMPLE,
        "target_pct": round(pct_of_core(TARGET_INSTR_PER_SAMPLE), 2),
    }
    out.update(phase_figures(raw))
    out["goals"] = [
        goal("navigating_instr_mean", out["phases"]["navigating"]["instr_mean"], "<=", GOAL_NAVIGATING_MEAN,
             "instructions/sample", "mean over the navigating samples (after the alignment)"),
        goal("worst_sample_instr", out["worst_sample"]["instr"], "<=", GOAL_WORST_SAMPLE, "instructions",
             f"costliest sample, {out['worst_sample']['phase']}"),
    ]
    out["ok"] = bool(pipe["mean"] <= TARGET_INSTR_PER_SAMPLE and math.isfinite(pipe["mean"])
                     and all(g["passed"] for g in out["goals"]))
    return out


def goal(name: str, value: float, op: str, limit: float, unit: str, note: str) -> dict[str, Any]:
    """One figure against its goal (the layout of bench.faults.goal)."""
    passed = bool(math.isfinite(value) and (value <= limit if op == "<=" else value >= limit))
    return {"name": name, "value": value, "op": op, "limit": limit, "unit": unit, "passed": passed, "note": note}


def phase_figures(raw: dict[str, Any]) -> dict[str, Any]:
    """Navigating / aligning / all samples apart, the worst sample and its phase, the navigating breakdown and the
    magnetometer frames, from the image's exact sums."""
    nav, ali = raw["pipeline"], raw["pipeline_aligning"]

    def phase(n: int, total: int, worst: int) -> dict[str, Any]:
        return {"samples": n, "instr_total": total, "instr_mean": round(total / n, 1) if n else math.nan,
                "instr_max": worst if n else None}

    phases = {"navigating": phase(nav["n"], nav["sum"], nav["max"]),
              "aligning": phase(ali["n"], ali["sum"], ali["max"]),
              "all": phase(nav["n"] + ali["n"], nav["sum"] + ali["sum"], max(nav["max"], ali["max"]))}
    worst_phase = "navigating" if nav["max"] >= ali["max"] else "aligning"
    n = nav["n"]
    br = {b: raw["blocks"][b]["sum"] / n for b in BLOCKS}
    br["nav_output"] = raw["blocks"]["output"]["sum"] / n
    br["frame_decode"] = raw["frame_decode"]["sum"] / n
    # the rest of the sample: the app's dispatch, calibration of the triads, rows, output encoding, flow credit
    br["calibration_app"] = nav["sum"] / n - sum(br.values())
    mag = raw["mag_frame"]
    return {"phases": phases, "worst_sample": {"instr": max(nav["max"], ali["max"]), "phase": worst_phase},
            "breakdown_navigating": {k: round(v, 1) for k, v in br.items()},
            "mag_frame": {"frames": mag["n"], "instr_mean": mag["mean"], "instr_max": mag["max"],
                          "instr_per_sample": round(mag["sum"] / (nav["n"] + ali["n"]), 1)}}


def format_report(r: dict[str, Any]) -> str:
    lines = [f"Cortex-M4F instruction budget ({r['navigating_samples']} navigating samples, "
             f"{r['input']['n_sensors']} sensors, {r['input']['geometry']}):"]
    for b in BLOCKS:
        x = r["blocks"][b]
        lines.append(f"  {b:12s} {x['instr_per_sample']:9.0f} instr/sample ({x['pct_168mhz_1khz']:.2f} %), "
                     f"{x['instr_mean_when_run']:.0f} when run, max {x['instr_max']}")
    p = r["pipeline"]
    lines.append(f"  {'nav_step':12s} {r['nav_step']['instr_mean']:9.0f} instr/sample; outside it: frame decode "
                 f"{p['frame_decode_instr_mean']:.0f}, calibration + app {p['other_instr_mean']:.0f}")
    lines.append(f"  {'pipeline':12s} {p['instr_mean']:9.0f} instr/sample mean over navigating samples "
                 f"({p['pct_168mhz_1khz_mean']:.2f} % of 168 MHz at 1 kHz), p99 {p['instr_p99']}, max "
                 f"{p['instr_max']} ({p['pct_168mhz_1khz_max']:.2f} %)")
    ph = r["phases"]
    lines.append(f"  {'phases':12s} navigating {ph['navigating']['instr_mean']:.1f} ({ph['navigating']['samples']}), "
                 f"aligning {ph['aligning']['instr_mean']:.1f} ({ph['aligning']['samples']}), all "
                 f"{ph['all']['instr_mean']:.1f}; worst sample {r['worst_sample']['instr']} "
                 f"({r['worst_sample']['phase']}); magnetometer frame {r['mag_frame']['instr_mean']:.0f} "
                 f"(max {r['mag_frame']['instr_max']}, {r['mag_frame']['frames']} frames)")
    for g in r["goals"]:
        lines.append(f"  goal {g['name']}: {g['value']:g} {g['op']} {g['limit']}: {'met' if g['passed'] else 'FAILED'}")
    return "\n".join(lines)


def default_echo_elf() -> Path:
    return REPO / "build" / "stm32" / "qemu" / "echo.elf"


def measure_serial_throughput(elf: str | Path | None = None, n_bytes: int = 65536, chunk: int = 1024,
                              timeout_s: float = 60.0, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Input throughput of QEMU's emulated USART: stream n_bytes into the echo image over loopback TCP and time
    their return (output is ~0.2 MB/s, so the input side is what is measured). No -icount (as HIL runs)."""
    import socket

    from bench.boards.qemu import QemuBoard

    board = QemuBoard(elf=Path(elf) if elf else default_echo_elf(), banner_timeout=10.0)
    board.start()
    try:
        host, port = board.serial_spec.url.removeprefix("socket://").split(":")
        with socket.create_connection((host, int(port)), timeout=5.0) as s:
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.settimeout(0.05)
            payload = bytes((i * 7 + 3) & 0xFF for i in range(n_bytes))
            got = bytearray()
            sent = 0
            t0 = time.monotonic()
            while len(got) < n_bytes:
                # keep at most `chunk` bytes in flight so QEMU's socket buffer, not our send, sets the pace
                if sent < n_bytes and sent - len(got) < chunk:
                    k = min(chunk, n_bytes - sent)
                    s.sendall(payload[sent:sent + k])
                    sent += k
                try:
                    data = s.recv(65536)
                except socket.timeout:
                    data = b""
                got += data
                if time.monotonic() - t0 > timeout_s:
                    raise RuntimeError(f"echo throughput: only {len(got)} of {n_bytes} bytes back in {timeout_s} s")
            wall = time.monotonic() - t0
        if bytes(got) != payload:
            bad = next(i for i, (a, b) in enumerate(zip(got, payload)) if a != b)
            raise RuntimeError(f"echo throughput: byte {bad} came back as {got[bad]:#x}, sent {payload[bad]:#x}")
    finally:
        board.stop()
    bps = n_bytes / wall
    log(f"bench firmware (qemu): USART input {bps / 1000:.1f} kB/s ({n_bytes} bytes echoed in {wall:.2f} s)")
    return {"bytes": n_bytes, "wall_s": round(wall, 3), "input_bytes_per_s": round(bps, 0),
            "in_flight_bytes": chunk, "method": "echo image, loopback TCP, nodelay, no icount"}


def qemu_section(log: Callable[[str], None] = print, *, seconds: float = 12.0) -> dict[str, Any]:
    """The "qemu" section of `pyranav bench firmware --json FILE`: instruction budget + USART input throughput."""
    out: dict[str, Any] = {}
    out["budget"] = run_budget(seconds=seconds, log=log)
    log(format_report(out["budget"]))
    out["serial_input"] = measure_serial_throughput(log=log)
    out["ok"] = out["budget"]["ok"]
    out["goals"] = out["budget"]["goals"]
    return out


def measure(progress: Callable[[str], None] = print) -> dict[str, Any]:
    """Hook called by `pyranav bench firmware` (bench/twin_cli.py): builds the ARM images, then qemu_section()."""
    progress("building the STM32 images (make -C firmware stm32 stm32-budget)")
    r = subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), "stm32", "stm32-budget"], capture_output=True,
                       text=True)
    if r.returncode != 0:
        raise RuntimeError(f"ARM build failed: {(r.stderr or r.stdout)[-1500:]}")
    return qemu_section(progress)
