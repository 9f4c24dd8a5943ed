description: "short synthetic walk (20 s) into the twin over serial, triad mode: device vs reference and link health"
stream:
  synth: {path: loop170, seed: 11, errors: residual}
  max_duration_s: 20
board: twin
link: serial
rate_hz: 1000
geometry: triad
params: {nav_output_divider: 10}
timeout_s: 120
criteria:
  device_vs_reference: {max_position_m: 0.05, max_attitude_deg: 0.5, min_stance_agreement_pct: 99.5}
  link: {max_crc_errors: 0, max_frame_errors: 0, max_seq_gaps: 0, max_host_decode_errors: 0, max_lost_outputs: 0}
