"""NavConfig: the pipeline's parameters, defaults from protocols/params.yaml (protocols.params.defaults()).

Field names are the parameter names of the table (the device's set_param ids), so a config can be sent to a board
one to one. Overrides: NavConfig.from_params(detector_gamma=2e4) or cfg.replace(...)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from protocols import params as _params

DETECTOR_TYPES = {"glrt": 0, "mv": 1, "mag": 2, "are": 3}
MEASUREMENT_MODES = {"triad": 0, "paper": 1}


@dataclass(frozen=True)
class NavConfig:
    # nav / init
    gravity: float
    ins_order: int
    init_time_s: float
    init_gyro_bias: int
    init_use_mag: int
    init_max_s: float
    init_row_offsets: int
    # detector
    detector_type: int
    detector_window: int
    detector_gamma: float
    detector_sigma_a: float
    detector_sigma_g: float
    detector_adapt: float
    detector_gamma_max: float
    # EKF
    ekf_sigma_acc: float
    ekf_sigma_gyro: float
    ekf_sigma_zupt: float
    ekf_init_sigma_pos: float
    ekf_init_sigma_vel: float
    ekf_init_sigma_att: float
    ekf_init_sigma_yaw: float
    ekf_bias_states: int
    ekf_sigma_acc_bias: float
    ekf_sigma_gyro_bias: float
    ekf_init_sigma_gyro_bias: float
    ekf_init_sigma_acc_bias: float
    ekf_zupt_yaw_lock: int
    ekf_aru: int
    ekf_sigma_aru: float
    ekf_aru_min_still_s: float
    # magnetometer
    mag_enable: int
    mag_sigma_heading: float
    mag_field_norm: float
    mag_reject_norm: float
    mag_reject_dip: float
    mag_gate: float
    mag_stance_delay: int
    mag_max_age_s: float
    # fusion / FDI
    measurement_mode: int
    fusion_mode: int
    fusion_sigma_gyro: float
    fusion_sigma_acc: float
    fusion_sigma_mag: float
    lever_arm_comp: int
    fdi_enable: int
    fdi_threshold: float
    fdi_persist: int
    fdi_rel_gyro: float
    fdi_rel_acc: float
    fdi_rel_mag: float
    # geometry (nominal; a calibration replaces rotations and lever arms)
    geom_alpha_deg: float
    geom_azimuth0_deg: float
    geom_radius_m: float
    geom_height_m: float
    # time gaps (SPEC 8.1)
    gap_max_periods: float
    # sensor timing alignment (SPEC 2.1, reference.timing)
    timing_align: int
    timing_gyro_delay_s: float
    timing_accel_delay_s: float
    timing_offset0_s: float
    timing_offset1_s: float
    timing_offset2_s: float
    timing_offset3_s: float

    @classmethod
    def from_params(cls, **overrides: Any) -> "NavConfig":
        d = _params.defaults()
        names = [f.name for f in dataclasses.fields(cls)]
        missing = [n for n in names if n not in d]
        if missing:
            raise KeyError(f"protocols/params.yaml lacks the navigation parameters {missing}")
        unknown = [k for k in overrides if k not in names]
        if unknown:
            raise KeyError(f"unknown navigation parameter(s) {unknown}; known: {names}")
        vals: dict[str, Any] = {n: d[n] for n in names}
        vals.update(overrides)
        return cls(**vals).validated()

    def replace(self, **kw: Any) -> "NavConfig":
        unknown = [k for k in kw if k not in self.as_dict()]
        if unknown:
            raise KeyError(f"unknown navigation parameter(s) {unknown}")
        return dataclasses.replace(self, **kw).validated()

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def validated(self) -> "NavConfig":
        b = _params.bounds()
        for k, v in self.as_dict().items():
            lo, hi = b[k]
            if not (lo <= v <= hi) or not np.isfinite(v):
                raise ValueError(f"navigation parameter {k} = {v} outside its range [{lo}, {hi}] (protocols/params.yaml)")
        return self


def defaults() -> NavConfig:
    return NavConfig.from_params()
