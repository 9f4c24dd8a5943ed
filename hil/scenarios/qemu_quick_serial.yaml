description: "short synthetic walk (20 s, 250 Hz) into the emulated STM32F4 (QEMU netduinoplus2) over its USART: device vs reference and link health"
stream:
  synth: {path: loop170, seed: 11, errors: residual, mag_rate_hz: 50}
  max_duration_s: 20
board: qemu
link: serial
rate_hz: 250
geometry: triad
params: {nav_output_divider: 5}
timeout_s: 300
criteria:
  device_vs_reference: {max_position_m: 0.05, max_attitude_deg: 0.5, min_stance_agreement_pct: 99.5}
  link: {max_crc_errors: 0, max_frame_errors: 0, max_seq_gaps: 0, max_host_decode_errors: 0, max_lost_outputs: 0}
