"""Pass criteria of a scenario: each configured limit becomes one `Criterion` with its measured figure.

Inputs (plain numpy arrays, so the checks can be tested without a board):
    DeviceTrack   what the board returned (nav outputs at decimated samples + per-sample stance from the bitmap)
    RefTrack      the reference pipeline on the very same stream, one row per input sample
    truth         optional bench.recording.Truth
    link          dict of link counters (device status + host side)
The comparisons (max difference, agreement %) live here; the navigation metrics (E_return, e_dist) are the
reference package's (reference.metrics), computed on the device trajectory exactly as on the reference's.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np


@dataclass
class Criterion:
    name: str                 # "group.key", e.g. "device_vs_reference.max_position_m"
    value: float | None       # measured figure (None = could not be measured -> fails)
    limit: float
    op: str                   # "<=" or ">="
    unit: str = ""
    passed: bool = False
    detail: str = ""

    def message(self) -> str:
        if self.value is None:
            return f"{self.name}: not measured ({self.detail or 'no data'})"
        v, lim = self.value, self.limit
        state = "ok" if self.passed else "FAILED"
        by = ""
        if not self.passed and math.isfinite(v):
            diff = (v - lim) if self.op == "<=" else (lim - v)
            by = f", off by {diff:.4g} {self.unit}".rstrip()
        extra = f" ({self.detail})" if self.detail else ""
        return f"{self.name}: {v:.4g} {self.unit} (limit {self.op} {lim:g}){by} {state}{extra}".replace("  ", " ")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        if d["value"] is not None and not math.isfinite(d["value"]):
            d["value"] = str(d["value"])
        return d


def check(name: str, value: float | None, limit: float, op: str, unit: str = "", detail: str = "") -> Criterion:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return Criterion(name, None if value is None else float("nan"), float(limit), op, unit, False,
                         detail or "not measured")
    v = float(value)
    ok = v <= limit if op == "<=" else v >= limit
    return Criterion(name, v, float(limit), op, unit, bool(ok), detail)


@dataclass
class DeviceTrack:
    sample_seq: np.ndarray            # (K,) index of the input sample each output reflects (0-based)
    pos: np.ndarray                   # (K, 3)
    vel: np.ndarray                   # (K, 3)
    quat: np.ndarray                  # (K, 4)
    fault_mask: np.ndarray            # (K,) bit i = sensor i excluded
    stance: np.ndarray                # (K,) stance at sample_seq
    stance_samples: np.ndarray        # (N,) int8 per input sample: 1/0, -1 = not reported
    parity: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def n_outputs(self) -> int:
        return int(self.sample_seq.size)


@dataclass
class RefTrack:
    t: np.ndarray                     # (N,) s, input sample times
    pos: np.ndarray                   # (N, 3)
    vel: np.ndarray                   # (N, 3)
    quat: np.ndarray                  # (N, 4)
    stance: np.ndarray                # (N,) bool
    fault_mask: np.ndarray            # (N,) bit i = sensor i excluded on any channel


def quat_angle_deg(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Rotation angle between unit quaternions, row by row (sign-insensitive)."""
    a = np.asarray(q1, float)
    b = np.asarray(q2, float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    d = np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0)
    return np.degrees(2.0 * np.arccos(d))


def compare_device_reference(dev: DeviceTrack, ref: RefTrack) -> dict[str, Any]:
    """Per-output differences (arrays) and summary figures."""
    n = ref.pos.shape[0]
    idx = dev.sample_seq.astype(np.int64)
    ok = (idx >= 0) & (idx < n)
    idx = idx[ok]
    dpos = dev.pos[ok] - ref.pos[idx]
    dvel = dev.vel[ok] - ref.vel[idx]
    datt = quat_angle_deg(dev.quat[ok], ref.quat[idx])
    known = dev.stance_samples[:n] >= 0
    m = min(dev.stance_samples.size, n)
    known = dev.stance_samples[:m] >= 0
    agree = (dev.stance_samples[:m][known] == ref.stance[:m][known].astype(np.int8))
    res = {
        "t": ref.t[idx], "dpos": dpos, "dvel": dvel, "datt_deg": datt,
        "max_position_m": float(np.max(np.linalg.norm(dpos, axis=1))) if idx.size else None,
        "max_velocity_mps": float(np.max(np.linalg.norm(dvel, axis=1))) if idx.size else None,
        "max_attitude_deg": float(np.max(datt)) if idx.size else None,
        "stance_agreement_pct": float(100.0 * agree.mean()) if agree.size else None,
        "stance_known_pct": float(100.0 * known.mean()) if known.size else 0.0,
        "outputs_compared": int(idx.size),
    }
    return res


