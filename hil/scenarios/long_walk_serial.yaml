description: "a long walk (10 min, mixed path with pauses), triad mode, serial"
stream:
  synth: {path: figure8, seed: 5, errors: residual, duration_s: 600, gait: {pauses: [[120, 10], [300, 20]]}}
  max_duration_s: 600
board: twin
link: serial
rate_hz: 1000
geometry: triad
params: {nav_output_divider: 10}
timeout_s: 1800
criteria:
  device_vs_reference: {max_position_m: 0.10, max_attitude_deg: 1.0, min_stance_agreement_pct: 99.5}
  device_vs_truth: {max_e_return_pct: 3.0}
  link: {max_crc_errors: 0, max_seq_gaps: 0, max_lost_outputs: 0}
