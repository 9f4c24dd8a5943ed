"""ROS ``sensor_msgs/Imu`` (+ ``sensor_msgs/MagneticField``) into recordings: from bags and from topic CSV.

Inputs (format ``ros``):
- **bags**, read with the pure-Python ``rosbags`` library: a ROS 1 ``.bag`` file, a ROS 2 bag directory
  (``metadata.yaml`` + ``.db3``/``.mcap``) or a file inside one. Topics are chosen with ``topics`` (``--topic``,
  repeatable: sensor 0, 1, ...) and ``mag_topics`` (``--mag-topic``, one per sensor, in the same order); when the bag
  holds one Imu topic it is used, and one MagneticField topic goes with a single IMU.
- **topic CSV**: ``rostopic echo -p`` (ROS 1: ``%time,field.header.seq,field.header.stamp,...,
  field.angular_velocity.x,...,field.linear_acceleration.x,...``), ``ros2 topic echo --csv`` (no header: the
  message's fields in order, 40 for Imu, 15 for MagneticField) and exports that name columns by topic and field
  path (``/imu/angular_velocity/x``, ``header.stamp.sec`` + ``header.stamp.nanosec``, ``__time``). A magnetometer
  CSV comes with ``mag_file`` (``--mag-file``).

Timestamps: the messages' header stamps (the sensor's time) unless they are all zero or ``stamp="receive"``; then
the bag's receive times (``%time`` in a CSV). They are kept to the microsecond: ``t_us`` counts from the first one
and ``meta["timing"]["t0_us"]`` is that stamp (unix microseconds for a real ROS log), so stamp = t0_us + t_us. A CSV stamp column of integers whose median step is >= 1000 is in nanoseconds, otherwise in seconds.
Messages out of stamp order are sorted and repeated stamps dropped, both reported (notes and import warnings).
Several IMU topics: the first topic's messages are the rows; another topic's message belongs to a row when its
stamp is within half a sample period of the row's, else that sensor is MISSING on the row. The magnetometer table
is built the same way from the magnetometer topics. Values are float SI (m/s^2, rad/s; MagneticField in tesla ->
uT), stored as int32 counts at the import scales (bench.recording IMPORT_*): ROS messages carry no count scale.
Non-finite readings become MISSING. The array's geometry is not in ROS messages: ``geometry`` (see
bench.importers.geometry; default ``aligned`` with a note saying so).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.importers import finish_import, warn as _warn
from bench.importers.geometry import geometry_meta
from bench.importers.text import data_rows, read_text
from bench.recording import (IMPORT_ACCEL_COUNTS_PER_MPS2, IMPORT_GYRO_COUNTS_PER_RADPS, IMPORT_MAG_COUNTS_PER_UT,
                             STATUS_MISSING, Recording, RecordingError, make_meta, sensor_meta)

IMU_TYPE = "sensor_msgs/msg/Imu"
MAG_TYPE = "sensor_msgs/msg/MagneticField"
TESLA_TO_UT = 1e6
ROS2_IMU_FIELDS = 40   # ros2 topic echo --csv: sec, nanosec, frame_id, orientation 4, 9, angular_velocity 3, 9, linear_acceleration 3, 9
ROS2_MAG_FIELDS = 15   # sec, nanosec, frame_id, magnetic_field 3, covariance 9
BAG_SUFFIXES = (".bag", ".db3", ".mcap")


@dataclass
class Stream:
    """One topic's messages: stamps (ns) and values (n, 6) accel+gyro or (n, 3) mag, SI (mag uT)."""

    topic: str
    t_ns: np.ndarray
    values: np.ndarray
    frame_id: str = ""
    stamp: str = "header"                  # "header" | "receive"
    receive_ns: np.ndarray | None = None   # receive time of each message when known (bag time, %time)
    info: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------------- detection

