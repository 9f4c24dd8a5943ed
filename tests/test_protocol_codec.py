"""Python codec behaviour beyond the vectors: batch encoder == per-frame encoder, streaming splits, bad input."""

import zlib

import numpy as np
import pytest

from protocols import calib_blob, can as pcan, params, serial, spec


def _imu(n, rng):
    return (rng.integers(-32768, 32767, (n, 4, 3), endpoint=True), rng.integers(-32768, 32767, (n, 4, 3), endpoint=True),
            rng.integers(0, 255, (n, 4), endpoint=True))


def test_batch_encoder_matches_single_frames():
    rng = np.random.default_rng(3)
    a, g, s = _imu(500, rng)
    a[::7] = 0                                           # many zeros -> exercise COBS codes
    t = np.arange(500) * 1000 + 2**32 - 100_000
    batch = serial.encode_batch("imu_sample", 2**32 - 500, t % 2**32, accel=a, gyro=g, status=s)
    single = b"".join(serial.encode("imu_sample", 2**32 - 500 + i, int(t[i] % 2**32), accel=a[i], gyro=g[i],
                                    status=s[i]) for i in range(500))
    assert batch == single
    c = serial.encode_batch("imu_compact", np.arange(50), np.arange(50), accel=a[:50, :, 2], gyro=g[:50, :, 2],
                            status=s[:50])
    assert c == b"".join(serial.encode("imu_compact", i, i, accel=a[i, :, 2], gyro=g[i, :, 2], status=s[i])
                         for i in range(50))
    out = serial.Decoder().feed(batch)
    assert len(out) == 500 and np.array_equal(np.stack([f.fields["accel"] for f in out]), a)


def test_batch_encoder_rejects_bad_input():
    with pytest.raises(serial.EncodeError, match="shape"):
        serial.encode_batch("imu_sample", 0, np.arange(3), accel=np.zeros((3, 4)))
    with pytest.raises(serial.EncodeError, match="range"):
        serial.encode_batch("imu_sample", 0, np.arange(1), accel=np.full((1, 4, 3), 40000))
    with pytest.raises(serial.EncodeError, match="unknown field"):
        serial.encode_batch("imu_sample", 0, np.arange(1), acc=np.zeros((1, 4, 3)))
    with pytest.raises(serial.EncodeError, match="u32"):
        serial.encode_batch("imu_sample", -1, np.arange(2))


def test_encode_rejects_bad_fields():
    with pytest.raises(serial.EncodeError, match="unknown field"):
        serial.encode("ping", 0, 0, foo=1)
    with pytest.raises(serial.EncodeError, match="expected 12 values"):
        serial.encode("imu_sample", 0, 0, accel=[1, 2, 3])
    with pytest.raises(serial.EncodeError, match="outside i16"):
        serial.encode("imu_sample", 0, 0, accel=np.full((4, 3), -40000))
    with pytest.raises(serial.EncodeError, match="text of 20 bytes"):
        serial.encode("version", 0, 0, git_hash="x" * 20)
    with pytest.raises(serial.EncodeError, match="non-integer"):
        serial.encode("set_mode", 0, 0, mode=1.5)
    with pytest.raises(KeyError, match="unknown message"):
        serial.encode("nope", 0, 0)


def test_decoder_random_splits_and_garbage_resync():
    rng = np.random.default_rng(11)
    a, g, s = _imu(200, rng)
    good = serial.encode_batch("imu_sample", 0, np.arange(200), accel=a, gyro=g, status=s)
    frames = good.split(b"\0")[:-1]
    stream = bytearray()
    n_garbage = 0
    for i, fr in enumerate(frames):
        if i % 10 == 5:
            stream += bytes(rng.integers(1, 255, 30, dtype=np.uint8)) + b"\0"   # garbage run, then resync
            n_garbage += 1
        stream += fr + b"\0"
    dec = serial.Decoder()
    out = []
    i = 0
    while i < len(stream):
        k = int(rng.integers(1, 200))
        out += dec.feed(bytes(stream[i:i + k]))
        i += k
    ok = [x for x in out if isinstance(x, serial.Frame)]
    bad = [x for x in out if isinstance(x, serial.FrameError)]
    assert [f.seq for f in ok] == list(range(200))
    assert len(bad) == n_garbage and dec.n_frames == 200


