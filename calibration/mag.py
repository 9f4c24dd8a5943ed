"""Magnetometer hard- and soft-iron calibration by ellipsoid fit, with a coverage check.

m_cal = S (m - h): h the hard-iron offset (raw units), S symmetric positive definite (soft iron and scale) scaled so
|m_cal| is the local field magnitude F (uT, the fitted mean radius in SI when the declared scale is trusted, or a
field given by the user). Refuses: too little coverage of the sphere (the fit would extrapolate), a quadric that is
not an ellipsoid, an implausibly eccentric ellipsoid (axis ratio > max_axis_ratio), and residuals above max_rms_rel
(a disturbed field, not an ellipsoid).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.ellipsoid import fit_ellipsoid
from calibration.errors import CalibrationError


def coverage_directions() -> np.ndarray:
    """26 reference directions: 6 faces, 12 edges, 8 corners of a cube."""
    d = [np.array(v, float) for v in np.ndindex(3, 3, 3)]
    d = [v - 1 for v in d if np.any(v != 1)]
    d = np.array(d)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def coverage(dirs: np.ndarray, cone_deg: float = 30.0) -> tuple[float, np.ndarray]:
    """Fraction of the 26 reference directions with a sample within cone_deg, and the mask of covered ones."""
    ref = coverage_directions()
    u = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    cov = (u @ ref.T).max(axis=0) > np.cos(np.radians(cone_deg))
    return float(cov.mean()), cov


@dataclass
class MagFit:
    hard_iron: np.ndarray     # raw units
    soft_iron: np.ndarray     # 3x3, uT per raw unit
    field_uT: float
    coverage: float
    rms_rel: float            # rms of |m_cal|/F - 1
    axis_ratio: float
    n_samples: int
    resid: np.ndarray         # |m_cal| - F per sample used (uT)

    def apply(self, raw: np.ndarray) -> np.ndarray:
        return (np.asarray(raw, float) - self.hard_iron) @ self.soft_iron.T


def fit_mag(samples: np.ndarray, *, nominal_scale: float = 1.0, field_uT: float | None = None,
            min_coverage: float = 0.5, max_axis_ratio: float = 2.0, max_rms_rel: float = 0.05,
            max_points: int = 2000, what: str = "magnetometer") -> MagFit:
    x = np.asarray(samples, float)
    x = x[np.all(np.isfinite(x), axis=1)]
    if len(x) < 50:
        raise CalibrationError(f"{what}: only {len(x)} samples (need >= 50 spread over many orientations)")
    if len(x) > max_points:
        x = x[np.linspace(0, len(x) - 1, max_points).astype(int)]
    ell = fit_ellipsoid(x, what=what)
    frac, _ = coverage(x - ell.centre)
    if frac < min_coverage:
        raise CalibrationError(
            f"{what}: the samples cover {frac:.0%} of the sphere of field directions (need {min_coverage:.0%}); "
            "turn the unit through more orientations (tumble it) before fitting hard/soft iron")
    radii = ell.radii
    ratio = float(radii.max() / radii.min())
    if ratio > max_axis_ratio:
        raise CalibrationError(
            f"{what}: the fitted ellipsoid has an axis ratio of {ratio:.2f} (limit {max_axis_ratio:g}); "
            "that is not a plausible soft-iron distortion: check for a disturbed field or a bad sensor")
    if ell.rms_rel > max_rms_rel:
        raise CalibrationError(
            f"{what}: samples deviate from the fitted ellipsoid by {ell.rms_rel:.1%} rms (limit {max_rms_rel:.0%}); "
            "the field is not an ellipsoid (a local disturbance or motion near iron)")
    S = ell.sym_factor()
    if field_uT is None:
        # the radius in SI of the declared scale: geometric mean of the radii
        field_uT = float(np.prod(radii) ** (1 / 3) / nominal_scale)
    S = S * field_uT
    mc = (x - ell.centre) @ S.T
    r = np.linalg.norm(mc, axis=1) - field_uT
    return MagFit(ell.centre, S, float(field_uT), frac, float(np.sqrt(np.mean((r / field_uT) ** 2))), ratio,
                  len(x), r)
