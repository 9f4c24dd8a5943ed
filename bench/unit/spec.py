"""The simulated prototype unit: a seeded unit spec (YAML / JSON) -> its sensors' true errors, with the truth written
beside the spec.

    unit = load_unit("unit7.yaml")      # checked (a bad key or value names the file and field); writes
                                        # unit7.truth.json beside it (the true errors, the truth calibration blob)
    unit.truth                          # the same dict as in that file

Spec keys (UNIT_DEFAULTS; every key optional, unknown keys are errors):

    unit_id: 7              # the unit's u32 id (the twin's --unit-id; an uploaded calibration must carry it)
    seed: 7                 # the unit's errors (the same draw as `calibrate synth --unit-seed 7`)
    n_sensors: 4            # MPU9250s fitted (pyramid faces 0..n-1)
    profile: datasheet      # reference.sensors error profile: datasheet | residual | ideal
    mount_err_deg: 1.0      # each sensor's mounting error on its face, per axis (1 sigma)
    accel_noise_ug: 300     # white noise densities (ug/sqrt(Hz), deg/s/sqrt(Hz))
    gyro_noise_dps: 0.01
    bias_noise: false       # bias instability and random walk (reference.sensors) too
    temperature_C: 25.0     # the unit's temperature at power-on; temp_drift_C: warm-up by +drift (1 - exp(-t/tau))
    temp_drift_C: 0.0       #   over each session, through the profile's temperature coefficients
    temp_tau_s: 120.0
    field_uT: 50.0          # the bench's magnetic field (magnitude, inclination) for the pose sessions
    inclination_deg: 60.0
    gravity: 9.80665        # local gravity (m/s^2) of the pose sessions
    asa: null               # AK8963 fuse-ROM sensitivity values per sensor [[x, y, z], ...] (null: drawn)
    faults: []              # driver-level faults (FAULT_KINDS), e.g. {kind: drdy, sensor: 1, at_s: 5, mode: stopped}

One error model: the errors are drawn and applied by reference.sensors (through bench.synth.calibration's unit
draw), never re-implemented here. The truth's `est` part is the truth in the calibration estimators'
parameterisation (raw-count bias, imu_tk T K, mounting of the calibrated frame) at the driver's scales (MPU9250
+-16 g, +-2000 deg/s, AK8963 16 bit: the simulated unit runs the real driver with its defaults).
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.errors import UserError

G0 = 9.80665
ACCEL_FS_G, GYRO_FS_DPS = 16, 2000            # the driver's defaults (mpu_cfg_default)
ACCEL_COUNTS_PER_MPS2 = 32768.0 / (ACCEL_FS_G * G0)            # = 1 / mpu_acc_lsb
GYRO_COUNTS_PER_RADPS = 32768.0 / math.radians(GYRO_FS_DPS)    # = 1 / mpu_gyr_lsb
MAG_COUNTS_PER_UT = 1.0 / 0.15                                  # AK8963 16 bit, after the fuse-ROM adjustment
TEMP_COUNTS_PER_C, TEMP_OFFSET_C = 333.87, 21.0
WHO_AM_I_9250 = 0x71

UNIT_DEFAULTS: dict[str, Any] = {
    "unit_id": 1, "seed": 0, "n_sensors": 4, "profile": "datasheet", "mount_err_deg": 1.0,
    "accel_noise_ug": 300.0, "gyro_noise_dps": 0.01, "bias_noise": False,
    "temperature_C": 25.0, "temp_drift_C": 0.0, "temp_tau_s": 120.0,
    "field_uT": 50.0, "inclination_deg": 60.0, "gravity": G0, "asa": None, "faults": [],
}
# kind: (required keys, optional keys with defaults). at_s / end_s: seconds into each motion the unit plays
# (a session, a walk); who_am_i is the chip's identity from power-on.
FAULT_KINDS: dict[str, tuple[set[str], dict[str, Any]]] = {
    "who_am_i": ({"sensor"}, {"value": 0x00}),
    "drdy": ({"sensor", "at_s"}, {"mode": "stopped", "end_s": None}),
    "freeze": ({"sensor", "at_s"}, {"end_s": None}),
    "hofl": ({"sensor", "at_s"}, {"end_s": None}),
    "absent": ({"sensor", "at_s"}, {"end_s": None}),
}


class UnitSpecError(UserError, ValueError):
    """A unit spec that cannot describe a unit; the message names the file and the key."""


def _num(where: str, v: Any, *, lo: float | None = None, positive: bool = False, integer: bool = False):
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if ok and integer and float(v) != int(v):
        ok = False
    if not ok or (positive and v <= 0) or (lo is not None and v < lo):
        what = "a whole number" if integer else "a number"
        cond = " > 0" if positive else (f" >= {lo:g}" if lo is not None else "")
        raise UnitSpecError(f"{where}: expected {what}{cond}, got {v!r}")
    return int(v) if integer else float(v)


def _check_faults(faults: Any, n_sensors: int) -> list[dict[str, Any]]:
    if not isinstance(faults, list):
        raise UnitSpecError("faults: expected a list of fault mappings")
    out = []
    for k, f in enumerate(faults):
        where = f"faults[{k}]"
        if not isinstance(f, dict) or f.get("kind") not in FAULT_KINDS:
            raise UnitSpecError(f"{where}: expected a mapping with kind one of {', '.join(FAULT_KINDS)}")
        req, opt = FAULT_KINDS[f["kind"]]
        missing = sorted(req - set(f))
        bad = sorted(set(f) - req - set(opt) - {"kind"})
        if missing or bad:
            raise UnitSpecError(f"{where} ({f['kind']}): " + (f"missing {', '.join(missing)}" if missing else
                                f"unknown key(s) {', '.join(bad)} (allowed: {', '.join(sorted(req | set(opt)))})"))
        g = {"kind": f["kind"], **opt, **f}
        g["sensor"] = _num(f"{where}.sensor", g["sensor"], lo=0, integer=True)
        if g["sensor"] >= n_sensors:
            raise UnitSpecError(f"{where}.sensor = {g['sensor']}: the unit has sensors 0..{n_sensors - 1}")
        if "at_s" in g:
            g["at_s"] = _num(f"{where}.at_s", g["at_s"], lo=0.0)
            if g.get("end_s") is not None and _num(f"{where}.end_s", g["end_s"], lo=0.0) <= g["at_s"]:
                raise UnitSpecError(f"{where}.end_s = {g['end_s']}: must be after at_s = {g['at_s']}")
        if g["kind"] == "drdy" and g["mode"] not in ("int_dead", "stopped"):
            raise UnitSpecError(f"{where}.mode = {g['mode']!r}: expected int_dead (the INT line) or stopped (the "
                                "chip stops sampling)")
        if g["kind"] == "who_am_i":
            g["value"] = _num(f"{where}.value", g["value"], lo=0, integer=True)
            if g["value"] > 255 or g["value"] in (0x71, 0x73):
                raise UnitSpecError(f"{where} (who_am_i): value = {g['value']}: give a byte that is not an "
                                    "MPU-9250's answer (0x71, 0x73)")
        out.append(g)
    return out


def normalise_spec(spec: dict[str, Any]) -> dict[str, Any]:
    """Defaults filled in, every key checked (unknown keys are errors: a typo must not silently do nothing)."""
    if not isinstance(spec, dict):
        raise UnitSpecError("a unit spec is a mapping of keys (see bench/unit/spec.py)")
    bad = sorted(set(spec) - set(UNIT_DEFAULTS))
    if bad:
        raise UnitSpecError(f"unknown key(s) {', '.join(bad)}; expected some of {', '.join(UNIT_DEFAULTS)}")
    out = copy.deepcopy(UNIT_DEFAULTS)
    out.update(copy.deepcopy(spec))
    out["unit_id"] = _num("unit_id", out["unit_id"], lo=0, integer=True)
    if out["unit_id"] > 0xFFFFFFFF:
        raise UnitSpecError(f"unit_id = {out['unit_id']}: expected 0..4294967295 (a u32)")
    out["seed"] = _num("seed", out["seed"], lo=0, integer=True)
    out["n_sensors"] = _num("n_sensors", out["n_sensors"], lo=1, integer=True)
    if out["n_sensors"] > 4:
        raise UnitSpecError(f"n_sensors = {out['n_sensors']}: the pyramid has 4 faces")
    if out["profile"] not in ("datasheet", "residual", "ideal"):
        raise UnitSpecError(f"profile = {out['profile']!r}: expected datasheet, residual or ideal")
    for k in ("mount_err_deg", "accel_noise_ug", "gyro_noise_dps", "temp_drift_C", "inclination_deg"):
        out[k] = _num(k, out[k], lo=0.0 if k != "inclination_deg" else -90.0)
    for k in ("temp_tau_s", "field_uT", "gravity"):
        out[k] = _num(k, out[k], positive=True)
    out["temperature_C"] = _num("temperature_C", out["temperature_C"], lo=-40.0)
    if not isinstance(out["bias_noise"], bool):
        raise UnitSpecError(f"bias_noise = {out['bias_noise']!r}: expected true or false")
    if out["asa"] is not None:
        a = np.asarray(out["asa"])
        if a.shape != (out["n_sensors"], 3) or not np.all((a >= 0) & (a <= 255) & (a == np.round(a))):
            raise UnitSpecError(f"asa: expected {out['n_sensors']} x 3 fuse-ROM bytes 0..255, got {out['asa']!r}")
        out["asa"] = a.astype(int).tolist()
    out["faults"] = _check_faults(out["faults"], out["n_sensors"])
    return out


def read_spec(path: str | Path) -> dict[str, Any]:
    """A spec file (YAML or JSON), checked; errors name the file (and line / column for bad YAML)."""
    import yaml
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UnitSpecError(f"{p}: cannot read the unit spec: {exc}") from None
    try:
        data = json.loads(text) if p.suffix == ".json" else yaml.safe_load(text)
    except json.JSONDecodeError as exc:
        raise UnitSpecError(f"{p}:{exc.lineno}:{exc.colno}: not valid JSON: {exc.msg}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{p}:{mark.line + 1}:{mark.column + 1}" if mark is not None else str(p)
        raise UnitSpecError(f"{where}: not valid YAML: {getattr(exc, 'problem', None) or exc}") from None
    try:
        return normalise_spec(data or {})
    except UnitSpecError as exc:
        raise UnitSpecError(f"{p}: {exc}") from None


def truth_path(spec_path: str | Path) -> Path:
    p = Path(spec_path)
    return p.with_name(p.name.rsplit(".", 1)[0] + ".truth.json")


@dataclass
class Unit:
    """A drawn unit: per sensor its reference.sensors errors, true mounting (sensor -> body), lever arm, ASA."""

    spec: dict[str, Any]
    errors: list[Any]                 # reference.sensors.SensorErrors per sensor
    R: np.ndarray                     # (S, 3, 3) true sensor -> body
    lever: np.ndarray                 # (S, 3) m
    C_nom: np.ndarray                 # (S, 3, 3) nominal sensor -> body
    asa: np.ndarray                   # (S, 3) fuse-ROM bytes
    truth: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None
    truth_file: Path | None = None

    @property
    def n(self) -> int:
        return len(self.errors)

    @property
    def unit_id(self) -> int:
        return int(self.spec["unit_id"])

    @property
    def mag_adj(self) -> np.ndarray:
        """AK8963 sensitivity adjustment per sensor and AK8963 axis: (ASA - 128) / 256 + 1."""
        return (self.asa - 128.0) / 256.0 + 1.0

    def boot_faults(self) -> list[dict[str, Any]]:
        return [f for f in self.spec["faults"] if f["kind"] == "who_am_i"]

    def timed_faults(self) -> list[dict[str, Any]]:
        return [f for f in self.spec["faults"] if f["kind"] != "who_am_i"]


def draw_unit(spec: dict[str, Any]) -> Unit:
    """The unit's errors, drawn as bench.synth.calibration draws a synthetic session's unit (same seed: same unit)."""
    from bench.synth.calibration import _draw_sensor
    from reference.geometry import pyramid
    spec = normalise_spec(spec)
    n = spec["n_sensors"]
    geom = pyramid(present=tuple(range(n)))
    urng = np.random.default_rng([spec["seed"], 7])          # bench.synth.calibration's unit stream
    errs, Rs = [], []
    drift = spec["temp_drift_C"] > 0
    for i in range(n):
        err, dR = _draw_sensor(urng, spec["profile"], spec["mount_err_deg"], spec["accel_noise_ug"] * 1e-6,
                               spec["gyro_noise_dps"], spec["bias_noise"], drift)
        if spec["profile"] == "ideal":
            err.accel.white = err.gyro.white = err.mag.white = 0.0
        errs.append(err)
        Rs.append(geom.C[i] @ dR)
    arng = np.random.default_rng([spec["seed"], 11])
    asa = np.asarray(spec["asa"], float) if spec["asa"] is not None else arng.integers(150, 191, (n, 3)).astype(float)
    unit = Unit(spec, errs, np.stack(Rs), np.asarray(geom.r, float), np.asarray(geom.C, float), asa)
    unit.truth = build_truth(unit)
    return unit


def _scales_meta(i: int) -> dict[str, Any]:
    return {"id": f"s{i}", "accel_counts_per_mps2": ACCEL_COUNTS_PER_MPS2,
            "gyro_counts_per_radps": GYRO_COUNTS_PER_RADPS, "mag_counts_per_uT": MAG_COUNTS_PER_UT}


def truth_blob(unit: Unit) -> bytes:
    """The firmware calibration blob of the unit's TRUE errors: a = M R^T f + b  ->  R M^-1 (a - b) with q_sb = R
    (likewise the gyro, and the magnetometer with its hard iron as b): the best calibration the unit can have."""
    from protocols import calib_blob as cb
    from scipy.spatial.transform import Rotation
    b = cb.identity(n_sensors=unit.n, unit_id=unit.unit_id)
    rate = 1000.0
    for i, e in enumerate(unit.errors):
        d = b["sensors"][i]
        d["accel_bias"] = np.asarray(e.accel.bias, np.float32)
        d["accel_matrix"] = np.linalg.inv(e.accel.M).ravel().astype(np.float32)
        d["gyro_bias"] = np.asarray(e.gyro.bias, np.float32)
        d["gyro_matrix"] = np.linalg.inv(e.gyro.M).ravel().astype(np.float32)
        d["mag_hard_iron"] = np.asarray(e.mag.bias, np.float32)
        d["mag_soft_iron"] = np.linalg.inv(e.mag.M).ravel().astype(np.float32)
        x, y, z, w = Rotation.from_matrix(unit.R[i]).as_quat()
        d["q_sb"] = np.array([w, x, y, z], np.float32)
        d["lever_arm"] = np.asarray(unit.lever[i], np.float32)
        d["noise"] = np.array([max(e.accel.sigma(rate), 1e-4), max(e.gyro.sigma(rate), 1e-5),
                               max(e.mag.sigma(100.0), 0.05)], np.float32)
    bad = cb.validate(b)
    if bad is not None:
        raise UnitSpecError(f"the unit's truth does not fit a calibration blob: {bad}")
    return cb.pack(b)


def build_truth(unit: Unit) -> dict[str, Any]:
    """Everything known about the unit: the spec, per sensor the SI error model and the estimators' truth
    (bench.synth.calibration._truth_sensor at the driver's scales), ASA, and the truth calibration blob."""
    from bench.synth.calibration import _truth_sensor
    from protocols import calib_blob as cb
    sensors = []
    for i, e in enumerate(unit.errors):
        s = _truth_sensor(f"s{i}", e, unit.R[i], unit.C_nom[i], _scales_meta(i))
        s["asa"] = unit.asa[i].astype(int).tolist()
        s["lever_arm_m"] = unit.lever[i].tolist()
        s["error_model"] = e.to_dict()
        sensors.append(s)
    blob = truth_blob(unit)
    sp = unit.spec
    return {
        "schema": "pyranav-unit-truth", "schema_version": 1, "spec": sp, "unit_id": unit.unit_id,
        "scales": {"accel_fs_g": ACCEL_FS_G, "gyro_fs_dps": GYRO_FS_DPS, **_scales_meta(0)},
        "calibration_truth": {
            "gravity_mps2": sp["gravity"], "field_uT": sp["field_uT"], "sensors": sensors,
            "accel_sigma_sample_mps2": math.sqrt(1000.0 / 2.0) * sp["accel_noise_ug"] * 1e-6 * G0,
            "gyro_sigma_sample_radps": math.sqrt(1000.0 / 2.0) * math.radians(sp["gyro_noise_dps"]),
            "scales_declared": True},
        "truth_blob_hex": blob.hex(), "truth_calib_id": cb.unpack(blob)["calib_id"],
    }


def load_unit(spec: str | Path | dict[str, Any], *, write_truth: bool = True) -> Unit:
    """A unit from a spec file or mapping; for a file the truth is written beside it (SPEC stem + .truth.json,
    atomically; same spec, same file)."""
    from common.files import write_json
    if isinstance(spec, dict):
        return draw_unit(spec)
    p = Path(spec)
    unit = draw_unit(read_spec(p))
    unit.path = p
    if write_truth:
        unit.truth_file = write_json(truth_path(p), unit.truth)
    return unit


def next_session(unit: Unit) -> int:
    """A new session number for a spec file's unit (kept beside it in SPEC stem + ".sessions"): each capture of
    the unit is a fresh session (new noise, new hand motion), numbered so that it can be reproduced with
    `--session N`. A unit given as a mapping always starts at 1."""
    from common.files import atomic_write
    if unit.path is None:
        return 1
    p = unit.path.with_name(unit.path.name.rsplit(".", 1)[0] + ".sessions")
    try:
        n = int(p.read_text().strip() or 0) + 1
    except (OSError, ValueError):
        n = 1
    atomic_write(p, f"{n}\n")
    return n
