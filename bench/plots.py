"""Navigation figures, shared by `pyranav nav --plot DIR` and the HIL report (hil/plots.py).

Each function returns a bench.figures.Figure (drawn as a PNG >= 1000 px wide and as a zoomable plotly figure):
    top_view          ENU x/y of every track (truth, reference, device), start and end marked
    view_3d           the same in 3-D: one scale for x and y, height stretched only when it is under a quarter of
                      the horizontal extent (bench.figures.box_3d)
    height_velocity   height, horizontal speed and vertical velocity against time
    error_along_path  horizontal error against the truth (or distance from the start without truth)
    stance_timeline   one labelled lane per source (truth, reference, device), disagreements marked; optionally the
                      detector statistic against its threshold above it
    fault_timeline    per sensor: the injected faults (truth fault_mask, else the recording's meta faults) and the
                      fault flags each source raised, colour = channel; the fault criterion's instant and deadline
Inputs are plain arrays (`Track`), so the same figures serve a reference run, a board's output and a truth.
`write_nav_plots(dir, rec, res, ...)` is what `nav --plot` writes: the PNGs and a self-contained index.html.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from bench.figures import (GREY, LIMIT, PALETTE, Figure, Line, Panel, Span, Trace, figure_block, intervals,
                           save_png, to_plotly, write_page, write_specs)

CHANNELS = ("gyro", "accel", "mag")                 # SPEC fault-mask channel c: bit 4c + i = sensor i
EXCLUDED = "flagged: sensor excluded"   # a per-sensor mask (the device's, and the HIL reference track's)
CHANNEL_COLOR = {"gyro": "#D55E00", "accel": "#0072B2", "mag": "#009E73", "all": "#7F7F7F", "link gap": "#000000", EXCLUDED: "#CC79A7"}
TRUTH_STYLE = {"color": "#555555", "width": 2.6, "opacity": 0.55}
SOURCE_COLOR = {"truth": "#555555", "reference": PALETTE[0], "device": PALETTE[1]}


@dataclass
class Track:
    """One trajectory: t (s, from the stream start), p (K,3) ENU m, v (K,3) m/s or None."""
    name: str
    t: np.ndarray
    p: np.ndarray
    v: np.ndarray | None = None
    color: str | None = None
    dash: str = "solid"

    def style(self) -> dict[str, Any]:
        if self.name == "truth":
            return dict(TRUTH_STYLE, dash=self.dash)
        return {"color": self.color or SOURCE_COLOR.get(self.name), "dash": self.dash, "width": 1.2}


def _tr(track: Track, x, y, name: str | None = None, **kw) -> Trace:
    st = dict(track.style(), envelope=False)
    st.update(kw)
    return Trace(x, y, name=track.name if name is None else name, **st)


def top_view(tracks: Sequence[Track], title: str) -> Figure:
    p = Panel(xlabel="East x (m)", ylabel="North y (m)", equal=True)
    for tr in tracks:
        if tr.p.shape[0]:
            p.traces.append(_tr(tr, tr.p[:, 0], tr.p[:, 1]))
    main = next((t for t in tracks if t.name != "truth" and t.p.shape[0]), None)
    if main is not None:
        p.traces.append(Trace([main.p[0, 0]], [main.p[0, 1]], "start", mode="markers", color="#009E73", size=9))
        for tr in tracks:
            if tr.name != "truth" and tr.p.shape[0]:
                p.traces.append(Trace([tr.p[-1, 0]], [tr.p[-1, 1]], f"{tr.name} end", mode="markers", marker="x",
                                      color=tr.style()["color"], size=10))
    return Figure("top_view", f"{title}: top view (ENU)", [p], height_px=760, sharex=False)


def view_3d(tracks: Sequence[Track], title: str) -> Figure:
    p = Panel(kind="3d", xlabel="East x (m)", ylabel="North y (m)", zlabel="Up z (m, see its scale)")
    for tr in tracks:
        if tr.p.shape[0]:
            st = tr.style()
            p.traces.append(Trace(tr.p[:, 0], tr.p[:, 1], name=tr.name, z=tr.p[:, 2], color=st["color"],
                                  dash=st["dash"], width=st["width"], opacity=st.get("opacity", 1.0)))
    return Figure("view_3d", f"{title}: 3-D view", [p], height_px=800, sharex=False)


def height_velocity(tracks: Sequence[Track], title: str) -> Figure:
    """Height, horizontal speed, vertical velocity: all independent of the unobservable initial heading, so
    truth and solution compare without aligning them."""
    ph = Panel(ylabel="height z (m)", title="height")
    ps = Panel(ylabel="horizontal speed (m/s)", title="horizontal speed")
    pv = Panel(ylabel="vertical velocity (m/s)", xlabel="time (s)", title="vertical velocity")
    for tr in tracks:
        if not tr.p.shape[0]:
            continue
        ph.traces.append(_tr(tr, tr.t, tr.p[:, 2]))
        if tr.v is not None and tr.v.shape[0]:
            ps.traces.append(_tr(tr, tr.t, np.hypot(tr.v[:, 0], tr.v[:, 1]), envelope=True))
            pv.traces.append(_tr(tr, tr.t, tr.v[:, 2], envelope=True))
    return Figure("height_velocity", f"{title}: height and velocity", [ph, ps, pv], height_px=820)


def error_along_path(t: np.ndarray, err: np.ndarray | None, p: np.ndarray, title: str) -> Figure:
    if err is not None:
        pan = Panel([Trace(t, err, "horizontal error", color=PALETTE[0])], ylabel="horizontal error vs truth (m)",
                    xlabel="time (s)")
    else:
        d = np.hypot(p[:, 0] - p[0, 0], p[:, 1] - p[0, 1])
        pan = Panel([Trace(t, d, "distance from start", color=PALETTE[0])], xlabel="time (s)",
                    ylabel="distance from start (m)", note="no truth: distance from the start shown")
    return Figure("error_along_path", f"{title}: error along the path", [pan], height_px=450)


@dataclass
class Lane:
    """A row of a timeline: boolean per sample (stance) or a mask per sample (faults)."""
    name: str
    t: np.ndarray
    on: np.ndarray
    color: str = GREY


def stance_timeline(lanes: Sequence[Lane], title: str, *, disagree_t: np.ndarray | None = None,
                    detector: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                    subtitle: str = "") -> Figure:
    """Lanes top to bottom in the given order, each labelled on the y axis; disagreements as ticks on their own
    lane; detector = (t, T, gamma) adds the statistic and its threshold above."""
    panels = []
    if detector is not None:
        t, T, g = detector
        panels.append(Panel([Trace(t, np.where(np.isfinite(T) & (T > 0), T, np.nan), "detector statistic T",
                                   color=PALETTE[0], width=0.8),
                             Trace(t, g, "threshold gamma", color=LIMIT, dash="dash", envelope=False)],
                            ylabel="detector T", ylog=True, title="stance detector"))
    names = list(lanes) + ([None] if disagree_t is not None else [])
    n = len(names)
    p = Panel(xlabel="time (s)", ylabel="", title=subtitle or "stance (filled = foot still)",
              ylim=(-0.3, n - 0.1))
    ticks, labels = [], []
    for k, ln in enumerate(lanes):
        y0 = n - 1 - k
        for a, b in intervals(ln.t, ln.on):
            p.spans.append(Span(a, b, y0, y0 + 0.7, color=ln.color, opacity=0.75))
        ticks.append(y0 + 0.35)
        labels.append(f"{ln.name} ({100.0 * np.mean(np.asarray(ln.on, bool)):.0f} % stance)"
                      if len(ln.on) else ln.name)
    if disagree_t is not None:
        dt = np.asarray(disagree_t, float)
        if dt.size:
            p.traces.append(Trace(dt, np.full(dt.size, 0.35), f"disagree ({dt.size} samples)", mode="markers",
                                  marker="|", color=LIMIT, size=12))
        ticks.append(0.35)
        labels.append(f"disagreements: {dt.size}")
    p.yticks = (ticks, labels)
    # an invisible trace carries the x range when no lane has stance (nothing else would)
    t_all = [np.asarray(ln.t, float) for ln in lanes if len(ln.t)]
    if t_all:
        p.traces.append(Trace([min(float(x[0]) for x in t_all), max(float(x[-1]) for x in t_all)], [-0.2, -0.2],
                              "", color="#ffffff", width=0.1, opacity=0.0))
    panels.append(p)
    return Figure("stance_timeline", f"{title}: stance timeline", panels,
                  height_px=300 + 60 * n + (260 if detector is not None else 0))


def injected_faults(rec: Any, t0_us: int | None = None) -> list[dict[str, Any]]:
    """The recording's injected faults as [{sensor, channel, t0, t1, kind}] (s from the stream start): from the
    truth fault_mask where the recording has one (exact, per channel), else from meta['faults']; link gaps (rows
    lost for every sensor) from meta['faults'] with sensor None."""
    t0_us = int(rec.t_us[0]) if t0_us is None else int(t0_us)
    t_end = float((int(rec.t_us[-1]) - t0_us) * 1e-6) if len(rec.t_us) else 0.0
    meta = [f for f in (rec.meta.get("faults") or []) if isinstance(f, dict)]
    kinds = {int(f["sensor"]): f.get("kind", "") for f in meta if "sensor" in f}
    out: list[dict[str, Any]] = []
    tr = getattr(rec, "truth", None)
    if tr is not None and tr.fault_mask is not None and np.any(tr.fault_mask):
        tt = (np.asarray(tr.t_us, np.int64) - t0_us) * 1e-6
        fm = np.asarray(tr.fault_mask, np.int64)
        for c, ch in enumerate(CHANNELS):
            for i in range(4):
                for a, b in intervals(tt, (fm >> (4 * c + i)) & 1):
                    out.append({"sensor": i, "channel": ch, "t0": a, "t1": min(b, t_end), "kind": kinds.get(i, "")})
    else:
        for f in meta:
            if "sensor" in f and "start_s" in f:
                end = f.get("end_s")
                out.append({"sensor": int(f["sensor"]), "channel": f.get("channel", "all"),
                            "t0": float(f["start_s"]), "t1": t_end if end is None else float(end),
                            "kind": f.get("kind", "fault")})
    for f in meta:
        if f.get("kind") == "gap":
            out.append({"sensor": None, "channel": "all", "t0": float(f["start_s"]), "t1": float(f["end_s"]),
                        "kind": "gap"})
    return out


def fault_timeline(title: str, n_sensors: int, injected: Sequence[dict[str, Any]],
                   flags: Sequence[tuple[str, np.ndarray, np.ndarray, bool]], t_end: float, *,
                   criterion: dict[str, Any] | None = None) -> Figure:
    """Lanes per sensor: "injected" then one per flag source. flags = [(source, t, mask, per_channel)]: mask bit
    4c + i when per_channel (the reference's SPEC mask), else bit i (the device's exclusion mask).
    criterion: the scenario's `fault` criteria (sensor, at_s, max_flag_delay_ms) as lines."""
    sources = ["injected"] + [f[0] for f in flags]
    per = len(sources)
    n = n_sensors * per
    p = Panel(xlabel="time (s)", ylim=(-0.3, n + 0.1), title="faults injected and flagged (colour = channel)")
    ticks, labels = [], []
    seen: set[str] = set()

    def lane(i: int, k: int) -> float:
        return n - (i * per + k) - 1

    def span(a, b, y0, c: str, row: int, rows: int) -> None:
        h = 0.75 / rows
        lab = c if c not in seen else ""
        seen.add(c)
        p.spans.append(Span(a, b, y0 + row * h, y0 + (row + 1) * h, color=CHANNEL_COLOR.get(c, GREY), opacity=0.85,
                            label=lab))
    for i in range(n_sensors):
        for k, src in enumerate(sources):
            ticks.append(lane(i, k) + 0.375)
            labels.append(f"sensor {i} {src}")
    for f in injected:
        rows = [f["sensor"]] if f["sensor"] is not None else list(range(n_sensors))
        for i in rows:
            c = f["channel"] if f["channel"] in CHANNELS else ("link gap" if f["kind"] == "gap" else "all")
            ci = CHANNELS.index(c) if c in CHANNELS else 0
            span(f["t0"], f["t1"], lane(i, 0), c, ci if c in CHANNELS else 0, 3 if c in CHANNELS else 1)
    counts = {}
    for k, (src, t, mask, per_channel) in enumerate(flags, start=1):
        mask = np.asarray(mask, np.int64)
        t = np.asarray(t, float)
        counts[src] = 0
        for i in range(n_sensors):
            if per_channel:
                for ci, ch in enumerate(CHANNELS):
                    iv = intervals(t, (mask >> (4 * ci + i)) & 1)
                    counts[src] += len(iv)
                    for a, b in iv:
                        span(a, b, lane(i, k), ch, ci, 3)
            else:
                iv = intervals(t, (mask >> i) & 1)
                counts[src] += len(iv)
                for a, b in iv:
                    span(a, b, lane(i, k), EXCLUDED, 0, 1)
    if criterion and criterion.get("at_s") is not None:
        at = float(criterion["at_s"])
        p.lines.append(Line(at, f"fault at {at:g} s", axis="x", color="#000000", dash="dot"))
        if criterion.get("max_flag_delay_ms") is not None:
            d = at + float(criterion["max_flag_delay_ms"]) * 1e-3
            p.lines.append(Line(d, f"flag deadline (+{criterion['max_flag_delay_ms']:g} ms)", axis="x"))
    p.yticks = (ticks, labels)
    p.traces.append(Trace([0.0, max(t_end, 1e-3)], [-0.2, -0.2], "", color="#ffffff", width=0.1, opacity=0.0))
    if not injected and not any(counts.values()):
        p.note = "no fault injected, none flagged"
    return Figure("faults", f"{title}: fault injection and fault flags", [p], height_px=260 + 34 * n)


