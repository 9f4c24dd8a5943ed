"""Every golden vector (protocols/golden/vectors.json) in both directions through the Python codecs."""

import math

import numpy as np
import pytest
from cobs import cobs

from protocols import calib_blob, can as pcan, golden, params, serial, spec

V = golden.load()


def _same(a, b):
    """Field values equal (floats compared exactly as float32; vectors hold float32 values)."""
    if isinstance(a, list) or isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or np.float32(a) == np.float32(b)
    return a == b


def test_vectors_cover_every_message_and_error():
    names = {v["name"] for v in V["serial"]}
    assert names == set(spec.MESSAGES), set(spec.MESSAGES) - names
    errors = {e["error"] for v in V["serial_malformed"] for e in v["expect"] if "error" in e}
    for name in ("bad_crc", "truncated", "unknown_type", "bad_length", "oversize", "cobs"):
        assert spec.ERRORS[name] in errors, name
    can_errors = {-e for v in V["can_malformed"] for e in v["expect"] if e < 0}
    for name in ("can_unknown_id", "can_bad_dlc", "can_incomplete", "unknown_type"):
        assert spec.ERRORS[name] in can_errors, name
    mapped = {v["name"] for v in V["can"]}
    from protocols import canmap
    assert mapped == set(canmap.GROUP_BY_MESSAGE) | {spec.message(t).name for t in canmap.TUNNEL_BY_TYPE}


@pytest.mark.parametrize("vec", V["serial"], ids=lambda v: f"{v['name']}:{v['desc']}")
def test_serial_vector_both_directions(vec):
    frame = bytes.fromhex(vec["frame"])
    # decode
    items = serial.Decoder().feed(frame)
    assert len(items) == 1 and isinstance(items[0], serial.Frame), items
    f = items[0]
    assert (f.name, f.type_id, f.seq, f.t_us) == (vec["name"], vec["type_id"], vec["seq"], vec["t_us"])
    got = golden.jsonable(f.fields)
    assert set(got) == set(vec["fields"])
    for k in got:
        assert _same(got[k], vec["fields"][k]), (k, got[k], vec["fields"][k])
    # encode from the decoded values
    assert serial.encode(vec["name"], vec["seq"], vec["t_us"], **vec["fields"]) == frame
    assert serial.pack_payload(vec["name"], **vec["fields"]).hex() == vec["payload"]
    # the frame is COBS(header | payload | crc16) + 0x00, checked with the libraries directly
    body = cobs.decode(frame[:-1])
    assert frame[-1] == 0 and 0 not in frame[:-1]
    assert int.from_bytes(body[-2:], "little") == serial.crc16(body[:-2])
    assert body[spec.HEADER_LEN:-2].hex() == vec["payload"]


def test_serial_vectors_byte_by_byte_and_batched():
    stream = b"".join(bytes.fromhex(v["frame"]) for v in V["serial"])
    dec = serial.Decoder()
    out = []
    for i in range(len(stream)):
        out += dec.feed(stream[i:i + 1])
    assert [(f.name, f.seq) for f in out] == [(v["name"], v["seq"]) for v in V["serial"]]
    assert dec.n_frames == len(V["serial"]) and dec.n_errors == {}


@pytest.mark.parametrize("vec", V["serial_malformed"], ids=lambda v: v["desc"])
def test_malformed_vector(vec):
    stream = bytes.fromhex(vec["stream"])
    for split in (len(stream), 1, 7):          # whole, byte by byte, odd chunks: same outcomes
        dec = serial.Decoder()
        got = []
        for i in range(0, len(stream), split):
            for x in dec.feed(stream[i:i + split]):
                got.append({"ok": x.type_id, "seq": x.seq} if isinstance(x, serial.Frame) else {"error": x.code})
        assert got == vec["expect"], (split, got)
    errs = [x for x in serial.Decoder().feed(stream) if isinstance(x, serial.FrameError)]
    for e in errs:
        assert e.name == spec.ERROR_NAMES[e.code] and e.detail


