"""HTML report of a calibration file: parameters in the units people compare (accelerometer bias in mg, scale
errors in ppm of the declared scale, non-orthogonality and mounting in mrad, gyro bias in deg/s and deg/h), the
noise table (Allan white noise N, bias instability B, random walk K per sensor, channel and axis), the acceptance
checks, and figures: residuals per pose, accelerometer and gyroscope parameters with their 1-sigma, gyroscope
residual per turn, orientation coverage, Allan deviation (colour = sensor, line style = axis: 12 distinct curves).

Everything is read from the calibration document (it carries the per-pose residuals and the Allan curves), so a
report can be made at any time from the file alone. The page is self-contained (bench.figures: zoomable plotly
figures, plotly.js inlined); each figure is also a PNG >= 1000 px wide.
"""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import Any

import numpy as np

from bench.figures import (PALETTE, Figure, Line, Panel, Trace, figure_block, save_png, style, to_plotly,
                           write_page, write_specs)
from calibration.session import TARGET_CONE_DEG, TARGETS

G0 = 9.80665
DEG = 180.0 / math.pi
AXES = "xyz"


# ------------------------------------------------------------------------------------------------ unit conversion

def _a(v) -> np.ndarray | None:
    return None if v is None else np.asarray(v, float)


def accel_figures(s: dict) -> dict[str, Any]:
    """One sensor's accelerometer in mg / ppm / mrad: bias (the SI bias / g), scale error of each axis against the
    declared scale ((k * counts_per_mps2 - 1) * 1e6) and the off-diagonal terms (T of imutk, or the symmetric
    matrix's off-diagonal times the declared scale: both dimensionless, shown in mrad)."""
    a = s["accel"]
    cps = float(s["scales_declared"]["accel_counts_per_mps2"])
    out: dict[str, Any] = {
        "bias_mg": _a(a["bias"].get("value_si")) / G0 * 1e3,
        "bias_sigma_mg": (None if a["bias"].get("sigma_si") is None else _a(a["bias"]["sigma_si"]) / G0 * 1e3)}
    if "scale" in a:   # imutk: K diagonal, T off-diagonal (rad)
        out["scale_ppm"] = (_a(a["scale"]["value"]) * cps - 1.0) * 1e6
        out["scale_sigma_ppm"] = _a(a["scale"]["sigma"]) * cps * 1e6
        out["offdiag_names"] = list(a["misalignment"]["names"])
        out["offdiag_mrad"] = _a(a["misalignment"]["value"]) * 1e3
        out["offdiag_sigma_mrad"] = _a(a["misalignment"]["sigma"]) * 1e3
    else:              # full: symmetric S, s_xx s_yy s_zz then s_xy s_xz s_yz ((m/s^2)/count)
        mp = a["matrix_params"]
        v, sg = _a(mp["value"]), _a(mp["sigma"])
        out["scale_ppm"] = (v[:3] * cps - 1.0) * 1e6
        out["scale_sigma_ppm"] = sg[:3] * cps * 1e6
        out["offdiag_names"] = list(mp["names"][3:])
        out["offdiag_mrad"] = v[3:] * cps * 1e3
        out["offdiag_sigma_mrad"] = sg[3:] * cps * 1e3
    r = a["residuals"]
    out["rms_before_mg"] = r["before_rms_mps2"] / G0 * 1e3
    out["rms_after_mg"] = r["after_rms_mps2"] / G0 * 1e3
    out["chi2_per_dof"] = r["chi2_per_dof"]
    return out


