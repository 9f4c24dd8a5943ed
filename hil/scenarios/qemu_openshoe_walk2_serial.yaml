description: "recorded OpenShoe walk (one IMU, 250 Hz, closed loop ~85 m) replayed into the emulated STM32F4 (QEMU) over its USART"
stream:
  recording: "${datasets}/openshoe/walk_100521_2.txt"
  format: openshoe
board: qemu
link: serial
rate_hz: 250
geometry: triad
closed_loop: true
params: {nav_output_divider: 5}
timeout_s: 1200
criteria:
  device_vs_reference: {max_position_m: 0.05, max_attitude_deg: 0.5, min_stance_agreement_pct: 99.5}
  device_vs_truth: {max_e_return_pct: 1.0}
  link: {max_crc_errors: 0, max_seq_gaps: 0, max_host_decode_errors: 0, max_lost_outputs: 0}
