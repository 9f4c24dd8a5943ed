"""Sensor noise from a long still recording: overlapping Allan deviation (allantools) per axis per sensor.

Read-outs (IEEE Std 952 conventions, sigma_A = Allan deviation):
- white noise N: sigma_A(tau) = N / sqrt(tau) on the slope -1/2 part. N is the CONTINUOUS-TIME density in
  unit/sqrt(Hz) (accel: m/s^2/sqrt(Hz) = velocity random walk m/s/sqrt(s); gyro: rad/s/sqrt(Hz) = angle random walk
  rad/sqrt(s)). The DISCRETE per-sample standard deviation at rate fs is N * sqrt(fs). (A datasheet density n quoted
  over a noise bandwidth B gives sigma = n sqrt(B); with B = fs/2, N = n / sqrt(2).)
- bias instability B: min sigma_A / 0.664 (unit: m/s^2 or rad/s), with the tau where the minimum lies;
- rate random walk K: sigma_A(tau) = K sqrt(tau / 3) on the slope +1/2 part (unit/sqrt(s)); None when the recording is
  too short to reach that part.
These feed the WLS weights (R = diag(N^2 fs) per sample) and the EKF process noise (N^2 as the continuous PSD).
"""

from __future__ import annotations

from dataclasses import dataclass

import allantools
import numpy as np

from calibration.errors import CalibrationError


@dataclass
class AxisNoise:
    white: float              # N, unit/sqrt(Hz)
    bias_instability: float   # B, unit
    tau_bi: float             # s
    random_walk: float | None  # K, unit/sqrt(s)
    sigma_sample: float       # N * sqrt(fs), unit


@dataclass
class AllanCurve:
    taus: np.ndarray          # s
    adev: np.ndarray          # (n_tau, 3)


def allan(x: np.ndarray, fs: float) -> AllanCurve:
    x = np.asarray(x, float)
    if len(x) < 100:
        raise CalibrationError(f"Allan deviation needs a still recording of >= 100 samples, got {len(x)}")
    curves = []
    taus = None
    for a in range(x.shape[1]):
        t2, ad, _, _ = allantools.oadev(x[:, a], rate=fs, data_type="freq", taus="octave")
        taus = t2 if taus is None else taus
        curves.append(ad[:len(taus)])
    n = min(len(c) for c in curves)
    return AllanCurve(np.asarray(taus[:n]), np.column_stack([c[:n] for c in curves]))


def read_out(curve: AllanCurve, fs: float) -> list[AxisNoise]:
    out = []
    lt = np.log(curve.taus)
    for a in range(curve.adev.shape[1]):
        ad = curve.adev[:, a]
        with np.errstate(divide="ignore", invalid="ignore"):   # zero where the noise is below one count
            la = np.log(ad)
            slope = np.gradient(la, lt) if len(lt) > 2 else np.full(len(lt), -0.5)
        white_region = np.abs(slope + 0.5) < 0.15
        idx = np.flatnonzero(white_region)
        if idx.size == 0:
            idx = np.array([0])
        idx = idx[:max(1, min(len(idx), 4))]
        N = float(np.median(ad[idx] * np.sqrt(curve.taus[idx])))
        i_min = int(np.argmin(ad))
        B = float(ad[i_min] / 0.664)
        rw = np.flatnonzero((np.abs(slope - 0.5) < 0.2) & (np.arange(len(ad)) > i_min))
        K = float(np.median(ad[rw] * np.sqrt(3.0 / curve.taus[rw]))) if rw.size else None
        out.append(AxisNoise(N, B, float(curve.taus[i_min]), K, N * np.sqrt(fs)))
    return out
