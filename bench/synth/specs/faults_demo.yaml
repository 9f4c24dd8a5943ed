# Every fault kind once on a figure-eight (truth: meta.json faults and the truth fault_mask column).
path: figure8
mode: array
seed: 3
errors: residual
faults:
  - {kind: bias_jump, sensor: 0, channel: gyro, start_s: 20, value: [0.02, 0.0, 0.0]}
  - {kind: stuck, sensor: 1, channel: accel, start_s: 40, end_s: 45}
  - {kind: dropout, sensor: 2, start_s: 50, end_s: 51}
  - {kind: saturation, sensor: 3, channel: accel, start_s: 60, end_s: 70, level: 19.6}
  - {kind: dying, sensor: 2, start_s: 90, ramp_s: 5}
