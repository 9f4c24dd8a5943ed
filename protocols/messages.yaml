# pyranav wire protocol: THE definition. C (firmware/core/proto_gen.*, proto_can_gen.*), the DBC
# (protocols/pyranav.dbc) and the Python codecs are generated from / load this file.
# After editing run `pyranav protocol generate`; `pyranav protocol check` (and a test) fail on stale output.
#
# Serial frame (little-endian everywhere):
#   COBS( type u8 | seq u32 | t_us u32 | payload (fixed length per type) | crc16 u16 ) 0x00
#   crc16 = CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0) over type..payload.
# Field types: u8 u16 u32 i8 i16 i32 f32, char (zero-padded text). `shape` makes an array (row-major).
# `scale`: SI value = raw * scale (documentation for raw counts; 1 when the field already is SI).

protocol_version: 2

frame:
  header: [{name: type, type: u8}, {name: seq, type: u32}, {name: t_us, type: u32}]
  crc: {name: crc16-ccitt-false, poly: 0x1021, init: 0xFFFF, xorout: 0x0000, byteorder: little}
  max_payload: 128        # parser buffer bound: longer frames are rejected as `oversize`
  delimiter: 0x00

# Decode and command error codes. Same numbers in C (PROTO_ERR_*) and Python (protocols.spec.ERRORS).
errors:
  - {code: 0, name: ok, doc: no error}
  - {code: 1, name: bad_crc, doc: CRC-16 over header+payload does not match}
  - {code: 2, name: truncated, doc: decoded frame shorter than header + CRC}
  - {code: 3, name: unknown_type, doc: message type id not in the definition}
  - {code: 4, name: bad_length, doc: payload length differs from the fixed length of its type}
  - {code: 5, name: oversize, doc: more bytes than the largest frame before a delimiter (garbage or lost delimiter)}
  - {code: 6, name: cobs, doc: "invalid COBS encoding (a code byte points past the end of the frame)"}
  - {code: 7, name: can_incomplete, doc: a CAN group was committed with required frames missing}
  - {code: 8, name: can_unknown_id, doc: CAN identifier not in the mapping}
  - {code: 9, name: can_bad_dlc, doc: CAN frame shorter than its mapped layout}
  - {code: 16, name: bad_param_id, doc: parameter id not in the parameter table}
  - {code: 17, name: param_out_of_bounds, doc: "parameter value outside [min, max]"}
  - {code: 18, name: bad_mode, doc: mode value not in enum mode}
  - {code: 19, name: wrong_mode, doc: command not allowed in the current mode}
  - {code: 20, name: bad_argument, doc: a command field has an invalid value}
  - {code: 21, name: calib_sequence, doc: "calibration chunk/end without begin, or offset not contiguous"}
  - {code: 22, name: calib_too_large, doc: calibration length exceeds the blob buffer}
  - {code: 23, name: calib_transfer_crc, doc: CRC-32 of the uploaded bytes differs from calib_begin.crc32}
  - {code: 24, name: calib_bad_magic, doc: calibration blob magic wrong}
  - {code: 25, name: calib_bad_version, doc: calibration blob schema version not supported}
  - {code: 26, name: calib_bad_size, doc: calibration blob length or n_sensors wrong}
  - {code: 27, name: calib_bad_crc, doc: calibration blob trailing CRC-32 wrong}
  - {code: 28, name: calib_bad_value, doc: "calibration value out of range or not finite"}
  - {code: 29, name: storage_fail, doc: persistent storage write/read failed}
  - {code: 30, name: busy, doc: device busy, retry later}
  - {code: 31, name: not_supported, doc: command not supported by this build/port}
  - {code: 32, name: bad_config, doc: "a stream_config field outside its bounds (the field's `range` below)"}
  - {code: 33, name: duplicate_sensor, doc: a sensor index appears twice in the measurement configuration}
  - {code: 34, name: unobservable, doc: "the configured sensors and mode cannot observe all three axes of a channel (SPEC 1, Observability guard)"}
  - {code: 35, name: calib_singular, doc: "an accel, gyro or mag soft-iron matrix is singular or its condition number exceeds calib_blob.matrix_cond_max"}
  - {code: 36, name: calib_sensor_count, doc: calibration n_sensors differs from the number of sensors fitted on the unit}
  - {code: 37, name: calib_wrong_unit, doc: "calibration unit_id differs from the unit's id (calib_end.force_unit = 1 overrides)"}
  - {code: 38, name: calib_bad_id, doc: "calib_id is not the CRC-32 of the blob content (calib_blob.calib_id rule)"}
  - {code: 39, name: calib_slot_in_use, doc: "calib_begin asked for the slot that holds the newest valid record, which a save never overwrites"}