def test_single_bit_flips_never_accepted():
    f = serial.encode("nav_solution", 1, 2, pos=[1, 2, 3], quat=[1, 0, 0, 0])
    for bit in range(8 * (len(f) - 1)):
        b = bytearray(f)
        b[bit // 8] ^= 1 << (bit % 8)
        assert not any(isinstance(x, serial.Frame) for x in serial.Decoder().feed(bytes(b))), bit


def test_can_imu_missing_sensor_and_interleaving():
    rng = np.random.default_rng(5)
    a, g, _ = _imu(2, rng)
    f1 = pcan.imu_sample_to_frames(10, 100, a[0], g[0], [0, 0, 0, 0])
    f2 = pcan.imu_sample_to_frames(11, 200, a[1], g[1], [0, 0, 0, 0])
    nav = pcan.encode("nav_solution", 0, 150, sample_seq=10, pos=[1, 2, 3], quat=[1, 0, 0, 0])
    assert len(f1) == 9 and len(nav) == 9
    # drop sensor 3's gyro frame of sample 10, interleave a nav solution
    lost = [m for m in f1 if m.arbitration_id != 0x107]
    seq = lost[:4] + nav[:5] + lost[4:] + nav[5:] + f2
    asm = pcan.FrameAssembler()
    out = [r for m in seq for r in asm.feed(m)]
    assert [x.name for x in out] == ["imu_sample", "nav_solution", "imu_sample"]
    s10 = out[0]
    assert s10.seq == 10 and s10.fields["status"].tolist() == [0, 0, 0, spec.FLAGS["sensor_status"]["missing"]]
    assert np.array_equal(s10.fields["gyro"][:3], g[0][:3]) and not s10.fields["gyro"][3].any()
    assert np.array_equal(s10.fields["accel"], a[0])     # accel of sensor 3 still arrived
    assert out[1].seq == 10 and out[1].fields["pos"].tolist() == [1, 2, 3]


def test_can_quantisation_bounds():
    assert pcan.quantise(0.5 * 2**-10, 2**-10, "i24") == 1          # half LSB rounds away from zero
    assert pcan.quantise(-0.5 * 2**-10, 2**-10, "i24") == -1
    assert pcan.quantise(1e9, 2**-10, "i24") == 2**23 - 1
    assert pcan.quantise(-1e9, 2**-10, "i24") == -2**23
    assert pcan.quantise(float("nan"), 2**-10, "i24") == 0
    assert pcan.quantise(-3.0, 2**-6, "u16") == 0
    with pytest.raises(serial.EncodeError, match="no CAN mapping"):
        pcan.encode("status", 0, 0)


def test_params_table():
    d = params.defaults()
    assert d["nav_output_divider"] >= 1 and abs(d["gravity"] - 9.81) < 0.1
    for p in params.BY_ID.values():
        assert params.check(p.id, p.default) == 0
        assert params.from_bits(p.id, params.to_bits(p.id, p.default)) == p.default
        lo, hi = params.bounds()[p.name]
        assert lo <= p.default <= hi
    assert params.check("gravity", float("nan")) == spec.ERRORS["param_out_of_bounds"]
    assert params.check("no_such_param", 1) == spec.ERRORS["bad_param_id"]


def test_calib_blob_roundtrip_and_errors():
    b = calib_blob.identity(n_sensors=4, unit_id=9)
    b["sensors"][2]["lever_arm"] = [0.01, -0.02, 0.03]
    data = calib_blob.pack(b)
    assert len(data) == calib_blob.BLOB_LEN
    u = calib_blob.unpack(data)
    # the id is the CRC-32 of the content with the id field zero (zlib, computed here independently)
    body = bytearray(data[:-4])
    body[12:16] = b"\0\0\0\0"
    assert u["calib_id"] == zlib.crc32(bytes(body)) and np.allclose(u["sensors"][2]["lever_arm"], [0.01, -0.02, 0.03])
    # an id that is not the content's is refused, and so is content changed under an old id
    with pytest.raises(calib_blob.CalibBlobError, match="calib_bad_id") as ei:
        calib_blob.unpack(calib_blob.pack(dict(u, calib_id=77)))
    assert ei.value.field == "calib_id"
    u["sensors"][0]["accel_bias"][0] = 0.5
    with pytest.raises(calib_blob.CalibBlobError, match="calib_bad_id"):
        calib_blob.unpack(calib_blob.pack(u))
    b["sensors"][1]["q_sb"] = [1.01, 0, 0, 0]
    with pytest.raises(calib_blob.CalibBlobError, match="calib_bad_value") as ei:
        calib_blob.unpack(calib_blob.pack(b))
    assert (ei.value.field, ei.value.sensor) == ("q_sb", 1)
    with pytest.raises(calib_blob.CalibBlobError, match="calib_bad_size"):
        calib_blob.unpack(data + b"\0")
    with pytest.raises(calib_blob.CalibBlobError, match="unit_id"):
        calib_blob.pack(dict(b, unit_id=2 ** 40))        # does not fit the u32 field: a named error


def test_calib_blob_validate_names_the_field():
    """validate() says which field of which sensor failed, with the firmware's error code."""
    b = calib_blob.identity(n_sensors=4)
    assert calib_blob.validate(b) is None
    b["sensors"][3]["gyro_matrix"] = np.zeros(9)
    bad = calib_blob.validate(b)
    assert (bad.code, bad.field, bad.sensor) == (spec.ERRORS["calib_singular"], "gyro_matrix", 3)
    b["sensors"][3]["gyro_matrix"] = np.diag([1.0, 1.0, 0.02]).ravel()     # kF = 70.7
    bad = calib_blob.validate(b)
    assert bad.name == "calib_singular" and "70.7" in str(bad)
    b["sensors"][3]["gyro_matrix"] = np.diag([1.0, 1.0, 0.1]).ravel()      # kF = 14.3: accepted
    assert calib_blob.validate(b) is None
    b["sensors"][0]["accel_bias"][1] = np.inf
    bad = calib_blob.validate(b)
    assert (bad.name, bad.field, bad.sensor, bad.index) == ("calib_bad_value", "accel_bias", 0, 1)
    assert "not finite" in str(bad)
    b = calib_blob.identity(n_sensors=3)
    b["n_sensors"] = 7
    assert calib_blob.validate(b).field == "n_sensors"
    # the Frobenius condition number: 3 for a scaled rotation, the float32 test agrees with float64 away from the
    # bound
    rng = np.random.default_rng(3)
    for _ in range(200):
        m = rng.normal(0, 1, (3, 3))
        k = calib_blob.condition_number(m)
        if abs(k - calib_blob.MATRIX_COND_MAX) > 0.01 * calib_blob.MATRIX_COND_MAX:
            assert calib_blob.matrix_ok(m) == (k <= calib_blob.MATRIX_COND_MAX)
    assert abs(calib_blob.condition_number(2.0 * np.eye(3)) - 3.0) < 1e-12


def test_can_batch_encoder_matches_single():
    rng = np.random.default_rng(8)
    n = 300
    a, g, s = _imu(n, rng)
    s = s & 0x01                                            # some sensors missing -> frames skipped
    key = lambda lst: [(m.arbitration_id, bytes(m.data)) for m in lst]  # noqa: E731
    batch = pcan.encode_batch("imu_sample", 7, np.arange(n) * 4000, accel=a, gyro=g, status=s)
    single = [pcan.encode("imu_sample", 7 + i, 4000 * i, accel=a[i], gyro=g[i], status=s[i]) for i in range(n)]
    assert [key(x) for x in batch] == [key(y) for y in single]
    nav = {"sample_seq": rng.integers(0, 2**32, n), "pos": rng.normal(0, 1e4, (n, 3)), "vel": rng.normal(0, 20, (n, 3)),
           "quat": rng.normal(0, 1, (n, 4)), "cov": np.abs(rng.normal(0, 1, (n, 9))) ** 3,
           "parity": rng.normal(0, 300, n), "stance_bitmap": rng.integers(0, 2**32, n),
           "stance_count": rng.integers(0, 33, n), "stance": rng.integers(0, 2, n), "fault_mask": rng.integers(0, 16, n)}
    nav["pos"][::5, 0] = np.nan
    nav["vel"][::7, 1] = 0.5 * 2**-11                        # exactly half an LSB: rounds away from zero
    nav["vel"][1::7, 1] = -0.5 * 2**-11
    batch = pcan.encode_batch("nav_solution", 0, np.arange(n), **nav)
    single = [pcan.encode("nav_solution", i, i, **{k: v[i] for k, v in nav.items()}) for i in range(n)]
    assert [key(x) for x in batch] == [key(y) for y in single]
    with pytest.raises(serial.EncodeError, match="grouped"):
        pcan.encode_batch("ping", 0, np.arange(2))


def test_decode_batch_equals_streaming_decoder():
    from protocols import golden
    rng = np.random.default_rng(21)
    a, g, s = _imu(400, rng)
    parts = [serial.encode_batch("imu_sample", 0, np.arange(400), accel=a, gyro=g, status=s),
             serial.encode_batch("nav_solution", 0, np.arange(40), sample_seq=np.arange(40) * 10,
                                 pos=rng.normal(0, 5, (40, 3)), cov=np.zeros((40, 9)))]
    stream = bytearray()
    for i in range(40):                               # interleave: 10 imu then 1 nav, with a corrupted frame
        stream += parts[0][i * 10 * 65:(i + 1) * 10 * 65]
        stream += parts[1][i * 105:(i + 1) * 105]
    stream[5 * 65 + 3] ^= 0x10
    stream += b"\x11\x22"                             # unterminated tail
    ref = serial.Decoder().feed(bytes(stream))
    bt = serial.decode_batch(bytes(stream))
    assert bt.rest == b"\x11\x22"
    assert [e.code for e in bt.errors] == [x.code for x in ref if isinstance(x, serial.FrameError)]
    assert len(bt.errors) == 1 and bt.errors[0].raw
    imu = [x for x in ref if isinstance(x, serial.Frame) and x.name == "imu_sample"]
    arr = bt.arrays["imu_sample"]
    assert arr.size == len(imu) == 399
    assert np.array_equal(arr["seq"], [f.seq for f in imu])
    assert np.array_equal(arr["gyro"], np.stack([f.fields["gyro"] for f in imu]))
    nav = bt.arrays["nav_solution"]
    assert np.array_equal(nav["sample_seq"], np.arange(40) * 10)
    # frame_index restores arrival order across types
    order = np.argsort(np.concatenate([arr["frame_index"], nav["frame_index"]]))
    names = np.array(["imu_sample"] * arr.size + ["nav_solution"] * nav.size)[order]
    assert list(names) == [x.name for x in ref if isinstance(x, serial.Frame)]
    # every golden malformed stream gives the same errors and frame count
    for m in golden.load()["serial_malformed"]:
        st = bytes.fromhex(m["stream"])
        d = serial.Decoder().feed(st)
        b = serial.decode_batch(st)
        assert [e.code for e in b.errors] == [x.code for x in d if isinstance(x, serial.FrameError)], m["desc"]
        assert b.n_frames == sum(isinstance(x, serial.Frame) for x in d)
