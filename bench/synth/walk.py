"""Synthetic walks with truth: foot motion (bench.synth.motion) -> per-sensor rigid-body signals -> MPU9250/AK8963
error model (reference.sensors) -> faults -> int16 counts -> a bench.recording.Recording with truth.

    rec = walk(path="loop170", mode="array", seed=1)           # the paper's ~170 m loop, four sensors
    rec = walk(**spec)                                          # spec: the keys of WALK_DEFAULTS (YAML/JSON file)

Seeded: the same spec gives identical arrays (independent random streams for gait, sensor errors and noise, so e.g.
adding a fault does not change the noise). See docs/recordings.md ("Synthetic walks") for every key.
"""

from __future__ import annotations

from common.errors import UserError

import copy
import json
import math
from pathlib import Path

import numpy as np

from bench.recording import (AK8963_TO_SENSOR, IMPORT_ACCEL_COUNTS_PER_MPS2, IMPORT_GYRO_COUNTS_PER_RADPS,
                             IMPORT_MAG_COUNTS_PER_UT, STATUS_MISSING, STATUS_SATURATED, Recording, Truth, make_meta,
                             mpu9250_sensor_meta, sensor_meta)
from bench.synth import motion, timing
from reference import geometry as geo
from reference import sensors as sm

CHUNK = 40_000  # samples per vectorised chunk (bounded memory for 30-min walks; fixed so results never depend on it)

WALK_DEFAULTS = {
    "path": "loop170",          # loop170 | figure8 | corridor | stairs | straight
    "length_m": None,           # scale the preset path (loop170/figure8/corridor/straight)
    "laps": 1,                  # laps of the (closed) path
    "duration_s": None,         # walk at least this long: more laps (long walks, e.g. 1800)
    "mode": "array",            # array (pyramid, `present` sensors) | single (one IMU, sensor frame = body frame)
    "present": [0, 1, 2, 3],    # pyramid faces fitted (array mode)
    "alpha_deg": geo.ALPHA_OPT_DEG,
    "azimuth0_deg": 45.0,
    "radius_m": 0.012,          # sensor centres from the symmetry axis
    "height_m": 0.0,
    "seed": 0,
    "rate_hz": 1000.0,
    "mag_rate_hz": 100.0,       # 0 / None: no magnetometer
    "errors": "datasheet",      # datasheet | residual | ideal  (reference.sensors profiles)
    "noise": True,              # white noise, bias instability, random walk
    "quantise": True,           # int16 counts at accel_fs_g / gyro_fs_dps; false: int32 at 1e-6 SI (lossless)
    "accel_fs_g": 16,
    "gyro_fs_dps": 2000,
    "gravity": 9.81,            # m/s^2, the value of reference params nav.gravity
    "field_uT": 50.0,           # geomagnetic field magnitude
    "dip_deg": 70.0,            # inclination (field points down in the north)
    "declination_deg": 0.0,     # magnetic north relative to nav +y (North)
    "disturbances": [],         # [{center: [x, y, z], radius_m, field_uT: [3]}]: gaussian local anomalies (nav frame)
    "faults": [],               # see FAULT_KINDS
    "gait": {},                 # GaitParams overrides (cadence_spm, speed_mps, pauses, impact_g, ...)
    "temp_drift_C": 0.0,        # temperature change over the walk (linear ramp), drives the bias temp coefficients
    "truth_every": 1,           # truth rows every N samples
    # sensor timing and earth models (bench.synth.timing), each off by default (none / null):
    "latitude_deg": None,       # earth rotation (15.041 deg/h) in the gyros at this latitude; nav frame ENU
    "gyro_dlpf_cfg": None,      # MPU9250 DLPF_CFG 0..6: the gyro low-pass and its datasheet group delay
    "accel_dlpf_cfg": None,     # MPU9250 A_DLPFCFG 0..6: the accelerometer's
    "dlpf_model": "lowpass",    # lowpass (2-pole low-pass + pure delay = the datasheet delay) | delay (pure delay)
    "sample_offsets_s": None,   # [s per sensor]: each sensor sampled this long after its row's timestamp
    "unit_id": "synth",
}
FAULT_KINDS = {
    # kind: (required keys, optional keys with defaults)
    "stuck": ({"sensor", "start_s"}, {"channel": "all", "end_s": None}),
    "bias_jump": ({"sensor", "start_s", "value"}, {"channel": "gyro", "end_s": None}),
    "dropout": ({"sensor", "start_s", "end_s"}, {"channel": "all"}),
    "saturation": ({"sensor", "start_s"}, {"channel": "accel", "end_s": None, "level": None}),
    "dying": ({"sensor", "start_s"}, {"channel": "all", "end_s": None, "ramp_s": 5.0, "noise_factor": 30.0,
                                      "drift": None}),
    # whole rows lost between sensor and recorder (link/bus loss): seq and t_us jump; the truth stays complete
    "gap": ({"start_s", "end_s"}, {}),
}
CH_BITS = {"gyro": 0, "accel": 1, "mag": 2}  # SPEC fault-mask channel numbers (bit 4c + i)


