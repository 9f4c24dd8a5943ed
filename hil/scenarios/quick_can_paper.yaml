description: "short synthetic walk (10 s) at 250 Hz into the twin over CAN (socketcand), paper mode"
stream:
  synth: {path: loop170, seed: 12, errors: residual, mag_rate_hz: 50}
  max_duration_s: 12
board: twin
link: can
rate_hz: 250
geometry: paper
params: {nav_output_divider: 10}
timeout_s: 120
criteria:
  device_vs_reference: {max_position_m: 0.05, max_attitude_deg: 0.5, min_stance_agreement_pct: 99.5}
  link: {max_seq_gaps: 0, max_host_decode_errors: 0, max_lost_outputs: 0}