@pytest.mark.parametrize("vec", V["can"], ids=lambda v: f"{v['name']}:{v['desc']}")
def test_can_vector_both_directions(vec):
    payload = bytes.fromhex(vec["payload"])
    frames = pcan.encode_payload(vec["type_id"], vec["seq"], vec["t_us"], payload)
    assert [[f.arbitration_id, bytes(f.data).hex()] for f in frames] == vec["frames"]
    assert all(not f.is_extended_id and len(f.data) <= 8 for f in frames)
    asm = pcan.FrameAssembler()
    res = []
    for cid, hx in vec["frames"]:
        res += asm.feed(pcan.can.Message(arbitration_id=cid, data=bytes.fromhex(hx), is_extended_id=False))
    assert len(res) == 1 and isinstance(res[0], serial.Frame)
    f = res[0]
    assert (f.name, f.seq, f.t_us) == (vec["name"], vec["decoded"]["seq"], vec["decoded"]["t_us"])
    assert serial.pack_payload(f.name, **f.fields).hex() == vec["decoded"]["payload"]
    # every frame decodes with plain cantools too (the DBC is the CAN contract for other tools)
    db = pcan.database()
    for cid, hx in vec["frames"]:
        db.decode_message(cid, bytes.fromhex(hx))


@pytest.mark.parametrize("vec", V["can_malformed"], ids=lambda v: v["desc"])
def test_can_malformed_vector(vec):
    asm = pcan.FrameAssembler()
    got = []
    for cid, hx in vec["frames"]:
        r = asm.feed(pcan.can.Message(arbitration_id=cid, data=bytes.fromhex(hx), is_extended_id=False))
        got.append(0 if not r else (1 if isinstance(r[0], serial.Frame) else -r[0].code))
    assert got == vec["expect"]


@pytest.mark.parametrize("vec", V["calib"], ids=lambda v: v["desc"])
def test_calib_vector(vec):
    blob = bytes.fromhex(vec["blob"])
    if vec["expect"] == 0:
        b = calib_blob.unpack(blob)
        assert calib_blob.pack(b) == blob
        assert calib_blob.validate(b) is None
        assert b["calib_id"] == calib_blob.content_id(blob)
    else:
        with pytest.raises(calib_blob.CalibBlobError) as ei:
            calib_blob.unpack(blob)
        assert ei.value.code == vec["expect"]
        assert ei.value.field                     # says which field failed


@pytest.mark.parametrize("vec", V["stream_config_bounds"], ids=lambda v: v["desc"])
def test_stream_config_bounds_vector(vec):
    """The Python bounds check names the field the C proto_check_stream_config returns for the same payload."""
    from protocols import bounds
    fields = serial.unpack_payload(spec.message("stream_config"), bytes.fromhex(vec["payload"]))
    bad = bounds.violation("stream_config", fields)
    names = [f.name for f in spec.message("stream_config").fields]
    assert (0 if bad is None else 1 + names.index(bad[0])) == vec["expect"]
    if vec["expect"]:
        with pytest.raises(bounds.BoundsError, match=vec["field"]):
            bounds.check("stream_config", fields)


def test_param_cases():
    cases = golden.param_cases()
    assert len(cases) >= 3 * len(params.BY_ID)
    for c in cases:
        got = params.check(c["id"], params.from_bits(c["id"], c["bits"])) if c["id"] in params.BY_ID \
            else spec.ERRORS["bad_param_id"]
        assert got == c["expect"], c


def test_crc_and_cobs_vectors():
    import zlib
    for c in V["crc"]:
        d = bytes.fromhex(c["data"])
        assert serial.crc16(d) == c["crc16"] and zlib.crc32(d) == c["crc32"]
    assert serial.crc16(b"123456789") == 0x29B1          # CRC-16/CCITT-FALSE check value
    for c in V["cobs"]:
        assert cobs.encode(bytes.fromhex(c["data"])).hex() == c["encoded"]
