"""Accuracy metrics exactly as the paper defines them (SPEC.md section 9).

E_return = (1/N) sum sqrt(dx^2 + dy^2) / L * 100 %,   e_dist = (1/N) sum |L - L_meas| / L * 100 %
with L the true (horizontal) path length, L_meas the solution's, (dx, dy) = solution end - true end."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


PATH_STEP_S = 0.1  # path length from positions every 0.1 s: per-sample jitter (ZUPT corrections) must not add up


def path_length(p: np.ndarray, t: np.ndarray | None = None, step_s: float = PATH_STEP_S) -> float:
    """Horizontal path length sum |p_k,xy - p_k-1,xy| (m) of a (K, >=2) trajectory; with times t, over the
    positions at the first sample of every step_s interval (plus the last sample)."""
    p = np.asarray(p, float)
    if p.ndim != 2 or p.shape[1] < 2 or len(p) < 1:
        raise ValueError(f"trajectory must be (K, 2 or 3), got {p.shape}")
    if t is not None:
        t = np.asarray(t, float)
        if t.shape != (len(p),):
            raise ValueError(f"t must have one time per position, got {t.shape} for {p.shape}")
        b = np.floor((t - t[0]) / step_s)
        idx = np.flatnonzero(np.r_[True, np.diff(b) > 0])
        if idx[-1] != len(p) - 1:
            idx = np.r_[idx, len(p) - 1]
        p = p[idx]
    return float(np.sum(np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1]))))


@dataclass
class WalkMetrics:
    return_error_m: float      # horizontal |end - true end|
    end_error_3d_m: float
    L_m: float                 # path length used as the reference L
    L_source: str              # "truth" | "given" | "solution"
    L_meas_m: float            # the solution's path length
    E_return_pct: float        # return error / L * 100
    e_dist_pct: float | None   # |L - L_meas| / L * 100 (None when L is the solution's own)

    def as_dict(self) -> dict:
        return asdict(self)


def walk_metrics(p: np.ndarray, true_end: np.ndarray, true_path_length: float | None = None,
                 L_source: str = "truth", t: np.ndarray | None = None) -> WalkMetrics:
    """Metrics of one test. true_end (3,) or (2,); without true_path_length, L = the solution's path length.
    t: the solution's sample times (path length over 0.1 s steps, see path_length)."""
    p = np.asarray(p, float)
    end = p[-1]
    te = np.asarray(true_end, float)
    dxy = end[:2] - te[:2]
    ret = float(np.hypot(*dxy))
    e3 = float(np.linalg.norm(end[:len(te)] - te)) if len(te) == 3 and p.shape[1] == 3 else ret
    L_meas = path_length(p, t)
    if true_path_length is None:
        L, src = L_meas, "solution"
    else:
        L, src = float(true_path_length), L_source
    if not L > 0:
        raise ValueError(f"path length L must be > 0, got {L}")
    e_dist = None if src == "solution" else abs(L - L_meas) / L * 100.0
    return WalkMetrics(ret, e3, L, src, L_meas, ret / L * 100.0, e_dist)


def e_return(return_errors, L) -> float:
    """The paper's E_return (%) over N tests: mean of sqrt(dx^2+dy^2)/L."""
    r = np.asarray(return_errors, float)
    return float(np.mean(r / np.broadcast_to(np.asarray(L, float), r.shape)) * 100.0)


def e_dist(L, L_meas) -> float:
    """The paper's e_dist (%) over N tests: mean of |L - L_meas|/L."""
    L = np.asarray(L, float)
    return float(np.mean(np.abs(L - np.asarray(L_meas, float)) / L) * 100.0)


def error_along_path(t_sol, p_sol, t_true, p_true) -> np.ndarray:
    """Horizontal position error per solution sample against the truth interpolated to the solution's times."""
    px = np.interp(t_sol, t_true, p_true[:, 0])
    py = np.interp(t_sol, t_true, p_true[:, 1])
    return np.hypot(p_sol[:, 0] - px, p_sol[:, 1] - py)
