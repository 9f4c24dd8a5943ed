"""The calibration pipeline: a recording of a static multi-pose session -> per-sensor models + array alignment.

solve(rec, options) runs: input checks (no data, units, saturation) -> joint still detection over all sensors ->
pose-set checks (count, coverage, degeneracy) -> accelerometer fit per sensor -> gyroscope (bias, then scale and
misalignment from the rotations) -> array alignment -> magnetometer ellipsoid -> noise (Allan, from the longest still
pose or a separate still recording). Errors the operator can fix raise CalibrationError with what to do.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from bench.recording import STATUS_MISSING, STATUS_SATURATED, Recording
from calibration import acceptance
from calibration import accel as accel_mod
from calibration.acceptance import AcceptanceLimits
from calibration.accel import AccelFit, fit_accel, pooled_mean_cov
from calibration.alignment import Alignment, align
from calibration.errors import CalibrationError
from calibration.gyro import SCALE_RANGE, GyroFit, fit_gyro
from calibration.mag import MagFit, fit_mag
from calibration.noise import AllanCurve, AxisNoise, allan, read_out
from calibration.static import StaticInterval, StaticParams, detect_static

# target orientations for coverage guidance: which body axis points up (6 faces, 8 corners)
_FACES = {"+X up": (1, 0, 0), "-X up": (-1, 0, 0), "+Y up": (0, 1, 0), "-Y up": (0, -1, 0), "+Z up": (0, 0, 1),
          "-Z up (upside down)": (0, 0, -1)}
_CORNERS = {f"corner {'+' if x > 0 else '-'}X{'+' if y > 0 else '-'}Y{'+' if z > 0 else '-'}Z up": (x, y, z)
            for x in (1, -1) for y in (1, -1) for z in (1, -1)}
TARGETS = {**_FACES, **_CORNERS}
TARGET_CONE_DEG = 30.0


@dataclass
class SolveOptions:
    model: str = "imutk"
    gravity: float = accel_mod.G0
    min_poses: int = 12
    static: StaticParams = field(default_factory=StaticParams)
    sensors: list[int] | None = None          # indices to use (default all)
    accel_scale_known: bool = True            # False: raw counts of unknown scale (skip the units check)
    gyro_scale_known: bool = True             # False: find the gyro scale from the turns (raw counts, unknown)
    gyro_scale_range: tuple[float, float] = SCALE_RANGE   # rad/s per count searched when the scale is unknown
    min_spread: float = 0.12                  # smallest eigenvalue of the pose-direction scatter (1/3 = isotropic)
    field_uT: float | None = None
    noise_recording: Recording | None = None
    progress: callable = None
    limits: AcceptanceLimits = field(default_factory=AcceptanceLimits)


@dataclass
class SensorResult:
    index: int
    sensor_id: str
    accel: AccelFit
    gyro: GyroFit | None
    mag: MagFit | None
    mag_note: str
    dirs: np.ndarray                     # (n_pose, 3) calibrated gravity directions
    noise_accel: list[AxisNoise] | None
    noise_gyro: list[AxisNoise] | None
    allan_accel: AllanCurve | None
    allan_gyro: AllanCurve | None
    accel_unit: str
    gyro_unit: str
    accel_cps: float                     # declared counts per m/s^2
    gyro_cps: float


@dataclass
class SolveResult:
    rec_meta: dict
    options: SolveOptions
    intervals: list[StaticInterval]
    poses: list[StaticInterval]
    pose_dirs_body: np.ndarray
    sensors: list[SensorResult]
    alignment: Alignment | None
    nominal: np.ndarray
    solve_time_s: float
    warnings: list[str]
    fs: float
    temperature_C: float | None
    noise_source: str
    rate_check: dict | None = None
    acceptance: dict | None = None            # acceptance.summary(): pass, failed, limits, checks

    @property
    def accepted(self) -> bool:
        return bool(self.acceptance and self.acceptance["pass"])


def body_directions(means: np.ndarray, nominal: np.ndarray) -> np.ndarray:
    """Rough body-frame 'up' direction per pose from raw pose means (S, n, 3) and nominal rotations (S,3,3)."""
    u = means / np.linalg.norm(means, axis=2, keepdims=True)
    v = np.einsum("sij,snj->sni", nominal, u).mean(axis=0)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _centred(means: np.ndarray, scale_known: bool) -> np.ndarray:
    """Pose means with the offset removed as well as the data allow (raw ADC counts sit near mid-scale): an ellipsoid
    fit when there are enough poses, else the declared zero (known scale) or the mean of the poses."""
    from calibration.ellipsoid import fit_ellipsoid
    out = []
    for m in means:
        try:
            e = fit_ellipsoid(m, what="pose means")
            out.append((m - e.centre) @ e.sym_factor().T)
            continue
        except CalibrationError:
            pass
        out.append(m if scale_known else m - m.mean(axis=0))
    return np.array(out)


def missing_orientations(dirs_body: np.ndarray, cone_deg: float = TARGET_CONE_DEG) -> list[str]:
    out = []
    for name, d in TARGETS.items():
        d = np.array(d, float) / np.linalg.norm(d)
        if len(dirs_body) == 0 or (dirs_body @ d).max() < math.cos(math.radians(cone_deg)):
            out.append(name)
    return out


def spread(dirs_body: np.ndarray) -> tuple[float, np.ndarray]:
    """Smallest eigenvalue of the direction scatter (1/3 isotropic, 0 all in one plane) and its axis."""
    if len(dirs_body) < 2:
        return 0.0, np.array([0.0, 0.0, 1.0])
    w, V = np.linalg.eigh(dirs_body.T @ dirs_body / len(dirs_body))
    return float(w[0]), V[:, 0]


def nominal_rotations(meta: dict, n: int) -> np.ndarray:
    geo = meta.get("geometry", {})
    rot = geo.get("rotations")
    if isinstance(rot, list) and np.shape(rot) == (n, 3, 3):
        return np.array(rot, float)
    if geo.get("mode") == "array":
        from reference.geometry import ALPHA_OPT_DEG, mounting_rotation
        a = math.radians(geo.get("alpha_deg") or ALPHA_OPT_DEG)
        az = geo.get("azimuths_deg") or [45.0 + 90.0 * i for i in range(n)]
        return np.stack([mounting_rotation(a, math.radians(b)) for b in az[:n]])
    return np.broadcast_to(np.eye(3), (n, 3, 3)).copy()


def _axis_name(v: np.ndarray) -> str:
    i = int(np.argmax(np.abs(v)))
    return "XYZ"[i]


def _check_inputs(rec: Recording, idx: list[int], opts: SolveOptions, warnings: list[str]):
    n = rec.n_samples
    a_cps, g_cps, _ = rec.scales()
    for s in idx:
        sid = rec.meta["sensor_ids"][s]
        miss = (rec.status[:, s] & STATUS_MISSING) != 0
        acc = rec.accel[:, s].astype(float)
        if miss.all() or not np.any(acc[~miss]):
            raise CalibrationError(
                f"sensor {sid} (index {s}) has no accelerometer data ({int(miss.sum())} of {n} samples missing, "
                f"the rest zero); check its wiring/chip select, or leave it out with --sensors")
        if np.all(acc[~miss].std(axis=0) == 0):
            raise CalibrationError(f"sensor {sid} (index {s}): accelerometer output is constant "
                                   f"({acc[~miss][0].tolist()}) over the whole session: the sensor is stuck")
        if miss.any():
            raise CalibrationError(f"sensor {sid} (index {s}): {int(miss.sum())} samples missing; "
                                   "calibrate from a session without dropouts")


def _check_units(sid: str, means_si: np.ndarray, gravity: float, cps: float):
    mag = float(np.median(np.linalg.norm(means_si, axis=1)))
    if not 0.7 * gravity < mag < 1.3 * gravity:
        raise CalibrationError(
            f"sensor {sid} accelerometer: still-pose magnitude is {mag:.4g} m/s^2 in the declared units (scale "
            f"{cps:g} counts per m/s^2), but gravity is {gravity:.4g} m/s^2. The values do not fit the declared "
            f"units{' - they look like raw counts' if mag > 3 * gravity else ''}: declare raw counts (columns "
            f"without unit suffix, or `--accel-scale unknown`) or give the right scale (this data suggests "
            f"{cps * mag / gravity:.4g} counts per m/s^2).")


def _check_saturation(rec: Recording, s: int, poses: list[StaticInterval], scale_known: bool = True):
    sid = rec.meta["sensor_ids"][s]
    sens = rec.meta["sensors"][s]
    a_cps = sens["accel_counts_per_mps2"]
    fs = sens.get("accel_fs_mps2") if scale_known else None
    dtype_lim = (32767, -32768) if rec.meta.get("count_dtype") == "int16" else None
    bad = []
    for k, p in enumerate(poses):
        raw = rec.accel[p.start:p.stop, s][p.mask]
        st = rec.status[p.start:p.stop, s][p.mask]
        sat = (st & STATUS_SATURATED) != 0
        if dtype_lim:
            sat |= np.any((raw >= dtype_lim[0]) | (raw <= dtype_lim[1]), axis=1)
        if fs:
            sat |= np.any(np.abs(raw / a_cps) >= 0.999 * fs, axis=1)
        if sat.any():
            axes = "".join(a for j, a in enumerate("xyz") if np.any(np.abs(raw[sat, j]) >= np.abs(raw[sat]).max() * 0.999))
            bad.append((k, p.t0, int(sat.sum()), axes))
    if bad:
        desc = ", ".join(f"pose {k + 1} at t={t0:.1f} s ({n} samples, axis {ax})" for k, t0, n, ax in bad[:6])
        raise CalibrationError(
            f"sensor {sid} accelerometer: saturated samples in {len(bad)} pose(s): {desc}. Saturated readings bias "
            "the pose means; use a larger full-scale range (accel_fs) or check the sensor")


def _pose_set_checks(rec: Recording, idx: list[int], opts: SolveOptions, poses: list[StaticInterval],
                     rejected: list[StaticInterval], means: np.ndarray, dirs_body: np.ndarray,
                     warnings: list[str]) -> None:
    """Units, pose count, spread, saturation; warnings for rejected candidates, repeats and missing orientations."""
    a_cps = rec.scales()[0]
    for j, s in enumerate(idx):
        if opts.accel_scale_known and len(poses):
            _check_units(rec.meta["sensor_ids"][s], means[j] / a_cps[s], opts.gravity, a_cps[s])
    miss = missing_orientations(dirs_body)
    if len(poses) < opts.min_poses:
        more = opts.min_poses - len(poses)
        msg = (f"too few poses: {len(poses)} accepted, at least {opts.min_poses} needed ({more} more). "
               f"Missing orientations: {', '.join(miss[:max(more, 6)]) if miss else 'none (repeat poses in new yaw)'}.")
        if rejected:
            msg += f" {len(rejected)} candidate pose(s) were rejected: " + "; ".join(
                f"t={iv.t0:.1f} s: {iv.reason}" for iv in rejected[:4])
        raise CalibrationError(msg)
    lam, axis = spread(dirs_body)
    if lam < opts.min_spread:
        raise CalibrationError(
            f"degenerate pose set: the {len(poses)} gravity directions lie close to one plane (spread {lam:.3f}, "
            f"need >= {opts.min_spread}; the poses turn about one axis, body {_axis_name(axis)}). Scale and bias along "
            f"that axis are not observable: add poses with the body {_axis_name(axis)} axis up and down. Missing: "
            f"{', '.join(miss) if miss else '-'}")
    for s in idx:
        _check_saturation(rec, s, poses, opts.accel_scale_known)
    for iv in rejected:
        warnings.append(f"candidate pose at t={iv.t0:.1f}-{iv.t1:.1f} s rejected: {iv.reason}")
    # repeated poses (same direction within 5 deg) only inflate one orientation's weight: warn
    cosm = dirs_body @ dirs_body.T
    rep = [(a, b) for a in range(len(poses)) for b in range(a + 1, len(poses)) if cosm[a, b] > math.cos(math.radians(5))]
    if rep:
        warnings.append(f"{len(rep)} pair(s) of poses repeat the same orientation within 5 deg "
                        f"(e.g. poses {rep[0][0] + 1} and {rep[0][1] + 1})")
    if miss:
        warnings.append("orientations not covered (within 30 deg): " + ", ".join(miss))


def _fit_mag(rec: Recording, s: int, opts: SolveOptions, warnings: list[str]) -> tuple[MagFit | None, str]:
    if rec.mag is None or not len(rec.mag_t_us):
        return None, ""
    sid = rec.meta["sensor_ids"][s]
    m_cps = rec.scales()[2]
    raw_m = rec.mag[:, s].astype(float)
    ok = (rec.mag_status[:, s] & STATUS_MISSING) == 0
    if rec.meta["sensors"][s].get("mag_axes", "sensor") == "ak8963":
        from bench.recording import AK8963_TO_SENSOR
        raw_m = raw_m @ AK8963_TO_SENSOR.T
    try:
        return fit_mag(raw_m[ok], nominal_scale=m_cps[s] if np.isfinite(m_cps[s]) else 1.0,
                       field_uT=opts.field_uT, what=f"sensor {sid} magnetometer"), ""
    except CalibrationError as exc:
        warnings.append(f"magnetometer not calibrated: {exc}")
        return None, str(exc)


def _solve_sensor(rec: Recording, j: int, s: int, ctx: dict, opts: SolveOptions, warnings: list[str]) -> SensorResult:
    """Accelerometer, gyroscope, magnetometer and noise of one sensor (column j of ctx's arrays, index s)."""
    sid = rec.meta["sensor_ids"][s]
    a_cps, g_cps, _ = rec.scales()
    poses, acc_all, gyr_all, t, fs = ctx["poses"], ctx["acc"], ctx["gyr"], ctx["t"], ctx["fs"]
    prog = opts.progress or (lambda msg: None)
    prog(f"sensor {sid}: accelerometer")
    segs = [acc_all[p.start:p.stop, j][p.mask] for p in poses]
    fit = fit_accel(ctx["means"][j], np.array([len(x) for x in segs], float), pooled_mean_cov(segs),
                    model=opts.model, gravity=opts.gravity,
                    nominal_scale=1.0 / a_cps[s] if opts.accel_scale_known else None,
                    what=f"sensor {sid} accelerometer")
    a_cal = fit.apply(ctx["means"][j])
    dirs = a_cal / np.linalg.norm(a_cal, axis=1, keepdims=True)
    gfit = None
    if ctx["has_gyro"]:
        prog(f"sensor {sid}: gyroscope")
        gfit = fit_gyro(t, gyr_all[:, j], poses, dirs, 1.0 / g_cps[s], scale_search=not opts.gyro_scale_known,
                        scale_range=opts.gyro_scale_range, what=f"sensor {sid} gyroscope")
        if gfit.note:
            warnings.append(f"sensor {sid}: {gfit.note}")
    if rec.mag is not None and len(rec.mag_t_us):
        prog(f"sensor {sid}: magnetometer")
    mfit, mnote = _fit_mag(rec, s, opts, warnings)
    # noise (Allan) in SI with the fitted scales
    g_matrix = gfit.matrix if gfit is not None and gfit.matrix is not None else np.eye(3) / g_cps[s]
    nrec = opts.noise_recording
    if nrec is not None:
        xa = (nrec.accel[:, s].astype(float) - fit.bias) @ fit.matrix.T
        xg = nrec.gyro[:, s].astype(float) @ g_matrix.T
        fsn = 1.0 / float(np.median(np.diff(nrec.t_us * 1e-6)))
    else:
        longest = ctx["longest"]
        seg = slice(longest.start, longest.stop)
        xa = fit.apply(acc_all[seg, j][longest.mask])
        xg = gyr_all[seg, j][longest.mask] @ g_matrix.T
        fsn = fs
    ca = allan(xa, fsn)
    cg = allan(xg, fsn) if ctx["has_gyro"] else None
    return SensorResult(s, sid, fit, gfit, mfit, mnote, dirs, read_out(ca, fsn), read_out(cg, fsn) if cg else None,
                        ca, cg, "counts", "counts", float(a_cps[s]), float(g_cps[s]))


def evaluate_acceptance(res: "SolveResult", limits: AcceptanceLimits) -> dict:
    """The acceptance checks (calibration.acceptance) of every sensor of a solution."""
    checks = []
    for j, sr in enumerate(res.sensors):
        checks += acceptance.accel_checks(sr.sensor_id, sr.accel, limits)
        if sr.gyro is not None:
            R = res.alignment.rotations[j] if res.alignment is not None else res.nominal[j]
            checks += acceptance.gyro_checks(sr.sensor_id, sr.gyro, limits, axes_body=R)
    return acceptance.summary(checks, limits)


def solve(rec: Recording, opts: SolveOptions | None = None) -> SolveResult:
    """Calibrate every sensor of a static multi-pose session. Raises CalibrationError for sessions that cannot be
    used; a solution always carries its acceptance checks (result.acceptance; result.accepted)."""
    opts = opts or SolveOptions()
    t_start = time.perf_counter()
    warnings: list[str] = []
    S = rec.n_sensors
    idx = list(range(S)) if opts.sensors is None else list(opts.sensors)
    for s in idx:
        if not 0 <= s < S:
            raise CalibrationError(f"sensor index {s} does not exist (the recording has {S} sensors: 0..{S - 1})")
    prog = opts.progress or (lambda msg: None)
    _check_inputs(rec, idx, opts, warnings)
    t = rec.t_us.astype(np.float64) * 1e-6
    fs = 1.0 / float(np.median(np.diff(t)))
    acc_all = rec.accel[:, idx, :].astype(np.float64)
    gyr_all = rec.gyro[:, idx, :].astype(np.float64)
    has_gyro = bool(np.any(gyr_all))
    prog("detecting still poses")
    intervals = detect_static(t, acc_all.reshape(len(t), -1), gyr_all.reshape(len(t), -1) if has_gyro else None,
                              opts.static)
    poses = [iv for iv in intervals if iv.accepted]
    rejected = [iv for iv in intervals if not iv.accepted]
    nominal = nominal_rotations(rec.meta, S)[idx]
    means = np.array([[acc_all[p.start:p.stop, j][p.mask].mean(axis=0) for p in poses] for j in range(len(idx))]) \
        if poses else np.zeros((len(idx), 0, 3))
    dirs_body = body_directions(_centred(means, opts.accel_scale_known), nominal) if poses else np.zeros((0, 3))
    _pose_set_checks(rec, idx, opts, poses, rejected, means, dirs_body, warnings)
    longest = max(poses, key=lambda p: p.mask.sum())
    if opts.noise_recording is not None:
        noise_src = f"separate still recording ({opts.noise_recording.duration_s:.0f} s)"
    else:
        noise_src = f"longest still pose ({longest.mask.sum() / fs:.1f} s at t={longest.t0:.1f} s)"
    ctx = {"poses": poses, "acc": acc_all, "gyr": gyr_all, "t": t, "fs": fs, "means": means, "has_gyro": has_gyro,
           "longest": longest}
    results = [_solve_sensor(rec, j, s, ctx, opts, warnings) for j, s in enumerate(idx)]
    ali = rate_check = None
    if len(idx) > 1:
        prog("array alignment")
        D = np.array([r.dirs for r in results])
        sig = np.array([np.sqrt(np.mean(r.accel.pose_sigma ** 2)) / opts.gravity for r in results])
        ali = align(D, nominal, sig)
        rate_check = _rate_check(t, gyr_all, poses, results, ali)
    res = SolveResult(rec.meta, opts, intervals, poses, dirs_body, results, ali, nominal,
                      time.perf_counter() - t_start, warnings, fs, rec.meta.get("temperature_C"), noise_src,
                      rate_check)
    res.acceptance = evaluate_acceptance(res, opts.limits)
    return res


def _rate_check(t, gyr_all, poses, results, ali) -> dict | None:
    """Cross-check of the gravity-based mounting rotations with the angular rate shared by all sensors during the
    turns: per sensor the Wahba rotation of its calibrated rates onto the fused body rate, and its angle to R_i."""
    from calibration.alignment import wahba
    if any(r.gyro is None or r.gyro.matrix is None for r in results):
        return None
    moving = np.ones(len(t), bool)
    for p in poses:
        moving[p.start:p.stop] = False
    idx = np.flatnonzero(moving)
    if idx.size < 50:
        return None
    step = max(1, idx.size // 5000)
    idx = idx[::step]
    W = np.array([(gyr_all[idx, j] - r.gyro.bias) @ r.gyro.matrix.T for j, r in enumerate(results)])
    body = np.einsum("sij,snj->sni", ali.rotations, W)
    v = body.mean(axis=0)
    keep = np.linalg.norm(v, axis=1) > 0.2           # rad/s: turning, not settling
    if keep.sum() < 20:
        return None
    out = {"samples": int(keep.sum()), "angle_mrad": [], "resid_rms_radps": []}
    for j in range(len(results)):
        Rr = wahba(v[keep], W[j][keep])
        dR = Rr @ ali.rotations[j].T
        out["angle_mrad"].append(float(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)) * 1e3))
        out["resid_rms_radps"].append(float(np.sqrt(np.mean(np.sum((body[j][keep] - v[keep]) ** 2, axis=1)))))
    return out
