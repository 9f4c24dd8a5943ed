description: "on QEMU: sensor 2's gyro takes a bias jump 15 s into the loop: FDI must flag and exclude it (1 kHz like the twin's fault scenario: at 250 Hz the exclusion holds for only ~98.3 % of the outputs on twin and QEMU alike; 30 s keep the QEMU run at ~2 minutes)"
stream:
  synth: {path: loop170, seed: 7, errors: residual}
  max_duration_s: 30
  faults: [{sensor: 2, kind: bias_jump, channel: gyro, start_s: 15.0, value: [0.5, 0.0, 0.0]}]
board: qemu
link: serial
rate_hz: 1000
geometry: triad
params: {nav_output_divider: 10}
timeout_s: 900
criteria:
  device_vs_reference: {max_position_m: 0.05, max_attitude_deg: 0.5, min_stance_agreement_pct: 99.5}
  fault: {sensor: 2, at_s: 15.0, max_flag_delay_ms: 200, excluded: true, no_false_alarm: true}
  link: {max_seq_gaps: 0, max_lost_outputs: 0}