def gyro_figures(s: dict) -> dict[str, Any] | None:
    """One sensor's gyroscope: bias (deg/s, and its spread over the poses in deg/h), scale error against the
    declared scale (ppm), misalignment (mrad), turn residual before/after (mrad); None without a gyro fit."""
    g = s.get("gyro")
    if not g:
        return None
    cps = float(s["scales_declared"]["gyro_counts_per_radps"])
    b = g["bias"]
    out: dict[str, Any] = {"bias_dps": _a(b["value_si"]) * DEG,
                           "bias_sigma_dps": None if b.get("sigma") is None else _a(b["sigma"]) / cps * DEG,
                           "pose_spread_dph": None if b.get("pose_spread") is None
                           else _a(b["pose_spread"]) / cps * DEG * 3600.0,
                           "estimated": bool(g.get("matrix_estimated")), "note": g.get("note", "")}
    if g.get("scale"):
        out["scale_ppm"] = (_a(g["scale"]["value"]) * cps - 1.0) * 1e6
        out["scale_sigma_ppm"] = _a(g["scale"]["sigma"]) * cps * 1e6
        out["mis_names"] = list(g["misalignment"]["names"])
        out["mis_mrad"] = _a(g["misalignment"]["value"]) * 1e3
        out["mis_sigma_mrad"] = _a(g["misalignment"]["sigma"]) * 1e3
    if g.get("residuals"):
        out["turn_before_mrad"] = g["residuals"]["before_rms_rad"] * 1e3
        out["turn_after_mrad"] = g["residuals"]["after_rms_rad"] * 1e3
    return out


# Noise in the units of datasheets: accel N ug/sqrt(Hz), B ug, K ug/sqrt(s); gyro N (angle random walk)
# deg/sqrt(h), B deg/h, K (rate random walk) deg/h/sqrt(h). Factors from the document's SI units.
NOISE_UNITS = {
    "accel": {"N": ("ug/sqrt(Hz)", 1e6 / G0), "B": ("ug", 1e6 / G0), "K": ("ug/sqrt(s)", 1e6 / G0)},
    "gyro": {"N": ("deg/sqrt(h)", DEG * 60.0), "B": ("deg/h", DEG * 3600.0), "K": ("deg/h/sqrt(h)", DEG * 3600.0 * 60.0)},
}


def noise_rows(doc: dict) -> list[dict[str, Any]]:
    """[{sensor, channel, axis, N, B, tau_B, K}] in NOISE_UNITS (None where not measured)."""
    rows = []
    for s in doc["sensors"]:
        for ch in ("accel", "gyro"):
            nz = (s.get("noise") or {}).get(ch)
            if not nz:
                continue
            u = NOISE_UNITS[ch]
            for i in range(3):
                rw = nz.get("random_walk")
                rows.append({"sensor": s["id"], "channel": ch, "axis": AXES[i],
                             "N": nz["white_density"][i] * u["N"][1], "B": nz["bias_instability"][i] * u["B"][1],
                             "tau_B": nz["bias_instability_tau_s"][i],
                             "K": None if rw is None else rw[i] * u["K"][1],
                             "sigma_sample_si": nz["sigma_sample"][i], "source": (s.get("noise") or {}).get("source")})
    return rows


# ------------------------------------------------------------------------------------------------ figures

def _sensor_color(i: int) -> str:
    return PALETTE[i % len(PALETTE)]


def fig_residuals(doc: dict) -> Figure:
    p0 = Panel(ylabel="before: |a| - g (mg)", title="before: declared scale, no bias")
    p1 = Panel(ylabel="after: |a| - g (mg)", xlabel="pose", title="after the fit")
    for j, s in enumerate(doc["sensors"]):
        r = s["accel"]["residuals"]
        k = np.arange(1, len(r["per_pose_after_mps2"]) + 1)
        for p, key in ((p0, "per_pose_before_mps2"), (p1, "per_pose_after_mps2")):
            p.traces.append(Trace(k, np.asarray(r[key]) / G0 * 1e3, s["id"], mode="lines+markers",
                                  color=_sensor_color(j), marker="o", size=6))
    return Figure("residuals", "Accelerometer gravity-magnitude residual per pose", [p0, p1], height_px=700)


def _grouped(panel: Panel, names: list[str], per_sensor: list[tuple[str, Any, Any]]) -> None:
    """Parameters of every sensor side by side: one group per parameter name, one colour per sensor."""
    n = max(1, len(per_sensor))
    w = n + 1
    for j, (sid, val, sig) in enumerate(per_sensor):
        if val is None:
            continue
        x = [g * w + j for g in range(len(names))]
        panel.traces.append(Trace(x, val, sid, mode="markers", color=_sensor_color(j), size=8,
                                  error=sig if sig is not None else None))
    panel.xticks = ([g * w + (n - 1) / 2 for g in range(len(names))], names)
    panel.lines.append(Line(0.0, "", color="#888888", dash="solid"))


