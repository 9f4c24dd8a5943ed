"""Sensor timing and earth models of the synthetic walks (spec keys of bench.synth.walk, each off by default):

- earth rotation (`latitude_deg`): the gyros measure w_ib = w_nb + C_bn w_ie^n, w_ie^n = OMEGA_E [0, cos lat, sin lat]
  in the generator's nav frame (ENU: x East, y North, z up; the walk starts heading East). The nav frame is taken as
  earth-fixed (transport rate and Coriolis, < 1e-6 rad/s and < 3e-4 m/s^2 at walking speed, are left out);
- MPU9250 digital low-pass filters (`gyro_dlpf_cfg`, `accel_dlpf_cfg`): per setting, the datasheet's group delay
  (DLPF_DELAY_S) is reproduced at low frequency either as a pure delay (`dlpf_model: delay`) or, by default, as a
  critically damped 2-pole low-pass whose -3 dB point is the datasheet's bandwidth, followed by the pure delay that
  makes the total DC group delay equal the datasheet's (`dlpf_model: lowpass`);
- per-sensor sampling instants (`sample_offsets_s`): sensor i's accel and gyro are sampled at t_k + offset_i while
  the row keeps the timestamp t_k (staggered reads over a shared bus, one timestamp per row).

Only the true signals are filtered and shifted (the error model's noise keeps its datasheet density at the output
rate); the magnetometer (AK8963, no DLPF) is sampled at the row times. The truth stays at the row times: what the
navigation sees is the measured signal late (or early) against it, as on the device.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter, lfilter_zi

from bench.synth import motion

OMEGA_E = 7.2921150e-5   # rad/s, earth rotation rate (WGS84; 15.041 deg/h)

# MPU-9250 Register Map and Descriptions rev 1.6 (InvenSense RM-MPU-9250A-00), register 26 CONFIG (DLPF_CFG, with
# FCHOICE_B = 00) and register 29 ACCEL_CONFIG 2 (A_DLPFCFG, with ACCEL_FCHOICE_B = 0): (bandwidth Hz, delay s).
# DLPF_CFG 7 (3600 Hz) and A_DLPFCFG 7 (420 Hz) are not modelled (no walk uses them).
GYRO_DLPF = {0: (250.0, 0.97e-3), 1: (184.0, 2.9e-3), 2: (92.0, 3.9e-3), 3: (41.0, 5.9e-3), 4: (20.0, 9.9e-3),
             5: (10.0, 17.85e-3), 6: (5.0, 33.48e-3)}
ACCEL_DLPF = {0: (218.1, 1.88e-3), 1: (218.1, 1.88e-3), 2: (99.0, 2.88e-3), 3: (44.8, 4.88e-3),
              4: (21.2, 8.87e-3), 5: (10.2, 16.83e-3), 6: (5.05, 32.48e-3)}
DLPF_MODELS = ("lowpass", "delay")
_CH = ("accel", "gyro")
_TABLE = {"accel": ACCEL_DLPF, "gyro": GYRO_DLPF}
_KEY = {"accel": "accel_dlpf_cfg", "gyro": "gyro_dlpf_cfg"}
MAX_OFFSET_S = 0.1   # a sampling offset beyond 100 ms is a typo, not a bus schedule


def check_spec(spec: dict, n_sensors: int, error: type) -> None:
    """Validate the timing keys in place (error: the spec error class; messages name the key)."""
    lat = spec["latitude_deg"]
    if lat is not None and (isinstance(lat, bool) or not isinstance(lat, (int, float)) or not -90 <= lat <= 90):
        raise error(f"latitude_deg: expected degrees in [-90, 90] (or none: no earth rate), got {lat!r}")
    for ch in _CH:
        v = spec[_KEY[ch]]
        if v is not None and (isinstance(v, bool) or v not in _TABLE[ch]):
            raise error(f"{_KEY[ch]}: expected one of {sorted(_TABLE[ch])} (or none: no DLPF), got {v!r}")
    if spec["dlpf_model"] not in DLPF_MODELS:
        raise error(f"dlpf_model: expected one of {DLPF_MODELS}, got {spec['dlpf_model']!r}")
    off = spec["sample_offsets_s"]
    if off is None:
        return
    if not isinstance(off, (list, tuple)) or len(off) != n_sensors:
        raise error(f"sample_offsets_s: expected a list of {n_sensors} offsets in seconds (one per sensor), "
                    f"got {off!r}")
    for i, o in enumerate(off):
        if isinstance(o, bool) or not isinstance(o, (int, float)) or not math.isfinite(o) or abs(o) > MAX_OFFSET_S:
            raise error(f"sample_offsets_s[{i}]: expected seconds within +-{MAX_OFFSET_S}, got {o!r}")
    spec["sample_offsets_s"] = [float(o) for o in off]


def dlpf_design(cfg: int, channel: str, rate: float, model: str) -> tuple[float, float]:
    """(pole a of the discrete 2-pole filter or 0 for none, pure delay s) of one DLPF setting at `rate`: the total
    DC group delay 2a/(1 - a)/rate + pure = the datasheet delay. Where the 2-pole filter at the datasheet bandwidth
    alone is later than the datasheet (the 10 and 5 Hz settings: the real filter is not critically damped), its
    poles move up until its delay is the datasheet's and there is no pure part (the delay is what navigation
    feels; the band edge is secondary)."""
    bw, delay = _TABLE[channel][cfg]
    if model == "delay":
        return 0.0, delay
    wp = 2.0 * math.pi * bw / math.sqrt(math.sqrt(2.0) - 1.0)   # two equal poles: -3 dB at 0.6436 wp
    a = math.exp(-wp / rate)
    if 2.0 * a / (1.0 - a) / rate > delay:
        x = delay * rate
        return x / (2.0 + x), 0.0
    return a, delay - 2.0 * a / (1.0 - a) / rate


def dc_group_delay(a: float, pure: float, rate: float) -> float:
    """The realised DC group delay (s) of the 2-pole filter with pole a and the pure delay."""
    return 2.0 * a / (1.0 - a) / rate + pure


class SensorTiming:
    """Per chunk: the true specific force and angular rate of each sensor in its true frame, at its sampling
    instant, through its DLPF, with the earth rate. With every model off the signals are those at the row times,
    computed exactly as before these models existed."""

    def __init__(self, spec: dict, n_sensors: int, rate: float, traj: motion.Trajectory):
        self.rate, self.traj, self.gravity, self.S = rate, traj, float(spec["gravity"]), n_sensors
        lat = spec["latitude_deg"]
        self.w_ie = None if lat is None else OMEGA_E * np.array([0.0, math.cos(math.radians(lat)),
                                                                 math.sin(math.radians(lat))])
        self.offsets = np.zeros(n_sensors) if spec["sample_offsets_s"] is None else np.array(spec["sample_offsets_s"])
        self.design = {ch: (None if spec[_KEY[ch]] is None
                            else dlpf_design(int(spec[_KEY[ch]]), ch, rate, spec["dlpf_model"])) for ch in _CH}
        self.spec = spec
        self.zi: dict[tuple[str, int], np.ndarray] = {}
        self.on = self.w_ie is not None or any(self.design.values()) or bool(np.any(self.offsets))

    def shift(self, ch: str, i: int) -> float:
        """Time of the signal sensor i's channel ch reads at a row, relative to the row time (s): its sampling
        offset less the DLPF's pure delay."""
        d = self.design[ch]
        return float(self.offsets[i]) - (d[1] if d else 0.0)

    def kinematics_at(self, t: np.ndarray, base: tuple) -> dict:
        """Rigid-body (w_b, dw_b, f_b, R) at each distinct shift of this chunk (0: the chunk's own)."""
        kin = {0.0: base}
        for ch in _CH:
            for i in range(self.S):
                s = self.shift(ch, i)
                if s not in kin:
                    pj, ej = self.traj.evaluate(t + s)
                    _, _, _, R, _, w, dw, f = motion.kinematics(pj, ej, self.gravity)
                    kin[s] = (w, dw, f, R)
        return kin

    def true_signals(self, i: int, r: np.ndarray, C: np.ndarray, kin: dict) -> tuple[np.ndarray, np.ndarray]:
        """(specific force, angular rate) (n, 3) of sensor i (lever arm r, true sensor -> body C) in its frame."""
        w, dw, f, _ = kin[self.shift("accel", i)]
        # specific force at the lever arm: f + dw x r + w x (w x r); body -> true sensor frame: x_s = C^T x_b
        fa = (f + np.cross(dw, r) + np.cross(w, np.cross(w, r))) @ C
        w, _, _, R = kin[self.shift("gyro", i)]
        if self.w_ie is not None:
            w = w + np.einsum("nji,j->ni", R, self.w_ie)   # earth rate in the body frame: C_bn w_ie^n
        wg = w @ C
        return self._filter("accel", i, fa), self._filter("gyro", i, wg)

    def _filter(self, ch: str, i: int, x: np.ndarray) -> np.ndarray:
        d = self.design[ch]
        if not d or d[0] == 0.0 or not len(x):
            return x
        a = d[0]
        b_, a_ = [(1.0 - a) ** 2], [1.0, -2.0 * a, a * a]
        key = (ch, i)
        if key not in self.zi:   # the walk starts still: the filter starts settled on the first sample
            self.zi[key] = lfilter_zi(b_, a_)[:, None] * x[0][None, :]
        y, self.zi[key] = lfilter(b_, a_, x, axis=0, zi=self.zi[key])
        return y

    def truth(self) -> dict:
        """meta synth.timing: what was modelled (the realised group delays, the offsets, the earth rate)."""
        out = {"latitude_deg": self.spec["latitude_deg"],
               "earth_rate_nav_radps": None if self.w_ie is None else self.w_ie.tolist(),
               "sample_offsets_s": self.offsets.tolist(), "dlpf_model": self.spec["dlpf_model"]}
        for ch in _CH:
            d = self.design[ch]
            out[f"{ch}_dlpf_cfg"] = self.spec[_KEY[ch]]
            out[f"{ch}_group_delay_s"] = 0.0 if not d else dc_group_delay(d[0], d[1], self.rate)
            out[f"{ch}_pure_delay_s"] = 0.0 if not d else d[1]
            out[f"{ch}_pole"] = 0.0 if not d else d[0]
        return out