class SpecError(UserError, ValueError):
    """An invalid synthetic-walk spec; the message names the key and what was expected."""


def normalise_spec(spec: dict) -> dict:
    """Defaults filled in and every key checked (unknown keys are errors: a typo must not silently do nothing)."""
    out = copy.deepcopy(WALK_DEFAULTS)
    for k, v in (spec or {}).items():
        if k not in WALK_DEFAULTS:
            raise SpecError(f"unknown synth key '{k}'; expected one of {sorted(WALK_DEFAULTS)}")
        out[k] = v
    if out["path"] not in motion.PATHS:
        raise SpecError(f"path: expected one of {motion.PATHS}, got {out['path']!r}")
    if out["mode"] not in ("array", "single"):
        raise SpecError(f"mode: expected 'array' or 'single', got {out['mode']!r}")
    if out["errors"] not in ("datasheet", "residual", "ideal"):
        raise SpecError(f"errors: expected datasheet | residual | ideal, got {out['errors']!r}")
    for k in ("rate_hz", "gravity", "field_uT"):
        if not isinstance(out[k], (int, float)) or out[k] <= 0:
            raise SpecError(f"{k}: expected a positive number, got {out[k]!r}")
    for k in ("duration_s", "length_m"):
        if out.get(k) is not None and (not isinstance(out[k], (int, float)) or out[k] <= 0):
            raise SpecError(f"{k}: expected a positive number (or none), got {out[k]!r}")
    if not isinstance(out["laps"], int) or isinstance(out["laps"], bool) or out["laps"] < 1:
        raise SpecError(f"laps: expected a whole number >= 1, got {out['laps']!r}")
    if out["mag_rate_hz"]:
        dec = out["rate_hz"] / out["mag_rate_hz"]
        if abs(dec - round(dec)) > 1e-9 or dec < 1:
            raise SpecError(f"mag_rate_hz: must divide rate_hz ({out['rate_hz']}), got {out['mag_rate_hz']}")
    if out["quantise"]:
        if out["accel_fs_g"] not in (2, 4, 8, 16):
            raise SpecError(f"accel_fs_g: expected 2, 4, 8 or 16, got {out['accel_fs_g']!r}")
        if out["gyro_fs_dps"] not in (250, 500, 1000, 2000):
            raise SpecError(f"gyro_fs_dps: expected 250, 500, 1000 or 2000, got {out['gyro_fs_dps']!r}")
    timing.check_spec(out, 1 if out["mode"] == "single" else len(out["present"]), SpecError)
    known = set(motion.GaitParams.__dataclass_fields__)
    for k in out["gait"]:
        if k not in known:
            raise SpecError(f"gait.{k}: unknown; expected one of {sorted(known)}")
    n = 1 if out["mode"] == "single" else len(out["present"])
    faults = []
    for i, f in enumerate(out["faults"]):
        if not isinstance(f, dict) or f.get("kind") not in FAULT_KINDS:
            raise SpecError(f"faults[{i}]: expected a mapping with kind in {sorted(FAULT_KINDS)}, got {f!r}")
        if f["kind"] == "gap":  # specs saved by earlier versions carry sensor None / channel "all" on a gap
            f = {k: v for k, v in f.items() if not ((k == "sensor" and v is None) or (k == "channel" and v == "all"))}
        req, opt = FAULT_KINDS[f["kind"]]
        missing = req - set(f)
        if missing:
            raise SpecError(f"faults[{i}] ({f['kind']}): missing {sorted(missing)}")
        extra = set(f) - req - set(opt) - {"kind"}
        if extra:
            raise SpecError(f"faults[{i}] ({f['kind']}): unknown keys {sorted(extra)}")
        g = {**opt, **f}
        for key in ("start_s", "end_s"):
            if g.get(key) is not None and (not isinstance(g[key], (int, float)) or isinstance(g[key], bool)
                                           or not math.isfinite(g[key]) or g[key] < 0):
                raise SpecError(f"faults[{i}].{key}: expected a number of seconds >= 0, got {g[key]!r}")
        if f["kind"] == "gap":
            # not a sensor fault: whole rows are lost (no sensor, no channel; the spec stays re-normalisable)
            if g["end_s"] <= g["start_s"]:
                raise SpecError(f"faults[{i}]: end_s must be after start_s")
            faults.append(g)
            continue
        if not isinstance(g["sensor"], int) or not 0 <= g["sensor"] < n:
            raise SpecError(f"faults[{i}].sensor: expected 0..{n - 1}, got {g['sensor']!r}")
        if g["channel"] not in ("all", *CH_BITS):
            raise SpecError(f"faults[{i}].channel: expected all | accel | gyro | mag, got {g['channel']!r}")
        if g.get("end_s") is not None and g["end_s"] <= g["start_s"]:
            raise SpecError(f"faults[{i}]: end_s must be after start_s")
        if f["kind"] == "bias_jump":
            val = np.broadcast_to(np.asarray(g["value"], float), (3,))
            g["value"] = val.tolist()
        faults.append(g)
    out["faults"] = faults
    return out


