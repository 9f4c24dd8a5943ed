"""HTML report with PNG plots for a calibration file: the acceptance checks (value, limit, pass/fail), residuals per
pose before/after and per turn (gyro), orientation coverage on a sphere, Allan deviation. Everything is read from the calibration document (it carries the per-pose residuals and the
Allan curves), so a report can be made at any time from the file alone."""

from __future__ import annotations

import html
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from calibration.session import TARGET_CONE_DEG, TARGETS  # noqa: E402
from common.files import atomic_write, save_figure  # noqa: E402


def _save(fig, path: Path) -> None:
    save_figure(fig, path, dpi=90)
    plt.close(fig)


def plot_residuals(doc: dict, path: Path) -> None:
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for s in doc["sensors"]:
        r = s["accel"]["residuals"]
        k = np.arange(1, len(r["per_pose_after_mps2"]) + 1)
        ax0.plot(k, np.asarray(r["per_pose_before_mps2"]) / 9.80665 * 1e3, "o-", label=s["id"])
        ax1.plot(k, np.asarray(r["per_pose_after_mps2"]) / 9.80665 * 1e3, "o-", label=s["id"])
    ax0.set_ylabel("before: |a| - g (mg)")
    ax0.set_title("Accelerometer gravity-magnitude residual per pose (before: declared scale, no bias)")
    ax1.set_ylabel("after: |a| - g (mg)")
    ax1.set_xlabel("pose")
    for ax in (ax0, ax1):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def plot_coverage(doc: dict, path: Path) -> None:
    v = np.asarray(doc["session"]["pose_up_body"], float)
    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="3d")
    u, w = np.mgrid[0:2 * np.pi:30j, 0:np.pi:15j]
    ax.plot_wireframe(np.cos(u) * np.sin(w), np.sin(u) * np.sin(w), np.cos(w), color="0.85", linewidth=0.5)
    if len(v):
        ax.scatter(v[:, 0], v[:, 1], v[:, 2], color="tab:blue", s=40, label="poses (body axis pointing up)")
    miss = []
    for name, d in TARGETS.items():
        d = np.asarray(d, float) / np.linalg.norm(d)
        covered = len(v) and (v @ d).max() >= np.cos(np.radians(TARGET_CONE_DEG))
        if not covered:
            miss.append(d)
    if miss:
        m = np.array(miss)
        ax.scatter(m[:, 0], m[:, 1], m[:, 2], color="tab:red", marker="x", s=60, label="missing orientation")
    ax.set_xlabel("X (forward)")
    ax.set_ylabel("Y (left)")
    ax.set_zlabel("Z (up)")
    ax.set_box_aspect((1, 1, 1))
    ax.set_title(f"Orientation coverage: {len(v)} poses")
    ax.legend(loc="lower left", fontsize=8)
    _save(fig, path)


def plot_allan(doc: dict, path: Path) -> bool:
    fig, axs = plt.subplots(1, 2, figsize=(11, 4.5))
    any_curve = False
    for s in doc["sensors"]:
        for ax, ch, unit, f in ((axs[0], "accel", "m/s^2", 1.0), (axs[1], "gyro", "deg/h", 180 / np.pi * 3600)):
            nz = (s.get("noise") or {}).get(ch)
            if not nz or not nz.get("allan"):
                continue
            tau = np.asarray(nz["allan"]["tau_s"])
            ad = np.asarray(nz["allan"]["adev"]) * f
            for a in range(ad.shape[1]):
                ax.loglog(tau, ad[:, a], label=f"{s['id']} {'xyz'[a]}", alpha=0.8)
            ax.set_ylabel(f"Allan deviation ({unit})")
            any_curve = True
    for ax, t in zip(axs, ("Accelerometer", "Gyroscope")):
        ax.set_xlabel("tau (s)")
        ax.set_title(t)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    _save(fig, path)
    return any_curve


def plot_turns(doc: dict, path: Path) -> bool:
    """Gyro: per turn, the angle between predicted and measured gravity after the fit, against the turn's tilt
    (what predicting no rotation leaves)."""
    checks = [c for c in (doc.get("acceptance") or {}).get("checks", []) if c["name"] == "gyro_turn_residual"
              and (c.get("detail") or {}).get("per_turn_after_rad") is not None]
    if not checks:
        return False
    fig, ax = plt.subplots(figsize=(9, 3.5))
    for c in checks:
        d = c["detail"]
        k = np.arange(1, len(d["per_turn_after_rad"]) + 1)
        ax.semilogy(k, np.asarray(d["per_turn_after_rad"]) * 1e3, "o-", label=f"{c['sensor']} after")
    d = checks[0]["detail"]
    ax.semilogy(np.arange(1, len(d["per_turn_no_rotation_rad"]) + 1), np.asarray(d["per_turn_no_rotation_rad"]) * 1e3,
                "k--", label="tilt of the turn (no-rotation prediction)")
    ax.set_xlabel("turn")
    ax.set_ylabel("gravity direction error (mrad)")
    ax.set_title("Gyroscope: how well the calibrated rate predicts each turn")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, path)
    return True


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{v:.4g}"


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
                    f"<td>{_fmt(c['value'])} {c['unit'] if c['value'] is not None else ''}</td>"
                    f"<td>{html.escape(lim)}</td>"
                    f"<td>{verdict}</td><td>{html.escape(c['message'])}</td></tr>")
    head = ("<p><b>All acceptance checks pass.</b></p>" if acc["pass"] else
            f"<p style='color:#b00'><b>FAILED: {html.escape(', '.join(acc['failed']))}</b></p>")
    return (head + "<table><tr><th>sensor</th><th>check</th><th>value</th><th>limit</th><th>result</th>"
            "<th>detail</th></tr>" + "".join(rows) + "</table>")


