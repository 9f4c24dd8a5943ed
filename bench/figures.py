"""Figures described once, drawn twice: a static PNG (matplotlib) and a zoomable plotly figure for HTML pages.

A `Figure` is plain data (panels of traces, limit lines, bands and spans), so the same description gives
- `save_png(fig, path)`: a PNG at least 1000 px wide (`WIDTH_PX`), written atomically;
- `to_plotly(fig)`: the plotly figure as a JSON-able dict (data + layout), decimated for the page;
- `html_document(title, body, figures)`: one self-contained HTML page with plotly.js inlined once (no network at
  view time) and each figure drawn when it scrolls into view, so a page with many scenarios opens quickly.
Pages built here: the HIL suite report (hil/report.py), `nav --plot` (bench/plots.py), the calibration report.
A further page (e.g. a trend page over many runs) is `html_document` with its own body and figures.

Colours: `PALETTE` has 10 well-separated colours (Okabe-Ito + 2) and `DASHES` 4 line styles; `style(i, j)` gives
colour i, dash j, so 4 sensors x 3 axes are 12 distinct curves.
"""

from __future__ import annotations

import html as _html
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from common.files import atomic_write, save_figure

WIDTH_PX = 1280           # static images: wide enough to read a 100 s walk (the issue asks >= 1000 px)
DPI = 100
MAX_POINTS = 3000         # per trace on an HTML page (min/max envelope, so peaks and limit crossings survive)
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442", "#000000",
           "#8C564B", "#7F7F7F")
DASHES = ("solid", "dash", "dot", "dashdot")
_MPL_DASH = {"solid": "-", "dash": "--", "dot": ":", "dashdot": "-."}
GREY = "#999999"
LIMIT = "#C00000"


def style(i: int, j: int = 0) -> dict[str, str]:
    """Colour i (sensor), dash j (axis): distinct for len(PALETTE) x len(DASHES) curves."""
    return {"color": PALETTE[i % len(PALETTE)], "dash": DASHES[j % len(DASHES)]}


@dataclass
class Trace:
    x: Any
    y: Any
    name: str = ""
    z: Any = None              # 3-D panels only
    mode: str = "line"         # line | step | markers | lines+markers | bar | barh
    color: str | None = None
    dash: str = "solid"
    width: float = 1.2
    marker: str = "o"          # o | x | | (vertical tick) | s
    size: float = 5.0
    error: Any = None          # symmetric error bars (bar, markers)
    opacity: float = 1.0
    envelope: bool = True      # decimate to a min/max envelope (lines); False: stride (smooth curves)


@dataclass
class Line:
    """A horizontal (axis "y") or vertical (axis "x") reference line, e.g. a criterion's limit."""
    value: float
    label: str = ""
    axis: str = "y"
    color: str = LIMIT
    dash: str = "dash"


@dataclass
class Span:
    """A filled rectangle: x0..x1 over y0..y1 (lanes of a timeline) or, with y0 = y1 = None, the panel height."""
    x0: float
    x1: float
    y0: float | None = None
    y1: float | None = None
    color: str = GREY
    opacity: float = 0.5
    label: str = ""            # legend entry (the first span of a label only)


@dataclass
class Panel:
    traces: list[Trace] = field(default_factory=list)
    title: str = ""
    xlabel: str = ""
    ylabel: str = ""
    zlabel: str = ""
    lines: list[Line] = field(default_factory=list)
    spans: list[Span] = field(default_factory=list)
    kind: str = "2d"           # 2d | 3d
    xlog: bool = False
    ylog: bool = False
    equal: bool = False        # equal x/y scale (top views)
    ylim: tuple[float, float] | None = None
    yticks: tuple[Sequence[float], Sequence[str]] | None = None   # lane labels of a timeline
    xticks: tuple[Sequence[float], Sequence[str]] | None = None   # category labels of a bar chart
    note: str = ""             # a line of text inside the panel (e.g. "no device output")


@dataclass
class Figure:
    key: str                   # file stem (key.png) and element id
    title: str
    panels: list[Panel]
    height_px: int = 520
    sharex: bool = True
    caption: str = ""


