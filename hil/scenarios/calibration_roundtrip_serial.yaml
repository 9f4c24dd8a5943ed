kind: calibration_roundtrip
description: "calibrate a new unit end to end: a fresh simulated unit (the real MPU9250/AK8963 driver on the twin in LIVE mode at 1 kHz), guided capture over serial, solve (within 2x the CRB of the session), upload to its A/B storage, verify on a fresh session after a restart, and the same live loop walk uncalibrated, with the truth and with the new calibration; a perturbed upload (gyro +1 %) must be caught by verify and by the navigation limits"
board: twin
link: serial
unit: {unit_id: 11, seed: 11}
roundtrip:
  poses: guided
  min_poses: 12
  verify_min_poses: 6
  hold_s: 3.0
  sessions: [1, 2, 3]
  walk: {path: loop170, seed: 5}
  params: {nav_output_divider: 10}
  perturb_gyro_scale: 0.01
timeout_s: 3600
retries: 0
criteria:
  roundtrip: {max_crb_ratio: 2.0, verify: true, max_e_return_pct: 0.1, max_end_error_m: 0.5,
              max_e_return_excess_pct: 0.05, max_end_error_excess_m: 0.1, perturbed_caught: true}
