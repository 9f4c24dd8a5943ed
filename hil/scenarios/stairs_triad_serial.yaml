description: "stairs up and down (synthetic), triad mode, serial"
stream:
  synth: {path: stairs, seed: 4, errors: residual}
board: twin
link: serial
rate_hz: 1000
geometry: triad
params: {nav_output_divider: 10}
timeout_s: 900
criteria:
  device_vs_reference: {max_position_m: 0.05, max_attitude_deg: 0.5, min_stance_agreement_pct: 99.5}
  device_vs_truth: {max_end_error_m: 3.0}
  link: {max_crc_errors: 0, max_seq_gaps: 0, max_lost_outputs: 0}