def load_spec(path) -> dict:
    """A spec from a YAML or JSON file (a mapping of WALK_DEFAULTS keys)."""
    import yaml

    path = Path(path)
    try:
        text = path.read_text()
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (OSError, ValueError, yaml.YAMLError) as exc:
        raise SpecError(f"{path}: cannot read the spec ({exc})") from None
    if not isinstance(data, dict):
        raise SpecError(f"{path}: expected a mapping of synth keys at the top level")
    try:
        return normalise_spec(data)
    except SpecError as exc:
        raise SpecError(f"{path}: {exc}") from None


def _geometry(spec) -> geo.ArrayGeometry:
    if spec["mode"] == "single":
        return geo.single()
    return geo.pyramid(spec["alpha_deg"], spec["azimuth0_deg"], spec["radius_m"], spec["height_m"],
                       tuple(spec["present"]))


def _field(spec, p: np.ndarray) -> np.ndarray:
    """Geomagnetic field (uT, nav ENU) at positions p (n,3)."""
    dip, dec = math.radians(spec["dip_deg"]), math.radians(spec["declination_deg"])
    F = spec["field_uT"]
    base = F * np.array([math.cos(dip) * math.sin(dec), math.cos(dip) * math.cos(dec), -math.sin(dip)])
    m = np.broadcast_to(base, p.shape).copy()
    for d in spec["disturbances"]:
        c = np.asarray(d["center"], float)
        w = np.exp(-np.sum((p - c) ** 2, axis=1) / (2.0 * float(d["radius_m"]) ** 2))
        m += w[:, None] * np.asarray(d["field_uT"], float)[None, :]
    return m