def fig_accel_params(doc: dict) -> Figure:
    A = [(s["id"], accel_figures(s)) for s in doc["sensors"]]
    pb = Panel(ylabel="bias (mg)", title="accelerometer bias (error bars: 1 sigma)")
    ps = Panel(ylabel="scale error (ppm)", title="scale error against the declared scale")
    po = Panel(ylabel="non-orthogonality (mrad)", title="axis non-orthogonality / cross-coupling")
    _grouped(pb, ["b_x", "b_y", "b_z"], [(i, a["bias_mg"], a["bias_sigma_mg"]) for i, a in A])
    _grouped(ps, ["k_x", "k_y", "k_z"], [(i, a["scale_ppm"], a["scale_sigma_ppm"]) for i, a in A])
    _grouped(po, A[0][1]["offdiag_names"], [(i, a["offdiag_mrad"], a["offdiag_sigma_mrad"]) for i, a in A])
    return Figure("accel_params", "Accelerometer parameters (mg, ppm, mrad)", [pb, ps, po], height_px=900,
                  sharex=False)


def fig_gyro_params(doc: dict) -> Figure | None:
    G = [(s["id"], gyro_figures(s)) for s in doc["sensors"]]
    if not any(g for _, g in G):
        return None
    pb = Panel(ylabel="bias (deg/s)", title="gyroscope bias (error bars: 1 sigma of the mean over the poses)")
    _grouped(pb, ["b_x", "b_y", "b_z"], [(i, g["bias_dps"] if g else None, g["bias_sigma_dps"] if g else None)
                                         for i, g in G])
    panels = [pb]
    if any(g and "scale_ppm" in g for _, g in G):
        ps = Panel(ylabel="scale error (ppm)", title="scale error against the declared scale")
        pm = Panel(ylabel="misalignment (mrad)", title="axis misalignment (T_g off-diagonal)")
        names = next(g["mis_names"] for _, g in G if g and "mis_names" in g)
        _grouped(ps, ["k_x", "k_y", "k_z"], [(i, g.get("scale_ppm") if g else None,
                                               g.get("scale_sigma_ppm") if g else None) for i, g in G])
        _grouped(pm, names, [(i, g.get("mis_mrad") if g else None, g.get("mis_sigma_mrad") if g else None)
                             for i, g in G])
        panels += [ps, pm]
    else:
        pb.note = "bias only: the session has no turns for scale and misalignment"
    return Figure("gyro_params", "Gyroscope parameters (deg/s, ppm, mrad)", panels, height_px=300 * len(panels) + 60,
                  sharex=False)


def fig_turns(doc: dict) -> Figure | None:
    """Gyro: per turn, the angle between predicted and measured gravity after the fit, against the turn's tilt
    (what predicting no rotation leaves)."""
    checks = [c for c in (doc.get("acceptance") or {}).get("checks", []) if c["name"] == "gyro_turn_residual"
              and (c.get("detail") or {}).get("per_turn_after_rad") is not None]
    if not checks:
        return None
    ids = [s["id"] for s in doc["sensors"]]
    p = Panel(xlabel="turn", ylabel="gravity direction error (mrad)", ylog=True,
              title="how well the calibrated rate predicts each turn")
    for c in checks:
        d = c["detail"]
        j = ids.index(c["sensor"]) if c["sensor"] in ids else 0
        k = np.arange(1, len(d["per_turn_after_rad"]) + 1)
        p.traces.append(Trace(k, np.asarray(d["per_turn_after_rad"]) * 1e3, f"{c['sensor']} after",
                              mode="lines+markers", color=_sensor_color(j)))
    d = checks[0]["detail"]
    p.traces.append(Trace(np.arange(1, len(d["per_turn_no_rotation_rad"]) + 1),
                          np.asarray(d["per_turn_no_rotation_rad"]) * 1e3, "tilt of the turn (no-rotation prediction)",
                          color="#000000", dash="dash", envelope=False))
    return Figure("turns", "Gyroscope residual per turn", [p], height_px=480)


