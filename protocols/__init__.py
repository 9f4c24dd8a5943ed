"""pyranav wire protocol, defined once in protocols/messages.yaml (messages, errors, CAN mapping, calibration
blob) and protocols/params.yaml (device parameters). See docs/protocol.md.

Modules:
  spec        the loaded definition: MESSAGES / BY_ID (Message: type_id, fields, payload_len), ERRORS, ENUMS, FLAGS
  serial      COBS + CRC-16 frames: encode(), Decoder().feed(), encode_batch() (numpy, vectorised), frame_bytes()
  can         DBC via cantools: database(), encode(), encode_batch(), imu_sample_to_frames(), FrameAssembler
  params      parameter table: defaults(), bounds(), check(), to_bits()/from_bits()
  calib_blob  calibration blob pack()/unpack()/validate(), identity()
  budget      link budget computed from the definition (`pyranav protocol budget`)
  codegen     generator of the C codecs, params table, DBC, C vectors and docs tables (`pyranav protocol generate`)
  golden      golden vectors (protocols/golden/vectors.json)
  cli         `pyranav protocol ...` and `pyranav bench protocol`
"""