class _FaultRun:
    """Applies the spec's faults chunk by chunk (SI-level faults before quantisation, count-level after)."""

    def __init__(self, faults, rate):
        self.f = faults
        self.rate = rate
        self.held: dict[tuple[int, str], np.ndarray] = {}

    @staticmethod
    def _chans(f):
        return tuple(CH_BITS) if f["channel"] == "all" else (f["channel"],)

    def window(self, f, t):
        end = f["end_s"] if f.get("end_s") is not None else np.inf
        return (t >= f["start_s"]) & (t < end)

    def si(self, s, ch, t, y, ce: sm.ChannelErrors, rng, rate=None):
        """SI-level faults on sensor s channel ch: y (n,3) modified in place; returns the saturation mask."""
        sat = np.zeros(len(t), bool)
        for f in self.f:
            if f["kind"] == "gap" or f["sensor"] != s or ch not in self._chans(f):
                continue
            w = self.window(f, t)
            if not w.any():
                continue
            if f["kind"] == "bias_jump":
                y[w] += np.asarray(f["value"], float)
            elif f["kind"] == "saturation":
                lvl = f["level"] if f["level"] is not None else {"accel": 2 * sm.G0, "gyro": math.radians(250.0),
                                                                   "mag": 100.0}[ch]
                over = np.any(np.abs(y) >= lvl, axis=1) & w
                y[w] = np.clip(y[w], -lvl, lvl)
                sat |= over
            elif f["kind"] == "dying":
                ramp = max(f["ramp_s"], 1e-9)
                u = np.clip((t - f["start_s"]) / ramp, 0.0, 1.0)
                extra_sigma = ce.sigma(rate or self.rate) * (f["noise_factor"] - 1.0) * u
                drift = f["drift"] if f["drift"] is not None else {"accel": 0.5 * sm.G0, "gyro": math.radians(20.0),
                                                                     "mag": 50.0}[ch]
                y[w] += (extra_sigma[w, None] * rng.standard_normal((int(w.sum()), 3))
                         + drift * u[w, None] * np.array([1.0, -0.7, 0.4]))
        return sat

    def counts(self, s, ch, t, c, status):
        """Count-level faults: stuck (hold the first faulty sample), dropout, dead end of a dying sensor."""
        for k, f in enumerate(self.f):
            if f["kind"] == "gap" or f["sensor"] != s or ch not in self._chans(f):
                continue
            w = self.window(f, t)
            if f["kind"] == "dying":
                w &= t >= f["start_s"] + f["ramp_s"]
            if not w.any():
                continue
            if f["kind"] == "stuck":
                key = (k, ch)
                if key not in self.held:
                    self.held[key] = c[np.flatnonzero(w)[0]].copy()
                c[w] = self.held[key]
            elif f["kind"] in ("dropout", "dying"):
                c[w] = 0
                status[w] |= STATUS_MISSING

    def mask(self, t, n_sensors):
        """SPEC fault-mask bits (4c + i) of the truth: which sensor/channel is faulty when."""
        m = np.zeros(len(t), np.uint16)
        for f in self.f:
            if f["kind"] == "gap":
                continue  # not a sensor fault: the rows are simply absent
            w = self.window(f, t)
            for ch in self._chans(f):
                m[w] |= np.uint16(1 << (4 * CH_BITS[ch] + f["sensor"]))
        return m


