description: "20 CRC-corrupted sample frames on the serial link: the device must count exactly them and carry on"
stream:
  synth: {path: straight, seed: 13, errors: residual}
  max_duration_s: 10
board: twin
link: serial
rate_hz: 1000
geometry: triad
params: {nav_output_divider: 10}
inject: {crc_errors: 20}
criteria:
  link: {min_crc_errors: 20, max_crc_errors: 20, max_host_decode_errors: 0}
