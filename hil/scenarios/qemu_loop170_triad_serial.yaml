description: "the paper's ~170 m closed loop on the emulated STM32F4 (QEMU netduinoplus2), four sensors, triad mode, 250 Hz over the emulated USART (QEMU takes only ~17-20 kB/s of input)"
stream:
  synth: {path: loop170, seed: 1, errors: residual, mag_rate_hz: 50}
board: qemu
link: serial
rate_hz: 250
geometry: triad
closed_loop: true
params: {nav_output_divider: 5}
timeout_s: 1200
criteria:
  device_vs_reference: {max_position_m: 0.05, max_attitude_deg: 0.5, min_stance_agreement_pct: 99.5}
  device_vs_truth: {max_e_return_pct: 2.5, max_e_dist_pct: 3.0}
  link: {max_crc_errors: 0, max_frame_errors: 0, max_seq_gaps: 0, max_host_decode_errors: 0, max_lost_outputs: 0}