# ------------------------------------------------------------------------------------------------ data helpers

def _arr(v: Any) -> np.ndarray:
    return np.asarray(v if v is not None else [], dtype=float).ravel()


def decimate(x: Any, y: Any, n: int = MAX_POINTS, envelope: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """At most ~n points. envelope: per bucket its min and max in time order (what a zoomed-out line shows, peaks
    included); else every k-th point."""
    x, y = _arr(x), _arr(y)
    m = min(x.size, y.size)
    x, y = x[:m], y[:m]
    if m <= n:
        return x, y
    if not envelope:
        k = int(math.ceil(m / n))
        idx = np.r_[np.arange(0, m, k), m - 1]
        return x[idx], y[idx]
    b = int(math.ceil(m / (n // 2)))
    nb = int(math.ceil(m / b))
    yy = np.full(nb * b, np.nan)
    yy[:m] = y
    yy = yy.reshape(nb, b)
    all_nan = np.all(np.isnan(yy), axis=1)
    yy[all_nan] = 0.0   # such a bucket keeps its first sample: NaN, so the line breaks there as it should
    lo, hi = np.nanargmin(yy, axis=1), np.nanargmax(yy, axis=1)
    base = np.arange(nb) * b
    idx = np.unique(np.r_[base + np.minimum(lo, hi), base + np.maximum(lo, hi), m - 1])
    idx = idx[idx < m]
    return x[idx], y[idx]


def step_changes(x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
    """A step signal (stance, flags) as its change points only: exact, and small however long the walk."""
    x, y = _arr(x), _arr(y)
    m = min(x.size, y.size)
    if m == 0:
        return x[:0], y[:0]
    x, y = x[:m], y[:m]
    same = (y[1:] == y[:-1]) | (np.isnan(y[1:]) & np.isnan(y[:-1]))
    keep = np.r_[True, ~same]
    keep[-1] = True
    return x[keep], y[keep]


def intervals(t: Any, on: Any) -> list[tuple[float, float]]:
    """[(t_start, t_end)] where the boolean `on` is true (a run ends at the next sample's time)."""
    t = _arr(t)
    on = np.asarray(on, bool).ravel()[:t.size]
    if not on.any():
        return []
    d = np.diff(np.r_[0, on.astype(np.int8), 0])
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    return [(float(t[s]), float(t[e]) if e < t.size else float(t[-1] + dt)) for s, e in zip(starts, ends)]


def box_3d(p: Panel) -> tuple[list[tuple[float, float]], float]:
    """Axis ranges of a 3-D panel with one scale for x and y (a walk keeps its shape from any angle) and the height
    box ratio: z true to scale when that is between a quarter of the horizontal extent and all of it, else stretched
    or squeezed to that (the z axis has its own ticks)."""
    pts = [np.c_[_arr(t.x), _arr(t.y), _arr(t.z)] for t in p.traces if _arr(t.z).size]
    if not pts:
        return [(-1.0, 1.0)] * 3, 1.0
    a = np.concatenate(pts)
    a = a[np.all(np.isfinite(a), axis=1)]
    if not a.size:
        return [(-1.0, 1.0)] * 3, 1.0
    lo, hi = a.min(axis=0), a.max(axis=0)
    c = (lo + hi) / 2
    h = max(float(np.max(hi[:2] - lo[:2])), 1e-3) * 1.05
    zr = max(float(hi[2] - lo[2]), 1e-3) * 1.05
    zratio = min(max(zr / h, 0.25), 1.0)
    return [(c[0] - h / 2, c[0] + h / 2), (c[1] - h / 2, c[1] + h / 2), (c[2] - zr / 2, c[2] + zr / 2)], zratio


def _num(v: np.ndarray) -> list:
    """Floats for JSON, 6 significant digits, NaN -> None (plotly breaks the line there)."""
    return [None if not math.isfinite(x) else float(f"{x:.6g}") for x in v.tolist()]


# ------------------------------------------------------------------------------------------------ PNG

def save_png(fig: Figure, path: str | Path) -> Path:
    """The figure as a PNG of WIDTH_PX x fig.height_px (atomic write)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = len(fig.panels)
    w_in, h_in = WIDTH_PX / DPI, max(fig.height_px, 200) / DPI
    mfig = plt.figure(figsize=(w_in, h_in))
    axes = []
    for i, p in enumerate(fig.panels):
        if p.kind == "3d":
            ax = mfig.add_subplot(n, 1, i + 1, projection="3d")
        else:
            share = axes[0] if (fig.sharex and axes and fig.panels[0].kind == "2d") else None
            ax = mfig.add_subplot(n, 1, i + 1, sharex=share)
        axes.append(ax)
        _mpl_panel(ax, p)
    mfig.suptitle(fig.title, fontsize=12)
    _layout(mfig, fig)
    out = save_figure(mfig, Path(path), dpi=DPI, pil_kwargs={"compress_level": 2})   # encode time matters more
    plt.close(mfig)
    return out


def _layout(mfig, fig: Figure) -> None:
    """Margins from the figure's own text (tick labels of lanes, titles) instead of tight_layout, which draws the
    whole figure once more just to measure it."""
    h = max(fig.height_px, 200)
    ylab = max([len(str(t)) for p in fig.panels if p.yticks for t in p.yticks[1]] + [8])
    left = min(0.4, (ylab * 7.0 + 70.0) / WIDTH_PX)
    rot = any(p.xticks for p in fig.panels)
    hspace_px = 62.0 + (30.0 if rot else 0.0)
    n = len(fig.panels)
    top = 1.0 - 72.0 / h
    bottom = (52.0 + (30.0 if rot else 0.0)) / h
    hspace = hspace_px * n / max(1.0, (top - bottom) * h - hspace_px * (n - 1)) if n > 1 else 0.2
    mfig.subplots_adjust(left=left, right=0.985, top=top, bottom=bottom, hspace=hspace)


def _mpl_panel(ax, p: Panel) -> None:
    labelled: set[str] = set()
    rows: dict[tuple, list[tuple[float, float]]] = {}   # spans of one row and colour: one collection
    for s in p.spans:
        lab = s.label if s.label and s.label not in labelled else None
        if s.label:
            labelled.add(s.label)
        if s.y0 is None:
            ax.axvspan(s.x0, s.x1, color=s.color, alpha=s.opacity, lw=0, label=lab)
        else:
            key = (s.y0, s.y1, s.color, s.opacity)
            rows.setdefault(key, []).append((s.x0, s.x1 - s.x0))
            if lab:
                ax.fill_between([], [], color=s.color, alpha=s.opacity, lw=0, label=lab)
    for (y0, y1, color, alpha), xs in rows.items():
        ax.broken_barh(xs, (y0, y1 - y0), facecolors=color, alpha=alpha, lw=0)
    for tr in p.traces:
        if tr.mode in ("bar", "barh"):   # categories stay strings
            kw = {"label": tr.name or None, "alpha": tr.opacity, "color": tr.color}
            if tr.mode == "bar":
                ax.bar(list(tr.x), np.asarray(tr.y, float), yerr=None if tr.error is None else _arr(tr.error),
                       capsize=3, **kw)
            else:
                ax.barh(list(tr.y), np.asarray(tr.x, float), **kw)
            continue
        x, y = _arr(tr.x), _arr(tr.y)
        if p.kind == "2d" and tr.mode == "line":   # what a 1280 px line can show (peaks kept)
            x, y = decimate(x, y, 4 * WIDTH_PX, tr.envelope)
        kw: dict[str, Any] = {"label": tr.name or None, "alpha": tr.opacity}
        if tr.color:
            kw["color"] = tr.color
        if p.kind == "3d" and tr.mode == "markers":
            ax.scatter(x, y, _arr(tr.z), marker=tr.marker, s=tr.size ** 2, **kw)
        elif p.kind == "3d":
            ax.plot(x, y, _arr(tr.z), lw=tr.width, ls=_MPL_DASH.get(tr.dash, "-"), **kw)
        elif tr.mode == "step":
            ax.step(x, y, where="post", lw=tr.width, ls=_MPL_DASH.get(tr.dash, "-"), **kw)
        elif tr.mode == "markers":
            err = None if tr.error is None else _arr(tr.error)
            if err is not None:
                ax.errorbar(x, y, yerr=err, fmt=tr.marker, ms=tr.size, capsize=3, **kw)
            else:
                ax.plot(x, y, tr.marker, ms=tr.size, **kw)
        else:
            mk = tr.marker if tr.mode == "lines+markers" else None
            ax.plot(x, y, marker=mk, lw=tr.width, ls=_MPL_DASH.get(tr.dash, "-"), ms=tr.size, **kw)
    for ln in p.lines:
        f = ax.axhline if ln.axis == "y" else ax.axvline
        f(ln.value, color=ln.color, ls=_MPL_DASH.get(ln.dash, "--"), lw=1.0, label=ln.label or None)
    if p.kind == "3d":
        ax.set_zlabel(p.zlabel)
        (xl, yl, zl), zratio = box_3d(p)
        ax.set_xlim(*xl)
        ax.set_ylim(*yl)
        ax.set_zlim(*zl)
        ax.set_box_aspect((1.0, 1.0, zratio))
    if p.xlog:
        ax.set_xscale("log")
    if p.ylog:
        ax.set_yscale("log")
    if p.equal and p.kind == "2d":
        ax.set_aspect("equal", adjustable="datalim")
    if p.ylim:
        ax.set_ylim(*p.ylim)
    if p.yticks:
        ax.set_yticks(list(p.yticks[0]), list(p.yticks[1]))
    if p.xticks:
        ax.set_xticks(list(p.xticks[0]), list(p.xticks[1]), rotation=30, ha="right")
    ax.set_xlabel(p.xlabel)
    ax.set_ylabel(p.ylabel)
    if p.title:
        ax.set_title(p.title, fontsize=10)
    if p.note:
        ax.text(0.5, 0.5, p.note, transform=ax.transAxes, ha="center", va="center", color="#a00")
    if p.kind == "2d":
        ax.grid(True, alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if labels:
        ax.legend(fontsize=7, ncol=min(6, max(1, len(labels) // 4 + 1)), loc="upper right", framealpha=0.8)


# ------------------------------------------------------------------------------------------------ plotly

def _pl_dash(d: str) -> str:
    return {"solid": "solid", "dash": "dash", "dot": "dot", "dashdot": "dashdot"}.get(d, "solid")


def _pl_symbol(m: str) -> str:
    return {"o": "circle", "x": "x", "|": "line-ns-open", "s": "square"}.get(m, "circle")


def _pl_trace(tr: Trace, p: Panel, axes: tuple[str, str] | None, scene: str | None,
              legendgroup: str) -> dict[str, Any]:
    d: dict[str, Any] = {"name": tr.name, "showlegend": bool(tr.name), "opacity": tr.opacity,
                         "legendgroup": legendgroup + tr.name}
    if scene:
        x, y, z = _arr(tr.x), _arr(tr.y), _arr(tr.z)
        if x.size > MAX_POINTS // 2:
            k = int(math.ceil(x.size / (MAX_POINTS // 2)))
            x, y, z = x[::k], y[::k], z[::k]
        d.update(type="scatter3d", x=_num(x), y=_num(y), z=_num(z), scene=scene)
        if tr.mode == "markers":
            d.update(mode="markers", marker={"symbol": "x" if tr.marker == "x" else "circle", "size": tr.size,
                                             "color": tr.color})
        else:
            d.update(mode="lines", line={"width": max(2.0, tr.width * 2), "color": tr.color,
                                         "dash": _pl_dash(tr.dash)})
        return d
    d.update(xaxis=axes[0], yaxis=axes[1])
    if tr.mode in ("bar", "barh"):
        x, y = list(np.asarray(tr.x).ravel()), list(np.asarray(tr.y).ravel())
        x = [v if isinstance(v, str) else float(v) for v in x]
        y = [v if isinstance(v, str) else float(v) for v in y]
        d.update(type="bar", x=x, y=y, orientation="h" if tr.mode == "barh" else "v",
                 marker={"color": tr.color})
        if tr.error is not None:
            d["error_y"] = {"type": "data", "array": _num(_arr(tr.error)), "visible": True}
        return d
    if tr.mode == "step":
        x, y = step_changes(tr.x, tr.y)
        d.update(type="scatter", mode="lines", x=_num(x), y=_num(y),
                 line={"shape": "hv", "width": tr.width, "color": tr.color, "dash": _pl_dash(tr.dash)})
        return d
    x, y = decimate(tr.x, tr.y, MAX_POINTS, tr.envelope and tr.mode == "line")
    d.update(type="scattergl" if x.size > 20000 else "scatter", x=_num(x), y=_num(y))
    if tr.mode in ("markers", "lines+markers"):
        d["mode"] = tr.mode
        d["marker"] = {"symbol": _pl_symbol(tr.marker), "size": tr.size, "color": tr.color}
        if tr.error is not None:
            d["error_y"] = {"type": "data", "array": _num(_arr(tr.error)), "visible": True}
        if tr.mode == "lines+markers":
            d["line"] = {"width": tr.width, "color": tr.color, "dash": _pl_dash(tr.dash)}
    else:
        d["mode"] = "lines"
        d["line"] = {"width": tr.width, "color": tr.color, "dash": _pl_dash(tr.dash)}
    return d


def to_plotly(fig: Figure) -> dict[str, Any]:
    """The figure as a plotly JSON dict {"data": [...], "layout": {...}}, panels stacked, x shared if 2-D."""
    n = len(fig.panels)
    gap = 0.09 if n > 1 else 0.0
    h = (1.0 - gap * (n - 1)) / n
    data: list[dict[str, Any]] = []
    layout: dict[str, Any] = {
        "title": {"text": fig.title, "font": {"size": 15}}, "height": max(fig.height_px, 260),
        "margin": {"l": 70, "r": 30, "t": 60, "b": 50}, "hovermode": "closest",
        "legend": {"font": {"size": 10}}, "shapes": [], "annotations": [], "template": "plotly_white"}
    first_x = None
    for i, p in enumerate(fig.panels):
        top = 1.0 - i * (h + gap)
        dom = [max(0.0, top - h), top]
        if p.kind == "3d":
            sc = "scene" if i == 0 else f"scene{i + 1}"
            (xl, yl, zl), zratio = box_3d(p)
            layout[sc] = {"domain": {"x": [0, 1], "y": dom}, "aspectmode": "manual",
                          "aspectratio": {"x": 1, "y": 1, "z": zratio},
                          "xaxis": {"title": {"text": p.xlabel}, "range": list(xl)},
                          "yaxis": {"title": {"text": p.ylabel}, "range": list(yl)},
                          "zaxis": {"title": {"text": p.zlabel}, "range": list(zl)}}
            data += [_pl_trace(tr, p, None, sc, f"{i}:") for tr in p.traces]
            continue
        xa, ya = ("x", "y") if i == 0 else (f"x{i + 1}", f"y{i + 1}")
        xk, yk = "xaxis" + xa[1:], "yaxis" + ya[1:]
        xax: dict[str, Any] = {"anchor": ya, "title": {"text": p.xlabel}, "type": "log" if p.xlog else "linear",
                               "showline": True, "mirror": True, "linecolor": "#888"}
        if fig.sharex and first_x and not p.xticks:
            xax["matches"] = first_x
        first_x = first_x or xa
        if p.xticks:
            xax.update(tickvals=list(p.xticks[0]), ticktext=list(p.xticks[1]))
        yax: dict[str, Any] = {"anchor": xa, "domain": dom, "title": {"text": p.ylabel},
                               "type": "log" if p.ylog else "linear", "showline": True, "mirror": True,
                               "linecolor": "#888"}
        if p.equal:
            yax.update(scaleanchor=xa, scaleratio=1)
        if p.ylim:
            yax["range"] = list(p.ylim)
        if p.yticks:
            yax.update(tickvals=list(p.yticks[0]), ticktext=list(p.yticks[1]))
        layout[xk], layout[yk] = xax, yax
        if p.title:
            layout["annotations"].append({"text": f"<b>{_html.escape(p.title)}</b>", "xref": "paper",
                                          "yref": "paper", "x": 0.0, "y": dom[1], "xanchor": "left",
                                          "yanchor": "bottom", "showarrow": False, "font": {"size": 12}})
        if p.note:
            layout["annotations"].append({"text": _html.escape(p.note), "xref": f"{xa} domain",
                                          "yref": f"{ya} domain", "x": 0.5, "y": 0.5, "showarrow": False,
                                          "font": {"color": "#a00"}})
        labelled: set[str] = set()
        for s in p.spans:
            shape = {"type": "rect", "xref": xa, "x0": s.x0, "x1": s.x1, "fillcolor": s.color, "opacity": s.opacity,
                     "line": {"width": 0}, "layer": "below"}
            if s.y0 is None:
                shape.update(yref=f"{ya} domain", y0=0, y1=1)
            else:
                shape.update(yref=ya, y0=s.y0, y1=s.y1)
            layout["shapes"].append(shape)
            if s.label and s.label not in labelled:   # a legend entry for the kind of span
                labelled.add(s.label)
                data.append({"type": "scatter", "mode": "markers", "x": [None], "y": [None], "name": s.label,
                             "marker": {"symbol": "square", "size": 12, "color": s.color, "opacity": s.opacity},
                             "xaxis": xa, "yaxis": ya, "showlegend": True})
        for ln in p.lines:
            if ln.axis == "y":
                shape = {"type": "line", "xref": f"{xa} domain", "x0": 0, "x1": 1, "yref": ya, "y0": ln.value,
                         "y1": ln.value}
            else:
                shape = {"type": "line", "yref": f"{ya} domain", "y0": 0, "y1": 1, "xref": xa, "x0": ln.value,
                         "x1": ln.value}
            shape["line"] = {"color": ln.color, "dash": _pl_dash(ln.dash), "width": 1.5}
            layout["shapes"].append(shape)
            if ln.label:
                ann = {"text": _html.escape(ln.label), "showarrow": False, "font": {"color": ln.color, "size": 10}}
                if ln.axis == "y":
                    ann.update(xref=f"{xa} domain", x=1.0, xanchor="right", yref=ya, y=ln.value, yanchor="bottom")
                else:
                    ann.update(yref=f"{ya} domain", y=1.0, yanchor="top", xref=xa, x=ln.value, xanchor="left")
                layout["annotations"].append(ann)
        data += [_pl_trace(tr, p, (xa, ya), None, f"{i}:") for tr in p.traces]
    return {"data": data, "layout": layout}


def write_figure(fig: Figure, out_dir: str | Path) -> tuple[Path, dict[str, Any]]:
    """PNG into out_dir/KEY.png; returns (png path, plotly dict)."""
    return save_png(fig, Path(out_dir) / f"{fig.key}.png"), to_plotly(fig)


def write_specs(path: str | Path, specs: dict[str, dict[str, Any]]) -> Path:
    """The plotly dicts of a folder's figures ({label: {"png": name, "plotly": dict}}) as compact JSON, so a report
    page can be rebuilt (or merged from shards) without the data that made them."""
    return atomic_write(path, json.dumps(specs, separators=(",", ":"), allow_nan=False) + "\n")


def read_specs(path: str | Path) -> dict[str, dict[str, Any]]:
    """write_specs' file; {} when absent or unreadable (the page then falls back to the PNGs)."""
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    return d if isinstance(d, dict) else {}


# ------------------------------------------------------------------------------------------------ HTML

_plotly_js_cache: list[str] = []


def plotly_js() -> str:
    """plotly.js as shipped in the plotly package (no network)."""
    if not _plotly_js_cache:
        from plotly.offline import get_plotlyjs
        _plotly_js_cache.append(get_plotlyjs())
    return _plotly_js_cache[0]


BASE_CSS = """body{font-family:sans-serif;margin:1.5em;color:#222} table{border-collapse:collapse;margin:.5em 0}
td,th{border:1px solid #ccc;padding:3px 8px;text-align:left;font-size:13px} th{background:#f2f2f2}
nav.pn{margin-bottom:1em} nav.pn a{margin-right:1.2em}
.pn-fig{margin:8px 0;max-width:1400px} .pn-plot{width:100%;min-height:260px;border:1px solid #eee}
figcaption{font-size:90%;color:#555} .small{color:#555;font-size:90%} pre.err{background:#fee;padding:6px}
.flaky{background:#ffe;padding:6px} td.num{text-align:right;font-variant-numeric:tabular-nums}"""

# Each figure is drawn when it comes near the viewport (many scenarios stay fast to open); printing draws all.
_RENDER_JS = """(function(){
var cfg={responsive:true,displaylogo:false,toImageButtonOptions:{format:'png',scale:2}};
function draw(el){if(el.getAttribute('data-drawn'))return;el.setAttribute('data-drawn','1');
var src=document.getElementById(el.getAttribute('data-spec'));var spec=JSON.parse(src.textContent);
Plotly.newPlot(el,spec.data,spec.layout,cfg);}
window.pyranavDrawAll=function(){document.querySelectorAll('.pn-plot').forEach(draw);};
var els=document.querySelectorAll('.pn-plot');
if('IntersectionObserver' in window){var io=new IntersectionObserver(function(es){es.forEach(function(e){
if(e.isIntersecting){io.unobserve(e.target);draw(e.target);}});},{rootMargin:'400px'});
els.forEach(function(el){io.observe(el);});}else{window.pyranavDrawAll();}
window.addEventListener('beforeprint',window.pyranavDrawAll);
})();"""


def _script_json(obj: Any) -> str:
    """JSON safe inside <script>: no '</' can close the element."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")


def figure_block(fig_id: str, spec: dict[str, Any] | None, caption: str = "", png: str | None = None) -> str:
    """A figure of a page: the interactive plot (spec = plotly dict) or, without one, the PNG; with a link to the
    static PNG either way. Pass the returned HTML into html_document's body."""
    cap = _html.escape(caption)
    link = f" &middot; <a href='{_html.escape(png)}'>PNG</a>" if png else ""
    if spec is None:
        if not png:
            return ""
        return (f"<figure class='pn-fig'><img src='{_html.escape(png)}' style='max-width:100%'>"
                f"<figcaption>{cap}</figcaption></figure>")
    sid = f"spec-{fig_id}"
    h = int(spec.get("layout", {}).get("height", 450))
    return (f"<figure class='pn-fig'><div class='pn-plot' id='{_html.escape(fig_id)}' data-spec='{sid}' "
            f"style='height:{h}px'></div><script type='application/json' id='{sid}'>{_script_json(spec)}</script>"
            f"<figcaption>{cap}{link}</figcaption></figure>")


def html_document(title: str, body: str, *, nav: Sequence[tuple[str, str]] = (), css: str = "",
                  with_plots: bool = True) -> str:
    """A self-contained page: the body (with figure_block()s), plotly.js inlined once, the drawing script."""
    links = "".join(f"<a href='{_html.escape(h)}'>{_html.escape(t)}</a>" for t, h in nav)
    navhtml = f"<nav class='pn'>{links}</nav>" if links else ""
    scripts = ""
    if with_plots and "class='pn-plot'" in body:
        scripts = f"<script>{plotly_js()}</script><script>{_RENDER_JS}</script>"
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{_html.escape(title)}</title>"
            f"<meta name='viewport' content='width=device-width,initial-scale=1'>"
            f"<style>{BASE_CSS}{css}</style></head><body>{navhtml}{body}{scripts}</body></html>\n")


def write_page(path: str | Path, title: str, body: str, **kw: Any) -> Path:
    return atomic_write(path, html_document(title, body, **kw))
