"""The simulated unit's physics: rigid-body motion chunks (bench.unit.motion) -> each chip's register values.

Per sensor i (true mounting R_i sensor -> body, lever arm r_i), the MPU9250/AK8963 error model of reference.sensors
(apply_channel: scale/cross-axis, bias, white noise, bias instability, random walk, temperature coefficients), on
    f_i = f + dw x r_i + w x (w x r_i)   (specific force at the sensor),   w,   m       in the sensor frame,
then the registers: accelerometer and gyroscope counts at +-16 g / +-2000 deg/s (the driver's defaults; the fake
rescales to whatever range the driver configures), TEMP_OUT = (T - 21 C) 333.87, and the AK8963's own HX, HY, HZ
registers (its axes, before the fuse-ROM adjustment the driver applies: raw = m_ak / (0.15 uT * adj)) at 100 Hz.
The noise stream is seeded by the unit and the session, so a session replays bit for bit.
"""

from __future__ import annotations

import numpy as np

from bench.recording import AK8963_TO_SENSOR
from bench.unit.spec import (ACCEL_COUNTS_PER_MPS2, GYRO_COUNTS_PER_RADPS, MAG_COUNTS_PER_UT, TEMP_COUNTS_PER_C,
                             TEMP_OFFSET_C, Unit)
from reference.sensors import CHANNELS, BiasState, apply_channel


def _i16(x: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(x), -32768, 32767).astype(np.int16)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for (n, 3) rows and a (3,) or (n, 3) b (np.cross costs ~0.5 ms per call in overhead)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


class Physics:
    def __init__(self, unit: Unit, session_seed: int = 0, rate_hz: float = 1000.0, mag_every: int = 10):
        self.unit = unit
        self.rate = float(rate_hz)
        self.mag_every = int(mag_every)
        self.rng = np.random.default_rng([int(unit.spec["seed"]), int(session_seed), 13])
        self.state = [{ch: BiasState() for ch in CHANNELS} for _ in range(unit.n)]
        self.k = 0                      # samples produced (the magnetometer's 100 Hz phase)

    def temperature(self, t: np.ndarray) -> np.ndarray:
        sp = self.unit.spec
        return sp["temperature_C"] + sp["temp_drift_C"] * (1.0 - np.exp(-t / sp["temp_tau_s"]))

    def registers(self, ch) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """acc, gyr, mag (n, S, 3) and temp (n, S) int16 register values, mag_valid (n,) for one chunk."""
        n, S = len(ch), self.unit.n
        T = self.temperature(ch.t)
        dT = T - self.unit.spec["temperature_C"]
        sel = ((self.k + np.arange(n)) % self.mag_every) == 0
        acc = np.empty((n, S, 3), np.int16)
        gyr = np.empty((n, S, 3), np.int16)
        mag = np.zeros((n, S, 3), np.int16)
        for i in range(S):
            e, C, r, st = self.unit.errors[i], self.unit.R[i], self.unit.lever[i], self.state[i]
            f_i = ch.f + _cross(ch.dw, r) + _cross(ch.w, _cross(ch.w, r))
            ya = apply_channel(f_i @ C, e.accel, self.rate, self.rng, st["accel"], dT)   # x_s = C^T x_b
            yg = apply_channel(ch.w @ C, e.gyro, self.rate, self.rng, st["gyro"], dT)
            acc[:, i] = _i16(ya * ACCEL_COUNTS_PER_MPS2)
            gyr[:, i] = _i16(yg * GYRO_COUNTS_PER_RADPS)
            if sel.any():
                ym = apply_channel(ch.m[sel] @ C, e.mag, self.rate / self.mag_every, self.rng, st["mag"])
                y_ak = ym @ AK8963_TO_SENSOR.T          # sensor axes -> AK8963 axes (its own inverse)
                mag[sel, i] = _i16(y_ak * MAG_COUNTS_PER_UT / self.unit.mag_adj[i][None, :])
        temp = np.repeat(_i16((T - TEMP_OFFSET_C) * TEMP_COUNTS_PER_C)[:, None], S, axis=1)
        self.k += n
        return acc, gyr, temp, mag, sel