def is_bag(path) -> bool:
    """A ROS 1 bag file, a ROS 2 bag directory (metadata.yaml) or a storage file of one."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    if path.suffix in (".db3", ".mcap"):
        return True
    try:
        with open(path, "rb") as fh:
            return fh.read(13) == b"#ROSBAG V2.0\n"
    except OSError:
        return False


def looks_like_ros_csv(lines: list[str]) -> bool:
    """The first lines of a text file look like a ROS topic CSV (detect_format)."""
    first = next((ln for ln in lines if ln.strip()), "")
    if first.startswith("%time") or re.search(r"(angular_velocity|linear_acceleration|magnetic_field)[./_]x", first):
        return True
    return _ros2_kind(first.split(",")) is not None


def _ros2_kind(fields: list[str]) -> str | None:
    """'imu' / 'mag' when the fields are a headerless `ros2 topic echo --csv` line of that message."""
    if len(fields) not in (ROS2_IMU_FIELDS, ROS2_MAG_FIELDS) or not (_is_int(fields[0]) and _is_int(fields[1])):
        return None
    try:
        [float(x) for x in fields[3:]]
    except ValueError:
        return None
    return "imu" if len(fields) == ROS2_IMU_FIELDS else "mag"


def _is_int(s: str) -> bool:
    s = s.strip()
    return s.isdigit() or (s[:1] == "-" and s[1:].isdigit())


# ------------------------------------------------------------------------------------------------------- entry

def read_ros(path, topics=None, mag_topics=None, mag_file=None, geometry=None, stamp: str = "header",
             closed_loop: bool = False, path_length_m: float | None = None) -> Recording:
    """A recording from a ROS bag or topic CSV (module docstring). topics / mag_topics: names in sensor order
    (None: automatic; mag_topics=[]: no magnetometer)."""
    path = Path(path)
    stamp = stamp or "header"
    if stamp not in ("header", "receive"):
        raise RecordingError(path, "option stamp", f"expected 'header' or 'receive', got {stamp!r}")
    topics = _names(topics)
    mag_topics = _names(mag_topics)
    warned: list[str] = []
    notes: list[str] = []
    if is_bag(path):
        if mag_file is not None:
            raise RecordingError(path, "option mag_file", "a bag holds its magnetometer topics: use mag_topics")
        imu, mag, source_info = _read_bag(path, topics, mag_topics, stamp, notes)
        kind = "bag"
    else:
        imu, mag, source_info = _read_csv_input(path, topics, mag_topics, mag_file, stamp, warned, notes)
        kind = "csv"
    rec = _assemble(path, imu, mag, geometry, warned, notes, closed_loop, path_length_m,
                    {"kind": kind, **source_info})
    return finish_import(rec, path, warned)


def _names(v) -> list[str] | None:
    if v is None:
        return None
    if isinstance(v, str):
        v = v.split(",")
    v = [str(x).strip() for x in v if str(x).strip()]
    return [] if [x.lower() for x in v] == ["none"] else v


def _same_topic(a: str, b: str) -> bool:
    return a.strip("/") == b.strip("/")


def _pick(path, kind: str, available: list[str], wanted: list[str] | None, option: str, auto_ok: bool) -> list[str]:
    """Topics in sensor order: the wanted ones (each must exist), or the only one available."""
    if wanted is not None:
        out = []
        for w in wanted:
            hit = [a for a in available if _same_topic(a, w)]
            if not hit:
                raise RecordingError(path, f"{option} {w}", f"no {kind} topic of that name; the input has "
                                     f"{', '.join(available) if available else 'none'}")
            out.append(hit[0])
        if len(set(out)) != len(out):
            raise RecordingError(path, option, f"a topic is given twice: {out}")
        return out
    if not available or not auto_ok:
        return []
    if len(available) == 1:
        return list(available)
    raise RecordingError(path, option, f"{len(available)} {kind} topics ({', '.join(available)}): choose with "
                         f"{option} (repeat it for an array: sensor 0, 1, ...)")


# --------------------------------------------------------------------------------------------------------- bags

def _bag_root(path: Path) -> Path:
    """The path rosbags opens: a ROS 2 bag is its directory."""
    if path.is_file() and path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return path.parent
    return path


def _read_bag(path: Path, topics, mag_topics, stamp: str, notes: list[str]):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    root = _bag_root(path)
    try:
        reader = AnyReader([root], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except Exception as exc:  # rosbags raises its own error types for unreadable bags
        raise RecordingError(path, None, f"not a readable ROS bag ({type(exc).__name__}: {exc})") from None
    try:
        conns = reader.connections
        imu_avail = sorted({c.topic for c in conns if c.msgtype == IMU_TYPE})
        mag_avail = sorted({c.topic for c in conns if c.msgtype == MAG_TYPE})
        imu_t = _pick(path, "sensor_msgs/Imu", imu_avail, topics, "--topic", True)
        if not imu_t:
            have = sorted({f"{c.topic} ({c.msgtype})" for c in conns})
            raise RecordingError(path, None, f"no sensor_msgs/Imu topic; the bag has {', '.join(have) or 'no topics'}")
        mag_t = _pick(path, "sensor_msgs/MagneticField", mag_avail, mag_topics, "--mag-topic", len(imu_t) == 1)
        unused = [t for t in mag_avail if t not in mag_t]
        if unused and mag_topics is None:
            notes.append(f"MagneticField topics not used: {', '.join(unused)} (choose with --mag-topic, one per "
                         "--topic).")
        wanted = set(imu_t) | set(mag_t)
        sel = [c for c in conns if c.topic in wanted and c.msgtype in (IMU_TYPE, MAG_TYPE)]
        raws: dict[str, list] = {t: [] for t in wanted}
        recv: dict[str, list] = {t: [] for t in wanted}
        types = {c.topic: c.msgtype for c in sel}
        firsts: dict[str, object] = {}
        try:
            for conn, recv_ns, raw in reader.messages(connections=sel):
                raws[conn.topic].append(bytes(raw))
                recv[conn.topic].append(recv_ns)
                if conn.topic not in firsts:
                    firsts[conn.topic] = reader.deserialize(raw, conn.msgtype)
            ros1 = root.is_file() and root.suffix == ".bag"
            decoded = {t: decode_messages(raws[t], types[t], ros1, lambda b, ty=types[t]: reader.deserialize(b, ty))
                       for t in wanted if raws[t]}
        except RecordingError:
            raise
        except Exception as exc:
            raise RecordingError(path, None, f"cannot read the bag's messages ({type(exc).__name__}: {exc})") from None
        version = "ROS 1" if ros1 else "ROS 2"
    finally:
        reader.close()

    def stream(topic: str) -> Stream:
        if topic not in decoded:
            raise RecordingError(path, f"topic {topic}", "has no messages")
        t, vals = decoded[topic]
        first = firsts[topic]
        if types[topic] == IMU_TYPE:
            info = _imu_info(first.orientation_covariance, first.angular_velocity_covariance,
                             first.linear_acceleration_covariance)
        else:
            info = {"magnetic_field_covariance": _cov(first.magnetic_field_covariance)}
        return _stamped(path, Stream(topic, t, vals, first.header.frame_id, "header", np.array(recv[topic], np.int64),
                                     info), stamp, notes)

    return [stream(t) for t in imu_t], [stream(t) for t in mag_t], {"bag": version, "topics": imu_t,
                                                                    "mag_topics": mag_t}


# Offsets (bytes from the end of the header's frame_id) of the vectors we read; ROS 1 packs doubles without padding,
# ROS 2 CDR aligns them to 8 bytes counted from the end of the 4-byte encapsulation header.
_IMU_OFFSETS = {"linear_acceleration": 200, "angular_velocity": 104}   # after orientation 4 + covariance 9 doubles
_IMU_LEN, _MAG_LEN = 296, 96


def decode_messages(raws: list[bytes], msgtype: str, ros1: bool, deserialize) -> tuple[np.ndarray, np.ndarray]:
    """(stamps ns, values) of serialized Imu ((n, 6): accel, gyro) or MagneticField ((n, 3) uT) messages.

    Messages of one length and frame_id length (a driver's usual stream) are decoded together with numpy from their
    fixed layout; anything else (big-endian CDR, odd sizes) goes through `deserialize` (rosbags), message by message.
    Both give the same numbers (tests/test_import_ros.py)."""
    n = len(raws)
    t = np.zeros(n, np.int64)
    width = 6 if msgtype == IMU_TYPE else 3
    vals = np.zeros((n, width))
    lengths = np.fromiter((len(r) for r in raws), np.int64, n)
    slow = np.zeros(n, bool)
    for length in np.unique(lengths):
        idx = np.flatnonzero(lengths == length)
        if length < 16:
            slow[idx] = True
            continue
        buf = np.frombuffer(b"".join(raws[i] for i in idx), np.uint8).reshape(len(idx), int(length))
        L = buf[:, 12:16].copy().view("<u4").reshape(-1).astype(np.int64)
        for lv in np.unique(L):
            sub = np.flatnonzero(L == lv)
            rows = idx[sub]
            b = buf[sub]
            p = 16 + int(lv)
            if not ros1:
                p = 4 + -(-(p - 4) // 8) * 8
                if np.any(b[:, 0] != 0) or np.any(b[:, 1] != 1):   # not little-endian plain CDR
                    slow[rows] = True
                    continue
            need = _IMU_LEN if width == 6 else _MAG_LEN
            if p + need != length:
                slow[rows] = True
                continue
            sec = b[:, 4:8].copy().view("<u4" if ros1 else "<i4").reshape(-1).astype(np.int64)
            nsec = b[:, 8:12].copy().view("<u4").reshape(-1).astype(np.int64)
            t[rows] = sec * 1_000_000_000 + nsec
            if width == 6:
                o_a, o_g = p + _IMU_OFFSETS["linear_acceleration"], p + _IMU_OFFSETS["angular_velocity"]
                vals[rows, :3] = b[:, o_a:o_a + 24].copy().view("<f8")
                vals[rows, 3:] = b[:, o_g:o_g + 24].copy().view("<f8")
            else:
                vals[rows] = b[:, p:p + 24].copy().view("<f8") * TESLA_TO_UT
    for i in np.flatnonzero(slow):
        msg = deserialize(raws[i])
        t[i] = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if width == 6:
            a, w = msg.linear_acceleration, msg.angular_velocity
            vals[i] = (a.x, a.y, a.z, w.x, w.y, w.z)
        else:
            m = msg.magnetic_field
            vals[i] = (m.x * TESLA_TO_UT, m.y * TESLA_TO_UT, m.z * TESLA_TO_UT)
    return t, vals


def _cov(c) -> list[float]:
    return [float(x) for x in np.asarray(c, float).reshape(-1)]


def _imu_info(ocov, wcov, acov) -> dict:
    oc = _cov(ocov)
    return {"orientation": "absent (covariance[0] = -1)" if oc and oc[0] == -1 else "present, not used",
            "angular_velocity_covariance": _cov(wcov), "linear_acceleration_covariance": _cov(acov)}


def _stamped(path, s: Stream, stamp: str, notes: list[str]) -> Stream:
    """Use the receive times when asked, or when every header stamp is zero (a driver that does not stamp)."""
    if s.receive_ns is None:
        if stamp == "receive":
            raise RecordingError(path, f"topic {s.topic}", "stamp 'receive': this input has no receive times")
        return s
    if stamp == "receive" or not np.any(s.t_ns):
        if stamp != "receive":
            notes.append(f"{s.topic}: every header stamp is zero; the receive times are used.")
        s.t_ns, s.stamp = s.receive_ns.copy(), "receive"
    return s


# ----------------------------------------------------------------------------------------------------- topic CSV

_FIELD = re.compile(r"^(.*?)(angular_velocity|linear_acceleration|magnetic_field)[./_]([xyz])$")
_STAMP = re.compile(r"^(.*?)header[./_]stamp(?:[./_](sec|secs|nanosec|nsecs))?$")
_SEQ = re.compile(r"^(.*?)header[./_]seq$")
_FRAME = re.compile(r"^(.*?)header[./_]frame_id$")
_RECV = ("%time", "__time", "time", "timestamp", "rosbagtimestamp")


def _read_csv_input(path: Path, topics, mag_topics, mag_file, stamp: str, warned: list[str], notes: list[str]):
    groups = _read_topic_csv(path, warned, notes)
    imu_avail = [g for g in groups if "imu" in groups[g]]
    mag_groups = {g: v for g, v in groups.items() if "mag" in v}
    imu_t = _pick(path, "sensor_msgs/Imu", imu_avail, topics, "--topic", True)
    if not imu_t:
        raise RecordingError(path, "line 1", "no sensor_msgs/Imu columns (angular_velocity.x/y/z and "
                             "linear_acceleration.x/y/z); a MagneticField CSV goes with --mag-file beside the Imu CSV")
    if mag_file is not None:
        mpath = Path(mag_file)
        mag_groups = {g: v for g, v in _read_topic_csv(mpath, warned, notes).items() if "mag" in v}
        if not mag_groups:
            raise RecordingError(mpath, "line 1", "no sensor_msgs/MagneticField columns (magnetic_field.x/y/z)")
    mag_t = _pick(mag_file or path, "sensor_msgs/MagneticField", list(mag_groups), mag_topics, "--mag-topic",
                  len(imu_t) == 1)
    imu = [_stamped(path, groups[t]["imu"], stamp, notes) for t in imu_t]
    mag = [_stamped(path, mag_groups[t]["mag"], stamp, notes) for t in mag_t]
    return imu, mag, {"csv": "topic CSV", "topics": imu_t, "mag_topics": mag_t,
                      **({"mag_file": Path(mag_file).name} if mag_file is not None else {})}


def _read_topic_csv(path: Path, warned: list[str], notes: list[str]) -> dict[str, dict[str, Stream]]:
    """Per topic (column prefix; the file name for rostopic's 'field.' columns) its 'imu' and/or 'mag' stream."""
    tf = read_text(path)
    first = next((i for i, ln in enumerate(tf.lines) if ln.strip()), None)
    if first is None:
        raise RecordingError(path, "line 1", "empty file; expected a ROS topic CSV")
    head = [h.strip() for h in tf.lines[first].split(",")]
    kind = _ros2_kind(head)
    if kind is not None:
        return _read_ros2_echo(path, tf, first, kind, warned)
    cols = _csv_columns(path, head, first + 1)
    needed = sorted({j for c in cols.values() for j in c["num"].values()} | {j for c in cols.values() for j in c["raw"].values()})
    raw_cols = {j for c in cols.values() for j in c["raw"].values()}

    def parse(n: int, parts: list[str]):
        if len(parts) != len(head):
            raise RecordingError(path, f"line {n}", f"expected {len(head)} comma-separated values (as the header), "
                                 f"got {len(parts)}")
        out = {}
        for j in needed:
            p = parts[j].strip()
            if j in raw_cols:
                if p and not _isnum(p):
                    raise RecordingError(path, f"line {n} column {j + 1} ({head[j]})", f"expected a time stamp, got {p!r}")
                out[j] = p
            elif p == "" or p.lower() == "nan":
                out[j] = np.nan
            else:
                try:
                    out[j] = float(p)
                except ValueError:
                    raise RecordingError(path, f"line {n} column {j + 1} ({head[j]})", f"expected a number, got {p!r}") from None
        return out

    rows, _ = data_rows(tf, first + 1, lambda ln: ln.split(","), parse, len(head))
    warned.extend(w for w in tf.warnings if w not in warned)
    if not rows:
        raise RecordingError(path, f"line {first + 2}", "no data rows after the header")
    out: dict[str, dict[str, Stream]] = {}
    for topic, c in cols.items():
        for kind, axes in (("imu", ("ax", "ay", "az", "gx", "gy", "gz")), ("mag", ("mx", "my", "mz"))):
            if not all(a in c["num"] for a in axes):
                continue
            vals = np.array([[r[c["num"][a]] for a in axes] for r in rows], float)
            have = ~np.all(np.isnan(vals), axis=1)           # rows of another topic (exports that merge topics)
            if not have.any():
                continue
            t_ns, recv_ns, src = _csv_stamps(path, head, c, [r for r, h in zip(rows, have) if h])
            if kind == "mag":
                vals = vals * TESLA_TO_UT
            name = topic if topic else path.stem
            out.setdefault(name, {})[kind] = Stream(name, t_ns, vals[have], "", src, recv_ns,
                                                    {"columns": c["label"]})
    if not out:
        raise RecordingError(path, f"line {first + 1}", "no sensor_msgs/Imu or MagneticField columns: expected "
                             "angular_velocity.x/y/z and linear_acceleration.x/y/z (or magnetic_field.x/y/z)")
    return out


def _isnum(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _csv_columns(path: Path, head: list[str], hline: int) -> dict[str, dict]:
    """Column indices per topic prefix: 'num' value columns (ax.. gz, mx.., seq), 'raw' stamp columns (strings)."""
    cols: dict[str, dict] = {}
    recv = None
    for j, h in enumerate(head):
        name = h.lstrip("%").removeprefix("field.") if h.startswith("field.") else h
        if h in _RECV or h.lower() in _RECV:
            recv = j
            continue
        m = _FIELD.match(name)
        if m:
            prefix, fld, ax = m.groups()
            c = cols.setdefault(prefix.rstrip("./_"), {"num": {}, "raw": {}, "label": []})
            key = {"angular_velocity": "g", "linear_acceleration": "a", "magnetic_field": "m"}[fld] + ax
            c["num"][key] = j
            c["label"].append(h)
            continue
        m = _STAMP.match(name)
        if m:
            prefix, part = m.groups()
            c = cols.setdefault(prefix.rstrip("./_"), {"num": {}, "raw": {}, "label": []})
            c["raw"][{"sec": "sec", "secs": "sec", "nanosec": "nsec", "nsecs": "nsec", None: "stamp"}[part]] = j
            continue
        m = _SEQ.match(name)
        if m:
            cols.setdefault(m.group(1).rstrip("./_"), {"num": {}, "raw": {}, "label": []})["num"]["seq"] = j
    for c in cols.values():
        if recv is not None:
            c["raw"]["recv"] = recv
    # rostopic's "field." prefix is the topic's own: its columns have an empty prefix
    return {k: v for k, v in cols.items() if any(a in v["num"] for a in ("ax", "mx"))}


def _stamp_ns(path, head, j: int, strs: list[str]) -> np.ndarray:
    """A stamp column: integers with a median step >= 1000 are nanoseconds, anything else seconds."""
    if any(s == "" for s in strs):
        k = next(i for i, s in enumerate(strs) if s == "")
        raise RecordingError(path, f"data row {k + 1} column {j + 1} ({head[j]})", "empty time stamp")
    if all(_is_int(s) for s in strs):
        v = np.array([int(s) for s in strs], np.int64)
        if len(v) < 2 or np.median(np.abs(np.diff(v))) >= 1000:
            return v
        return v * 1_000_000_000
    return np.rint(np.array([float(s) for s in strs]) * 1e9).astype(np.int64)


def _csv_stamps(path, head, c: dict, rows: list[dict]) -> tuple[np.ndarray, np.ndarray | None, str]:
    raw = c["raw"]
    recv = _stamp_ns(path, head, raw["recv"], [r[raw["recv"]] for r in rows]) if "recv" in raw else None
    if "sec" in raw and "nsec" in raw:
        sec = np.array([int(float(r[raw["sec"]])) for r in rows], np.int64)
        nsec = np.array([int(float(r[raw["nsec"]])) for r in rows], np.int64)
        return sec * 1_000_000_000 + nsec, recv, "header"
    if "stamp" in raw:
        return _stamp_ns(path, head, raw["stamp"], [r[raw["stamp"]] for r in rows]), recv, "header"
    if recv is not None:
        return recv, None, "receive"
    raise RecordingError(path, "line 1", "no time column: expected header.stamp (or header.stamp.sec + "
                         "header.stamp.nanosec), %time or __time")


def _read_ros2_echo(path: Path, tf, first: int, kind: str, warned: list[str]) -> dict[str, dict[str, Stream]]:
    """`ros2 topic echo --csv`: no header, the message's fields in declaration order."""
    n_fields = ROS2_IMU_FIELDS if kind == "imu" else ROS2_MAG_FIELDS
    cols = [16, 17, 18, 28, 29, 30] if kind == "imu" else [3, 4, 5]

    def parse(n: int, parts: list[str]):
        if len(parts) != n_fields:
            raise RecordingError(path, f"line {n}", f"expected {n_fields} comma-separated values (a "
                                 f"`ros2 topic echo --csv` {'Imu' if kind == 'imu' else 'MagneticField'} line), got {len(parts)}")
        for j in (0, 1):
            if not _is_int(parts[j]):
                raise RecordingError(path, f"line {n} column {j + 1} (header.stamp.{'sec' if j == 0 else 'nanosec'})",
                                     f"expected an integer, got {parts[j]!r}")
        try:
            vals = [float(parts[j]) for j in cols]
        except ValueError:
            j = next(j for j in cols if not _isnum(parts[j]))
            raise RecordingError(path, f"line {n} column {j + 1}", f"expected a number, got {parts[j]!r}") from None
        return int(parts[0]) * 1_000_000_000 + int(parts[1]), parts[2], vals

    rows, _ = data_rows(tf, first, lambda ln: ln.split(","), parse, n_fields)
    warned.extend(w for w in tf.warnings if w not in warned)
    if not rows:
        raise RecordingError(path, f"line {first + 1}", "no data rows")
    t = np.array([r[0] for r in rows], np.int64)
    vals = np.array([r[2] for r in rows], float)
    if kind == "imu":
        vals = vals[:, [3, 4, 5, 0, 1, 2]]     # file order: angular_velocity, linear_acceleration
    else:
        vals = vals * TESLA_TO_UT
    return {path.stem: {kind: Stream(path.stem, t, vals, rows[0][1], "header", None,
                                     {"columns": "ros2 topic echo --csv (no header)"})}}


# ----------------------------------------------------------------------------------------------------- assemble

def _clean(path, s: Stream, warned: list[str], notes: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Stamps in us, sorted, without repeats; values with them."""
    t = (s.t_ns + 500) // 1000
    order = np.argsort(t, kind="stable")
    back = int(np.count_nonzero(np.diff(t) < 0))
    if back:
        msg = f"{path}: topic {s.topic}: {back} message(s) out of stamp order; sorted by stamp"
        _warn(warned, msg)
    t, v = t[order], s.values[order]
    dup = np.r_[False, np.diff(t) == 0]
    if dup.any():
        _warn(warned, f"{path}: topic {s.topic}: {int(dup.sum())} message(s) repeat the previous stamp (to the "
                      "microsecond); dropped")
        t, v = t[~dup], v[~dup]
    if t.size == 0:
        raise RecordingError(path, f"topic {s.topic}", "has no messages")
    return t, v


def _match(base: np.ndarray, t: np.ndarray, tol: float) -> np.ndarray:
    """For each base time the index of t's nearest sample within tol (each used once), else -1."""
    j = np.searchsorted(t, base)
    lo = np.clip(j - 1, 0, len(t) - 1)
    hi = np.clip(j, 0, len(t) - 1)
    k = np.where(np.abs(t[lo] - base) <= np.abs(t[hi] - base), lo, hi)
    d = np.abs(t[k] - base)
    k = np.where(d <= tol, k, -1)
    # a sample nearest to two rows belongs to the nearer one
    ok = k >= 0
    if ok.any():
        kk, dd, rows = k[ok], d[ok], np.flatnonzero(ok)
        order = np.lexsort((dd, kk))
        first = np.r_[True, np.diff(kk[order]) != 0]
        keep = np.zeros(len(kk), bool)
        keep[order[first]] = True
        k[rows[~keep]] = -1
    return k


def _rate(t_us: np.ndarray) -> float:
    return 1e6 / float(np.median(np.diff(t_us))) if len(t_us) > 1 else 1.0


def _table(path, streams: list[Stream], width: int, warned, notes, what: str):
    """Rows = the first stream's stamps; every stream's values matched onto them. (t_us, values (n,S,w), missing)."""
    cleaned = [_clean(path, s, warned, notes) for s in streams]
    base = cleaned[0][0]
    n, S = len(base), len(streams)
    vals = np.zeros((n, S, width))
    missing = np.zeros((n, S), bool)
    period = 1e6 / _rate(base)
    for i, (t, v) in enumerate(cleaned):
        k = np.arange(n) if i == 0 else _match(base, t, 0.5 * period)
        if i:
            lost = len(t) - int(np.count_nonzero(k >= 0))
            miss = int(np.count_nonzero(k < 0))
            if miss or lost:
                notes.append(f"{what} {streams[i].topic}: {miss} row(s) without a message within half a period of "
                             f"{streams[0].topic}'s (MISSING), {lost} message(s) matched to no row.")
        vals[k >= 0, i] = v[k[k >= 0]]
        missing[:, i] = k < 0
    bad = ~np.all(np.isfinite(vals), axis=2)
    if np.any(bad & ~missing):
        notes.append(f"{what}: {int(np.count_nonzero(bad & ~missing))} non-finite reading(s) marked MISSING.")
    missing |= bad
    vals[missing] = 0.0
    return base, vals, missing


def _grid_seq(t_us: np.ndarray, notes: list[str]) -> np.ndarray:
    """Sample numbers on the nominal grid, so that lost samples show as seq gaps (ROS 2 has no header.seq)."""
    n = len(t_us)
    if n < 2:
        return np.arange(n, dtype=np.int64)
    grid = np.rint((t_us - t_us[0]) / np.median(np.diff(t_us))).astype(np.int64)
    if np.all(np.diff(grid) >= 1):
        lost = int(grid[-1] + 1 - n)
        if lost:
            notes.append(f"About {lost} samples missing (intervals of whole sample periods; seq has the gaps).")
        return grid
    return np.arange(n, dtype=np.int64)


def _assemble(path: Path, imu: list[Stream], mag: list[Stream], geometry, warned, notes, closed_loop, path_length_m,
              source_info: dict) -> Recording:
    S = len(imu)
    if mag and len(mag) != S:
        raise RecordingError(path, "--mag-topic", f"one magnetometer topic per IMU topic (sensor order): got "
                             f"{len(mag)} for {S}")
    t_us, v, miss = _table(path, imu, 6, warned, notes, "IMU")
    accel = np.rint(v[:, :, :3] * IMPORT_ACCEL_COUNTS_PER_MPS2)
    gyro = np.rint(v[:, :, 3:] * IMPORT_GYRO_COUNTS_PER_RADPS)
    lim = np.iinfo(np.int32).max
    if np.abs(accel).max(initial=0) > lim or np.abs(gyro).max(initial=0) > lim:
        raise RecordingError(path, "values", "accelerations or rates beyond +-2147 m/s^2 or rad/s: not SI values")
    status = np.where(miss, STATUS_MISSING, 0).astype(np.uint8)
    mag_t = np.zeros(0, np.int64)
    mag_c = mag_st = None
    if mag:
        mag_t, mv, mmiss = _table(path, mag, 3, warned, notes, "magnetometer")
        mag_c = np.rint(mv * IMPORT_MAG_COUNTS_PER_UT).astype(np.int32)
        mag_st = np.where(mmiss, STATUS_MISSING, 0).astype(np.uint8)
    # t_us counts from the first stamp (as the other importers do; float seconds of unix time would lose
    # precision); the source clock's time of t_us = 0 is meta["timing"]["t0_us"]
    t0 = int(min(t_us[0], mag_t[0])) if len(mag_t) else int(t_us[0])
    t_us, mag_t = t_us - t0, mag_t - t0
    geo, geo_note = geometry_meta(geometry, S, path, default="aligned")
    sensors = [sensor_meta(s.topic, f"ROS sensor_msgs/Imu {s.frame_id}".strip(), IMPORT_ACCEL_COUNTS_PER_MPS2,
                           IMPORT_GYRO_COUNTS_PER_RADPS, IMPORT_MAG_COUNTS_PER_UT if mag else None, None, None, None,
                           "sensor") for s in imu]
    seq = _grid_seq(t_us, notes)
    rate = _rate(t_us)
    d = np.diff(t_us)
    timing = {"stamp": imu[0].stamp, "t0_us": t0, "clock": "ROS time (unix epoch unless simulated): stamp = "
              "t0_us + t_us", "rate_hz_from": "1 / median stamp interval",
              "interval_p99_us": float(np.percentile(np.abs(d - np.median(d)), 99)) if len(d) > 1 else 0.0}
    if imu[0].receive_ns is not None and imu[0].stamp == "header":
        lat = (imu[0].receive_ns - imu[0].t_ns) * 1e-6
        timing["receive_minus_stamp_ms"] = {"median": float(np.median(lat)), "max": float(np.max(lat))}
    ros = {**source_info, "frame_ids": [s.frame_id for s in imu], "mag_frame_ids": [s.frame_id for s in mag],
           "messages": {s.topic: int(len(s.t_ns)) for s in imu + mag}, "topic_info": {s.topic: s.info for s in imu + mag}}
    meta = make_meta(source="ros", sensors=sensors, rate_hz=rate, mag_rate_hz=_rate(mag_t) if len(mag_t) > 1 else None,
                     geometry=geo, count_dtype="int32", unit_id=imu[0].topic, closed_loop=closed_loop,
                     path_length_m=path_length_m, source_file=path.name, timing=timing, ros=ros,
                     notes=" ".join([f"Imported from ROS {source_info['kind']} {path.name}, topics "
                                     f"{', '.join(s.topic for s in imu)}"
                                     + (f" + {', '.join(s.topic for s in mag)}" if mag else "") + ".",
                                     geo_note, *notes]))
    return Recording(t_us, seq, accel.astype(np.int32), gyro.astype(np.int32), status, meta,
                     mag_t, mag_c, mag_st, None)

