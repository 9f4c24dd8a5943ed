"""Array geometry of the pyramid block (SPEC.md section 1): face normals, mounting rotations, lever arms, H.

Pure numpy, no I/O. Angles in this module's public API are in degrees where the name says `_deg`, else radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np

from common.errors import UserError

#: the paper's optimal tilt: tan^2(alpha) = 1/2
ALPHA_OPT_DEG = float(np.degrees(np.arctan(1.0 / np.sqrt(2.0))))  # 35.26439 deg
MODES = ("paper", "triad")
CHANNELS = ("gyro", "accel", "mag")
#: the fusion's conditioning rule (SPEC 1 / 2): N = H^T H is usable iff det(N) > COND_EPS (trace(N)/3)^3
COND_EPS = 1e-9
#: the configuration-time observability guard (SPEC 1.1; FU_RANK_TOL in firmware/core/fusion.h): stricter than the
#: per-sample rule so a configuration that passes is not at the edge of losing a sample's fusion
GUARD_EPS = 1e-6


class GeometryError(UserError, ValueError):
    """A sensor selection or measurement mode that cannot work: duplicate or unknown sensors, or a design matrix
    that does not observe all three axes. The message names the sensors, the mode and what is missing."""


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def face_normal(alpha: float, beta: float) -> np.ndarray:
    """The paper's eq. (1): sensitivity axis of a sensor on a face with tilt alpha and azimuth beta (radians)."""
    return np.array([np.cos(alpha) * np.cos(beta), np.cos(alpha) * np.sin(beta), np.sin(alpha)])


def mounting_rotation(alpha: float, beta: float) -> np.ndarray:
    """C_i (sensor -> body) = Rz(beta) Ry(pi/2 - alpha): the sensor z axis is the face normal."""
    C: np.ndarray = rot_z(beta) @ rot_y(np.pi / 2.0 - alpha)
    return C


@dataclass(frozen=True)
class ArrayGeometry:
    """Mounting of N sensors: C[i] rotates sensor i's frame into the body frame, r[i] its lever arm (m, body)."""

    C: np.ndarray                      # (N, 3, 3)
    r: np.ndarray                      # (N, 3)
    sensor_ids: tuple[int, ...]        # the physical positions (0..3 on the pyramid) of the N sensors
    name: str = "pyramid"
    alpha_deg: float | None = None
    azimuth_deg: tuple[float, ...] = field(default=())

    @property
    def n(self) -> int:
        return int(self.C.shape[0])

    def subset(self, keep: list[int] | tuple[int, ...]) -> "ArrayGeometry":
        """The geometry of only the listed sensors (indices into this geometry)."""
        keep = check_sensor_indices(keep, self.n)
        return ArrayGeometry(self.C[keep].copy(), self.r[keep].copy(), tuple(self.sensor_ids[k] for k in keep),
                             self.name, self.alpha_deg,
                             tuple(self.azimuth_deg[k] for k in keep) if self.azimuth_deg else ())


def pyramid(alpha_deg: float = ALPHA_OPT_DEG, azimuth0_deg: float = 45.0, radius_m: float = 0.012,
            height_m: float = 0.0, present: tuple[int, ...] = (0, 1, 2, 3)) -> ArrayGeometry:
    """The four-face pyramid (sensor i at azimuth azimuth0 + 90 i deg), keeping the sensors in `present`."""
    present = tuple(check_sensor_indices(present, 4))
    a = np.radians(alpha_deg)
    az = [azimuth0_deg + 90.0 * i for i in present]
    C = np.stack([mounting_rotation(a, np.radians(b)) for b in az])
    r = np.stack([[radius_m * np.cos(np.radians(b)), radius_m * np.sin(np.radians(b)), height_m] for b in az])
    return ArrayGeometry(C, r, tuple(present), "pyramid", float(alpha_deg), tuple(az))


def single() -> ArrayGeometry:
    """One orthogonal IMU whose axes are the body axes (a recording of one triad, e.g. OpenShoe)."""
    return ArrayGeometry(np.eye(3)[None].copy(), np.zeros((1, 3)), (0,), "single", None, ())


