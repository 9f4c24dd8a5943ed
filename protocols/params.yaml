# pyranav parameter table: THE list of device tunables (set_param/get_param by id, stored with `save`).
# Generated into firmware/core/params_gen.{h,c}; loaded by protocols.params. Run `pyranav protocol generate`
# after editing. The VALUES of the algorithm parameters are owned by the reference pipeline (H2): edit
# default/min/max here freely, add rows with new ids (never reuse or renumber an id).
# type: f32 or u32. Enum-like parameters are u32 with their values in `doc`.

params:
  # ---- navigation / INS ----
  - {id: 1, name: gravity, type: f32, default: 9.81, min: 9.7, max: 9.9, unit: m/s^2, doc: local gravity magnitude}
  - {id: 2, name: init_samples, type: u32, default: 100, min: 1, max: 5000, unit: sample, doc: "unused by the reference pipeline (superseded by init_time_s, id 3)"}
  - {id: 3, name: init_time_s, type: f32, default: 0.5, min: 0.01, max: 60.0, unit: s, doc: "minimum still-start alignment time: roll/pitch, gyro bias and heading from the means over the still start (SPEC 4)"}
  - {id: 4, name: init_gyro_bias, type: u32, default: 1, min: 0, max: 1, unit: "", doc: "1 = initial gyro bias = mean rate over the alignment window"}
  - {id: 5, name: init_use_mag, type: u32, default: 1, min: 0, max: 1, unit: "", doc: "1 = initial heading from the magnetometer when present (else yaw 0)"}
  - {id: 6, name: init_max_s, type: f32, default: 30.0, min: 0.01, max: 600.0, unit: s, doc: "the alignment lasts at least init_time_s, then until the detector sees motion, at most init_max_s"}
  - {id: 7, name: init_row_offsets, type: u32, default: 1, min: 0, max: 1, unit: "", doc: "1 = still-start row offsets: per sensor axis gyro mean and accel parity residual removed before fusion (SPEC 4)"}
  - {id: 9, name: ins_order, type: u32, default: 1, min: 0, max: 1, unit: "", doc: "attitude update: 0 rectangular (w dt), 1 trapezoid + coning term of a linearly varying rate (SPEC 5)"}
  # ---- zero-velocity detector ----
  - {id: 10, name: detector_type, type: u32, default: 0, min: 0, max: 3, unit: "", doc: "0 GLRT (SHOE), 1 MV, 2 MAG, 3 ARE (SPEC 6)"}
  - {id: 11, name: detector_window, type: u32, default: 3, min: 1, max: 32, unit: sample, doc: detector window length W}
  - {id: 12, name: detector_gamma, type: f32, default: 15000.0, min: 0.0, max: 1.0e9, unit: "", doc: detector threshold gamma}
  - {id: 13, name: detector_sigma_a, type: f32, default: 0.01, min: 1.0e-5, max: 10.0, unit: m/s^2, doc: accelerometer noise sigma in the detector}
  - {id: 14, name: detector_sigma_g, type: f32, default: 0.0017453292, min: 1.0e-6, max: 1.0, unit: rad/s, doc: gyro noise sigma in the detector (0.1 deg/s)}
  - {id: 15, name: detector_adapt, type: f32, default: 0.0, min: 0.0, max: 1000.0, unit: "", doc: "adaptive threshold: gamma = clamp(detector_adapt x min T of the previous low region, detector_gamma, detector_gamma_max); 0 = fixed gamma (SPEC 6)"}
  - {id: 16, name: detector_gamma_max, type: f32, default: 300000.0, min: 0.0, max: 1.0e9, unit: "", doc: "upper clamp of the adaptive threshold; T below it delimits a low region (a stance candidate)"}
  # ---- EKF ----
  - {id: 20, name: ekf_sigma_acc, type: f32, default: 0.1, min: 1.0e-6, max: 100.0, unit: m/s^2/sqrt(Hz), doc: "process noise density on dv: Q_v = ekf_sigma_acc^2 dt per step (SPEC 7)"}
  - {id: 21, name: ekf_sigma_gyro, type: f32, default: 1.0e-4, min: 1.0e-8, max: 1.0, unit: rad/s/sqrt(Hz), doc: "process noise density on dtheta: Q_th = ekf_sigma_gyro^2 dt per step"}
  - {id: 22, name: ekf_sigma_zupt, type: f32, default: 0.005, min: 1.0e-5, max: 10.0, unit: m/s, doc: ZUPT pseudo-measurement sigma}
  - {id: 23, name: ekf_init_sigma_pos, type: f32, default: 1.0e-5, min: 0.0, max: 100.0, unit: m, doc: initial position sigma}
  - {id: 24, name: ekf_init_sigma_vel, type: f32, default: 1.0e-5, min: 0.0, max: 100.0, unit: m/s, doc: initial velocity sigma}
  - {id: 25, name: ekf_init_sigma_att, type: f32, default: 0.0017453292, min: 0.0, max: 3.2, unit: rad, doc: initial roll/pitch sigma}
  - {id: 26, name: ekf_bias_states, type: u32, default: 3, min: 0, max: 3, unit: "", doc: "bias states: bit0 gyro bias, bit1 accel bias (0 = the 9-state filter)"}
  - {id: 27, name: ekf_sigma_acc_bias, type: f32, default: 1.0e-4, min: 0.0, max: 1.0, unit: m/s^2/sqrt(s), doc: accel bias random walk density}
  - {id: 28, name: ekf_sigma_gyro_bias, type: f32, default: 1.0e-5, min: 0.0, max: 1.0, unit: rad/s/sqrt(s), doc: gyro bias random walk density}
  - {id: 29, name: ekf_init_sigma_yaw, type: f32, default: 0.0017453292, min: 0.0, max: 3.2, unit: rad, doc: initial yaw sigma}
  - {id: 70, name: ekf_init_sigma_gyro_bias, type: f32, default: 1.0e-4, min: 0.0, max: 1.0, unit: rad/s, doc: initial gyro bias sigma (after the alignment estimate)}
  - {id: 71, name: ekf_init_sigma_acc_bias, type: f32, default: 0.05, min: 0.0, max: 10.0, unit: m/s^2, doc: initial accel bias sigma}
  - {id: 72, name: ekf_zupt_yaw_lock, type: u32, default: 3, min: 0, max: 3, unit: "", doc: "ZUPT gain constraints (SPEC 7.1): bit0 no gain on yaw and the yaw-rate gyro bias, bit1 no gain on the gyro bias"}
  - {id: 73, name: ekf_aru, type: u32, default: 1, min: 0, max: 1, unit: "", doc: "1 = angular-rate (zero rotation) update in stance (SPEC 7.2)"}
  - {id: 74, name: ekf_sigma_aru, type: f32, default: 0.0087266463, min: 1.0e-6, max: 1.0, unit: rad/s, doc: angular-rate update sigma}
  - {id: 75, name: ekf_aru_min_still_s, type: f32, default: 1.0, min: 0.0, max: 60.0, unit: s, doc: "the ARU runs only after the stance has lasted this long (standing still: the foot no longer rolls); 0 = every stance sample"}
  # ---- magnetometer heading update ----
  - {id: 30, name: mag_enable, type: u32, default: 0, min: 0, max: 1, unit: "", doc: "1 = magnetometer heading updates"}
  - {id: 31, name: mag_sigma_heading, type: f32, default: 0.1, min: 1.0e-4, max: 3.2, unit: rad, doc: heading measurement sigma}
  - {id: 32, name: mag_field_norm, type: f32, default: 0.0, min: 0.0, max: 100.0, unit: uT, doc: "expected local field magnitude; 0 = take it from the alignment window"}
  - {id: 33, name: mag_reject_norm, type: f32, default: 5.0, min: 0.0, max: 100.0, unit: uT, doc: reject when |m| deviates more than this}
  - {id: 34, name: mag_reject_dip, type: f32, default: 0.0873, min: 0.0, max: 3.2, unit: rad, doc: reject when dip angle deviates more than this}
  - {id: 35, name: mag_gate, type: f32, default: 9.0, min: 0.0, max: 1.0e6, unit: "", doc: "reject a heading update whose y^2/S exceeds this (chi-square 1 dof)"}
  - {id: 36, name: mag_stance_delay, type: u32, default: 5, min: 0, max: 1000, unit: sample, doc: "one heading update per stance phase, at the first valid mag sample this many samples into the stance"}
  - {id: 37, name: mag_max_age_s, type: f32, default: 0.05, min: 0.0, max: 10.0, unit: s, doc: "a held magnetometer sample older than this is invalid"}
  # ---- array fusion / FDI ----
  - {id: 40, name: fusion_mode, type: u32, default: 0, min: 0, max: 1, unit: "", doc: "0 LS, 1 WLS (weights from calibration noise sigmas)"}
  - {id: 41, name: lever_arm_comp, type: u32, default: 1, min: 0, max: 1, unit: "", doc: "1 = compensate accelerometer lever arms"}
  - {id: 42, name: fdi_enable, type: u32, default: 1, min: 0, max: 1, unit: "", doc: "1 = parity-space fault detection and isolation"}
  - {id: 43, name: fdi_threshold, type: f32, default: 4.75, min: 0.0, max: 100.0, unit: "", doc: "normal quantile zq of the chi-square threshold (Wilson-Hilferty; 4.75 ~ 1e-6 false alarms per test)"}
  - {id: 44, name: fdi_persist, type: u32, default: 50, min: 1, max: 1000, unit: sample, doc: consecutive samples over threshold before exclusion}
  - {id: 45, name: measurement_mode, type: u32, default: 0, min: 0, max: 1, unit: "", doc: "0 triad (all 3 axes of every sensor, H 12x3), 1 paper (face normals only, H 4x3)"}
  - {id: 46, name: fusion_sigma_gyro, type: f32, default: 5.2e-3, min: 1.0e-8, max: 1.0, unit: rad/s, doc: per-sample gyro noise sigma per sensor axis (WLS weights, FDI) when no calibration gives one}
  - {id: 47, name: fusion_sigma_acc, type: f32, default: 0.08, min: 1.0e-8, max: 10.0, unit: m/s^2, doc: per-sample accel noise sigma per sensor axis}
  - {id: 48, name: fusion_sigma_mag, type: f32, default: 0.6, min: 1.0e-6, max: 100.0, unit: uT, doc: per-sample magnetometer noise sigma per sensor axis}
  - {id: 49, name: fdi_rel_gyro, type: f32, default: 0.01, min: 0.0, max: 1.0, unit: "", doc: "FDI: relative error of a gyro reading (scale/misalignment), added to its noise as (rel |w|)^2"}
  - {id: 56, name: fdi_rel_acc, type: f32, default: 0.01, min: 0.0, max: 1.0, unit: "", doc: "FDI relative error of an accel reading (0.01: 2.5x the smallest with no false alarm on seeded synthetic walks, docs/hil.md)"}
  - {id: 57, name: fdi_rel_mag, type: f32, default: 0.05, min: 0.0, max: 1.0, unit: "", doc: FDI relative error of a magnetometer reading}
  # ---- link state (firmware core: app.c; ids 65-69 reserved for it) ----
  - {id: 65, name: link_resync_ms, type: u32, default: 500, min: 0, max: 60000, unit: ms, doc: "a partial input frame older than this when the next byte arrives is dropped (the client that sent it is gone) and counted in status.resyncs; 0 = never"}
  - {id: 66, name: calib_upload_timeout_ms, type: u32, default: 10000, min: 100, max: 600000, unit: ms, doc: "an open calibration upload with no calib_begin/calib_chunk for this long is abandoned (status.uploads_abandoned)"}
  # ---- array geometry (nominal; a calibration file overrides rotations and lever arms) ----
  - {id: 50, name: geom_alpha_deg, type: f32, default: 35.26439, min: 1.0, max: 89.0, unit: deg, doc: face tilt alpha (optimum atan(1/sqrt 2))}
  - {id: 51, name: geom_azimuth0_deg, type: f32, default: 45.0, min: -360.0, max: 360.0, unit: deg, doc: azimuth of sensor 0; sensor i at +90 i deg}
  - {id: 52, name: geom_radius_m, type: f32, default: 0.012, min: 0.0, max: 1.0, unit: m, doc: sensor centre distance from the symmetry axis (lever arm)}
  - {id: 53, name: geom_height_m, type: f32, default: 0.0, min: -1.0, max: 1.0, unit: m, doc: sensor centre height above the array centre}
  # ---- link / streaming ----
  - {id: 60, name: nav_output_divider, type: u32, default: 1, min: 1, max: 32, unit: sample, doc: one nav_solution every N samples (stance_bitmap covers the N)}
  - {id: 61, name: flow_window, type: u32, default: 16, min: 1, max: 64, unit: frame, doc: replay input window announced in flow_credit}
  - {id: 62, name: flow_credit_every, type: u32, default: 4, min: 1, max: 64, unit: sample, doc: send flow_credit after this many consumed samples}
  - {id: 63, name: status_period_ms, type: u32, default: 1000, min: 10, max: 60000, unit: ms, doc: period of status frames when streamed}
  - {id: 64, name: sample_rate, type: f32, default: 1000.0, min: 1.0, max: 2000.0, unit: Hz, doc: live sampling rate}
  # ---- time gaps in the sample stream (SPEC 8.1; reference/gaps.py finds them with the same rule) ----
  - {id: 80, name: gap_max_periods, type: f32, default: 5.0, min: 1.5, max: 1.0e6, unit: sample, doc: "an interval of more than this many nominal sample periods between two samples is a gap (found on import, reported by inspect, nav and replay): the state is held across it (not integrated), the covariance grows by the process noise of its duration, the output is flagged GAP and roll/pitch are re-levelled when the foot is still again"}
  # ---- sensor timing alignment before fusion (SPEC 2.1, reference/timing.py, firmware/core/timing.c) ----
  - {id: 81, name: timing_align, type: u32, default: 0, min: 0, max: 1, unit: "", doc: "1 = delay every gyro and accel row to the largest latency (DLPF delay less the sensor's sampling offset) before fusion (SPEC 2.1); 0 = rows used as sampled"}
  - {id: 82, name: timing_gyro_delay_s, type: f32, default: 2.9e-3, min: 0.0, max: 0.05, unit: s, doc: "gyro DLPF group delay (MPU9250 DLPF_CFG 1, the driver's default: 2.9 ms; 3: 5.9 ms)"}
  - {id: 83, name: timing_accel_delay_s, type: f32, default: 1.88e-3, min: 0.0, max: 0.05, unit: s, doc: "accel DLPF group delay (MPU9250 A_DLPFCFG 1, the driver's default: 1.88 ms; 3: 4.88 ms)"}
  - {id: 84, name: timing_offset0_s, type: f32, default: 0.0, min: -0.01, max: 0.01, unit: s, doc: "sensor 0 is sampled this long after its row's timestamp (bus read order)"}
  - {id: 85, name: timing_offset1_s, type: f32, default: 0.0, min: -0.01, max: 0.01, unit: s, doc: "sensor 1's sampling offset"}
  - {id: 86, name: timing_offset2_s, type: f32, default: 0.0, min: -0.01, max: 0.01, unit: s, doc: "sensor 2's sampling offset"}
  - {id: 87, name: timing_offset3_s, type: f32, default: 0.0, min: -0.01, max: 0.01, unit: s, doc: "sensor 3's sampling offset"}
