"""The mounting geometry of an imported multi-sensor recording, when the source does not carry one.

ROS bags and CAN logs hold samples of several IMUs but not where those IMUs sit. `geometry_meta(spec, n)` gives the
recording's meta["geometry"] from an option:

- ``None``: one sensor -> ``single``; several -> the importer's default (``aligned`` for ROS, ``pyramid`` for the
  bench's own CAN frames);
- ``"aligned"``: every sensor's axes are the body axes and all sit at the body origin (the geometry is unknown: the
  array is fused as co-located, aligned IMUs; say so when it is not true);
- ``"pyramid"``: the nominal four-face pyramid of this project (sensor s on face s, reference.geometry.pyramid);
- a path: a recording (``NAME.rec`` or its ``meta.json``) whose geometry is copied, or a JSON/YAML file with
  ``rotations`` (S 3x3 sensor -> body matrices) and optionally ``lever_arms_m`` (S x 3, m), at the top level or
  under a ``geometry`` key.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

GEOMETRY_CHOICES = ("single", "aligned", "pyramid")


def geometry_meta(spec, n_sensors: int, where, default: str = "aligned") -> tuple[dict, str]:
    """(meta["geometry"], a sentence for the notes). `where` names the input in errors."""
    from bench.recording import RecordingError, single_geometry
    if spec is None:
        spec = "single" if n_sensors == 1 else default
    if isinstance(spec, dict):
        return _from_mapping(spec, n_sensors, where, "the given geometry"), "Geometry as given."
    spec = str(spec)
    if spec == "single":
        if n_sensors != 1:
            raise RecordingError(where, "geometry 'single'", f"needs exactly 1 sensor, the input has {n_sensors}: "
                                 "give --geometry aligned|pyramid|FILE")
        return single_geometry(), "One IMU: sensor frame = body frame."
    if spec == "aligned":
        return ({"mode": "array", "alpha_deg": None, "azimuths_deg": None,
                 "lever_arms_m": np.zeros((n_sensors, 3)).tolist(),
                 "rotations": [np.eye(3).tolist()] * n_sensors},
                f"Geometry unknown: the {n_sensors} sensors are taken as aligned with the body frame at its origin "
                "(give the real one with --geometry pyramid|FILE).")
    if spec == "pyramid":
        from reference.geometry import pyramid
        if not 1 <= n_sensors <= 4:
            raise RecordingError(where, "geometry 'pyramid'", f"the pyramid has 4 faces, the input has {n_sensors} sensors")
        geo = pyramid(present=tuple(range(n_sensors)))
        return ({"mode": "array", "alpha_deg": geo.alpha_deg, "azimuths_deg": list(geo.azimuth_deg),
                 "lever_arms_m": geo.r.tolist(), "rotations": geo.C.tolist()},
                f"Geometry: the nominal pyramid, sensors on faces 0..{n_sensors - 1}.")
    path = Path(spec)
    if path.is_dir():
        path = path / "meta.json"
    if not path.is_file():
        raise RecordingError(where, "geometry", f"expected one of {GEOMETRY_CHOICES} or a geometry/recording file, "
                             f"got {spec!r} (no such file)")
    try:
        text = path.read_text()
        data = json.loads(text) if path.suffix == ".json" else _yaml(text)
    except (OSError, ValueError) as exc:
        raise RecordingError(path, None, f"not a readable JSON/YAML geometry file ({exc})") from None
    if isinstance(data, dict) and isinstance(data.get("geometry"), dict):
        data = data["geometry"]
    return _from_mapping(data, n_sensors, path, str(path)), f"Geometry from {path}."


def _yaml(text: str):
    import yaml
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(str(exc)) from None


def _from_mapping(d, n: int, where, what: str) -> dict:
    from bench.recording import RecordingError
    if not isinstance(d, dict) or "rotations" not in d:
        raise RecordingError(where, "geometry", f"{what}: expected an object with 'rotations' (S 3x3 matrices)")
    rot = d["rotations"]
    if rot == "nominal":   # a pyramid recording's geometry: rebuilt from alpha/azimuths by Recording.geometry()
        out = {k: d.get(k) for k in ("mode", "alpha_deg", "azimuths_deg", "lever_arms_m")}
        out["rotations"] = "nominal"
        out["mode"] = "array"
    else:
        try:
            R = np.asarray(rot, float)
        except (TypeError, ValueError):
            raise RecordingError(where, "geometry.rotations", "expected numbers") from None
        if R.shape != (n, 3, 3):
            raise RecordingError(where, "geometry.rotations", f"expected {n} 3x3 matrices (one per sensor), got shape {R.shape}")
        err = np.abs(np.einsum("sij,skj->sik", R, R) - np.eye(3)).max()
        if err > 1e-6 or np.any(np.linalg.det(R) < 0):
            raise RecordingError(where, "geometry.rotations", f"not rotation matrices (|R R^T - I| = {err:.2g})")
        out = {"mode": "single" if n == 1 and np.allclose(R[0], np.eye(3)) else "array",
               "alpha_deg": d.get("alpha_deg"), "azimuths_deg": d.get("azimuths_deg"), "rotations": R.tolist()}
        out["lever_arms_m"] = d.get("lever_arms_m")
    la = out.get("lever_arms_m")
    if la is None:
        out["lever_arms_m"] = np.zeros((n, 3)).tolist()
    elif np.shape(la) != (n, 3):
        raise RecordingError(where, "geometry.lever_arms_m", f"expected {n} x 3 numbers, got shape {np.shape(la)}")
    return out
