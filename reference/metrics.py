"""Accuracy metrics: the one definition every consumer uses (nav, hil replay, hil run, bench nav; SPEC.md section 9).

E_return = (1/N) sum sqrt(dx^2 + dy^2) / L * 100 %,   e_dist = (1/N) sum |L - L_meas| / L * 100 %
with L the true (horizontal) path length, L_meas the solution's, (dx, dy) = solution end - true end.

Path lengths are measured on one grid, the same for every track: the **path points** are the first sample, the
last sample of every stance phase (the foot is still there, so its position does not depend on which samples of
the stance a track kept) and the last sample. L is the horizontal length of the polyline through them. Summing
every sample instead adds up the jitter of the ZUPT corrections (1 kHz) and makes L depend on the output
decimation; on stance-to-stance points the full reference track and a device track decimated 10x or 32x give the
same L to a millimetre on a 170 m loop. `PathPoints` collects the points of a track chunk by chunk (bounded
memory); `path_points` does it for whole arrays.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

GRID = "stance-to-stance"   # the name of the path grid, reported with every WalkMetrics


class PathPoints:
    """The path points (SPEC 9) of a track fed in consecutive chunks: add(t, p, stance) ... then points().

    A sample is a point if it is the track's first, the last of a stance phase, or the track's last. The last
    sample of a chunk is decided when the next chunk (or points()) shows whether the stance goes on."""

    def __init__(self) -> None:
        self._t: list[np.ndarray] = []
        self._p: list[np.ndarray] = []
        self._pend: tuple[float, np.ndarray, bool] | None = None   # last sample seen, not decided yet
        self.n = 0                                                  # samples fed

    def add(self, t_in: npt.ArrayLike, p_in: npt.ArrayLike, stance: npt.ArrayLike) -> None:
        t = np.asarray(t_in, float).reshape(-1)
        p = np.asarray(p_in, float)
        st = np.asarray(stance, bool).reshape(-1)
        if p.ndim != 2 or p.shape[0] != t.size or st.size != t.size or p.shape[1] < 2:
            raise ValueError(f"track chunk: t (K,), p (K, 2 or 3), stance (K,) expected; got {t.shape}, "
                             f"{p.shape}, {st.shape}")
        if t.size == 0:
            return
        if self._pend is None:           # the track's first sample is a point
            self._t.append(t[:1].copy())
            self._p.append(p[:1].copy())
            skip_first = True
        else:                            # the previous chunk's last sample is decided now
            pt, pp, ps = self._pend
            t = np.r_[pt, t]
            p = np.vstack([pp[None, :], p])
            st = np.r_[ps, st]
            skip_first = False
        self.n += t.size - (0 if skip_first else 1)
        sel = st[:-1] & ~st[1:]          # the last sample of a stance phase (all but this chunk's final sample)
        if skip_first and sel.size:
            sel[0] = False               # recorded above already
        idx = np.flatnonzero(sel)
        self._t.append(t[idx])
        self._p.append(p[idx])
        self._pend = (float(t[-1]), p[-1].copy(), bool(st[-1]))

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """(t (n,), p (n, d)) of the path points so far, the last sample fed included."""
        if self._pend is None:
            return np.zeros(0), np.zeros((0, 3))
        if self.n == 1:                  # a one-sample track: its first sample is its last
            return self._t[0].copy(), self._p[0].copy()
        t = np.concatenate(self._t + [np.array([self._pend[0]])])
        p = np.vstack(self._p + [self._pend[1][None, :]])
        return t, p


def path_points(t: npt.ArrayLike, p: npt.ArrayLike, stance: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """The path points (SPEC 9) of a whole track: t (K,), p (K, d), stance (K,) -> (t (n,), p (n, d))."""
    pp = PathPoints()
    pp.add(t, p, stance)
    return pp.points()


def path_length(p: np.ndarray) -> float:
    """Horizontal length sum |p_xy(i) - p_xy(i-1)| (m) of the polyline through the points p (n, >= 2)."""
    p = np.asarray(p, float)
    if p.ndim != 2 or p.shape[1] < 2:
        raise ValueError(f"points must be (n, 2 or 3), got {p.shape}")
    if len(p) < 2:
        return 0.0
    return float(np.sum(np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1]))))


@dataclass
class WalkMetrics:
    return_error_m: float      # horizontal |end - true end|
    end_error_3d_m: float      # |end - true end| in 3D
    height_error_m: float      # end z - true end z (signed; NaN for 2-D positions)
    L_m: float                 # path length used as the reference L
    L_source: str              # "truth" | "given" | "solution"
    L_meas_m: float            # the solution's path length
    E_return_pct: float | None  # return error / L * 100 (None when L = 0: standing still)
    e_dist_pct: float | None   # |L - L_meas| / L * 100 (None when L is the solution's own)
    n_path_points: int         # points of the solution's path (SPEC 9)
    grid: str = GRID

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def walk_metrics(points_p: np.ndarray, true_end: np.ndarray, true_path_length: float | None = None,
                 L_source: str = "truth") -> WalkMetrics:
    """Metrics of one test from the solution's path points (the last one is its end; see path_points).
    true_end (3,) or (2,); without true_path_length, L = the solution's path length (L_source "solution").
    A true L of 0 (the truth stood still) leaves E_return and e_dist undefined (None); the end errors stand."""
    p = np.asarray(points_p, float)
    if p.ndim != 2 or len(p) < 1:
        raise ValueError(f"need at least one path point (n, 2 or 3), got {p.shape}")
    end = p[-1]
    te = np.asarray(true_end, float)
    dxy = end[:2] - te[:2]
    ret = float(np.hypot(*dxy))
    has_z = len(te) == 3 and p.shape[1] == 3
    e3 = float(np.linalg.norm(end[:3] - te)) if has_z else ret
    dz = float(end[2] - te[2]) if has_z else float("nan")
    L_meas = path_length(p)
    if true_path_length is None:
        L, src = L_meas, "solution"
    else:
        L, src = float(true_path_length), L_source
    if not L >= 0:
        raise ValueError(f"path length L must be >= 0, got {L}")
    E = ret / L * 100.0 if L > 0 else None
    ed = None if src == "solution" or not L > 0 else abs(L - L_meas) / L * 100.0
    return WalkMetrics(ret, e3, dz, L, src, L_meas, E, ed, int(len(p)))


def e_return(return_errors: npt.ArrayLike, L: npt.ArrayLike) -> float:
    """The paper's E_return (%) over N tests: mean of sqrt(dx^2+dy^2)/L."""
    r = np.asarray(return_errors, float)
    return float(np.mean(r / np.broadcast_to(np.asarray(L, float), r.shape)) * 100.0)


def e_dist(L: npt.ArrayLike, L_meas: npt.ArrayLike) -> float:
    """The paper's e_dist (%) over N tests: mean of |L - L_meas|/L."""
    L = np.asarray(L, float)
    return float(np.mean(np.abs(L - np.asarray(L_meas, float)) / L) * 100.0)


def error_along_path(t_sol: np.ndarray, p_sol: np.ndarray, t_true: np.ndarray, p_true: np.ndarray) -> np.ndarray:
    """Horizontal position error per solution sample against the truth interpolated to the solution's times."""
    px = np.interp(t_sol, t_true, p_true[:, 0])
    py = np.interp(t_sol, t_true, p_true[:, 1])
    err: np.ndarray = np.hypot(p_sol[:, 0] - px, p_sol[:, 1] - py)
    return err