def fig_coverage(doc: dict) -> Figure:
    v = np.asarray(doc["session"]["pose_up_body"], float).reshape(-1, 3)
    p = Panel(kind="3d", xlabel="X (forward)", ylabel="Y (left)", zlabel="Z (up)")
    u = np.linspace(0, 2 * np.pi, 73)
    for lat in np.radians([-60, -30, 0, 30, 60]):      # a sphere of parallels and meridians
        p.traces.append(Trace(np.cos(u) * np.cos(lat), np.sin(u) * np.cos(lat), z=np.full(u.size, np.sin(lat)),
                              color="#d0d0d0", width=0.6, envelope=False))
    w = np.linspace(-np.pi / 2, np.pi / 2, 37)
    for lon in np.radians(np.arange(0, 180, 30)):
        p.traces.append(Trace(np.cos(w) * np.cos(lon), np.cos(w) * np.sin(lon), z=np.sin(w), color="#d0d0d0",
                              width=0.6, envelope=False))
    if len(v):
        p.traces.append(Trace(v[:, 0], v[:, 1], "poses (body axis pointing up)", z=v[:, 2], mode="markers",
                              color=PALETTE[0], size=7))
    miss = []
    for d in TARGETS.values():
        d = np.asarray(d, float) / np.linalg.norm(d)
        if not (len(v) and (v @ d).max() >= np.cos(np.radians(TARGET_CONE_DEG))):
            miss.append(d)
    if miss:
        m = np.array(miss)
        p.traces.append(Trace(m[:, 0], m[:, 1], "missing orientation", z=m[:, 2], mode="markers", marker="x",
                              color="#C00000", size=9))
    return Figure("coverage", f"Orientation coverage: {len(v)} poses", [p], height_px=760, sharex=False)


def fig_allan(doc: dict) -> Figure | None:
    """Allan deviation of every sensor and axis: colour = sensor, line style = axis (12 distinct curves per
    channel)."""
    pa = Panel(ylabel="Allan deviation (ug)", xlog=True, ylog=True, title="accelerometer")
    pg = Panel(ylabel="Allan deviation (deg/h)", xlabel="tau (s)", xlog=True, ylog=True, title="gyroscope")
    any_curve = False
    for j, s in enumerate(doc["sensors"]):
        for p, ch, f in ((pa, "accel", 1e6 / G0), (pg, "gyro", DEG * 3600.0)):
            nz = (s.get("noise") or {}).get(ch)
            if not nz or not nz.get("allan"):
                continue
            tau = np.asarray(nz["allan"]["tau_s"], float)
            ad = np.asarray(nz["allan"]["adev"], float).reshape(len(tau), -1) * f
            for a in range(ad.shape[1]):
                st = style(j, a)
                p.traces.append(Trace(tau, np.where(ad[:, a] > 0, ad[:, a], np.nan), f"{s['id']} {AXES[a]}",
                                      color=st["color"], dash=st["dash"], width=1.4, envelope=False))
                any_curve = True
    if not any_curve:
        return None
    return Figure("allan", "Allan deviation (colour = sensor, line style = axis)", [pa, pg], height_px=900)


def figures(doc: dict) -> list[tuple[str, Figure]]:
    out = [("Residuals per pose", fig_residuals(doc)), ("Accelerometer parameters", fig_accel_params(doc)),
           ("Gyroscope parameters", fig_gyro_params(doc)), ("Gyroscope residual per turn", fig_turns(doc)),
           ("Orientation coverage", fig_coverage(doc)), ("Allan deviation", fig_allan(doc))]
    return [(k, f) for k, f in out if f is not None]


# ------------------------------------------------------------------------------------------------ tables

def _fmt(v, digits: int = 4) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float) and not math.isfinite(v):
        return "-"
    return f"{v:.{digits}g}"


def _sig(x: float) -> str:
    """A 1-sigma: two significant digits, no exponent for large values."""
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.2g}"


def _pm(v, s, digits: int = 4) -> str:
    """x, y, z as "v &plusmn; s" each."""
    if v is None:
        return "-"
    sig = [None] * len(v) if s is None else list(s)
    return "<br>".join(f"{AXES[i] if len(v) == 3 else i}: {_fmt(float(x), digits)}" +
                       ("" if sig[i] is None else f" &plusmn; {_sig(float(sig[i]))}") for i, x in enumerate(v))