def _vec(v, f=1.0, fmt="{:.4g}") -> str:
    return "[" + ", ".join(fmt.format(x * f) for x in v) + "]" if v is not None else "-"


def write_report(doc: dict, out_dir) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plot_residuals(doc, out / "residuals.png")
    plot_coverage(doc, out / "coverage.png")
    has_allan = plot_allan(doc, out / "allan.png")
    has_turns = plot_turns(doc, out / "turns.png")
    rows = []
    for s in doc["sensors"]:
        a = s["accel"]
        r = a["residuals"]
        mis = a.get("misalignment", a.get("matrix_params", {}))
        g = s.get("gyro") or {}
        m = s["mounting"]
        mag = s.get("mag")
        magtxt = "-" if not mag else f"{mag['field_uT']:.1f} uT, coverage {mag['coverage']:.0%}"
        rows.append(
            f"<tr><td>{html.escape(s['id'])}</td>"
            f"<td>{_vec(a['bias']['value'])} &plusmn; {_vec(a['bias']['sigma'])} counts</td>"
            f"<td>{_vec(a.get('scale', {}).get('value'))} &plusmn; {_vec(a.get('scale', {}).get('sigma'))}</td>"
            f"<td>{_vec(mis.get('value'), 1e3)} &plusmn; {_vec(mis.get('sigma'), 1e3)} mrad</td>"
            f"<td>{r['before_rms_mps2'] / 9.80665 * 1e3:.2f} &rarr; {r['after_rms_mps2'] / 9.80665 * 1e3:.4f} mg"
            f" (chi2/dof {r['chi2_per_dof']:.2f})</td>"
            f"<td>{_vec(g.get('bias', {}).get('value_si'), 180 / np.pi, '{:.3f}')} deg/s</td>"
            f"<td>{_vec((g.get('scale') or {}).get('value'), 1, '{:.5g}')}</td>"
            f"<td>{_vec(m['error_from_nominal_mrad'], 1, '{:.2f}')} &plusmn; {_vec(m['sigma_mrad'], 1, '{:.3f}')}"
            f" mrad</td>"
            f"<td>{magtxt}</td></tr>")
    warn = "".join(f"<li>{html.escape(w)}</li>" for w in doc.get("warnings", [])) or "<li>none</li>"
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>Calibration {html.escape(doc['unit_id'])}</title>
<style>body{{font-family:sans-serif;margin:2em}} table{{border-collapse:collapse}} td,th{{border:1px solid #ccc;
padding:4px 8px;font-size:13px}} th{{background:#eee}}</style></head><body>
<h1>Calibration of unit {html.escape(doc['unit_id'])}</h1>
<p>calib_id {doc['calib_id']:#010x}, created {html.escape(doc['created_utc'])}, accelerometer model
{html.escape(doc['model']['accel'])}, {doc['session']['n_poses']} poses at {doc['session']['rate_hz']:.0f} Hz,
solve {doc['session']['solve_time_s']:.2f} s, temperature {doc.get('temperature_C')} &deg;C,
gravity {doc['gravity_mps2']} m/s^2.</p>
<p><small>{html.escape(doc['frame'])}</small></p>
<table><tr><th>sensor</th><th>accel bias</th><th>accel scale ((m/s^2)/count)</th><th>non-orthogonality</th>
<th>|a|-g rms before &rarr; after</th><th>gyro bias</th><th>gyro scale ((rad/s)/count)</th><th>mounting error vs nominal</th><th>magnetometer</th></tr>
{''.join(rows)}</table>
<h2>Acceptance checks</h2>{acceptance_table(doc)}
<h2>Warnings</h2><ul>{warn}</ul>
<h2>Residuals per pose</h2><img src="residuals.png">
{'<h2>Gyroscope residual per turn</h2><img src="turns.png">' if has_turns else ''}
<h2>Orientation coverage</h2><img src="coverage.png">
<h2>Allan deviation</h2>{'<img src="allan.png">' if has_allan else '<p>no noise data</p>'}
</body></html>
"""
    atomic_write(out / "index.html", page)
    return out / "index.html"