# ------------------------------------------------------------------------------------------------ nav --plot

def _truth_track(rec: Any) -> Track | None:
    tr = getattr(rec, "truth", None)
    if tr is None or not tr.p.shape[0]:
        return None
    tt = (np.asarray(tr.t_us, np.int64) - int(rec.t_us[0])) * 1e-6
    return Track("truth", tt, np.asarray(tr.p, float), np.asarray(tr.v, float))


def nav_figures(rec: Any, res: Any, err_along: np.ndarray | None = None, aligned: np.ndarray | None = None,
                title: str = "", err_t: np.ndarray | None = None) -> list[Figure]:
    """The figures of a reference-pipeline run on a recording. aligned: the solution in the truth's frame (nav_cli
    places it at the truth's position and heading at the end of the alignment); without it the solution is drawn
    in its own frame. err_t: the times of err_along when they are not res.t (nav: the stance path points)."""
    title = title or str(rec.meta.get("source") or "navigation")
    sol = np.asarray(aligned if aligned is not None else res.p, float)
    v = np.asarray(res.v, float)
    t = np.asarray(res.t, float)
    tracks = [Track("reference", t, sol, v)]
    truth = _truth_track(rec)
    if truth is not None:
        tracks.insert(0, truth)
    lanes = []
    if truth is not None:
        lanes.append(Lane("truth", truth.t, np.asarray(rec.truth.stance, bool), SOURCE_COLOR["truth"]))
    lanes.append(Lane("reference", t, np.asarray(res.stance, bool), SOURCE_COLOR["reference"]))
    det = (t, np.asarray(res.det_T, float), np.asarray(res.det_gamma, float)) if hasattr(res, "det_T") else None
    n_s = int(getattr(rec, "n_sensors", 1) or 1)
    fl = [("reference", t, np.asarray(res.fault, np.int64), True)] if hasattr(res, "fault") else []
    return [top_view(tracks, title), view_3d(tracks, title), height_velocity(tracks, title),
            error_along_path(t if err_t is None else np.asarray(err_t, float), err_along, sol, title),
            stance_timeline(lanes, title, detector=det),
            fault_timeline(title, n_s, injected_faults(rec), fl, float(t[-1]) if t.size else 0.0)]