def acceptance_table(doc: dict) -> str:
    acc = doc.get("acceptance")
    if not acc:
        return "<p>This file carries no acceptance checks (made before they existed).</p>"
    rows = []
    for c in acc["checks"]:
        verdict = {True: "PASS", False: "FAIL", None: "n/a"}[c["pass"]]
        colour = {True: "#dfd", False: "#fbb", None: "#eee"}[c["pass"]]
        lim = "-" if c["limit"] is None else f"{c['relation']} {c['limit']:g} {c['unit']}"
        rows.append(f"<tr style='background:{colour}'><td>{html.escape(c['sensor'])}</td><td>{c['name']}</td>"
                    f"<td class='num'>{_fmt(c['value'])} {c['unit'] if c['value'] is not None else ''}</td>"
                    f"<td>{html.escape(lim)}</td>"
                    f"<td>{verdict}</td><td>{html.escape(c['message'])}</td></tr>")
    head = ("<p><b>All acceptance checks pass.</b></p>" if acc["pass"] else
            f"<p style='color:#b00'><b>FAILED: {html.escape(', '.join(acc['failed']))}</b></p>")
    return (head + "<table><tr><th>sensor</th><th>check</th><th>value</th><th>limit</th><th>result</th>"
            "<th>detail</th></tr>" + "".join(rows) + "</table>")


def accel_table(doc: dict) -> str:
    rows = []
    for s in doc["sensors"]:
        a = accel_figures(s)
        rows.append(f"<tr><td>{html.escape(s['id'])}</td><td class='num'>{_pm(a['bias_mg'], a['bias_sigma_mg'])}</td>"
                    f"<td class='num'>{_pm(a['scale_ppm'], a['scale_sigma_ppm'], 5)}</td>"
                    f"<td class='num'>{'<br>'.join(f'{n}: {_fmt(float(v))} &plusmn; {_sig(float(e))}' for n, v, e in zip(a['offdiag_names'], a['offdiag_mrad'], a['offdiag_sigma_mrad']))}</td>"
                    f"<td class='num'>{a['rms_before_mg']:.2f} &rarr; {a['rms_after_mg']:.4f}</td>"
                    f"<td class='num'>{a['chi2_per_dof']:.2f}</td></tr>")
    return ("<table><tr><th>sensor</th><th>bias (mg)</th><th>scale error (ppm of declared)</th>"
            "<th>non-orthogonality (mrad)</th><th>|a| - g rms before &rarr; after (mg)</th><th>chi2/dof</th></tr>"
            + "".join(rows) + "</table>")


def gyro_table(doc: dict) -> str:
    rows = []
    for s in doc["sensors"]:
        g = gyro_figures(s)
        if g is None:
            rows.append(f"<tr><td>{html.escape(s['id'])}</td><td colspan='5'>no gyroscope calibration</td></tr>")
            continue
        mis = ("<br>".join(f"{n}: {_fmt(float(v))} &plusmn; {_sig(float(e))}"
                           for n, v, e in zip(g["mis_names"], g["mis_mrad"], g["mis_sigma_mrad"]))
               if "mis_mrad" in g else "-")
        turn = (f"{g['turn_before_mrad']:.3g} &rarr; {g['turn_after_mrad']:.3g}" if "turn_after_mrad" in g else "-")
        rows.append(f"<tr><td>{html.escape(s['id'])}</td><td class='num'>{_pm(g['bias_dps'], g['bias_sigma_dps'])}</td>"
                    f"<td class='num'>{_pm(g['pose_spread_dph'], None, 3)}</td>"
                    f"<td class='num'>{_pm(g.get('scale_ppm'), g.get('scale_sigma_ppm'), 5)}</td>"
                    f"<td class='num'>{mis}</td><td class='num'>{turn}</td></tr>")
    return ("<table><tr><th>sensor</th><th>bias (deg/s)</th><th>bias spread over the poses (deg/h)</th>"
            "<th>scale error (ppm of declared)</th><th>misalignment (mrad)</th>"
            "<th>turn residual rms before &rarr; after (mrad)</th></tr>" + "".join(rows) + "</table>")


