"""Acceptance checks of a solved calibration: every solution carries them, and `calibrate solve` exits 2 naming the
first failure (docs/calibration.md "Acceptance checks" gives the limits and the synthetic margins behind them).

Per sensor:
    accel_norm_rms, accel_norm_max   |C (r - b)| - g over the poses (mg): the model explains every pose
    accel_conditioning               condition number (largest / smallest singular value) of the accelerometer
                                     matrix with its columns normalised: how far from orthogonal the sensitivity
                                     axes are, whatever the per-axis scales
    gyro_estimated                   the gyro scale and misalignment were estimated (enough turns, all axes excited)
    gyro_scale_search                the common gyro scale was found inside its search range, not at an edge
    gyro_coverage_x/y/z              rotation about each gyro axis that moved gravity (deg): each axis was turned
    gyro_turn_residual               rms angle between predicted and measured gravity after each turn, relative to
                                     the rms tilt of the turns (what predicting no rotation at all leaves)
    gyro_conditioning                the same for the gyro matrix
    gyro_frame                       angle of the rotation part of the gyro matrix: gyro axes vs the accelerometer's
    gyro_scale_uncertainty           the fit's own relative standard uncertainty of each gyro scale (max)
A check that cannot be evaluated (the gyro matrix was not estimated) has pass None; gyro_estimated fails instead.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from calibration.accel import G0


@dataclass
class AcceptanceLimits:
    """Defaults chosen on seeded synthetic sessions (docs/calibration.md "Acceptance checks": values seen, margins)."""
    accel_rms_mg: float = 1.0             # rms of |a| - g over the poses after the fit (= verify's --tol-rms)
    accel_max_mg: float = 3.0             # largest |a| - g of any pose (= verify's --tol-max)
    accel_cond_max: float = 1.25          # of the unit-column matrix; +-2 % cross-axis: <= 1.09
    gyro_coverage_min_deg: float = 90.0   # per axis
    gyro_turn_ratio_max: float = 0.01     # after / no-rotation rms
    gyro_cond_max: float = 1.25
    gyro_frame_max_deg: float = 10.0
    gyro_scale_sigma_max: float = 0.002   # relative, 1 sigma

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]


def _check(name, sensor, value, limit, relation, unit, message, detail=None) -> dict:
    ok = None
    if isinstance(value, float) and not np.isfinite(value):    # a singular matrix: fails, stored as null (JSON)
        value, ok = None, False
    elif value is not None and limit is not None:
        ok = bool(value <= limit) if relation == "<=" else bool(value >= limit)
    elif limit is None and value is not None:       # boolean checks: value is the verdict
        ok = bool(value)
    out = {"name": name, "sensor": sensor, "value": value, "limit": limit, "relation": relation, "unit": unit,
           "pass": ok, "message": message}
    if detail is not None:
        out["detail"] = detail
    return out


def _f(x):
    return None if x is None else float(x)


def _axes(M) -> np.ndarray:
    """M with its columns (the sensitivity axes) scaled to unit length: per-axis scales of a raw ADC may differ
    by any factor, so only the directions of the axes are judged."""
    M = np.asarray(M, float)
    n = np.linalg.norm(M, axis=0)
    return M / np.where(n > 0, n, 1.0)[None, :]


def _cond(M) -> float:
    s = np.linalg.svd(_axes(M), compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")


def _rot_angle_deg(M) -> float:
    U, _, Vt = np.linalg.svd(_axes(M))
    W = U @ Vt
    return float(np.degrees(np.arccos(np.clip((np.trace(W) - 1) / 2, -1, 1))))


def accel_checks(sid: str, fit, lim: AcceptanceLimits) -> list[dict]:
    after = np.asarray(fit.resid_after, float) / G0 * 1e3
    rms, mx = float(np.sqrt(np.mean(after ** 2))), float(np.max(np.abs(after)))
    cond = _cond(fit.matrix)
    return [
        _check("accel_norm_rms", sid, rms, lim.accel_rms_mg, "<=", "mg",
               f"|a| - g rms {rms:.3f} mg over {len(after)} poses (limit {lim.accel_rms_mg:g} mg)"
               + ("" if rms <= lim.accel_rms_mg else ": the model does not fit these poses (moved, saturated, "
                                                     "disturbed, or a wrong --model)"),
               {"per_pose_after_mg": after.round(6).tolist(),
                "per_pose_before_mg": (np.asarray(fit.resid_before, float) / G0 * 1e3).round(6).tolist()}),
        _check("accel_norm_max", sid, mx, lim.accel_max_mg, "<=", "mg",
               f"largest pose |a| - g {mx:.3f} mg (pose {int(np.argmax(np.abs(after))) + 1}; limit "
               f"{lim.accel_max_mg:g} mg)" + ("" if mx <= lim.accel_max_mg else
                                             ": a pose the model does not explain moved, saturated or is disturbed")),
        _check("accel_conditioning", sid, cond, lim.accel_cond_max, "<=", "",
               f"accelerometer axes: condition number {cond:.4f} of the matrix with unit columns (limit "
               f"{lim.accel_cond_max:g}; 1 = orthogonal axes)"),
    ]


def gyro_checks(sid: str, g, lim: AcceptanceLimits, axes_body: np.ndarray | None = None) -> list[dict]:
    """axes_body: (3, 3) columns = the body-frame direction of each gyro axis (for the messages)."""
    out = [_check("gyro_estimated", sid, g.matrix is not None, None, "==", "",
                  "gyro scale and misalignment estimated" if g.matrix is not None else
                  f"gyro scale and misalignment not estimated: {g.note}")]
    s = g.search
    if s is not None and (not g.scale_known or s.at_edge):
        out.append(_check("gyro_scale_search", sid, not s.at_edge, None, "==", "",
                          ("common gyro scale {:.5g} rad/s per count found inside {:.3g}..{:.3g} (closed form {})"
                           .format(s.refined, *s.bracket, f"{s.closed_form:.5g}") if not s.at_edge else
                           f"gyro scale search failed: {s.note}"), s.as_dict()))
    for j, ax in enumerate("xyz"):
        v = None if g.coverage_deg is None else float(g.coverage_deg[j])
        where = "" if axes_body is None else " (body direction [{:+.2f}, {:+.2f}, {:+.2f}])".format(*axes_body[:, j])
        out.append(_check(f"gyro_coverage_{ax}", sid, v, lim.gyro_coverage_min_deg, ">=", "deg",
                          "coverage unknown (no turns)" if v is None else
                          f"gyro {ax} axis{where}: {v:.1f} deg of rotation about it moved gravity (need >= "
                          f"{lim.gyro_coverage_min_deg:g} deg" + (")" if v >= lim.gyro_coverage_min_deg else
                                                                   f"): turn the unit about its {ax} axis{where} "
                                                                   "while that axis is not vertical")))
    est = g.matrix is not None
    none_rms = None if g.resid_none is None else float(np.sqrt(np.mean(g.resid_none ** 2)))
    after_rms = float(np.sqrt(np.mean(g.resid_after ** 2))) if est else None
    ratio = after_rms / none_rms if est and none_rms else None
    detail = {"after_rms_rad": after_rms, "no_rotation_rms_rad": none_rms,
              "declared_scale_rms_rad": None if g.resid_before is None else
              float(np.sqrt(np.mean(g.resid_before ** 2))),
              "per_turn_after_rad": None if not est else np.round(g.resid_after, 9).tolist(),
              "per_turn_no_rotation_rad": None if g.resid_none is None else np.round(g.resid_none, 9).tolist()}
    out.append(_check("gyro_turn_residual", sid, ratio, lim.gyro_turn_ratio_max, "<=", "",
                      "not evaluated (gyro matrix not estimated)" if ratio is None else
                      f"after each turn the calibrated gyro predicts gravity within {after_rms * 1e3:.3f} mrad rms, "
                      f"{ratio:.2e} of the turns' {np.degrees(none_rms):.1f} deg rms tilt (limit "
                      f"{lim.gyro_turn_ratio_max:g})", detail))
    cond = _cond(g.matrix) if est else None
    frame = _rot_angle_deg(g.matrix) if est else None
    ssig = float(np.max(g.sigma[:3] / np.abs(g.params[:3]))) if est else None
    na = "not evaluated (gyro matrix not estimated)"
    out += [
        _check("gyro_conditioning", sid, cond, lim.gyro_cond_max, "<=", "",
               na if cond is None else f"gyro axes: condition number {cond:.4f} of the matrix with unit columns "
                                       f"(limit {lim.gyro_cond_max:g}; 1 = orthogonal axes)"),
        _check("gyro_frame", sid, frame, lim.gyro_frame_max_deg, "<=", "deg",
               na if frame is None else f"gyro axes {frame:.3f} deg from the accelerometer's calibrated frame "
                                        f"(limit {lim.gyro_frame_max_deg:g} deg)"),
        _check("gyro_scale_uncertainty", sid, ssig, lim.gyro_scale_sigma_max, "<=", "",
               na if ssig is None else f"gyro scales known to {ssig * 100:.3f} % (1 sigma, largest axis; limit "
                                       f"{lim.gyro_scale_sigma_max * 100:g} %)"),
    ]
    return out


def summary(checks: list[dict], lim: AcceptanceLimits) -> dict:
    failed = [c for c in checks if c["pass"] is False]
    return {"pass": not failed, "failed": [f"{c['sensor']}: {c['name']}" for c in failed],
            "limits": asdict(lim), "checks": checks}


def failure_message(acc: dict) -> str:
    failed = [c for c in acc["checks"] if c["pass"] is False]
    head = f"calibration rejected: {len(failed)} acceptance check(s) failed: "
    return head + "; ".join(f"sensor {c['sensor']} {c['name']}: {c['message']}" for c in failed)
