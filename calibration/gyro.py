"""Gyroscope calibration: bias from the still poses; scale and misalignment from the rotations between poses.

Model: w = T_g K_g (r - b_g(t)), r the raw reading, K_g = diag(k) ((rad/s) per raw unit), T_g with unit diagonal
and six free off-diagonal terms (imu_tk): it maps the gyro axes into the accelerometer's calibrated frame, so one
mounting rotation (alignment.py) serves both. b_g(t) is each still pose's mean reading, linearly interpolated in
time across the motion between two poses (tracks slow thermal drift).

Between consecutive poses k and k+1 the calibrated rate is integrated (quaternion, body-frame increments) and the
predicted gravity direction R_k^T u_k is compared with the measured u_{k+1} (both from the calibrated
accelerometer). scipy.optimize.least_squares solves for the 9 parameters.

Unknown scale (raw counts): the common scale is first found in closed form from the turns themselves. Per turn the
integrated raw rate c_k gives the turn axis n_k = c_k / |c_k| (scale-free); the signed angle between the two gravity
directions projected on the plane normal to n_k is the turn angle theta_k (the accelerometer-derived pose attitudes
are good); theta_k / |c_k| is that turn's scale. Their weighted median starts a bracketed 1-D refinement of the
common scale on the full integration cost (scipy minimize_scalar), whose minimum must lie inside the bracket: a
minimum at an edge extends the bracket, and one at the edge of the allowed range (SCALE_RANGE, or the caller's) is
reported as a
failed search, never accepted. The 9-parameter fit starts from the refined scale.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares


NAMES = ["k_x", "k_y", "k_z", "t_xy", "t_xz", "t_yx", "t_yz", "t_zx", "t_zy"]


def gyro_matrix(p: np.ndarray) -> np.ndarray:
    k = p[0:3]
    T = np.array([[1.0, p[3], p[4]], [p[5], 1.0, p[6]], [p[7], p[8], 1.0]])
    return T * k[None, :]


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def _qexp(theta: np.ndarray) -> np.ndarray:
    ang = np.linalg.norm(theta, axis=-1, keepdims=True)
    half = 0.5 * ang
    sinc = np.where(ang > 1e-12, np.sin(half) / np.where(ang > 1e-12, ang, 1.0), 0.5)
    return np.concatenate([np.cos(half), theta * sinc], axis=-1)


def integrate_segments(incr: np.ndarray) -> np.ndarray:
    """incr (n_seg, L, 3) rotation-vector increments (zero-padded) -> (n_seg, 3, 3) total rotations R (sensor at
    the end expressed in the sensor at the start: v_start = R v_end)."""
    q = _qexp(incr)
    while q.shape[1] > 1:
        if q.shape[1] % 2:
            pad = np.zeros((q.shape[0], 1, 4))
            pad[..., 0] = 1.0
            q = np.concatenate([q, pad], axis=1)
        q = _qmul(q[:, 0::2], q[:, 1::2])
    w, x, y, z = np.moveaxis(q[:, 0], -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], axis=1)


SCALE_RANGE = (1e-7, 1.0)      # rad/s per count searched: a decade beyond 1e-6..1e-1 on each side
BRACKET = 4.0                  # the 1-D refinement starts on [s0 / BRACKET, s0 * BRACKET]
MAX_EXTEND = 8                 # bracket extensions (x BRACKET each) before the search is declared failed


@dataclass
class ScaleSearch:
    """How the common gyro scale was found (raw counts of unknown scale, or a check of the declared one)."""
    closed_form: float | None        # rad/s per count: weighted median of the per-turn theta_k / |c_k|
    closed_form_spread: float | None  # relative robust spread (MAD / median) of the per-turn estimates
    turns_used: int
    refined: float | None            # rad/s per count after the bracketed 1-D refinement
    bracket: tuple[float, float] | None
    extensions: int = 0
    at_edge: bool = False            # the minimum sits at the edge of the search range (or no usable turn): failed
    declared: float | None = None    # the declared scale (rad/s per count) when known
    range: tuple[float, float] = SCALE_RANGE
    note: str = ""

    def as_dict(self) -> dict:
        return {"closed_form": self.closed_form, "closed_form_spread": self.closed_form_spread,
                "turns_used": self.turns_used, "refined": self.refined,
                "bracket": None if self.bracket is None else list(self.bracket), "extensions": self.extensions,
                "at_edge": self.at_edge, "declared": self.declared, "range": list(self.range),
                "unit": "(rad/s)/count", "note": self.note}


@dataclass
class GyroFit:
    bias: np.ndarray                 # raw units, mean over poses
    bias_per_pose: np.ndarray        # (n_pose, 3) raw units
    matrix: np.ndarray | None        # 3x3 (rad/s per raw unit) into the accel frame, None if not solved
    params: np.ndarray | None        # 9 (NAMES)
    cov: np.ndarray | None
    resid_before: np.ndarray | None  # per turn: angle (rad) between predicted and measured gravity, declared scale
    resid_after: np.ndarray | None   # the same with the fitted model
    rotations_deg: np.ndarray | None  # angle between the gravity directions of each turn's two poses
    note: str = ""
    names: list[str] = field(default_factory=lambda: list(NAMES))
    resid_none: np.ndarray | None = None   # per turn: the residual of predicting no rotation at all (= tilt, rad)
    coverage_deg: np.ndarray | None = None  # per gyro axis: rotation about it that moved gravity (see coverage)
    search: ScaleSearch | None = None
    scale_known: bool = True

    @property
    def sigma(self) -> np.ndarray | None:
        return None if self.cov is None else np.sqrt(np.diag(self.cov))


def _segments(t: np.ndarray, raw: np.ndarray, poses: list, bpp: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """Per turn (between poses k and k+1): k and its bias-free raw increments (raw units x s), summed into
    100 Hz blocks (coning inside 10 ms is negligible for hand turns)."""
    dt = float(np.median(np.diff(t)))
    block = max(1, int((1.0 / dt) // 100))
    segs = []
    for k in range(len(poses) - 1):
        a, b = poses[k].stop, poses[k + 1].start
        if b - a < 2:
            continue
        # bias interpolated in time between the two poses' means (raw units)
        tt = t[a:b]
        w = (tt - tt[0]) / max(tt[-1] - tt[0], 1e-9)
        bseg = bpp[k][None, :] * (1 - w[:, None]) + bpp[k + 1][None, :] * w[:, None]
        inc = (raw[a:b] - bseg) * np.diff(t[a:b + 1])[:, None]
        n = len(inc) // block * block
        tail = inc[n:].sum(axis=0)
        inc = inc[:n].reshape(-1, block, 3).sum(axis=1)
        if len(inc) == 0:
            inc = tail[None, :]
        else:
            inc[-1] += tail
        segs.append((k, inc))
    return segs


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.arccos(np.clip(np.sum(a * b, axis=-1), -1, 1))


def closed_form_scale(INC: np.ndarray, u0: np.ndarray, u1: np.ndarray) -> tuple[float | None, float | None, int]:
    """Common scale (rad/s per raw unit) from each turn's integrated raw rate and its two gravity directions.

    The turn axis n = c / |c| (c the integrated raw rate) does not depend on the scale. Gravity, fixed in space,
    turns by -theta about n in the sensor frame, so theta = minus the signed angle from the projection of u0 to
    that of u1 on the plane normal to n. Turns whose axis is close to gravity (projections shorter than 0.3) carry
    no information and are left out. Returns (weighted median, relative MAD spread, turns used)."""
    c = INC.sum(axis=1)
    cn = np.linalg.norm(c, axis=1)
    ok = cn > 0
    n = c / np.where(ok, cn, 1.0)[:, None]
    p0 = u0 - np.sum(u0 * n, axis=1, keepdims=True) * n
    p1 = u1 - np.sum(u1 * n, axis=1, keepdims=True) * n
    l0, l1 = np.linalg.norm(p0, axis=1), np.linalg.norm(p1, axis=1)
    theta = -np.arctan2(np.sum(np.cross(p0, p1) * n, axis=1), np.sum(p0 * p1, axis=1))
    use = ok & (np.minimum(l0, l1) > 0.3) & (theta > np.radians(5.0))
    if not use.any():
        return None, None, 0
    est = theta[use] / cn[use]
    w = (l0 * l1 * theta)[use]
    order = np.argsort(est)
    cw = np.cumsum(w[order])
    med = float(est[order][np.searchsorted(cw, 0.5 * cw[-1])])
    spread = float(np.median(np.abs(est / med - 1.0)))
    return med, spread, int(use.sum())


def refine_scale(cost, s0: float, scale_range: tuple[float, float] = SCALE_RANGE
                 ) -> tuple[float, tuple[float, float], int, bool]:
    """Minimise cost(scale) on a log grid over [s0 / BRACKET, s0 * BRACKET], extending the bracket while the
    minimum sits at an edge (within scale_range), then Brent between the grid neighbours of the minimum.
    Returns (scale, bracket, extensions, at_edge): at_edge when the minimum is at an edge of scale_range."""
    from scipy.optimize import minimize_scalar
    lo_lim, hi_lim = np.log(scale_range[0]), np.log(scale_range[1])
    c = float(np.clip(np.log(s0), lo_lim, hi_lim))
    lo, hi = max(c - np.log(BRACKET), lo_lim), min(c + np.log(BRACKET), hi_lim)
    ext = 0
    while True:
        grid = np.linspace(lo, hi, max(9, int(np.ceil((hi - lo) / 0.12)) + 1))   # 12 % steps
        costs = np.array([cost(np.exp(x)) for x in grid])
        i = int(np.argmin(costs))
        edge_lo, edge_hi = i == 0, i == len(grid) - 1
        if not (edge_lo or edge_hi):
            break
        if ext >= MAX_EXTEND or (edge_lo and lo <= lo_lim) or (edge_hi and hi >= hi_lim):
            return float(np.exp(grid[i])), (float(np.exp(lo)), float(np.exp(hi))), ext, True
        ext += 1
        lo, hi = (max(lo - np.log(BRACKET), lo_lim), hi) if edge_lo else (lo, min(hi + np.log(BRACKET), hi_lim))
    r = minimize_scalar(lambda x: cost(np.exp(x)), bounds=(grid[i - 1], grid[i + 1]), method="bounded",
                        options={"xatol": 1e-7})
    return float(np.exp(r.x)), (float(np.exp(lo)), float(np.exp(hi))), ext, False


def coverage(INC: np.ndarray, A: np.ndarray, u0: np.ndarray, block: int = 5) -> np.ndarray:
    """Per gyro axis j (degrees): sum over the turns' increments of |rotation about axis j| x sin(angle between
    axis j and gravity) - the rotation about that axis that moved gravity, which is all the accelerometer-derived
    poses can see of it (a turn about an axis while it is vertical teaches nothing about that axis' scale).
    Increments are summed over `block` 10 ms steps (a few % of coverage is all the check needs)."""
    L = INC.shape[1] // block * block
    inc = INC[:, :L].reshape(INC.shape[0], -1, block, 3).sum(axis=2)
    if INC.shape[1] > L:
        inc = np.concatenate([inc, INC[:, L:].sum(axis=1, keepdims=True)], axis=1)
    th = inc @ A.T                                           # calibrated increments (rad), sensor frame
    u = np.array(u0, float)
    cov = np.zeros(3)
    for n in range(th.shape[1]):
        d = th[:, n]
        cov += np.sum(np.abs(d) * np.sqrt(np.clip(1.0 - u ** 2, 0.0, 1.0)), axis=0)
        # gravity in the new sensor frame: rotated by -d (Rodrigues)
        ang = np.linalg.norm(d, axis=1, keepdims=True)
        k = d / np.where(ang > 0, ang, 1.0)
        u = u * np.cos(ang) - np.cross(k, u) * np.sin(ang) + k * np.sum(k * u, axis=1, keepdims=True) * (1 - np.cos(ang))
    return np.degrees(cov)


def fit_gyro(t: np.ndarray, raw: np.ndarray, poses: list, dirs: np.ndarray, nominal_scale: float | np.ndarray,
             *, min_rotation_deg: float = 20.0, scale_search: bool = False,
             scale_range: tuple[float, float] = SCALE_RANGE, what: str = "gyroscope") -> GyroFit:
    """poses: accepted StaticInterval list in time order; dirs: (n_pose, 3) calibrated gravity directions.
    scale_search: the nominal scale is unknown (raw counts): find the common scale from the turns first
    (closed_form_scale, then refine_scale within scale_range, rad/s per count); with a declared scale the same
    estimate checks it."""
    raw = np.asarray(raw, dtype=float)
    t = np.asarray(t, dtype=float)
    bpp = np.array([raw[p.start:p.stop][p.mask].mean(axis=0) for p in poses])
    cnt = np.array([p.mask.sum() for p in poses], float)
    bias = (bpp * cnt[:, None]).sum(axis=0) / cnt.sum()
    nom = np.broadcast_to(np.asarray(nominal_scale, dtype=float), (3,)).copy()
    res = GyroFit(bias, bpp, None, None, None, None, None, None, scale_known=not scale_search)
    segs = _segments(t, raw, poses, bpp)
    if not segs:
        res.note = "no motion between poses: gyro scale and misalignment not estimated (bias only)"
        return res
    L = max(len(s[1]) for s in segs)
    INC = np.zeros((len(segs), L, 3))
    for i, (_, inc) in enumerate(segs):
        INC[i, :len(inc)] = inc
    u0 = np.array([dirs[k] for k, _ in segs])
    u1 = np.array([dirs[k + 1] for k, _ in segs])

    def predict(p):
        R = integrate_segments(INC @ gyro_matrix(p).T)
        return np.einsum("nji,nj->ni", R, u0)          # R^T u0

    def common(f):
        return np.concatenate([np.full(3, f), np.zeros(6)])

    res.rotations_deg = np.degrees(_angle(u0, u1))
    res.resid_none = _angle(u0, u1)
    if not scale_search:
        res.resid_before = _angle(predict(np.concatenate([nom, np.zeros(6)])), u1)
    res.search = _search(INC, u0, u1, lambda f: float(np.sum((predict(common(f)) - u1) ** 2)),
                         None if scale_search else float(np.mean(nom)), scale_range)
    s_best = res.search.refined if res.search.refined is not None else (None if scale_search else float(np.mean(nom)))
    if np.count_nonzero(res.rotations_deg > min_rotation_deg) < 3:
        res.note = (f"fewer than 3 rotations larger than {min_rotation_deg:g} deg between poses: "
                    "gyro scale and misalignment not estimated (bias only)")
    elif scale_search and (res.search.at_edge or s_best is None):
        res.note = "gyro scale not found: " + res.search.note
    if res.note:
        res.coverage_deg = None if s_best is None else coverage(INC, np.eye(3) * s_best, u0)
        return res
    # start from the declared scale unless the turns say it is more than 25 % off (a wrong full-scale setting)
    if not scale_search and s_best is not None and abs(s_best / np.mean(nom) - 1) > 0.25:
        res.note = (f"the declared gyro scale ({np.mean(nom):.4g} rad/s per count) differs from the one the turns "
                    f"give ({s_best:.4g}) by {100 * (s_best / np.mean(nom) - 1):+.0f} %; the fit starts from the "
                    "turns' scale (is the declared full scale right?)")
        nom = np.full(3, s_best)
    elif scale_search:
        nom = np.full(3, s_best)
    return _fit_matrix(res, predict, INC, u0, u1, nom, len(segs))


def _search(INC, u0, u1, cost, declared: float | None, scale_range: tuple[float, float]) -> ScaleSearch:
    s0, spread, used = closed_form_scale(INC, u0, u1)
    out = ScaleSearch(s0, spread, used, None, None, declared=declared, range=tuple(scale_range))
    if s0 is None:
        out.at_edge = declared is None
        out.note = ("no turn tilts gravity enough to measure its angle (each turn needs a rotation axis away from "
                    "the vertical)")
        return out
    if declared is not None and abs(s0 / declared - 1) <= 0.25:
        out.refined = s0          # the declared scale is confirmed: the fit starts from it, no search needed
        return out
    out.refined, out.bracket, out.extensions, out.at_edge = refine_scale(cost, s0, scale_range)
    if out.at_edge:
        out.note = (f"the best common scale {out.refined:.3g} rad/s per count lies at the edge of the search range "
                    f"{out.bracket[0]:.3g}..{out.bracket[1]:.3g} (closed-form estimate {s0:.3g}); the turns do not "
                    "determine it")
    return out


def _fit_matrix(res: GyroFit, predict, INC, u0, u1, nom: np.ndarray, n_seg: int) -> GyroFit:
    """The 9-parameter least-squares fit from the common scale `nom`, its covariance and residuals."""
    p0 = np.concatenate([nom, np.zeros(6)])
    xs = np.concatenate([np.abs(nom), np.full(6, 1.0)])
    sol = least_squares(lambda x: (predict(p0 + x * xs) - u1).ravel(), np.zeros(9), method="lm", x_scale=1.0,
                        xtol=1e-10, ftol=1e-10, max_nfev=400)
    p = p0 + sol.x * xs
    J = sol.jac / xs[None, :]
    r = sol.fun
    dof = max(len(r) - n_seg - 9, 1)  # each residual vector has 2 informative components
    s2 = float(r @ r) / dof
    JTJ = J.T @ J
    if np.linalg.cond(sol.jac.T @ sol.jac) > 1e12:
        res.note = ("rotations between poses do not excite all gyro axes: scale and misalignment not estimated "
                    "(bias only)")
        res.coverage_deg = coverage(INC, np.eye(3) * float(np.mean(nom)), u0)
        return res
    res.matrix = gyro_matrix(p)
    res.params = p
    res.cov = np.linalg.inv(JTJ) * s2
    res.resid_after = _angle(predict(p), u1)
    res.coverage_deg = coverage(INC, res.matrix, u0)
    return res
