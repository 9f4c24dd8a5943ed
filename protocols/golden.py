"""Golden vectors (protocols/golden/vectors.json): encoded frames with their decoded values, CAN frames,
malformed inputs with the expected error codes, calibration blobs and parameter checks.

The file is built deterministically (seeded) by build() and committed; `pyranav protocol vectors --write`
rewrites it. Python tests and the C cmocka suite (via the generated firmware/tests/proto_vectors.h) check
every vector in both directions.
"""

from __future__ import annotations

from typing import Any

import json
import struct
import zlib
from collections.abc import Callable

import can
import numpy as np
import numpy.typing as npt
from cobs import cobs as _cobs

from protocols import calib_blob, can as pcan, canmap, params, serial, spec

VECTORS = spec.HERE / "golden" / "vectors.json"
_ILIM = {"u8": (0, 255), "i8": (-128, 127), "u16": (0, 65535), "i16": (-32768, 32767),
         "u32": (0, 2**32 - 1), "i32": (-2**31, 2**31 - 1)}


def jsonable(fields: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in fields.items():
        if isinstance(v, np.ndarray):
            out[k] = v.tolist()
        elif isinstance(v, (np.floating, np.integer)):
            out[k] = v.item()
        else:
            out[k] = v
    return out


def _f32(x: float) -> float:
    return float(np.float32(x))


def _random_fields(msg: spec.Message, rng: np.random.Generator, mode: str) -> dict[str, Any]:
    """mode: 'random', 'max' (type maxima), 'min' (type minima), 'zero'."""
    f: dict[str, Any] = {}
    a: npt.NDArray[Any]
    for fld in msg.fields:
        shape = fld.shape or ()
        if fld.type == "char":
            n = int(rng.integers(0, fld.count + 1)) if mode == "random" else (fld.count if mode == "max" else 0)
            f[fld.name] = "".join(chr(int(c)) for c in rng.integers(0x21, 0x7E, n))
            continue
        if fld.type == "f32":
            if mode == "zero":
                a = np.zeros(shape)
            elif mode in ("max", "min"):
                a = np.full(shape, 3.4028234e38 if mode == "max" else -1.1754944e-38)
            else:
                a = rng.normal(0, 10, shape) * 10.0 ** rng.integers(-6, 4, shape)
            a = np.asarray(a, np.float32)
            f[fld.name] = a.tolist() if shape else float(a)
            continue
        lo, hi = _ILIM[fld.type]
        if mode == "zero":
            a = np.zeros(shape, np.int64)
        elif mode == "max":
            a = np.full(shape, hi, np.int64)
        elif mode == "min":
            a = np.full(shape, lo, np.int64)
        else:
            a = rng.integers(lo, hi, shape, endpoint=True, dtype=np.int64)
        f[fld.name] = a.tolist() if shape else int(a)
    return f


def _serial_vector(name: str, seq: int, t_us: int, fields: dict[str, Any], desc: str) -> dict[str, Any]:
    frame = serial.encode(name, seq, t_us, **fields)
    dec = serial.decode_one(frame[:-1])
    assert isinstance(dec, serial.Frame), dec
    return {"desc": desc, "name": name, "type_id": spec.message(name).type_id, "seq": seq, "t_us": t_us,
            "fields": jsonable(dec.fields), "payload": serial.pack_payload(name, **fields).hex(),
            "frame": frame.hex()}


def _serial(rng: np.random.Generator) -> list[dict[str, Any]]:
    out = []
    for msg in spec.MESSAGES.values():
        out.append(_serial_vector(msg.name, int(rng.integers(0, 2**32)), int(rng.integers(0, 2**32)),
                                  _random_fields(msg, rng, "random"), "random values"))
    for mode in ("zero", "max", "min"):
        for name in ("imu_sample", "imu_compact", "nav_solution", "calib_chunk", "version"):
            seq = {"zero": 0, "max": 2**32 - 1, "min": 256}[mode]
            out.append(_serial_vector(name, seq, seq, _random_fields(spec.message(name), rng, mode),
                                      f"{mode} values"))
    # A realistic still sample (flat, +g on z) of the paper array, and its compact form.
    acc = np.array([[-1177, 0, 1665], [0, -1177, 1665], [1177, 0, 1665], [0, 1177, 1665]])
    out.append(_serial_vector("imu_sample", 1000, 1_000_000, {"accel": acc, "gyro": np.zeros((4, 3), int),
                                                                "status": [0, 0, 0x01, 0]}, "still, sensor 2 missing"))
    out.append(_serial_vector("stream_config", 0, 0, {
        "n_sensors": 4, "geometry": spec.ENUMS["geometry"]["paper"], "sample_format": 0, "sample_rate": 1000.0,
        "mag_rate": 100.0, "alpha": 0.6154797, "accel_lsb": [16384 / 9.80665 / 8] * 4,
        "gyro_lsb": [16.4 * 180 / np.pi] * 4, "mag_lsb": [1 / 0.15] * 4, "calib_id": 7}, "MPU9250 +-8 g, 2000 dps"))
    return out


def _malformed(good: list[dict[str, Any]]) -> list[dict[str, Any]]:
    E = spec.ERRORS
    f0 = bytes.fromhex(good[0]["frame"])           # a valid imu_sample frame
    ok0 = {"ok": good[0]["type_id"], "seq": good[0]["seq"]}
    ping = serial.encode("ping", 5, 6)
    okp = {"ok": spec.MESSAGES["ping"].type_id, "seq": 5}
    def raw_frame(body: bytes) -> bytes:      # COBS-frame an arbitrary body (no CRC fixing)
        stuffed: bytes = _cobs.encode(body)
        return stuffed + b"\0"

    def with_crc(body: bytes) -> bytes:
        return raw_frame(body + struct.pack("<H", serial.crc16(body)))

    flip = bytearray(f0)
    flip[10] ^= 0x01 if flip[10] not in (0x00, 0x01) else 0x02   # corrupt a payload byte, keep COBS valid
    hdr_ping = spec.HEADER.pack(spec.MESSAGES["ping"].type_id, 1, 2)
    # (description, byte stream, expected outcomes; None: the decoder's, for the randomised streams)
    cases: list[tuple[str, bytes, list[dict[str, Any]] | None]] = [
        ("bad CRC (one payload bit flipped)", bytes(flip), [{"error": E["bad_crc"]}]),
        ("truncated: 5 bytes between delimiters", raw_frame(b"\x01\x02\x03\x04\x05"), [{"error": E["truncated"]}]),
        ("frame cut after 20 bytes (its COBS block runs past the cut), then a good frame",
         f0[:20] + b"\0" + ping, [{"error": E["cobs"]}, okp]),
        ("valid COBS, 10 decoded bytes: shorter than header + CRC", raw_frame(bytes(range(1, 11))),
         [{"error": E["truncated"]}]),
        ("unknown type 0xEE with valid CRC", with_crc(spec.HEADER.pack(0xEE, 1, 2) + b"\x11\x22"),
         [{"error": E["unknown_type"]}]),
        ("wrong length: ping with 3 payload bytes", with_crc(hdr_ping + b"\x01\x02\x03"),
         [{"error": E["bad_length"]}]),
        ("wrong length: imu_sample one byte short", with_crc(
            spec.HEADER.pack(1, 1, 2) + bytes(range(1, spec.MESSAGES["imu_sample"].payload_len))),
         [{"error": E["bad_length"]}]),
        ("oversize: 400 non-zero garbage bytes then a good frame", bytes([0x55]) * 400 + b"\0" + ping,
         [{"error": E["oversize"]}, okp]),
        ("oversize by one byte", bytes([0x07]) * (spec.MAX_ENCODED_FRAME + 1) + b"\0",
         [{"error": E["oversize"]}]),
        ("COBS error: code byte points past the end", b"\x09\x01\x02\x03\0", [{"error": E["cobs"]}]),
        ("garbage between delimiters, then two good frames", b"\xff\xfe\x13\x37\x00\x00" + f0 + ping,
         [{"error": E["cobs"]}, ok0, okp]),
        ("stream starting mid-frame (no sync yet)", f0[25:] + ping, [{"error": E["cobs"]}, okp]),
        ("empty frames between delimiters are ignored", b"\0\0\0" + ping + b"\0\0", [okp]),
        ("two good frames back to back", f0 + ping, [ok0, okp]),
    ]
    # Randomised streams (seeded): good frames mixed with garbage runs, bit flips, truncations, dropped
    # delimiters and long runs. The expected outcomes are the Python decoder's; C must produce the same list.
    rng = np.random.default_rng(99)
    goods = [bytes.fromhex(g["frame"]) for g in good]
    for k in range(3):
        st = bytearray()
        for _ in range(60):
            fr = bytearray(goods[int(rng.integers(len(goods)))])
            r = rng.random()
            if r < 0.15:
                fr[int(rng.integers(len(fr) - 1))] ^= 1 << int(rng.integers(8))        # bit flip
            elif r < 0.25:
                fr = fr[:int(rng.integers(1, len(fr)))] + b"\0"                       # truncated
            elif r < 0.32:
                fr = fr[:-1]                                                          # delimiter lost
            elif r < 0.42:
                fr = bytearray(rng.integers(0, 256, int(rng.integers(1, 400)), dtype=np.uint8)) + fr   # garbage
            st += fr
        cases.append((f"random mix {k}: frames, flips, cuts, lost delimiters, garbage", bytes(st), None))
    out = []
    for desc, stream, expect in cases:
        got = [({"ok": x.type_id, "seq": x.seq} if isinstance(x, serial.Frame) else {"error": x.code})
               for x in serial.Decoder().feed(stream)]
        if expect is None:
            expect = got
        if got != expect:
            raise AssertionError(f"malformed vector {desc!r}: decoder gives {got}, vector says {expect}")
        out.append({"desc": desc, "stream": stream.hex(), "expect": expect})
    return out


def _can_vector(name: str, seq: int, t_us: int, fields: dict[str, Any], desc: str) -> dict[str, Any]:
    payload = serial.pack_payload(name, **fields)
    frames = pcan.encode(name, seq, t_us, **fields)
    asm = pcan.FrameAssembler()
    res = [r for fr in frames for r in asm.feed(fr)]
    assert len(res) == 1 and isinstance(res[0], serial.Frame), res
    d = res[0]
    dec_payload = serial.pack_payload(name, **d.fields)
    return {"desc": desc, "name": name, "type_id": spec.message(name).type_id, "seq": seq, "t_us": t_us,
            "payload": payload.hex(), "frames": [[f.arbitration_id, bytes(f.data).hex()] for f in frames],
            "decoded": {"seq": d.seq, "t_us": d.t_us, "payload": dec_payload.hex(), "fields": jsonable(d.fields)}}


def _can(rng: np.random.Generator) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    out = []
    acc = rng.integers(-32768, 32767, (4, 3), endpoint=True)
    gyr = rng.integers(-32768, 32767, (4, 3), endpoint=True)
    out.append(_can_vector("imu_sample", 0x12345678, 987654, {"accel": acc, "gyro": gyr, "status": [0, 2, 4, 0x18]},
                           "all four sensors"))
    acc[1] = 0
    gyr[1] = 0
    out.append(_can_vector("imu_sample", 513, 1000, {"accel": acc, "gyro": gyr, "status": [0, 1, 0, 0]},
                           "sensor 1 missing: its frames are not sent"))
    out.append(_can_vector("mag_sample", 77, 770000, {"mag": rng.integers(-4000, 4000, (4, 3)),
                                                      "status": [0, 0, 0x20, 0]}, "mag sample"))
    nav = {"sample_seq": 4242, "pos": [12.3456, -1234.5678, 0.0012], "vel": [1.25, -0.5, 0.03125],
           "quat": [0.9238795, 0.0, 0.0, 0.3826834], "cov": [1e-4, 2e-4, 4.0, 1e-5, 1e-5, 3.0, 1e-6, 1e-6, 1e-2],
           "parity": 2.75, "stance_bitmap": 0x0000FF0F, "stance_count": 10, "stance": 1, "fault_mask": 0x04}
    out.append(_can_vector("nav_solution", 99, 4_242_000, nav, "nav solution (quantised over CAN)"))
    sat = dict(nav, pos=[1e6, -1e6, -0.00048828125], vel=[100.0, -100.0, float("nan")], cov=[1e9] * 9,
               parity=-5.0, sample_seq=2**32 - 1)
    out.append(_can_vector("nav_solution", 0, 2**32 - 1, sat, "saturation, NaN -> 0, half-LSB rounds away"))
    for name in sorted({spec.message(t).name for tun in canmap.TUNNELS for t in tun.types}):
        msg = spec.message(name)
        out.append(_can_vector(name, int(rng.integers(0, 256)), 0, _random_fields(msg, rng, "random"), "tunnel"))
    E = spec.ERRORS
    good = [tuple(x) for x in out[0]["frames"]]
    nav_frames = [tuple(x) for x in out[3]["frames"]]
    # (description, (id, data hex) frames, expected per-frame outcomes; None: the assembler's)
    cases: list[tuple[str, list[tuple[Any, ...]], list[int] | None]] = [
        ("unknown CAN id", [(0x7FF, "0102")], [-E["can_unknown_id"]]),
        ("IMU accel frame with dlc 4", [(0x100, "01020304")], [-E["can_bad_dlc"]]),
        ("tunnel with unknown type", [(0x010, "ee00000000000000")], [-E["unknown_type"]]),
        ("tunnel reply type on the command id", [(0x010, "2000000000000000")], [-E["unknown_type"]]),
        ("tunnel set_param with dlc 5", [(0x010, "1601020304")], [-E["can_bad_dlc"]]),
        ("nav commit without its data frames", [nav_frames[-1]], [-E["can_incomplete"]]),
        ("nav missing NAV_VEL", [f for f in nav_frames if f[0] != 0x202],
         [0] * (len(nav_frames) - 2) + [-E["can_incomplete"]]),
        ("IMU frames of an older sample abandoned by a newer seq8", [good[0], (0x100, "00" * 6 + "ff00")] + good[1:],
         [0, -E["can_incomplete"], -E["can_incomplete"]] + [0] * (len(good) - 3) + [1]),
        ("IMU sync alone: every sensor missing", [good[-1]], [1]),
    ]
    # Randomised CAN traffic (seeded): frames of several messages, some dropped, some duplicated, some
    # corrupted dlc, random ids; expected outcomes are the Python assembler's, C must match.
    rng = np.random.default_rng(5150)
    pool = [tuple(x) for c in out for x in c["frames"]]
    frs: list[tuple[Any, ...]] = []
    for c in out[:5] * 6:
        for cid, hx in c["frames"]:
            r = rng.random()
            if r < 0.1:
                continue                                                      # dropped
            if r < 0.15:
                frs.append((cid, hx[:2 * int(rng.integers(0, 8))]))         # short dlc
            elif r < 0.2:
                frs.append((int(rng.integers(0, 0x800)), hx))              # random id
            elif r < 0.25:
                frs.append(pool[int(rng.integers(len(pool)))])              # stray frame of another message
            frs.append((cid, hx))
    cases.append(("random CAN traffic: drops, short dlc, random ids, strays", frs, None))
    mal = []
    for desc, frs, expect in cases:
        asm = pcan.FrameAssembler()
        got = []
        for cid, data in frs:
            fed = asm.feed(can.Message(arbitration_id=cid, data=bytes.fromhex(data), is_extended_id=False))
            got.append(0 if not fed else (1 if isinstance(fed[0], serial.Frame) else -fed[0].code))
        if expect is None:
            expect = got
        if got != expect:
            raise AssertionError(f"CAN malformed vector {desc!r}: assembler gives {got}, vector says {expect}")
        mal.append({"desc": desc, "frames": [[c, d] for c, d in frs], "expect": expect})
    return out, mal


def _calib(rng: np.random.Generator) -> list[dict[str, Any]]:
    E = spec.ERRORS
    base = calib_blob.identity(n_sensors=4, unit_id=0xA5A5_0001)
    for i, s in enumerate(base["sensors"]):
        s["accel_bias"] = np.float32(rng.normal(0, 0.05, 3))
        s["accel_matrix"] = np.float32(np.eye(3).reshape(-1) + rng.normal(0, 0.01, 9))
        s["gyro_bias"] = np.float32(rng.normal(0, 0.01, 3))
        s["lever_arm"] = np.float32(rng.normal(0, 0.01, 3))
        ang = np.pi / 4 + i * np.pi / 2
        s["q_sb"] = np.asarray([np.cos(ang / 2), 0, 0, np.sin(ang / 2)], np.float32)
    good = calib_blob.pack(base)
    cases = [("valid 4-sensor blob", good, 0)]
    three = calib_blob.identity(n_sensors=3)
    three["sensors"][3]["q_sb"] = [0, 0, 0, 0]            # unused record: not checked
    three["sensors"][3]["gyro_matrix"] = np.zeros(9)      # nor its conditioning
    cases.append(("valid 3-sensor blob, unused record zero", calib_blob.pack(three), 0))

    def mutate(fn: Callable[[dict[str, Any]], object], desc: str, code: int, reid: bool = False) -> None:
        b = calib_blob.unpack(good)
        fn(b)
        if reid:                                         # a consistent calib_id: only the value check can fail
            b["calib_id"] = None
        cases.append((desc, calib_blob.pack(b), code))

    def setm(sensor: int, name: str, m: npt.ArrayLike) -> Callable[[dict[str, Any]], None]:
        return lambda b: b["sensors"][sensor].__setitem__(name, np.float32(np.asarray(m, float).reshape(-1)))

    mutate(lambda b: b.__setitem__("magic", 0x12345678), "bad magic", E["calib_bad_magic"])
    mutate(lambda b: b.__setitem__("schema_version", 99), "bad schema version", E["calib_bad_version"])
    mutate(lambda b: b.__setitem__("n_sensors", 0), "n_sensors 0", E["calib_bad_size"])
    mutate(lambda b: b.__setitem__("n_sensors", 5), "n_sensors 5", E["calib_bad_size"])
    mutate(lambda b: b["sensors"][1]["accel_bias"].__setitem__(0, np.nan), "NaN bias", E["calib_bad_value"])
    mutate(lambda b: b["sensors"][2]["gyro_bias"].__setitem__(2, 1.5), "gyro bias out of range",
           E["calib_bad_value"])
    mutate(lambda b: b["sensors"][3]["q_sb"].__setitem__(0, 0.99), "quaternion not unit", E["calib_bad_value"])
    mutate(lambda b: b["sensors"][0]["noise"].__setitem__(1, -0.1), "negative noise sigma", E["calib_bad_value"])
    mutate(setm(1, "gyro_matrix", np.zeros((3, 3))), "all-zero gyro matrix", E["calib_singular"], True)
    mutate(setm(2, "accel_matrix", [[1, 0, 0], [0, 1, 0], [1, 1, 0]]), "singular accel matrix (rank 2)",
           E["calib_singular"], True)
    mutate(setm(3, "mag_soft_iron", np.diag([1.0, 1.0, 0.03])), "near-singular soft iron (kF 47)",
           E["calib_singular"], True)
    mutate(setm(0, "mag_soft_iron", np.diag([0.1, 0.1, 1.9])), "strongly distorted soft iron, kF 26.9 < 30",
           0, True)
    mutate(lambda b: b["sensors"][2]["accel_bias"].__setitem__(1, 0.2), "content changed, calib_id kept",
           E["calib_bad_id"])
    mutate(lambda b: b.__setitem__("calib_id", b["calib_id"] ^ 1), "calib_id changed", E["calib_bad_id"])
    bad_crc = bytearray(good)
    bad_crc[100] ^= 0x40
    cases.append(("bit flip (CRC-32 wrong)", bytes(bad_crc), E["calib_bad_crc"]))
    cases.append(("one byte short", good[:-1], E["calib_bad_size"]))
    out = []
    for desc, blob, code in cases:
        try:
            calib_blob.unpack(blob)
            got = 0
        except calib_blob.CalibBlobError as exc:
            got = exc.code
        if got != code:
            raise AssertionError(f"calib vector {desc!r}: unpack gives {got}, vector says {code}")
        out.append({"desc": desc, "blob": blob.hex(), "expect": code})
    return out


def param_cases() -> list[dict[str, Any]]:
    """set_param cases derived from params.yaml (not stored in vectors.json, so editing params does not touch
    the golden file): default/min/max accepted, just above max / NaN / unknown id rejected."""
    out: list[dict[str, Any]] = []
    for p in params.BY_ID.values():
        for v, label in ((p.default, "default"), (p.min, "min"), (p.max, "max")):
            out.append({"id": p.id, "name": p.name, "bits": params.to_bits(p.id, v), "expect": 0, "desc": label})
        if p.type == "u32":
            if p.max < 0xFFFFFFFF:
                out.append({"id": p.id, "name": p.name, "bits": int(p.max) + 1,
                            "expect": spec.ERRORS["param_out_of_bounds"], "desc": "max + 1"})
        else:
            above = np.nextafter(np.float32(p.max), np.float32(np.inf))
            out.append({"id": p.id, "name": p.name, "bits": params.to_bits(p.id, float(above)),
                        "expect": spec.ERRORS["param_out_of_bounds"], "desc": "next float above max"})
            out.append({"id": p.id, "name": p.name, "bits": 0x7FC00000,
                        "expect": spec.ERRORS["param_out_of_bounds"], "desc": "NaN"})
    out.append({"id": 0xFFFF, "name": "", "bits": 0, "expect": spec.ERRORS["bad_param_id"], "desc": "unknown id"})
    for case in out:
        got = params.check(case["id"], params.from_bits(case["id"], case["bits"])) if case["id"] in params.BY_ID \
            else spec.ERRORS["bad_param_id"]
        if got != case["expect"]:
            raise AssertionError(f"param vector {case}: check gives {got}")
    return out


def build() -> dict[str, Any]:
    rng = np.random.default_rng(20261212)
    good = _serial(rng)
    can_ok, can_bad = _can(rng)
    crc = [{"data": d.hex(), "crc16": serial.crc16(d), "crc32": zlib.crc32(d)}
           for d in (b"123456789", b"", b"\x00" * 7, bytes(range(256)))]
    cobs = [{"data": d.hex(), "encoded": _cobs.encode(d).hex()}
            for d in (b"", b"\x00", b"\x00\x00", b"\x11\x22\x00\x33", b"\x01" * 254, b"\x01" * 255,
                      bytes(range(1, 256)), b"\x00" + b"\x01" * 253 + b"\x00")]
    return {"protocol_version": spec.PROTOCOL_VERSION, "serial": good, "serial_malformed": _malformed(good),
            "can": can_ok, "can_malformed": can_bad, "calib": _calib(rng), "crc": crc,
            "cobs": cobs, "stream_config_bounds": _stream_config_bounds()}


def stream_config_ok() -> dict[str, Any]:
    """A stream_config inside every bound: four MPU9250s (+-16 g, +-2000 deg/s, AK8963) at 1 kHz."""
    return {"n_sensors": 4, "geometry": spec.ENUMS["geometry"]["triad"], "sample_format": 0, "reserved": 0,
            "sample_rate": 1000.0, "mag_rate": 100.0, "alpha": 0.6154797, "accel_lsb": [2048 / 9.80665] * 4,
            "gyro_lsb": [939.65] * 4, "mag_lsb": [1 / 0.15] * 4, "calib_id": 0, "sensor_pos": [0, 1, 2, 3]}


def _stream_config_bounds() -> list[dict[str, Any]]:
    """stream_config payloads with the field the bounds check must name (0 = inside every bound): the C
    proto_check_stream_config and protocols.bounds.violation must give the same answer."""
    from protocols import bounds
    nan = float("nan")
    cases: list[tuple[str, dict[str, Any]]] = [("inside every bound", {}), ("single IMU, other sensors' scales zero (unchecked)",
                                          {"n_sensors": 1, "accel_lsb": [208.8, 0, 0, 0], "gyro_lsb": [939.7, 0, 0, 0],
                                           "mag_lsb": [0] * 4, "mag_rate": 0.0, "alpha": 0.0,
                                           "sensor_pos": [2, 0, 0, 0]}),
             ("n_sensors 0", {"n_sensors": 0}), ("n_sensors 5", {"n_sensors": 5}), ("geometry 2", {"geometry": 2}),
             ("sample format 9", {"sample_format": 9}), ("sample rate 1e5 Hz > max 2000", {"sample_rate": 1e5}),
             ("sample rate 2000 Hz (max)", {"sample_rate": 2000.0}),
             ("sample rate next float above max", {"sample_rate": float(np.nextafter(np.float32(2000),
                                                                                     np.float32(3000)))}),
             ("sample rate 0", {"sample_rate": 0.0}), ("NaN mag rate", {"mag_rate": nan}),
             ("mag rate 1e-3 Hz (not 0)", {"mag_rate": 1e-3}), ("alpha 1.6 rad", {"alpha": 1.6}),
             ("accel LSB 1e-30", {"accel_lsb": [208.8, 1e-30, 208.8, 208.8]}),
             ("gyro LSB inf", {"gyro_lsb": [939.7, 939.7, 939.7, float("inf")]}),
             ("negative mag LSB", {"mag_lsb": [6.67, 6.67, -6.67, 6.67]}),
             ("sensor position 4", {"sensor_pos": [0, 1, 4, 3]})]
    out = []
    for desc, change in cases:
        fields = dict(stream_config_ok(), **change)
        bad = bounds.violation("stream_config", fields)
        idx = 0 if bad is None else 1 + [f.name for f in spec.message("stream_config").fields].index(bad[0])
        out.append({"desc": desc, "payload": serial.pack_payload("stream_config", **fields).hex(), "expect": idx,
                    "field": None if bad is None else bad[0]})
    return out


def dumps(vectors: dict[str, Any]) -> str:
    return json.dumps(vectors, indent=1, allow_nan=True) + "\n"


def load() -> dict[str, Any]:
    with open(VECTORS) as fh:
        vectors: dict[str, Any] = json.load(fh)
    return vectors


def write() -> bool:
    text = dumps(build())
    if VECTORS.exists() and VECTORS.read_text() == text:
        return False
    from common.files import atomic_write
    atomic_write(VECTORS, text)
    return True
