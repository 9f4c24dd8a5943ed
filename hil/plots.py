"""PNG plots of one scenario (matplotlib, Agg: no display needed).

top.png        top view (ENU x/y): truth (if any), reference, device
diff.png       device minus reference over time: |dp| and components, attitude angle
stance.png     stance timeline: reference vs device (per sample, from the stance bitmap), disagreements marked
link.png       link counters (device and bench side)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hil import criteria as C  # noqa: E402
from common.files import save_figure  # noqa: E402


def _save(fig, path: Path) -> str:
    save_figure(fig, path, dpi=80)
    plt.close(fig)
    return str(path)


def scenario_plots(out_dir: Path, name: str, rec: Any, ref: C.RefTrack, dev: C.DeviceTrack,
                   counters: dict[str, Any]) -> dict[str, str]:
    out_dir = Path(out_dir)
    plots: dict[str, str] = {}
    # top view
    fig, ax = plt.subplots(figsize=(6, 5))
    tr = getattr(rec, "truth", None)
    if tr is not None and tr.p.shape[0]:
        p = tr.p - tr.p[0]
        ax.plot(p[:, 0], p[:, 1], color="0.6", lw=2.5, label="truth (from start)")
    ax.plot(ref.pos[:, 0], ref.pos[:, 1], color="C0", lw=1.2, label="reference")
    if dev.n_outputs:
        ax.plot(dev.pos[:, 0], dev.pos[:, 1], color="C3", lw=0.8, ls="--", label="device")
        ax.plot(dev.pos[-1, 0], dev.pos[-1, 1], "C3x")
    ax.plot(0, 0, "ko", ms=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("East x (m)")
    ax.set_ylabel("North y (m)")
    ax.set_title(f"{name}: top view")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    plots["top view"] = _save(fig, out_dir / "top.png")
    # device - reference
    cmp = C.compare_device_reference(dev, ref) if dev.n_outputs else None
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    if cmp is not None and cmp["outputs_compared"]:
        t = cmp["t"] - ref.t[0]
        d = cmp["dpos"]
        a1.plot(t, np.linalg.norm(d, axis=1) * 100, "k", lw=1, label="|dp|")
        for i, lab in enumerate("xyz"):
            a1.plot(t, d[:, i] * 100, lw=0.6, label=f"d{lab}")
        a2.plot(t, cmp["datt_deg"], "C2", lw=0.8)
    a1.set_ylabel("position (cm)")
    a1.legend(fontsize=7, ncol=4)
    a1.set_title(f"{name}: device minus reference")
    a2.set_ylabel("attitude (deg)")
    a2.set_xlabel("time (s)")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    plots["device - reference"] = _save(fig, out_dir / "diff.png")
    # stance
    fig, ax = plt.subplots(figsize=(7, 2.6))
    n = ref.t.size
    t = ref.t - ref.t[0]
    ax.fill_between(t, 0, ref.stance.astype(float), step="post", color="C0", alpha=0.35, label="reference")
    ds = dev.stance_samples[:n].astype(float)
    ds[ds < 0] = np.nan
    ax.step(t[:ds.size], ds * 0.8 + 0.1, where="post", color="C3", lw=0.6, label="device (x0.8)")
    dis = np.nonzero((dev.stance_samples[:n] >= 0) & (dev.stance_samples[:n] != ref.stance[:dev.stance_samples[:n].size]))[0]
    if dis.size:
        ax.plot(t[dis], np.full(dis.size, 1.05), "k|", ms=6, label=f"disagree ({dis.size})")
    ax.set_ylim(-0.05, 1.15)
    ax.set_xlabel("time (s)")
    ax.set_yticks([0, 1])
    ax.set_title(f"{name}: stance")
    ax.legend(fontsize=7, loc="lower right")
    plots["stance timeline"] = _save(fig, out_dir / "stance.png")
    # link counters
    fig, ax = plt.subplots(figsize=(6, 2.8))
    keys = [k for k in ("frames_ok", "nav_outputs", "expected_outputs", "crc_errors", "injected_crc_errors",
                        "frame_errors", "seq_gaps", "overruns", "dropped", "host_decode_errors") if k in counters]
    vals = [float(counters[k] or 0) for k in keys]
    ax.barh(keys, [max(v, 0.0) for v in vals], color=["C0" if "error" not in k and k not in
                                                      ("seq_gaps", "overruns", "dropped") else "C3" for k in keys])
    for i, v in enumerate(vals):
        ax.text(max(v, 0.0), i, f" {int(v)}", va="center", fontsize=7)
    ax.set_xscale("symlog")
    ax.set_title(f"{name}: link counters")
    fig.tight_layout()
    plots["link counters"] = _save(fig, out_dir / "link.png")
    return plots
