description: "the ~170 m loop at 250 Hz over CAN (socketcand), triad mode"
stream:
  synth: {path: loop170, seed: 3, errors: residual, mag_rate_hz: 50}
board: twin
link: can
rate_hz: 250
geometry: triad
closed_loop: true
params: {nav_output_divider: 10}
timeout_s: 900
criteria:
  device_vs_reference: {max_position_m: 0.05, max_attitude_deg: 0.5, min_stance_agreement_pct: 99.5}
  device_vs_truth: {max_e_return_pct: 2.5, max_e_dist_pct: 3.0}
  link: {max_seq_gaps: 0, max_host_decode_errors: 0, max_lost_outputs: 0}
