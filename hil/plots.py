"""Figures of one scenario: a PNG each (>= 1000 px wide) and NAME/figures.json with the zoomable plotly versions
that hil/report.py embeds into the self-contained index.html.

top.png             top view (ENU x/y): truth (from the start), reference, device
view3d.png          the same in 3-D
height_velocity.png height, horizontal speed, vertical velocity against time
diff.png            device minus reference: |dp|, |dv|, attitude angle on log axes with the scenario's limits as
                    lines, and the position components
stance.png          stance lanes (truth, reference, device from the per-sample bitmap) with the disagreements and
                    the agreement against its limit
faults.png          fault injection (truth fault_mask / meta faults) and the reference's and device's fault flags,
                    with the fault criterion's instant and deadline
link.png            link counters (device and bench side)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from bench import plots as NP
from bench.figures import LIMIT, PALETTE, Figure, Line, Panel, Trace
from hil import criteria as C

LABELS = {"top_view": ("top view", "top"), "view_3d": ("3D view", "view3d"),
          "height_velocity": ("height and velocity", "height_velocity"), "diff": ("device - reference", "diff"),
          "stance_timeline": ("stance timeline", "stance"), "faults": ("fault timeline", "faults"),
          "link": ("link counters", "link")}


def _limit(criteria: dict[str, Any] | None, group: str, key: str) -> float | None:
    v = ((criteria or {}).get(group) or {}).get(key)
    return float(v) if isinstance(v, (int, float)) else None


def _positive(v: np.ndarray) -> np.ndarray:
    """For a log axis: zeros (the start, where both are exactly 0) are gaps, not -inf."""
    v = np.asarray(v, float)
    return np.where(v > 0, v, np.nan)


def diff_figure(name: str, cmp: dict[str, Any] | None, ref_t0: float, criteria: dict[str, Any] | None) -> Figure:
    """Device minus reference with the device_vs_reference limits as horizontal lines (log axes, so a difference
    of a millimetre and a limit of centimetres are both readable)."""
    lp = _limit(criteria, "device_vs_reference", "max_position_m")
    lv = _limit(criteria, "device_vs_reference", "max_velocity_mps")
    la = _limit(criteria, "device_vs_reference", "max_attitude_deg")
    pp = Panel(ylabel="|dp| (cm)", ylog=True, title="position difference")
    pv = Panel(ylabel="|dv| (cm/s)", ylog=True, title="velocity difference")
    pa = Panel(ylabel="attitude (deg)", ylog=True, title="attitude difference (rotation angle)")
    pc = Panel(ylabel="dp components (cm)", xlabel="time (s)", title="position difference by axis")
    if cmp is not None and cmp.get("outputs_compared"):
        t = np.asarray(cmp["t"], float) - ref_t0
        d = np.asarray(cmp["dpos"], float) * 100.0
        pp.traces.append(Trace(t, _positive(np.linalg.norm(d, axis=1)), "|dp|", color="#000000"))
        pv.traces.append(Trace(t, _positive(np.linalg.norm(np.asarray(cmp["dvel"], float), axis=1) * 100.0),
                               "|dv|", color=PALETTE[2]))
        pa.traces.append(Trace(t, _positive(cmp["datt_deg"]), "attitude", color=PALETTE[3]))
        for i, lab in enumerate("xyz"):
            pc.traces.append(Trace(t, d[:, i], f"d{lab}", color=PALETTE[i], width=0.8))
        for pan, key in ((pp, "max_position_m"), (pv, "max_velocity_mps"), (pa, "max_attitude_deg")):
            v = cmp.get(key)
            if v is not None:
                unit = {"max_position_m": "cm", "max_velocity_mps": "cm/s"}.get(key, "deg")
                pan.title += f": max {v * (100.0 if unit != 'deg' else 1.0):.4g} {unit}"
    else:
        for pan in (pp, pv, pa, pc):
            pan.note = "no device output to compare"
    if lp is not None:
        pp.lines.append(Line(lp * 100.0, f"limit {lp * 100:g} cm"))
    if lv is not None:
        pv.lines.append(Line(lv * 100.0, f"limit {lv * 100:g} cm/s"))
    if la is not None:
        pa.lines.append(Line(la, f"limit {la:g} deg"))
    return Figure("diff", f"{name}: device minus reference", [pp, pv, pa, pc], height_px=1000)


def link_figure(name: str, counters: dict[str, Any]) -> Figure:
    keys = [k for k in ("frames_ok", "nav_outputs", "expected_outputs", "crc_errors", "injected_crc_errors",
                        "frame_errors", "seq_gaps", "overruns", "dropped", "host_decode_errors") if k in counters]
    vals = [float(counters[k] or 0) for k in keys]
    bad = ("crc_errors", "frame_errors", "seq_gaps", "overruns", "dropped", "host_decode_errors")
    traces = [Trace([max(v, 0.0) for v, k in zip(vals, keys) if (k in bad) == b],
                    [f"{k}: {int(v)}" for k, v in zip(keys, vals) if (k in bad) == b],
                    "errors / losses" if b else "frames", mode="barh", color=LIMIT if b else PALETTE[0])
              for b in (False, True)]
    traces = [t for t in traces if len(t.y)]
    p = Panel(traces, xlabel="count", title="device and bench counters (value after each name)")
    return Figure("link", f"{name}: link counters", [p], height_px=420, sharex=False)


def scenario_figures(name: str, rec: Any, ref: C.RefTrack, dev: C.DeviceTrack, counters: dict[str, Any],
                     criteria: dict[str, Any] | None = None) -> list[Figure]:
    t0 = float(ref.t[0]) if ref.t.size else 0.0
    t = ref.t - t0
    tracks = [NP.Track("reference", t, np.asarray(ref.pos, float), np.asarray(ref.vel, float))]
    tr = getattr(rec, "truth", None)
    truth_t = None
    if tr is not None and tr.p.shape[0]:
        truth_t = (np.asarray(tr.t_us, np.int64) - int(rec.t_us[0])) * 1e-6
        tracks.insert(0, NP.Track("truth", truth_t, np.asarray(tr.p, float) - tr.p[0], np.asarray(tr.v, float)))
    dev_t = np.zeros(0)
    if dev.n_outputs:
        idx = np.clip(dev.sample_seq.astype(np.int64), 0, max(ref.t.size - 1, 0))
        dev_t = t[idx]
        tracks.append(NP.Track("device", dev_t, np.asarray(dev.pos, float), np.asarray(dev.vel, float), dash="dash"))
    cmp = C.compare_device_reference(dev, ref) if dev.n_outputs else None
    # stance lanes
    n = ref.t.size
    ds = np.asarray(dev.stance_samples[:n], np.int8)
    lanes = []
    if tr is not None and tr.p.shape[0]:
        lanes.append(NP.Lane("truth", truth_t, np.asarray(tr.stance, bool), NP.SOURCE_COLOR["truth"]))
    lanes.append(NP.Lane("reference", t, np.asarray(ref.stance, bool), NP.SOURCE_COLOR["reference"]))
    lanes.append(NP.Lane("device", t[:ds.size], ds == 1, NP.SOURCE_COLOR["device"]))
    known = ds >= 0
    dis = np.flatnonzero(known & (ds != np.asarray(ref.stance[:ds.size], np.int8)))
    agree = cmp.get("stance_agreement_pct") if cmp else None
    lim = _limit(criteria, "device_vs_reference", "min_stance_agreement_pct")
    sub = "stance (filled = foot still)"
    if agree is not None:
        sub += f"; device-reference agreement {agree:.3f} %" + (f" (limit >= {lim:g} %)" if lim is not None else "")
        sub += f" over the {100.0 * known.mean():.1f} % of samples reported" if known.size else ""
    stance = NP.stance_timeline(lanes, name, disagree_t=t[dis], subtitle=sub)
    # faults: injected, then the reference's (per channel) and the device's (per sensor) flags
    n_s = int(getattr(rec, "n_sensors", 4) or 4)
    flags = [("reference", t, np.asarray(ref.fault_mask, np.int64), False)]   # RefTrack: bit i = sensor i
    if dev.n_outputs:
        flags.append(("device", dev_t, np.asarray(dev.fault_mask, np.int64), False))
    faults = NP.fault_timeline(name, n_s, NP.injected_faults(rec), flags, float(t[-1]) if t.size else 0.0,
                               criterion=(criteria or {}).get("fault"))
    return [NP.top_view(tracks, name), NP.view_3d(tracks, name), NP.height_velocity(tracks, name),
            diff_figure(name, cmp, t0, criteria), stance, faults, link_figure(name, counters)]


def scenario_plots(out_dir: Path, name: str, rec: Any, ref: C.RefTrack, dev: C.DeviceTrack,
                   counters: dict[str, Any], criteria: dict[str, Any] | None = None) -> dict[str, str]:
    """Write the PNGs and figures.json into out_dir; {label: png path} (what the report lists). criteria: the
    scenario's criteria (their limits become lines)."""
    out_dir = Path(out_dir)
    figs = scenario_figures(name, rec, ref, dev, counters, criteria)
    for f in figs:   # the report's file names (top.png, diff.png, stance.png, link.png, ...)
        f.key = LABELS[f.key][1]
    labels = [next(lab for lab, key in LABELS.values() if key == f.key) for f in figs]
    specs = NP.write_figures(out_dir, figs, labels)
    return {lab: str(out_dir / s["png"]) for lab, s in specs.items()}