def design_matrix(geom: ArrayGeometry, mode: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """H (m x 3) and, per row, the sensor index (into geom) and the sensor axis (0 x, 1 y, 2 z).

    paper: one row per sensor, the face normal (sensor z axis); triad: the three rows of C_i^T per sensor."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    rows, sens, axis = [], [], []
    for i in range(geom.n):
        ct = geom.C[i].T
        for a in ((2,) if mode == "paper" else (0, 1, 2)):
            rows.append(ct[a])
            sens.append(i)
            axis.append(a)
    return np.array(rows), np.array(sens, dtype=np.int64), np.array(axis, dtype=np.int64)


def paper_h(alpha: float, beta: float) -> np.ndarray:
    """The paper's eq. (2) literally (4x3), for checking design_matrix."""
    ca, sa, cb, sb = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta)
    return np.array([[ca * cb, ca * sb, sa], [-ca * cb, ca * sb, sa], [-ca * cb, -ca * sb, sa], [ca * cb, -ca * sb, sa]])


def ls_covariance(H: np.ndarray, sigma: float = 1.0) -> np.ndarray:
    """Error covariance sigma^2 (H^T H)^-1 of the LS estimate with equal sensors."""
    return sigma ** 2 * np.linalg.inv(H.T @ H)


def trace_cov_paper(alpha: float) -> float:
    """The paper's closed form trace((H^T H)^-1) = 1/cos^2(alpha) + 1/(4 sin^2(alpha)) (sigma = 1)."""
    return float(1.0 / np.cos(alpha) ** 2 + 1.0 / (4.0 * np.sin(alpha) ** 2))


def check_sensor_indices(sensors: Iterable[Any], n: int) -> list[int]:
    """The sensor selection as a list of distinct indices 0..n-1, or GeometryError naming what is wrong."""
    keep = list(sensors)
    if not keep:
        raise GeometryError(f"no sensors selected; expected distinct indices 0..{n - 1}")
    bad = [k for k in keep if isinstance(k, bool) or not isinstance(k, (int, np.integer))]
    if bad:
        raise GeometryError(f"sensor indices must be integers 0..{n - 1}, got {bad}")
    out = [k for k in keep if not 0 <= k < n]
    if out:
        raise GeometryError(f"sensor index {out[0]} out of range: the recording has {n} sensor(s) (0..{n - 1})")
    dup = sorted({k for k in keep if keep.count(k) > 1})
    if dup:
        raise GeometryError(f"sensor {dup[0]} selected more than once ({keep}); each sensor may be used once")
    return [int(k) for k in keep]


def observability(H: np.ndarray) -> dict[str, Any]:
    """Rank and conditioning of one channel's design matrix H (m x 3) with equal weights (SPEC 1.1)."""
    H = np.asarray(H, float)
    N = H.T @ H if H.size else np.zeros((3, 3))
    det = float(np.linalg.det(N))
    tr = float(np.trace(N))
    rank = int(np.linalg.matrix_rank(H)) if H.size else 0
    ok = H.shape[0] >= 3 and det > GUARD_EPS * (tr / 3.0) ** 3
    return {"rows": int(H.shape[0]), "rank": rank, "det": det, "trace": tr, "observable": bool(ok)}


def check_observable(geom: ArrayGeometry, mode: str) -> dict[str, Any]:
    """Refuse (GeometryError) a geometry + measurement mode whose design matrix cannot observe all three axes of
    every channel (gyro, accel, mag share H); returns the per-channel observability figures otherwise."""
    H, _, _ = design_matrix(geom, mode)
    obs = observability(H)
    if not obs["observable"]:
        what = (f"{obs['rows']} row(s)" if obs["rows"] < 3 else f"rank {obs['rank']}" if obs["rank"] < 3
                else f"det(H^T H) = {obs['det']:.3g} <= {GUARD_EPS:g} (trace/3)^3: ill-conditioned")
        raise GeometryError(
            f"{mode} mode with sensor position(s) {list(geom.sensor_ids)} cannot observe all three axes: its design "
            f"matrix has {what} (needs 3 independent rows); use more sensors"
            + (" or triad mode" if mode == "paper" else ""))
    return {ch: dict(obs) for ch in CHANNELS}
