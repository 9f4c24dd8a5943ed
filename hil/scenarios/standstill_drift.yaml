description: "standing still for 5 minutes: ZUPTs must hold the position (drift bound) and device = reference"
stream:
  synth: {path: straight, seed: 6, errors: residual, gait: {still_start_s: 300}}
  max_duration_s: 300
board: twin
link: serial
rate_hz: 1000
geometry: triad
params: {nav_output_divider: 10}
timeout_s: 900
criteria:
  device_vs_reference: {max_position_m: 0.01, max_attitude_deg: 0.2, min_stance_agreement_pct: 99.5}
  device_vs_truth: {max_end_error_m: 0.05}
  link: {max_seq_gaps: 0, max_lost_outputs: 0}
