"""MPU9250 (accelerometer + gyroscope) and AK8963 (magnetometer) error model. Pure numpy, no I/O.

One physical sensor has a small mounting misalignment (a rotation of its frame against the nominal mounting) and per
channel c (accel, gyro, mag) the error model, in the sensor's own frame, SI units:

    y = M x + b0 + b_gm(t) + b_rw(t) + k_T (T - T0) + n,      M = (I + diag(scale)) (I + X)

- x the true quantity in the (misaligned) sensor frame; M the scale-factor / cross-axis matrix, X off-diagonal
  cross-axis sensitivity (zero diagonal);
- b0 constant bias (turn-on bias); b_gm a first-order Gauss-Markov bias ("bias instability", standard deviation
  `bias_instability`, correlation time `bias_tau_s`); b_rw a random walk ("rate random walk", `random_walk` in
  unit/sqrt(s)); k_T a temperature coefficient (unit/K);
- n white noise with one-sided spectral density `white` (unit/sqrt(Hz)), the datasheet convention: the per-sample
  standard deviation at sample rate fs is white * sqrt(fs / 2) (noise band = Nyquist band). Measured with a
  one-sided Welch PSD the level is white^2.

Profiles (draw_errors): "datasheet" = an uncalibrated MPU9250 drawn uniformly within datasheet tolerances
(accel offset +-60 mg, gyro ZRO +-5 deg/s, sensitivity +-3 %, cross-axis +-2 %), "residual" = what is left after a
good calibration (+-3 mg, +-0.05 deg/s, +-0.2 %, +-0.1 %), "ideal" = no errors at all (noise off too).
The noise densities are the datasheet values in every profile but "ideal": 300 ug/sqrt(Hz), 0.01 deg/s/sqrt(Hz).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

G0 = 9.80665
DEG = math.pi / 180.0

ACCEL_WHITE = 300e-6 * G0          # m/s^2/sqrt(Hz)
GYRO_WHITE = 0.01 * DEG            # rad/s/sqrt(Hz)
MAG_WHITE = 0.3 / math.sqrt(50.0)  # uT/sqrt(Hz): 0.3 uT rms per sample at 100 Hz

CHANNELS = ("accel", "gyro", "mag")


@dataclass
class ChannelErrors:
    """Errors of one channel (3 axes) of one sensor. SI units of the channel (m/s^2, rad/s, uT)."""

    bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale: np.ndarray = field(default_factory=lambda: np.zeros(3))      # relative, e.g. 0.01 = +1 %
    cross: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))  # off-diagonal cross-axis, zero diagonal
    white: float = 0.0               # one-sided noise density, unit/sqrt(Hz)
    bias_instability: float = 0.0    # Gauss-Markov standard deviation, unit
    bias_tau_s: float = 100.0
    random_walk: float = 0.0         # unit/sqrt(s)
    temp_coeff: np.ndarray = field(default_factory=lambda: np.zeros(3))  # unit/K

    @property
    def M(self) -> np.ndarray:
        m: np.ndarray = (np.eye(3) + np.diag(self.scale)) @ (np.eye(3) + self.cross)
        return m

    def sigma(self, rate_hz: float) -> float:
        """Per-sample white-noise standard deviation at rate_hz."""
        return self.white * math.sqrt(rate_hz / 2.0)

    def to_dict(self) -> dict[str, Any]:
        return {"bias": self.bias.tolist(), "scale": self.scale.tolist(), "cross": self.cross.tolist(),
                "M": self.M.tolist(), "white": self.white, "bias_instability": self.bias_instability,
                "bias_tau_s": self.bias_tau_s, "random_walk": self.random_walk, "temp_coeff": self.temp_coeff.tolist()}


@dataclass
class SensorErrors:
    """All errors of one MPU9250 package. misalignment: rotation (3x3) of the true sensor frame against the nominal
    one, i.e. true sensor->body = C_nominal @ misalignment."""

    accel: ChannelErrors
    gyro: ChannelErrors
    mag: ChannelErrors
    misalignment: np.ndarray = field(default_factory=lambda: np.eye(3))

    def channel(self, name: str) -> ChannelErrors:
        ch: ChannelErrors = getattr(self, name)
        return ch

    def to_dict(self) -> dict[str, Any]:
        return {"accel": self.accel.to_dict(), "gyro": self.gyro.to_dict(), "mag": self.mag.to_dict(),
                "misalignment": self.misalignment.tolist()}


# profile: per channel (bias half-range, scale half-range, cross half-range, bias instability, tau, random walk,
# temp coeff half-range); uniform draws in +-half-range
PROFILES: dict[str, dict[str, Any]] = {
    "datasheet": {
        "accel": (60e-3 * G0, 0.03, 0.02, 0.04e-3 * G0, 100.0, 2e-5, 1.5e-3 * G0),
        "gyro": (5.0 * DEG, 0.03, 0.02, 0.003 * DEG, 100.0, 1e-4 * DEG, 0.03 * DEG),
        "mag": (20.0, 0.05, 0.02, 0.0, 100.0, 0.0, 0.0),
        "misalignment_deg": 0.5,
    },
    "residual": {
        "accel": (3e-3 * G0, 0.002, 0.001, 0.04e-3 * G0, 100.0, 2e-5, 0.05e-3 * G0),
        "gyro": (0.05 * DEG, 0.002, 0.001, 0.003 * DEG, 100.0, 1e-4 * DEG, 0.001 * DEG),
        "mag": (1.0, 0.005, 0.002, 0.0, 100.0, 0.0, 0.0),
        "misalignment_deg": 0.05,
    },
}
WHITE = {"accel": ACCEL_WHITE, "gyro": GYRO_WHITE, "mag": MAG_WHITE}


def ideal_errors() -> SensorErrors:
    return SensorErrors(ChannelErrors(), ChannelErrors(), ChannelErrors())


def small_rotation(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    th = float(np.linalg.norm(rotvec))
    if th < 1e-15:
        return np.eye(3)
    k = np.asarray(rotvec, float) / th
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    R: np.ndarray = np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * (K @ K)
    return R


def draw_errors(rng: np.random.Generator, profile: str = "datasheet", noise: bool = True, **scale_by: float) -> SensorErrors:
    """Draw one sensor's errors from a profile. scale_by: multiply a channel's error magnitudes, e.g. gyro=0.5."""
    if profile == "ideal":
        return ideal_errors()
    if profile not in PROFILES:
        raise ValueError(f"unknown sensor error profile {profile!r}; expected one of {sorted(PROFILES) + ['ideal']}")
    p = PROFILES[profile]
    chans = {}
    for ch in CHANNELS:
        b, sc, cr, bi, tau, rw, tc = p[ch]
        k = float(scale_by.get(ch, 1.0))
        cross = rng.uniform(-cr, cr, (3, 3)) * k
        np.fill_diagonal(cross, 0.0)
        chans[ch] = ChannelErrors(bias=rng.uniform(-b, b, 3) * k, scale=rng.uniform(-sc, sc, 3) * k, cross=cross,
                                  white=WHITE[ch] if noise else 0.0, bias_instability=bi * k if noise else 0.0,
                                  bias_tau_s=tau, random_walk=rw * k if noise else 0.0,
                                  temp_coeff=rng.uniform(-tc, tc, 3) * k)
    mis = small_rotation(rng.normal(0.0, p["misalignment_deg"] * DEG, 3))
    return SensorErrors(chans["accel"], chans["gyro"], chans["mag"], mis)


@dataclass
class BiasState:
    """Carried between chunks of one channel: Gauss-Markov and random-walk bias values (3,)."""

    gm: np.ndarray | None = None
    rw: np.ndarray = field(default_factory=lambda: np.zeros(3))


def apply_channel(x: np.ndarray, ch: ChannelErrors, rate_hz: float, rng: np.random.Generator,
                  state: BiasState | None = None, temp_delta: np.ndarray | None = None) -> np.ndarray:
    """Measured (n,3) from true x (n,3) in the sensor frame; `state` makes consecutive chunks continuous.
    Random numbers are drawn only for the terms that are on, in a fixed order (white, GM, RW)."""
    y: np.ndarray = x @ ch.M.T + ch.bias
    n = x.shape[0]
    if ch.white > 0:
        y += rng.standard_normal((n, 3)) * ch.sigma(rate_hz)
    state = state if state is not None else BiasState()
    dt = 1.0 / rate_hz
    if ch.bias_instability > 0:
        # b_k = a b_{k-1} + sqrt(1 - a^2) sigma e_k: stationary standard deviation sigma
        a = math.exp(-dt / ch.bias_tau_s)
        e = rng.standard_normal((n, 3)) * (ch.bias_instability * math.sqrt(1.0 - a * a))
        if state.gm is None:
            state.gm = rng.standard_normal(3) * ch.bias_instability
        gm = ar1(e, a, state.gm)
        state.gm = gm[-1].copy()
        y += gm
    if ch.random_walk > 0:
        rw = state.rw + np.cumsum(rng.standard_normal((n, 3)) * (ch.random_walk * math.sqrt(dt)), axis=0)
        state.rw = rw[-1].copy()
        y += rw
    if temp_delta is not None and np.any(ch.temp_coeff):
        y += temp_delta[:, None] * ch.temp_coeff[None, :]
    return y


def ar1(e: np.ndarray, a: float, b0: np.ndarray) -> np.ndarray:
    """b_k = a b_{k-1} + e_k (k = 1..n) from b_0, vectorised in blocks: b_k = a^k (b_0 + sum_j e_j a^-j), the block
    length chosen so that a^-j stays below e^5 (accuracy)."""
    n = e.shape[0]
    out = np.empty_like(e)
    if n == 0:
        return out
    step = -math.log(a) if 0.0 < a < 1.0 else 0.0
    B = n if step == 0.0 else max(1, min(n, int(5.0 / step)))
    prev = np.asarray(b0, float)
    for s in range(0, n, B):
        blk = e[s:s + B]
        pw = a ** np.arange(1, len(blk) + 1, dtype=float)
        out[s:s + len(blk)] = pw[:, None] * (prev[None, :] + np.cumsum(blk / pw[:, None], axis=0))
        prev = out[s + len(blk) - 1]
    return out


def quantise(y: np.ndarray, counts_per_si: float, dtype: type[np.signedinteger[Any]] = np.int16) -> tuple[np.ndarray, np.ndarray]:
    """Counts (rounded, saturated at the dtype's range) and a per-row saturation flag (any axis at the limit)."""
    info = np.iinfo(dtype)
    c = np.rint(np.nan_to_num(y) * counts_per_si)
    sat = np.any((c >= info.max) | (c <= info.min), axis=-1)
    return np.clip(c, info.min, info.max).astype(dtype), sat


def with_noise(err: SensorErrors, on: bool) -> SensorErrors:
    """A copy with the stochastic terms kept (on) or removed (off)."""
    if on:
        return err
    quiet = {ch: replace(err.channel(ch), white=0.0, bias_instability=0.0, random_walk=0.0) for ch in CHANNELS}
    return replace(err, accel=quiet["accel"], gyro=quiet["gyro"], mag=quiet["mag"])