def mounting_table(doc: dict) -> str:
    rows = []
    for s in doc["sensors"]:
        m = s["mounting"]
        mag = s.get("mag")
        magtxt = "-" if not mag else f"{mag['field_uT']:.1f} uT, coverage {mag['coverage']:.0%}"
        rows.append(f"<tr><td>{html.escape(s['id'])}</td>"
                    f"<td class='num'>{_pm(m['error_from_nominal_mrad'], m.get('sigma_mrad'), 4)}</td>"
                    f"<td class='num'>{_fmt(m.get('resid_rms_mrad'))}</td><td>{'yes' if m.get('measured') else 'no'}"
                    f"</td><td>{magtxt}</td></tr>")
    return ("<table><tr><th>sensor</th><th>mounting error vs nominal (mrad)</th><th>alignment residual rms (mrad)"
            "</th><th>measured</th><th>magnetometer</th></tr>" + "".join(rows) + "</table>")


def noise_table(doc: dict) -> str:
    rows = noise_rows(doc)
    if not rows:
        return "<p>no noise figures in this file</p>"
    u = NOISE_UNITS
    body = []
    for r in rows:
        un = u[r["channel"]]
        body.append(f"<tr><td>{html.escape(r['sensor'])}</td><td>{r['channel']}</td><td>{r['axis']}</td>"
                    f"<td class='num'>{_fmt(r['N'])}</td><td class='num'>{_fmt(r['B'])}</td>"
                    f"<td class='num'>{_fmt(r['tau_B'], 3)}</td><td class='num'>{_fmt(r['K'])}</td>"
                    f"<td>{un['N'][0]}, {un['B'][0]}, {un['K'][0]}</td></tr>")
    src = sorted({str(r["source"]) for r in rows})
    return (f"<p class='small'>From the Allan deviation (IEEE 952 read-outs, calibration/noise.py) of: "
            f"{html.escape('; '.join(src))}. N: white noise density (accel: velocity random walk; gyro: angle random "
            "walk), B: bias instability (min sigma_A / 0.664, at tau_B), K: rate random walk ('-': the recording is "
            "too short to reach it). SI values are in the file and in `calibrate export --format kalibr`.</p>"
            "<table id='noise'><tr><th>sensor</th><th>channel</th><th>axis</th><th>N</th><th>B</th><th>tau_B (s)</th>"
            "<th>K</th><th>units (N, B, K)</th></tr>" + "".join(body) + "</table>")


def write_report(doc: dict, out_dir) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = figures(doc)
    specs = {}
    blocks = []
    for label, f in figs:
        save_png(f, out / f"{f.key}.png")
        spec = to_plotly(f)
        specs[label] = {"png": f"{f.key}.png", "plotly": spec, "key": f.key}
        blocks.append(f"<h2>{html.escape(label)}</h2>" + figure_block(f"fig-{f.key}", spec, f.title, f"{f.key}.png"))
    write_specs(out / "figures.json", specs)
    warn = "".join(f"<li>{html.escape(w)}</li>" for w in doc.get("warnings", [])) or "<li>none</li>"
    body = f"""<h1>Calibration of unit {html.escape(doc['unit_id'])}</h1>
<p>calib_id {doc['calib_id']:#010x}, created {html.escape(doc['created_utc'])}, accelerometer model
{html.escape(doc['model']['accel'])}, {doc['session']['n_poses']} poses at {doc['session']['rate_hz']:.0f} Hz,
solve {doc['session']['solve_time_s']:.2f} s, temperature {doc.get('temperature_C')} &deg;C,
gravity {doc['gravity_mps2']} m/s^2.</p>
<p class='small'>{html.escape(doc['frame'])} Scale errors are relative to the declared scale of the stream
(counts per m/s^2 and per rad/s); the file keeps every parameter in its own units (counts, (m/s^2)/count, rad).</p>
<h2>Accelerometer</h2>{accel_table(doc)}
<h2>Gyroscope</h2>{gyro_table(doc)}
<h2>Mounting and magnetometer</h2>{mounting_table(doc)}
<h2>Noise</h2>{noise_table(doc)}
<h2>Acceptance checks</h2>{acceptance_table(doc)}
<h2>Warnings</h2><ul>{warn}</ul>
{''.join(blocks)}"""
    return write_page(out / "index.html", f"Calibration {doc['unit_id']}", body)