def _fault_figures(dev: DeviceTrack, t0_us: int, t_us: np.ndarray, spec: dict[str, Any]) -> dict[str, Any]:
    s = int(spec["sensor"])
    at = float(spec["at_s"])
    bit = (dev.fault_mask.astype(np.int64) >> s) & 1
    idx = np.clip(dev.sample_seq.astype(np.int64), 0, t_us.size - 1)
    t = (t_us[idx] - t0_us) * 1e-6
    flagged = np.nonzero((bit == 1) & (t >= at))[0]
    before = np.nonzero((dev.fault_mask.astype(np.int64) != 0) & (t < at))[0]
    out: dict[str, Any] = {"false_alarms": int(before.size),
                           "first_false_alarm_s": float(t[before[0]]) if before.size else None}
    if flagged.size:
        k = flagged[0]
        out["flag_delay_ms"] = float((t[k] - at) * 1e3)
        after = bit[k:]
        out["excluded_pct"] = float(100.0 * after.mean())
    else:
        out["flag_delay_ms"] = None
        out["excluded_pct"] = 0.0
    return out


def evaluate(criteria: dict[str, dict[str, Any]], *, dev: DeviceTrack | None, ref: RefTrack | None,
             t_us: np.ndarray, truth_metrics_dev: dict[str, Any] | None, link: dict[str, Any],
             expected_outputs: int | None) -> tuple[list[Criterion], dict[str, Any]]:
    """All configured criteria -> (list of Criterion, figures dict for the report)."""
    out: list[Criterion] = []
    figures: dict[str, Any] = {}
    dvr = criteria.get("device_vs_reference")
    if dvr is not None:
        cmp = compare_device_reference(dev, ref) if dev is not None and ref is not None else {}
        figures["device_vs_reference"] = {k: v for k, v in cmp.items() if not isinstance(v, np.ndarray)}
        for key, fig, op, unit in (("max_position_m", "max_position_m", "<=", "m"),
                                   ("max_velocity_mps", "max_velocity_mps", "<=", "m/s"),
                                   ("max_attitude_deg", "max_attitude_deg", "<=", "deg"),
                                   ("min_stance_agreement_pct", "stance_agreement_pct", ">=", "%")):
            if key in dvr:
                detail = f"{cmp.get('outputs_compared', 0)} outputs compared"
                if key == "min_stance_agreement_pct":
                    detail = f"{cmp.get('stance_known_pct', 0.0):.1f} % of samples reported"
                out.append(check(f"device_vs_reference.{key}", cmp.get(fig), dvr[key], op, unit, detail))
    dvt = criteria.get("device_vs_truth")
    if dvt is not None:
        tm = truth_metrics_dev or {}
        figures["device_vs_truth"] = tm
        src = f"L from {tm.get('L_source', '?')}, L = {tm.get('L_m', float('nan')):.1f} m"
        for key, fig, unit in (("max_e_return_pct", "E_return_pct", "%"), ("max_e_dist_pct", "e_dist_pct", "%"),
                               ("max_end_error_m", "end_error_3d_m", "m")):
            if key in dvt:
                out.append(check(f"device_vs_truth.{key}", tm.get(fig), dvt[key], "<=", unit, src))
    lk = criteria.get("link")
    if lk is not None:
        figures["link"] = dict(link)
        lost = None
        if expected_outputs is not None and dev is not None:
            lost = max(0, expected_outputs - dev.n_outputs)
        figures["link"]["lost_outputs"] = lost
        mapping = {"max_crc_errors": ("crc_errors", "<="), "max_frame_errors": ("frame_errors", "<="),
                   "max_seq_gaps": ("seq_gaps", "<="), "max_host_decode_errors": ("host_decode_errors", "<="),
                   "min_crc_errors": ("crc_errors", ">=")}
        for key, (fig, op) in mapping.items():
            if key in lk:
                out.append(check(f"link.{key}", link.get(fig), lk[key], op, "", "device counter"
                                 if fig != "host_decode_errors" else "bench decoder"))
        if "max_lost_outputs" in lk:
            out.append(check("link.max_lost_outputs", lost, lk["max_lost_outputs"], "<=", "",
                             f"expected {expected_outputs}"))
    fl = criteria.get("fault")
    if fl is not None:
        ff = _fault_figures(dev, int(t_us[0]), t_us, fl) if dev is not None and dev.n_outputs else {}
        figures["fault"] = ff
        if "max_flag_delay_ms" in fl:
            out.append(check("fault.max_flag_delay_ms", ff.get("flag_delay_ms"), fl["max_flag_delay_ms"], "<=",
                             "ms", f"sensor {fl['sensor']} from t = {fl['at_s']} s"))
        if fl.get("excluded"):
            out.append(check("fault.excluded_pct", ff.get("excluded_pct"), 99.0, ">=", "%",
                             "outputs after the flag with the sensor excluded"))
        if fl.get("no_false_alarm"):
            out.append(check("fault.false_alarms", ff.get("false_alarms"), 0, "<=", "outputs",
                             f"first at {ff.get('first_false_alarm_s')} s" if ff.get("false_alarms") else
                             "fault bits before the fault"))
    return out, figures