enums:
  mode: {idle: 0, live: 1, replay: 2}
  geometry: {paper: 0, triad: 1}          # paper = pyramid, one face-normal axis per sensor; triad = full triads
  sample_format: {full: 0, compact: 1}    # imu_sample or imu_compact on the stream
  reset_cause: {power_on: 0, software: 1, watchdog: 2, pin: 3, other: 4}
  # status.calib_origin: why the active calibration is the one it is
  #   none: no calibration active; stored: the newest valid record (at boot) or the one saved since;
  #   fallback: the older record, because the newest failed (status.slot_state / calib_error say how);
  #   uploaded: activated by an upload and not saved (yet)
  calib_origin: {none: 0, stored: 1, fallback: 2, uploaded: 3}
  # status.slot_state[slot]: what the last boot load or save found in storage slot A / B
  slot_state: {empty: 0, valid: 1, bad_header: 2, bad_crc: 3, bad_record: 4, bad_calib: 5, io_error: 6,
               no_storage: 7}

# Bit flags in imu/mag per-sensor status bytes.
flags:
  # no_drdy: the sample was read without the sensor's data-ready (late read; a dead INT line or a stopped chip);
  # stuck: the driver's verdict that the data is frozen (no new data, or identical accel+gyro bytes, for
  # MPU_STUCK_LIMIT reads in a row): the core does not use a stuck sample
  sensor_status: {missing: 0x01, accel_sat: 0x02, gyro_sat: 0x04, stale: 0x08, bus_error: 0x10, mag_overflow: 0x20,
                  no_drdy: 0x40, stuck: 0x80}
  stream: {imu: 0x01, mag: 0x02, nav: 0x04, status: 0x08}
  save: {params: 0x01, calib: 0x02}

max_sensors: 4
calib_chunk_max: 48