def write_figures(out_dir: str | Path, figures: Sequence[Figure], labels: Sequence[str] | None = None
                  ) -> dict[str, dict[str, Any]]:
    """PNG of each figure into out_dir; {label: {"png": file name, "plotly": dict}} (also out_dir/figures.json)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    specs: dict[str, dict[str, Any]] = {}
    for i, f in enumerate(figures):
        save_png(f, out_dir / f"{f.key}.png")
        specs[labels[i] if labels else f.key] = {"png": f"{f.key}.png", "plotly": to_plotly(f), "key": f.key}
    write_specs(out_dir / "figures.json", specs)
    return specs


def write_nav_plots(out_dir: str | Path, rec: Any, res: Any, err_along: np.ndarray | None = None,
                    aligned: np.ndarray | None = None, title: str = "",
                    err_t: np.ndarray | None = None) -> dict[str, Path]:
    """What `nav --plot DIR` writes: top_view, view_3d, height_velocity, error_along_path, stance_timeline and faults
    as PNGs, and index.html with all of them zoomable (self-contained). Returns {key: path}."""
    out_dir = Path(out_dir)
    figs = nav_figures(rec, res, err_along, aligned, title, err_t)
    specs = write_figures(out_dir, figs)
    body = f"<h1>{title or 'navigation'}</h1>" + "".join(
        figure_block(f"fig-{k}", s["plotly"], s["plotly"]["layout"]["title"]["text"], s["png"])
        for k, s in specs.items())
    write_page(out_dir / "index.html", f"pyranav nav: {title}", body)
    out = {k: out_dir / s["png"] for k, s in specs.items()}
    out["index"] = out_dir / "index.html"
    return out