def walk(progress=None, **spec) -> Recording:
    """Generate a synthetic walk (see WALK_DEFAULTS). progress(done_samples, total_samples) is called per chunk."""
    spec = normalise_spec(spec)
    ss = np.random.SeedSequence(int(spec["seed"]))
    rng_gait, rng_err, rng_noise, rng_fault = (np.random.default_rng(s) for s in ss.spawn(4))
    gait = motion.GaitParams(**spec["gait"])
    path = motion.make_path(spec["path"], spec["length_m"])
    ev = motion.schedule(path, gait, rng_gait, laps=int(spec["laps"]), min_duration_s=spec["duration_s"])
    traj = motion.Trajectory.build(ev, gait, rng_gait)
    geom = _geometry(spec)
    S = geom.n
    errs = [sm.with_noise(sm.draw_errors(rng_err, spec["errors"]), bool(spec["noise"])) for _ in range(S)]
    C_true = np.stack([geom.C[i] @ errs[i].misalignment for i in range(S)])  # true sensor -> body
    rate = float(spec["rate_hz"])
    n = int(math.floor(ev.duration * rate)) + 1
    mag_on = bool(spec["mag_rate_hz"])
    dec = int(round(rate / spec["mag_rate_hz"])) if mag_on else 0
    sens_meta, dtype = _sensor_meta(spec, S)
    scales = tuple(sens_meta[0][k] for k in ("accel_counts_per_mps2", "gyro_counts_per_radps", "mag_counts_per_uT"))

    accel = np.empty((n, S, 3), dtype)
    gyro = np.empty((n, S, 3), dtype)
    status = np.zeros((n, S), np.uint8)
    n_mag = (n - 1) // dec + 1 if mag_on else 0
    mag = np.empty((n_mag, S, 3), dtype) if mag_on else None
    mag_status = np.zeros((n_mag, S), np.uint8) if mag_on else None
    te = int(spec["truth_every"])
    n_tr = (n - 1) // te + 1
    tr = {k: np.empty((n_tr, w)) for k, w in (("p", 3), ("v", 3), ("q", 4), ("f", 3), ("w", 3))}
    tr_stance = np.empty(n_tr, bool)
    faults = _FaultRun(spec["faults"], rate)
    states = [{ch: sm.BiasState() for ch in sm.CHANNELS} for _ in range(S)]
    path_len = 0.0
    p_last = None
    t_end = (n - 1) / rate
    drift_C = float(spec["temp_drift_C"])
    tm = timing.SensorTiming(spec, S, rate, traj)
    for k0 in range(0, n, CHUNK):
        k1 = min(n, k0 + CHUNK)
        kk = np.arange(k0, k1)
        t = kk / rate
        pj, ej = traj.evaluate(t)
        p, v, a, R, q, w_b, dw_b, f_b = motion.kinematics(pj, ej, spec["gravity"])
        seg = p[:, :2] if p_last is None else np.vstack([p_last, p[:, :2]])
        path_len += float(np.sum(np.linalg.norm(np.diff(seg, axis=0), axis=1)))
        p_last = p[-1:, :2]
        sel = (kk % te) == 0
        ti = kk[sel] // te
        tr["p"][ti], tr["v"][ti], tr["q"][ti], tr["f"][ti], tr["w"][ti] = p[sel], v[sel], q[sel], f_b[sel], w_b[sel]
        tr_stance[ti] = traj.stance(t[sel])
        mchunk = None
        if mag_on:
            msel = kk % dec == 0
            mchunk = (t[msel], np.einsum("nji,nj->ni", R[msel], _field(spec, p[msel])), kk[msel] // dec)
        temp = (t / max(t_end, 1e-9)) * drift_C if drift_C else None
        kin = tm.kinematics_at(t, (w_b, dw_b, f_b, R))
        for i in range(S):
            fa_s, wg_s = tm.true_signals(i, geom.r[i], C_true[i], kin)
            ca, cg, st, cm, stm = _sensor_chunk(i, C_true[i], errs[i], states[i], faults, t, fa_s, wg_s,
                                                mchunk, rate, dec, scales, dtype, temp, rng_noise, rng_fault)
            accel[k0:k1, i], gyro[k0:k1, i], status[k0:k1, i] = ca, cg, st
            if cm is not None:
                mag[mchunk[2], i], mag_status[mchunk[2], i] = cm, stm
        if progress:
            progress(k1, n)
    t_us = np.rint(np.arange(n) * (1e6 / rate)).astype(np.int64)
    t_tr = t_us[::te]
    truth = Truth(t_tr, tr["p"], tr["v"], tr["q"], tr_stance, tr["f"], tr["w"],
                  fault_mask=faults.mask(t_tr * 1e-6, S) if spec["faults"] else None)
    geometry = {"mode": spec["mode"], "alpha_deg": geom.alpha_deg, "azimuths_deg": list(geom.azimuth_deg) or None,
                "lever_arms_m": geom.r.tolist(), "rotations": geom.C.tolist(), "sensor_positions": list(geom.sensor_ids),
                "radius_m": spec["radius_m"] if spec["mode"] == "array" else 0.0,
                "height_m": spec["height_m"] if spec["mode"] == "array" else 0.0}
    meta = make_meta(
        source="synth", sensors=sens_meta, rate_hz=rate, mag_rate_hz=rate / dec if mag_on else None, geometry=geometry,
        count_dtype="int16" if dtype is np.int16 else "int32", unit_id=spec["unit_id"], closed_loop=path.closed,
        path_length_m=path_len, faults=_fault_truth(spec["faults"], rate),
        notes=(f"Synthetic {spec['path']} walk ({path.length:.1f} m path x {len(ev.t_ho)} strides, seed {spec['seed']}, "
               f"errors {spec['errors']}). Truth = array centre; true sensor errors in synth.sensor_errors."),
        synth={"spec": dict(spec), "n_strides": int(len(ev.t_ho)), "path_design_length_m": path.length,
               "sensor_errors": [e.to_dict() for e in errs],
               "true_rotations": C_true.tolist(),
               **({"timing": tm.truth()} if tm.on else {}),
               "field_nav_uT": _field(spec, np.zeros((1, 3)))[0].tolist(),
               "stride_events_s": {"heel_off": ev.t_ho.tolist(), "toe_off": ev.t_to.tolist(),
                                   "heel_strike": ev.t_hs.tolist(), "foot_flat": ev.t_ff.tolist()}},
    )
    mag_t = t_us[::dec] if mag_on else np.zeros(0, np.int64)
    rec = Recording(t_us, np.arange(n, dtype=np.int64), accel, gyro, status, meta, mag_t, mag, mag_status, truth)
    rec = _drop_gap_rows(rec, [f for f in spec["faults"] if f["kind"] == "gap"])
    rec.meta["gaps"] = rec.gap_summary()
    return rec


def _sensor_meta(spec, S: int) -> tuple[list[dict], type]:
    """Per-sensor meta (scales) and the count type: MPU9250 int16 at the spec's full scales, or int32 at 1e-6 SI."""
    if spec["quantise"]:
        return [mpu9250_sensor_meta(f"synth-{i}", spec["accel_fs_g"], spec["gyro_fs_dps"]) for i in range(S)], np.int16
    return [sensor_meta(f"synth-{i}", "MPU9250 (synthetic, unquantised)", IMPORT_ACCEL_COUNTS_PER_MPS2,
                        IMPORT_GYRO_COUNTS_PER_RADPS, IMPORT_MAG_COUNTS_PER_UT, None, None, None, "ak8963")
            for i in range(S)], np.int32


def _sensor_chunk(i, C, err, state, faults, t, fa_s, wg_s, mchunk, rate, dec, scales, dtype, temp,
                  rng_noise, rng_fault):
    """One sensor over one chunk: its true specific force and rate in its true frame (bench.synth.timing: the
    rigid-body signals at its lever arm, sampling instant and DLPF), its error model, faults, counts. Returns accel,
    gyro counts and status, and (mag counts, mag status) or (None, None)."""
    a_sc, g_sc, m_sc = scales
    ya = sm.apply_channel(fa_s, err.accel, rate, rng_noise, state["accel"], temp)
    yg = sm.apply_channel(wg_s, err.gyro, rate, rng_noise, state["gyro"], temp)
    sat_a = faults.si(i, "accel", t, ya, err.accel, rng_fault)
    sat_g = faults.si(i, "gyro", t, yg, err.gyro, rng_fault)
    ca, qa = sm.quantise(ya, a_sc, dtype)
    cg, qg = sm.quantise(yg, g_sc, dtype)
    st = np.where(sat_a | sat_g | qa | qg, STATUS_SATURATED, 0).astype(np.uint8)
    faults.counts(i, "accel", t, ca, st)
    faults.counts(i, "gyro", t, cg, st)
    if mchunk is None or not len(mchunk[2]):
        return ca, cg, st, None, None
    tm, m_b, _ = mchunk
    ym = sm.apply_channel(m_b @ C, err.mag, rate / dec, rng_noise, state["mag"])
    sat_m = faults.si(i, "mag", tm, ym, err.mag, rng_fault, rate / dec)
    ym = ym @ AK8963_TO_SENSOR.T  # MPU axes -> AK8963 axes (the matrix is its own inverse)
    cm, qm = sm.quantise(ym, m_sc, dtype)
    stm = np.where(sat_m | qm, STATUS_SATURATED, 0).astype(np.uint8)
    faults.counts(i, "mag", tm, cm, stm)
    return ca, cg, st, cm, stm


def _fault_truth(faults, rate: float) -> list[dict]:
    """meta["faults"]: each fault as given, with its channels and first/last sample numbers."""
    out = []
    for f in faults:
        g = dict(f)
        g["channels"] = [] if f["kind"] == "gap" else list(_FaultRun._chans(f))
        g["start_sample"] = int(math.ceil(f["start_s"] * rate))
        g["end_sample"] = None if f.get("end_s") is None else int(math.ceil(f["end_s"] * rate))
        if f["kind"] == "dying":
            g["dead_from_s"] = f["start_s"] + f["ramp_s"]
        if f["kind"] == "gap":
            g["rows_removed"] = g["end_sample"] - g["start_sample"]
        out.append(g)
    return out


def _drop_gap_rows(rec: Recording, gaps: list[dict]) -> Recording:
    """Gap faults: the accel/gyro and magnetometer rows in [start_s, end_s) are lost between sensor and recorder, so
    seq and t_us jump over them. Nothing else changes: the kept rows are those of the same walk without the gap, and
    the truth stays complete (what the foot did meanwhile), so a consumer's handling of the gap can be measured."""
    if not gaps:
        return rec
    keep = np.ones(rec.n_samples, bool)
    keep_m = np.ones(len(rec.mag_t_us), bool)
    for f in gaps:
        lo, hi = f["start_s"] * 1e6, f["end_s"] * 1e6
        keep &= ~((rec.t_us >= lo) & (rec.t_us < hi))
        keep_m &= ~((rec.mag_t_us >= lo) & (rec.mag_t_us < hi))
    if not keep.any():
        raise SpecError(f"faults: the gaps remove every sample of the {rec.duration_s:.3f} s walk")
    has_mag = rec.mag is not None
    return Recording(rec.t_us[keep], rec.seq[keep], rec.accel[keep], rec.gyro[keep], rec.status[keep], rec.meta,
                     rec.mag_t_us[keep_m], rec.mag[keep_m] if has_mag else None,
                     rec.mag_status[keep_m] if has_mag else None, rec.truth)