messages:
  # ---- sensor stream (host->device in replay, device->host in live) ----
  - id: 0x01
    name: imu_sample
    doc: One IMU array sample, raw counts; header seq = sample seq, t_us = sample time.
    fields:
      - {name: accel, type: i16, shape: [4, 3], units: count, doc: "accel xyz per sensor (SI = raw / stream_config.accel_lsb)"}
      - {name: gyro, type: i16, shape: [4, 3], units: count, doc: "gyro xyz per sensor (SI = raw / stream_config.gyro_lsb)"}
      - {name: status, type: u8, shape: [4], doc: per-sensor flags sensor_status}
  - id: 0x02
    name: imu_compact
    doc: "Compact paper-axis sample: the face-normal (sensor z) axis only, for QEMU's ~10-20 kB/s serial input."
    fields:
      - {name: accel, type: i16, shape: [4], units: count, doc: face-normal accel per sensor}
      - {name: gyro, type: i16, shape: [4], units: count, doc: face-normal gyro per sensor}
      - {name: status, type: u8, shape: [4], doc: per-sensor flags sensor_status}
  - id: 0x03
    name: mag_sample
    doc: Magnetometer sample (<= 100 Hz), raw counts; own seq counter.
    fields:
      - {name: mag, type: i16, shape: [4, 3], units: count, doc: "mag xyz per sensor (SI uT = raw / mag_lsb)"}
      - {name: status, type: u8, shape: [4], doc: per-sensor flags sensor_status}
  - id: 0x04
    name: stream_config
    doc: "Describes the stream that follows (sent before samples, and on request); replays carry their own scaling. No reply when accepted; a field outside its range -> nack bad_config, a configuration that cannot observe three axes -> nack unobservable / duplicate_sensor."
    # range: [min, max], or {param: NAME, scale: S} = the params.yaml row's [min, max] x S (one definition of a
    # bound). allow_zero: 0 is accepted too (= absent / default). per_sensor: only entries < n_sensors are checked.
    # NaN and infinities are always outside. C: proto_check_stream_config() (generated); Python: protocols.bounds.
    fields:
      - {name: n_sensors, type: u8, range: [1, 4], doc: sensors present (1..4)}
      - {name: geometry, type: u8, range: [0, 1], doc: enum geometry}
      - {name: sample_format, type: u8, range: [0, 1], doc: enum sample_format}
      - {name: reserved, type: u8, doc: zero}
      - {name: sample_rate, type: f32, units: Hz, range: {param: sample_rate}}
      - {name: mag_rate, type: f32, units: Hz, range: {param: sample_rate}, allow_zero: true, doc: 0 = no magnetometer stream}
      - {name: alpha, type: f32, units: rad, range: {param: geom_alpha_deg, scale: 0.017453292519943295}, allow_zero: true, doc: "face tilt to the base plane (paper geometry); 0 = geom_alpha_deg"}
      - {name: accel_lsb, type: f32, shape: [4], units: count/(m/s^2), range: [10.0, 1.0e6], per_sensor: true, doc: "any 16-bit device: 1e-6..1e-1 m/s^2 per count"}
      - {name: gyro_lsb, type: f32, shape: [4], units: count/(rad/s), range: [10.0, 1.0e6], per_sensor: true, doc: "1e-6..1e-1 rad/s per count"}
      - {name: mag_lsb, type: f32, shape: [4], units: count/uT, range: [0.01, 1.0e4], allow_zero: true, per_sensor: true, doc: "0 = no magnetometer on that sensor"}
      - {name: calib_id, type: u32, doc: calibration the stream expects (0 = none)}
      - {name: sensor_pos, type: u8, shape: [4], range: [0, 3], per_sensor: true, default: [0, 1, 2, 3], doc: "array position (pyramid face, calibration record) of stream sensor i; must be distinct"}
  - id: 0x05
    name: nav_solution
    doc: "Navigation solution (ENU, q_nb Hamilton [w,x,y,z]); sent every nav_output_divider samples."
    fields:
      - {name: sample_seq, type: u32, doc: seq of the sample this solution reflects}
      - {name: pos, type: f32, shape: [3], units: m}
      - {name: vel, type: f32, shape: [3], units: m/s}
      - {name: quat, type: f32, shape: [4], doc: "q_nb [w, x, y, z]"}
      - {name: cov, type: f32, shape: [9], doc: "covariance diagonal: pos m^2 (3), vel (m/s)^2 (3), att rad^2 (3)"}
      - {name: parity, type: f32, doc: FDI parity test statistic}
      - {name: stance_bitmap, type: u32, doc: "bit i = stance at sample_seq - i (i < stance_count)"}
      - {name: stance_count, type: u8, doc: "valid bits in stance_bitmap (samples since previous nav output, <= 32)"}
      - {name: stance, type: u8, doc: 1 = zero-velocity (stance) at sample_seq}
      - {name: fault_mask, type: u8, doc: "bit i = sensor i not fully used: isolated or excluded by FDI on any channel, or its stream status says missing, saturated or stale; bit 4+c = fault detected on channel c (SPEC 3)"}
      - {name: reserved, type: u8, doc: zero}
  - id: 0x06
    name: flow_credit
    doc: Flow control for lockstep replay (device->host). Host may send samples up to last_seq + window.
    fields:
      - {name: last_seq, type: u32, doc: seq of the last consumed sample}
      - {name: window, type: u16, doc: free input slots}
  - id: 0x07
    name: status
    doc: Health counters (reply to get_status, or periodic when stream flag status is on).
    fields:
      - {name: frames_ok, type: u32}
      - {name: crc_errors, type: u32}
      - {name: frame_errors, type: u32, doc: all other decode errors}
      - {name: seq_gaps, type: u32}
      - {name: overruns, type: u32, doc: input buffer overruns}
      - {name: dropped, type: u32, doc: output frames dropped (link full)}
      - {name: cpu_load, type: f32, units: "%"}
      - {name: uptime_ms, type: u32, units: ms}
      - {name: last_seq, type: u32, doc: last sample seq processed}
      - {name: calib_id, type: u32, doc: active calibration id (0 = none)}
      - {name: mode, type: u8, doc: enum mode}
      - {name: calib_slot, type: u8, doc: "storage slot of the active calibration (255 = none stored: none, or uploaded and not saved)"}
      - {name: streaming, type: u8, doc: flags stream}
      - {name: n_sensors, type: u8, doc: sensors fitted on the unit (a calibration must have as many)}
      - {name: unit_id, type: u32, doc: the unit's id (a calibration must carry it)}
      - {name: uploads_abandoned, type: u32, doc: "calibration uploads dropped unfinished: calib_upload_timeout_ms without a chunk, a new serial session, or a new calib_begin"}
      - {name: resyncs, type: u32, doc: "partial input frames dropped: link_resync_ms without a byte, or a new serial session"}
      - {name: sessions, type: u32, doc: serial sessions the port reported (TCP clients connected or gone)}
      - {name: refused_clients, type: u32, doc: "link clients the port refused (twin: CAN bus full, socketcand handshake refused)"}
      - {name: can_parse_errors, type: u32, doc: socketcand elements the port could not parse (twin)}
      - {name: calib_origin, type: u8, doc: enum calib_origin (why the active calibration is this one)}
      - {name: saved_slot, type: u8, doc: "slot the last successful save wrote (255 = none since boot)"}
      - {name: slot_state, type: u8, shape: [2], doc: "enum slot_state of slots A, B at the last boot load / save"}
      - {name: calib_error, type: u8, doc: "error code of a stored calibration rejected at boot (0 = none): why calib_origin is fallback"}
      - {name: reserved, type: u8, shape: [3], doc: zero}
      - {name: sensor_state, type: u8, shape: [4], doc: "live sensors: the driver's state per sensor (flags sensor_status): missing = not found at bring-up (WHO_AM_I, configuration read-back) or lost at run time, else the flags of its latest sample; 0 on ports without sensors"}
      - {name: sensor_seen, type: u8, shape: [4], doc: "every sensor_status flag each sensor raised since the driver's bring-up (latched, so a transient fault between two status requests is still seen)"}
      - {name: sensor_who_am_i, type: u8, shape: [4], doc: "WHO_AM_I each sensor answered at bring-up (0x71 MPU-9250, 0x73 MPU-9255; anything else explains missing); 0 = no sensors"}
  - id: 0x08
    name: hello
    doc: Sent once at boot (wait for it before streaming).
    fields:
      - {name: proto_version, type: u16}
      - {name: reset_cause, type: u8, doc: enum reset_cause}
      - {name: mode, type: u8, doc: enum mode}
      - {name: build_id, type: u32}
  - id: 0x09
    name: log
    doc: Text log line from the device.
    fields:
      - {name: level, type: u8, doc: "0 debug, 1 info, 2 warn, 3 error"}
      - {name: text, type: char, shape: [63]}

  # ---- commands (host->device); each answered by ack or nack (data replies come before the ack) ----
  - {id: 0x10, name: ping, doc: Liveness check -> ack., fields: []}
  - {id: 0x11, name: get_version, doc: -> version then ack., fields: []}
  - {id: 0x12, name: reset, doc: "Software reset (ack is sent first, then hello after reboot).", fields: []}
  - id: 0x13
    name: set_mode
    doc: Switch mode -> ack, or nack bad_mode.
    fields: [{name: mode, type: u8, doc: enum mode}]
  - id: 0x14
    name: stream_start
    doc: Start output streams -> ack.
    fields: [{name: streams, type: u8, doc: flags stream}]
  - {id: 0x15, name: stream_stop, doc: Stop all output streams -> ack., fields: []}
  - id: 0x16
    name: set_param
    doc: "Set a parameter -> ack, or nack bad_param_id / param_out_of_bounds."
    fields:
      - {name: param_id, type: u16}
      - {name: value, type: u32, doc: "raw bits: u32 value, or IEEE-754 f32 bits for f32 params"}
  - id: 0x17
    name: get_param
    doc: -> param_value then ack, or nack bad_param_id.
    fields: [{name: param_id, type: u16}]
  - id: 0x18
    name: calib_begin
    doc: "Start a calibration upload of total_len bytes -> ack (an open upload is abandoned and counted)."
    fields:
      - {name: total_len, type: u32, units: byte}
      - {name: crc32, type: u32, doc: CRC-32 (zlib) of all total_len bytes}
      - {name: slot, type: u8, doc: "slot the save will write: 0 A, 1 B (nack calib_slot_in_use if it holds the newest record), 2 = the other one (automatic)"}
  - id: 0x19
    name: calib_chunk
    doc: "Upload bytes [offset, offset+len) -> ack; offsets must be contiguous."
    fields:
      - {name: offset, type: u32, units: byte}
      - {name: len, type: u8, units: byte, doc: "used bytes of data (<= calib_chunk_max)"}
      - {name: data, type: u8, shape: [48]}
  - id: 0x1A
    name: calib_end
    doc: "Finish upload: check transfer CRC and validate blob (and unit id, sensor count) -> ack, or nack calib_*. activate = 1 makes it active; 0 stages it: the next save(calib) stores it in the backup slot without activating it."
    fields:
      - {name: activate, type: u8}
      - {name: force_unit, type: u8, doc: "1 = accept a blob whose unit_id is not the unit's"}
  - id: 0x1B
    name: calib_read
    doc: -> calib_data then ack.
    fields:
      - {name: slot, type: u8}
      - {name: offset, type: u32}
      - {name: len, type: u8}
  - id: 0x1C
    name: save
    doc: "Write to persistent storage -> ack, or nack storage_fail / busy (upload open). A staged (not activated) calibration is stored in the backup slot, the newest record stays."
    fields: [{name: what, type: u8, doc: flags save}]
  - {id: 0x1D, name: get_status, doc: -> status then ack., fields: []}
  - {id: 0x1E, name: get_config, doc: -> stream_config then ack., fields: []}

  # ---- replies (device->host) ----
  - id: 0x20
    name: ack
    doc: Command accepted.
    fields:
      - {name: cmd_type, type: u8}
      - {name: cmd_seq, type: u32}
  - id: 0x21
    name: nack
    doc: Command rejected with an error code (errors table).
    fields:
      - {name: cmd_type, type: u8}
      - {name: cmd_seq, type: u32}
      - {name: code, type: u8}
  - id: 0x22
    name: version
    doc: Reply to get_version.
    fields:
      - {name: proto_version, type: u16}
      - {name: build_id, type: u32}
      - {name: version, type: char, shape: [16], doc: semantic version}
      - {name: git_hash, type: char, shape: [16], doc: short git hash (+ "-dirty")}
      - {name: board, type: char, shape: [12], doc: "port/board name (twin, qemu, disco)"}
  - id: 0x23
    name: param_value
    doc: Reply to get_param.
    fields:
      - {name: param_id, type: u16}
      - {name: value, type: u32, doc: raw bits as in set_param}
  - id: 0x24
    name: calib_data
    doc: Reply to calib_read.
    fields:
      - {name: slot, type: u8}
      - {name: offset, type: u32}
      - {name: total_len, type: u32, doc: length of the stored blob}
      - {name: len, type: u8}
      - {name: data, type: u8, shape: [48]}

# CAN mapping (classic CAN, 11-bit ids, 8-byte frames, byte-aligned little-endian signals).
# Groups: a message sent as several frames tagged with seq8 = seq & 0xff; the commit frame (highest id of the
# group, so it is sent last even under id arbitration) carries the full seq and t_us and completes the message.
# `optional` frames may be missing at commit (their sensor gets status |= missing). Integer fields are copied;
# f32 fields to integer signals are quantised: raw = round_half_away(value / scale), saturated; scales are powers of
# two so C and Python agree bit-for-bit. Tunnel: short messages (payload <= 6 bytes) as
# [type u8][seq8 u8][payload, zero-padded] on one id per direction (seq is 8 bits over CAN, t_us is 0).
# ISO-TP (ISO 15765-2, normal addressing): any message, whatever its length, as one ISO-TP message
# [type u8][seq8 u8][payload] (the tunnel's layout without its 6-byte limit) on `request` (host -> board) and
# `response` (board -> host); flow control frames go the other way on the same ids. A command sent over ISO-TP is
# answered over ISO-TP (data reply, then ack/nack, in order); the streams keep their frames (sample and nav groups,
# flow_credit in the REPLY tunnel). block_size / st_min: what the board asks of a sender in its flow control;
# n_*_ms: the standard's timeouts (N_As, N_Bs, N_Cr); padding fills unused bytes (frames are sent with DLC 8).
can:
  bitrate: 1000000
  isotp:
    request: {name: ISOTP_REQ, id: 0x012}
    response: {name: ISOTP_RSP, id: 0x013}
    block_size: 0
    st_min: 0
    padding: 0xCC
    wft_max: 8
    n_as_ms: 1000
    n_bs_ms: 1000
    n_cr_ms: 1000
  tunnel:
    - {name: CMD, id: 0x010, messages: [ping, get_version, reset, set_mode, stream_start, stream_stop, set_param,
                                        get_param, save, get_status, get_config]}
    - {name: REPLY, id: 0x011, messages: [ack, nack, param_value, flow_credit]}
  groups:
    - message: imu_sample
      frames:
        - {name: IMU_ACCEL, id: 0x100, per_sensor: 4, optional: true, missing: {field: status, value: 0x01},
           signals: [{name: ax, field: accel, elem: 0}, {name: ay, field: accel, elem: 1},
                     {name: az, field: accel, elem: 2}, {name: seq8, field: seq8},
                     {name: status, field: status, elem: 0}]}
        - {name: IMU_GYRO, id: 0x104, per_sensor: 4, optional: true, missing: {field: status, value: 0x01},
           signals: [{name: gx, field: gyro, elem: 0}, {name: gy, field: gyro, elem: 1},
                     {name: gz, field: gyro, elem: 2}, {name: seq8, field: seq8},
                     {name: status, field: status, elem: 0}]}
        - {name: IMU_SYNC, id: 0x108, commit: true,
           signals: [{name: seq, field: seq}, {name: t_us, field: t_us}]}
    - message: mag_sample
      frames:
        - {name: MAG, id: 0x180, per_sensor: 4, optional: true, missing: {field: status, value: 0x01},
           signals: [{name: mx, field: mag, elem: 0}, {name: my, field: mag, elem: 1},
                     {name: mz, field: mag, elem: 2}, {name: seq8, field: seq8},
                     {name: status, field: status, elem: 0}]}
        - {name: MAG_SYNC, id: 0x184, commit: true,
           signals: [{name: seq, field: seq}, {name: t_us, field: t_us}]}
    - message: nav_solution
      frames:
        - {name: NAV_POS_XY, id: 0x200,
           signals: [{name: seq8, field: seq8}, {name: pos_x, field: pos, elem: 0, type: i24, scale: 0.0009765625},
                     {name: pos_y, field: pos, elem: 1, type: i24, scale: 0.0009765625},
                     {name: stance, field: stance}]}
        - {name: NAV_POS_Z, id: 0x201,
           signals: [{name: seq8, field: seq8}, {name: pos_z, field: pos, elem: 2, type: i24, scale: 0.0009765625},
                     {name: fault_mask, field: fault_mask},
                     {name: parity, field: parity, type: u16, scale: 0.015625},
                     {name: stance_count, field: stance_count}]}
        - {name: NAV_VEL, id: 0x202,
           signals: [{name: seq8, field: seq8}, {name: vel_x, field: vel, elem: 0, type: i16, scale: 0.00048828125},
                     {name: vel_y, field: vel, elem: 1, type: i16, scale: 0.00048828125},
                     {name: vel_z, field: vel, elem: 2, type: i16, scale: 0.00048828125}]}
        - {name: NAV_QUAT_A, id: 0x203,
           signals: [{name: seq8, field: seq8}, {name: qw, field: quat, elem: 0, type: i16, scale: 0.00006103515625},
                     {name: qx, field: quat, elem: 1, type: i16, scale: 0.00006103515625},
                     {name: qy, field: quat, elem: 2, type: i16, scale: 0.00006103515625}]}
        - {name: NAV_QUAT_B, id: 0x204,
           signals: [{name: seq8, field: seq8}, {name: qz, field: quat, elem: 3, type: i16, scale: 0.00006103515625},
                     {name: stance_bitmap, field: stance_bitmap}]}
        - {name: NAV_COV_POS, id: 0x205,
           signals: [{name: seq8, field: seq8}, {name: var_px, field: cov, elem: 0, type: u16, scale: 0.000244140625},
                     {name: var_py, field: cov, elem: 1, type: u16, scale: 0.000244140625},
                     {name: var_pz, field: cov, elem: 2, type: u16, scale: 0.000244140625}]}
        - {name: NAV_COV_VEL, id: 0x206,
           signals: [{name: seq8, field: seq8}, {name: var_vx, field: cov, elem: 3, type: u16, scale: 0.0000152587890625},
                     {name: var_vy, field: cov, elem: 4, type: u16, scale: 0.0000152587890625},
                     {name: var_vz, field: cov, elem: 5, type: u16, scale: 0.0000152587890625}]}
        - {name: NAV_COV_ATT, id: 0x207,
           signals: [{name: seq8, field: seq8},
                     {name: var_ax, field: cov, elem: 6, type: u16, scale: 0.00000095367431640625},
                     {name: var_ay, field: cov, elem: 7, type: u16, scale: 0.00000095367431640625},
                     {name: var_az, field: cov, elem: 8, type: u16, scale: 0.00000095367431640625}]}
        - {name: NAV_SYNC, id: 0x208, commit: true,
           signals: [{name: sample_seq, field: sample_seq}, {name: t_us, field: t_us}]}

# Calibration blob (stored in flash, uploaded with calib_begin/chunk/end). Little-endian, fixed size:
# header, max_sensors sensor records (unused ones zero), trailing CRC-32 (zlib/IEEE) over everything before it.
# Corrected accel = M (a_raw_SI - b); gyro likewise; mag = soft_iron (m_raw_uT - hard_iron).
# Checked in this order (C proto_calib_unpack, Python protocols.calib_blob.unpack/validate): size, CRC, magic,
# version, n_sensors, ranges + finite + |q| (calib_bad_value), matrix conditioning (calib_singular), calib_id.
calib_blob:
  magic: 0x42435950          # "PYCB" little-endian
  schema_version: 1
  header:
    - {name: magic, type: u32}
    - {name: schema_version, type: u16}
    - {name: n_sensors, type: u8, range: [1, 4]}
    - {name: flags, type: u8}
    - {name: unit_id, type: u32}
    - {name: calib_id, type: u32}
  sensor:
    - {name: accel_bias, type: f32, shape: [3], units: m/s^2, range: [-5.0, 5.0]}
    - {name: accel_matrix, type: f32, shape: [9], doc: row-major, range: [-2.0, 2.0]}
    - {name: gyro_bias, type: f32, shape: [3], units: rad/s, range: [-1.0, 1.0]}
    - {name: gyro_matrix, type: f32, shape: [9], range: [-2.0, 2.0]}
    - {name: mag_hard_iron, type: f32, shape: [3], units: uT, range: [-2000.0, 2000.0]}
    - {name: mag_soft_iron, type: f32, shape: [9], range: [-5.0, 5.0]}
    - {name: q_sb, type: f32, shape: [4], doc: "mounting rotation sensor->body [w,x,y,z], |q| = 1 +- 1e-3", range: [-1.001, 1.001]}
    - {name: lever_arm, type: f32, shape: [3], units: m, range: [-0.5, 0.5]}
    - {name: noise, type: f32, shape: [3], doc: "sigmas: accel m/s^2, gyro rad/s, mag uT", range: [0.0, 100.0]}
  quat_norm_tol: 0.001
  # accel_matrix, gyro_matrix and mag_soft_iron of every used sensor: det != 0 and the Frobenius condition number
  # kF = |M|_F |M^-1|_F <= matrix_cond_max (kF = 3 for any scaled rotation; docs/protocol.md "Calibration blob").
  matrix_cond_max: 30.0
  # calib_id = CRC-32 (zlib) of the blob bytes before the trailing CRC with the calib_id field read as zero,
  # or 1 if that CRC is 0 (0 means "no calibration"): a calibration's id is the CRC of its content.
  calib_id: content_crc32
