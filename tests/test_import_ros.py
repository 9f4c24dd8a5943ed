"""ROS imports (bench.importers.ros): bags written here with rosbags' own writers (ROS 2 and ROS 1) and topic CSVs
in the tools' formats (rostopic echo -p, ros2 topic echo --csv), from synthetic walks, against the native recording.

"Same nav result": a float SI source is stored at 1e-6 SI per count, so the import equals the native recording's
samples quantised that way - the pipeline on both gives identical positions - and the native int16 recording
within what that quantisation (<= 5e-7 m/s^2, rad/s) can move a short walk.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench import recording as R
from bench.importers import ros
from bench.navigation import run_recording
from bench.synth import walk

REPO = Path(__file__).resolve().parents[1]
T0_NS = 1_700_000_000_000_000_000   # unix time of the first sample (kept: meta timing.t0_us)
KW = dict(path="straight", length_m=8, rate_hz=250, mag_rate_hz=50, seed=1)   # ~14 s


@pytest.fixture(scope="module")
def array_walk():
    return walk(mode="array", **KW)


@pytest.fixture(scope="module")
def single_walk():
    return walk(mode="single", **KW)


def quantised(rec: R.Recording) -> R.Recording:
    """The native recording as a float-SI source stores it: int32 counts at the IMPORT scales, sensor-axis mag."""
    si = rec.si()
    meta = copy.deepcopy(rec.meta)
    meta["count_dtype"] = "int32"
    for s in meta["sensors"]:
        s.update(accel_counts_per_mps2=R.IMPORT_ACCEL_COUNTS_PER_MPS2, gyro_counts_per_radps=R.IMPORT_GYRO_COUNTS_PER_RADPS,
                 mag_counts_per_uT=R.IMPORT_MAG_COUNTS_PER_UT, mag_axes="sensor")
    return R.Recording(rec.t_us.copy(), rec.seq.copy(), np.rint(si.accel * 1e6).astype(np.int32),
                       np.rint(si.gyro * 1e6).astype(np.int32), rec.status.copy(), meta, rec.mag_t_us.copy(),
                       np.rint(si.mag * 1e3).astype(np.int32), rec.mag_status.copy(), None)


# ----------------------------------------------------------------------------------------------------- writers

def _types(version: int):
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_HUMBLE if version == 2 else Stores.ROS1_NOETIC)
    return ts, ts.types


def imu_msg(T, version, stamp_ns, frame, a, g, seq=0):
    hdr_kw = dict(stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=frame)
    if version == 1:
        hdr_kw["seq"] = seq
    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    ocov = np.zeros(9)
    ocov[0] = -1.0
    return T["sensor_msgs/msg/Imu"](
        header=T["std_msgs/msg/Header"](**hdr_kw), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=ocov, angular_velocity=V3(x=g[0], y=g[1], z=g[2]),
        angular_velocity_covariance=np.full(9, 1e-6), linear_acceleration=V3(x=a[0], y=a[1], z=a[2]),
        linear_acceleration_covariance=np.full(9, 1e-4))


def mag_msg(T, version, stamp_ns, frame, m_tesla, seq=0):
    hdr_kw = dict(stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=frame)
    if version == 1:
        hdr_kw["seq"] = seq
    V3 = T["geometry_msgs/msg/Vector3"]
    return T["sensor_msgs/msg/MagneticField"](header=T["std_msgs/msg/Header"](**hdr_kw),
                                              magnetic_field=V3(x=m_tesla[0], y=m_tesla[1], z=m_tesla[2]),
                                              magnetic_field_covariance=np.zeros(9))


def write_bag(rec, path, version=2, skip=None, extra_topic=False):
    """Each sensor s on /imu{s} (+ /mag{s}); receive time 1 ms after the stamp. skip: {sensor: sample indices}."""
    ts, T = _types(version)
    si = rec.si()
    if version == 2:
        from rosbags.rosbag2 import Writer
        w, ser = Writer(path, version=8), ts.serialize_cdr
    else:
        from rosbags.rosbag1 import Writer
        w, ser = Writer(path), ts.serialize_ros1
    IMU, MAG = "sensor_msgs/msg/Imu", "sensor_msgs/msg/MagneticField"
    skip = skip or {}
    with w:
        conns = [w.add_connection(f"/imu{s}", IMU, typestore=ts) for s in range(rec.n_sensors)]
        mconns = [w.add_connection(f"/mag{s}", MAG, typestore=ts) for s in range(rec.n_sensors)]
        if extra_topic:
            w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        for i in range(rec.n_samples):
            st = T0_NS + int(rec.t_us[i]) * 1000
            for s in range(rec.n_sensors):
                if i in skip.get(s, ()):
                    continue
                m = imu_msg(T, version, st, f"imu{s}_link", si.accel[i, s], si.gyro[i, s], i)
                w.write(conns[s], st + 1_000_000, ser(m, IMU))
        for j in range(len(rec.mag_t_us)):
            st = T0_NS + int(rec.mag_t_us[j]) * 1000
            for s in range(rec.n_sensors):
                w.write(mconns[s], st + 1_000_000, ser(mag_msg(T, version, st, f"imu{s}_link", si.mag[j, s] * 1e-6, j), MAG))
    return path


def _cov_names(prefix: str) -> list[str]:
    return [f"{prefix}{k}" for k in range(9)]


def write_rostopic_csv(rec, imu_path, mag_path):
    """`rostopic echo -p /imu > imu.csv` and `... /mag > mag.csv` of a one-sensor walk (ns stamps, repr floats)."""
    si = rec.si()
    head = (["%time", "field.header.seq", "field.header.stamp", "field.header.frame_id"]
            + [f"field.orientation.{a}" for a in "xyzw"] + _cov_names("field.orientation_covariance")
            + [f"field.angular_velocity.{a}" for a in "xyz"] + _cov_names("field.angular_velocity_covariance")
            + [f"field.linear_acceleration.{a}" for a in "xyz"] + _cov_names("field.linear_acceleration_covariance"))
    lines = [",".join(head)]
    for i in range(rec.n_samples):
        st = T0_NS + int(rec.t_us[i]) * 1000
        vals = ([st + 1_000_000, i, st, "imu_link", 0.0, 0.0, 0.0, 1.0] + [-1.0] + [0.0] * 8 + list(si.gyro[i, 0])
                + [0.0] * 9 + list(si.accel[i, 0]) + [0.0] * 9)
        lines.append(",".join(repr(float(v)) if isinstance(v, (float, np.floating)) else str(v) for v in vals))
    Path(imu_path).write_text("\n".join(lines) + "\n")
    head = (["%time", "field.header.seq", "field.header.stamp", "field.header.frame_id"]
            + [f"field.magnetic_field.{a}" for a in "xyz"] + _cov_names("field.magnetic_field_covariance"))
    lines = [",".join(head)]
    for j in range(len(rec.mag_t_us)):
        st = T0_NS + int(rec.mag_t_us[j]) * 1000
        vals = [st + 1_000_000, j, st, "imu_link"] + [repr(float(x * 1e-6)) for x in si.mag[j, 0]] + ["0.0"] * 9
        lines.append(",".join(str(v) for v in vals))
    Path(mag_path).write_text("\n".join(lines) + "\n")


def write_ros2_echo_csv(rec, path):
    """`ros2 topic echo --csv /imu`: no header, 40 fields per message (rosidl_runtime_py.message_to_csv)."""
    si = rec.si()
    lines = []
    for i in range(rec.n_samples):
        st = T0_NS + int(rec.t_us[i]) * 1000
        vals = ([st // 10**9, st % 10**9, "imu_link", 0.0, 0.0, 0.0, 1.0] + [0.0] * 9 + list(si.gyro[i, 0]) + [0.0] * 9
                + list(si.accel[i, 0]) + [0.0] * 9)
        lines.append(",".join(repr(float(v)) if isinstance(v, (float, np.floating)) else str(v) for v in vals))
    Path(path).write_text("\n".join(lines) + "\n")


# ------------------------------------------------------------------------------------------------------- tests

def test_ros2_bag_of_an_array_walk_gives_the_native_nav_result(array_walk, tmp_path):
    rec = array_walk
    native = R.save(rec, tmp_path / "native.rec")
    bag = write_bag(rec, tmp_path / "walk_bag", version=2, extra_topic=True)
    assert R.detect_format(bag) == "ros"
    got = R.load(bag, topics=["/imu0", "imu1", "/imu2", "/imu3"], mag_topics=["/mag0", "/mag1", "/mag2", "/mag3"],
                 geometry=str(native))
    q = quantised(rec)
    # timestamps kept (t0_us + t_us = the stamp, to the microsecond), samples = the native ones at 1e-6 SI per count
    assert got.meta["timing"]["t0_us"] == T0_NS // 1000
    assert np.array_equal(got.t_us, rec.t_us) and np.array_equal(got.mag_t_us, rec.mag_t_us)
    assert np.array_equal(got.accel, q.accel) and np.array_equal(got.gyro, q.gyro) and np.array_equal(got.mag, q.mag)
    assert got.meta["rate_hz"] == 250.0 and got.meta["mag_rate_hz"] == 50.0 and not got.status.any()
    assert got.meta["geometry"]["rotations"] == rec.meta["geometry"]["rotations"]
    assert got.meta["ros"]["frame_ids"] == ["imu0_link", "imu1_link", "imu2_link", "imu3_link"]
    assert got.meta["timing"]["receive_minus_stamp_ms"]["median"] == pytest.approx(1.0)
    assert got.meta["gaps"]["count"] == 0
    a, b, c = run_recording(q), run_recording(got), run_recording(rec)
    assert np.array_equal(a.p, b.p) and np.array_equal(a.q, b.q) and np.array_equal(a.stance, b.stance)
    assert np.linalg.norm(b.p[:, :2], axis=1).max() > 5.0          # a real walk, not two zero trajectories
    assert np.abs(b.p - c.p).max() < 1e-4                          # vs the int16 native: the 1e-6 SI quantisation


def test_ros1_bag_single_topic_auto_picked_through_the_nav_cli(single_walk, tmp_path):
    rec = single_walk
    bag = write_bag(rec, tmp_path / "walk.bag", version=1)
    assert bag.read_bytes()[:13] == b"#ROSBAG V2.0\n" and R.detect_format(bag) == "ros"
    out = tmp_path / "nav.json"
    p = subprocess.run([sys.executable, "-m", "pyranav", "nav", str(bag), "--json", str(out), "--quiet"], cwd=REPO,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    d = json.loads(out.read_text())
    ref = run_recording(quantised(rec))
    assert d["n_samples"] == rec.n_samples and d["n_sensors"] == 1
    assert np.array_equal(np.array(d["end_position_m"]), ref.p[-1])
    got = R.load(bag)
    assert got.meta["ros"]["bag"] == "ROS 1" and got.meta["ros"]["topics"] == ["/imu0"]
    assert got.meta["ros"]["mag_topics"] == ["/mag0"] and got.meta["geometry"]["mode"] == "single"
    assert got.meta["ros"]["topic_info"]["/imu0"]["orientation"].startswith("absent")


def test_rostopic_csv_pair_and_ros2_echo_csv_equal_the_bag(single_walk, tmp_path):
    rec = single_walk
    q = quantised(rec)
    write_rostopic_csv(rec, tmp_path / "imu.csv", tmp_path / "mag.csv")
    assert R.detect_format(tmp_path / "imu.csv") == "ros"
    out = tmp_path / "imu.rec"
    p = subprocess.run([sys.executable, "-m", "pyranav", "import", str(tmp_path / "imu.csv"), "--mag-file",
                        str(tmp_path / "mag.csv"), "--out", str(out)], cwd=REPO, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    got = R.load_native(out)
    assert got.meta["source"] == "ros" and got.meta["timing"]["stamp"] == "header"
    assert np.array_equal(got.t_us, rec.t_us) and got.meta["timing"]["t0_us"] == T0_NS // 1000
    assert np.array_equal(got.accel, q.accel) and np.array_equal(got.gyro, q.gyro) and np.array_equal(got.mag, q.mag)
    assert np.array_equal(run_recording(got).p, run_recording(q).p)
    write_ros2_echo_csv(rec, tmp_path / "echo.csv")
    assert R.detect_format(tmp_path / "echo.csv") == "ros"
    e = R.load(tmp_path / "echo.csv")
    assert e.mag is None and e.meta["ros"]["frame_ids"] == ["imu_link"]
    assert np.array_equal(e.accel, q.accel) and np.array_equal(e.gyro, q.gyro) and np.array_equal(e.t_us, got.t_us)


def test_fast_decoder_equals_rosbags_deserialize_and_falls_back_on_big_endian(single_walk):
    ts, T = _types(2)
    si = single_walk.si()
    msgs = [imu_msg(T, 2, T0_NS + 4_000_000 * i, "imu_link" if i % 3 else "x", si.accel[i, 0], si.gyro[i, 0])
            for i in range(60)]
    raws = [bytes(ts.serialize_cdr(m, "sensor_msgs/msg/Imu", little_endian=(i % 5 != 0))) for i, m in enumerate(msgs)]
    calls = []

    def deser(b):
        calls.append(1)
        return ts.deserialize_cdr(b, "sensor_msgs/msg/Imu")
    t, v = ros.decode_messages(raws, ros.IMU_TYPE, False, deser)
    assert len(calls) == 12                 # the big-endian ones (every 5th) went through rosbags
    assert np.array_equal(t, T0_NS + 4_000_000 * np.arange(60))
    assert np.array_equal(v, np.c_[si.accel[:60, 0], si.gyro[:60, 0]])
    ts1, T1 = _types(1)
    raws1 = [bytes(ts1.serialize_ros1(imu_msg(T1, 1, T0_NS + 1000 * i, "imu", si.accel[i, 0], si.gyro[i, 0], i),
                                      "sensor_msgs/msg/Imu")) for i in range(20)]
    t1, v1 = ros.decode_messages(raws1, ros.IMU_TYPE, True, lambda b: pytest.fail("ROS 1 needs no fallback"))
    assert np.array_equal(t1, T0_NS + 1000 * np.arange(20)) and np.array_equal(v1[:, :3], si.accel[:20, 0])


def test_topic_choice_errors_name_the_topics(array_walk, tmp_path):
    rec = array_walk.head(400)
    bag = write_bag(rec, tmp_path / "b", version=2)
    with pytest.raises(R.RecordingError, match=r"4 sensor_msgs/Imu topics \(/imu0, /imu1, /imu2, /imu3\): choose with --topic"):
        R.load(bag)
    with pytest.raises(R.RecordingError, match=r"--topic /nope.*the input has /imu0, /imu1"):
        R.load(bag, topics=["/nope"])
    with pytest.raises(R.RecordingError, match="one magnetometer topic per IMU topic"):
        R.load(bag, topics=["/imu0", "/imu1"], mag_topics=["/mag0"])
    # an array without its geometry: aligned, and the notes say so
    got = R.load(bag, topics=["/imu0", "/imu1"], mag_topics="none")
    assert got.mag is None and got.meta["geometry"]["rotations"] == [np.eye(3).tolist()] * 2
    assert "Geometry unknown" in got.meta["notes"]
    got = R.load(bag, topics=["/imu2", "/imu0"], mag_topics=["/mag2", "/mag0"], geometry="pyramid")
    assert got.meta["sensor_ids"] == ["/imu2", "/imu0"]
    assert np.array_equal(got.accel[:, 0], quantised(rec).accel[:, 2])


def test_missing_reordered_and_repeated_messages_and_gaps(array_walk, tmp_path):
    rec = array_walk.head(2000)
    # sensor 1 loses samples 100-104; every sensor loses samples 1000-1749 (a 3 s gap)
    gap = set(range(1000, 1750))
    bag = write_bag(rec, tmp_path / "b", version=2, skip={0: gap, 1: set(range(100, 105)) | gap})
    got = R.load(bag, topics=["/imu0", "/imu1"], mag_topics="none")
    assert got.n_samples == 2000 - 750
    miss = (got.status[:, 1] & R.STATUS_MISSING) != 0
    assert np.array_equal(np.flatnonzero(miss), np.arange(100, 105)) and not got.status[:, 0].any()
    assert got.meta["gaps"]["count"] == 1 and got.meta["gaps"]["gaps"][0]["missing"] == 750
    assert got.meta["gaps"]["longest_s"] == pytest.approx(751 * 0.004)
    assert "5 row(s) without a message" in got.meta["notes"]
    assert got.seq[1000] == 1750          # seq on the nominal grid: the lost samples show as a seq gap
    # a topic CSV with two rows swapped and one row repeated: sorted and de-duplicated, both said
    write_ros2_echo_csv(rec.head(300), tmp_path / "e.csv")
    lines = (tmp_path / "e.csv").read_text().splitlines()
    lines[10], lines[11] = lines[11], lines[10]
    lines.insert(50, lines[50])
    (tmp_path / "e.csv").write_text("\n".join(lines) + "\n")
    with pytest.warns(UserWarning) as w:
        got = R.load(tmp_path / "e.csv")
    assert got.n_samples == 300 and np.array_equal(got.t_us, rec.t_us[:300])
    text = " | ".join(got.meta["import_warnings"])
    assert "1 message(s) out of stamp order; sorted" in text and "1 message(s) repeat the previous stamp" in text
    assert len(w) == 2


def test_csv_cut_final_line_dropped_and_bad_lines_named(single_walk, tmp_path):
    rec = single_walk.head(200)
    write_rostopic_csv(rec, tmp_path / "imu.csv", tmp_path / "mag.csv")
    text = (tmp_path / "imu.csv").read_text()
    (tmp_path / "cut.csv").write_text(text[:-40])         # the logger stopped mid-line
    with pytest.warns(UserWarning, match="final line cut mid-write"):
        got = R.load(tmp_path / "cut.csv")
    assert got.n_samples == 199 and "line 201" in got.meta["import_warnings"][0]
    lines = text.splitlines()
    fields = lines[5].split(",")
    fields[17] = "abc"                                     # field.angular_velocity.x
    lines[5] = ",".join(fields)
    (tmp_path / "bad.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(R.RecordingError, match=r"bad.csv, line 6 column 18 \(field.angular_velocity.x\): expected a number"):
        R.load(tmp_path / "bad.csv")
    (tmp_path / "nomsg.csv").write_text("%time,field.data\n1,2\n")
    with pytest.raises(R.RecordingError, match="no sensor_msgs/Imu or MagneticField columns"):
        R.load(tmp_path / "nomsg.csv", fmt="ros")
