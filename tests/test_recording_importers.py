"""x-io CSV and plain CSV importers: the documented columns, units, timing, and errors that name line and column."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.importers.csv import write_csv
from bench.recording import G0, RecordingError, detect_format, load

NGIMU_HEADER = ("Time (s),Gyroscope X (deg/s),Gyroscope Y (deg/s),Gyroscope Z (deg/s),Accelerometer X (g),"
                "Accelerometer Y (g),Accelerometer Z (g),Magnetometer X (uT),Magnetometer Y (uT),Magnetometer Z (uT),"
                "Barometer (hPa)")


def ngimu_rows(n=10):
    rows = []
    for i in range(n):
        mag = 10.0 + (i // 2)  # NGIMU holds each magnetometer reading for two rows here
        rows.append(f"{i * 0.01:.9f},{i * 1.0},-2.0,3.5,0.01,-0.02,{1.0 + i * 1e-3},{mag},-19.0,-40.0,1027.0")
    rows.insert(3, rows[2])  # an exact duplicate row, as in the x-io Gait-Tracking files
    return NGIMU_HEADER + "\n" + "\n".join(rows) + "\n"


def test_ngimu_sensors_csv(tmp_path):
    f = tmp_path / "sensors.csv"
    f.write_text(ngimu_rows())
    assert detect_format(f) == "xio" and detect_format(tmp_path) == "xio"
    rec = load(f)
    si = rec.si()
    assert rec.n_samples == 10 and "1 rows with a repeated timestamp dropped" in rec.meta["notes"]
    assert np.array_equal(rec.t_us, np.arange(10) * 10_000)
    assert rec.meta["rate_hz"] == pytest.approx(100.0)
    assert np.allclose(si.gyro[4, 0], np.radians([4.0, -2.0, 3.5]), atol=1e-6)
    assert np.allclose(si.accel[4, 0], np.array([0.01, -0.02, 1.004]) * G0, atol=1e-6)
    # held magnetometer readings become samples only when they change: 5 distinct readings
    assert len(rec.mag_t_us) == 5 and np.allclose(si.mag[:, 0, 0], [10, 11, 12, 13, 14])
    assert load(tmp_path).n_samples == 10  # the device directory works too
    assert list(rec.seq) == list(range(10))
    # a lost sample (a double interval) shows as a gap in seq
    f.write_text("\n".join(l for i, l in enumerate(ngimu_rows().splitlines()) if i != 6) + "\n")
    gap = load(f)
    assert list(gap.seq) == [0, 1, 2, 3, 5, 6, 7, 8, 9]  # line 7 of the file held sample 4 and "About 1 samples missing" in gap.meta["notes"]


def test_ximu3_directory_with_magnetometer(tmp_path):
    (tmp_path / "Inertial.csv").write_text(
        "Timestamp (us),Gyroscope X (deg/s),Gyroscope Y (deg/s),Gyroscope Z (deg/s),Accelerometer X (g),"
        "Accelerometer Y (g),Accelerometer Z (g)\n"
        + "".join(f"{34290905 + 2500 * i},0.2,-0.03,0.07,0.0001,0.0318,1.0078\n" for i in range(8)))
    (tmp_path / "Magnetometer.csv").write_text(
        "Timestamp (us),X Axis (a.u.),Y Axis (a.u.),Z Axis (a.u.)\n"
        + "".join(f"{34282191 + 10000 * i},18.19,-23.38,-59.1\n" for i in range(2)))
    rec = load(tmp_path)
    assert rec.meta["rate_hz"] == pytest.approx(400.0)
    assert rec.t_us[0] == 34290905 - 34282191 and rec.mag_t_us[0] == 0  # one clock, the earliest sample = 0
    assert np.allclose(rec.si().mag[0, 0], [18.19, -23.38, -59.1])
    assert "a.u." in rec.meta["notes"]


@pytest.mark.parametrize("mutate, expect", [
    (lambda t: t.replace("1.003,", "1.0x3,", 1), "line 6 column 7 (Accelerometer Z (g)): expected a number"),
    (lambda t: t.replace("Accelerometer Y (g)", "Accelerometer Y (m/s)"), "unit 'm/s' not understood"),
    (lambda t: t.replace(",Gyroscope Z (deg/s)", ",Gyro Z"), "missing column 'Gyroscope Z (deg/s)'"),
    (lambda t: t.replace("0.050000000,", "0.001000000,", 1), "timestamp goes backwards"),
])
def test_xio_malformed(tmp_path, mutate, expect):
    f = tmp_path / "bad.csv"
    f.write_text(mutate(ngimu_rows()))
    with pytest.raises(RecordingError) as err:
        load(f, fmt="xio")
    assert expect in str(err.value) and "bad.csv" in str(err.value)


def test_plain_csv_si_units(tmp_path):
    f = tmp_path / "si.csv"
    f.write_text("# closed_loop: true\n# path_length_m: 12.5\n"
                 "t_s,ax_g,ay_g,az_g,gx_dps,gy_dps,gz_dps,mx_G,my_G,mz_G\n"
                 "0.000,0,0,1,0,0,90,0.1,0.2,-0.4\n"
                 "0.004,0,0,1,0,0,90,,,\n"
                 "0.008,0.5,0,1,0,0,90,0.1,0.2,-0.5\n")
    assert detect_format(f) == "csv"
    rec = load(f)
    si = rec.si()
    assert rec.meta["closed_loop"] is True and rec.meta["path_length_m"] == 12.5
    assert rec.meta["rate_hz"] == pytest.approx(250.0) and rec.meta["geometry"]["mode"] == "single"
    assert np.allclose(si.accel[2, 0], [0.5 * G0, 0, G0]) and np.allclose(si.gyro[0, 0], [0, 0, math.pi / 2])
    assert np.array_equal(rec.mag_t_us, [0, 8000]) and np.allclose(si.mag[1, 0], [10, 20, -50])


def test_plain_csv_raw_counts_two_sensors(tmp_path):
    f = tmp_path / "raw.csv"
    f.write_text("# accel_counts_per_mps2: 208.83788 417.67576\n# gyro_counts_per_radps: 939.65\n"
                 "# mag_axes: ak8963\n"
                 "t_us,seq,ax0,ay0,az0,gx0,gy0,gz0,ax1,ay1,az1,gx1,gy1,gz1,mx0,my0,mz0,mx1,my1,mz1,status1\n"
                 "1000,7,0,0,2048,10,0,0,0,0,4096,0,0,0,100,200,300,1,2,3,0\n"
                 "2000,8,0,0,2048,10,0,0,0,0,4096,0,0,0,,,,,,,1\n")
    with pytest.raises(RecordingError, match="need the scale 'mag_counts_per_uT'"):
        load(f)
    rec = load(f, mag_counts_per_uT=1 / 0.15)
    si = rec.si()
    assert rec.accel.dtype == np.int16 and rec.n_sensors == 2 and rec.meta["geometry"]["mode"] == "array"
    assert np.allclose(si.accel[0, :, 2], [2048 / 208.83788, 4096 / 417.67576])
    assert list(rec.seq) == [7, 8] and rec.status[1, 1] == 1
    assert np.allclose(si.mag[0, 0], [200 * 0.15, 100 * 0.15, -300 * 0.15])  # AK8963 -> sensor axes


@pytest.mark.parametrize("text, expect", [
    ("t_s,ax,ay,az,gx,gy\n0,1,2,3,4,5\n", "missing column 'gz0'"),
    ("t_s,ax_g,ay_g,az_g,gx_dps,gy_dps,gz_furlong\n0,0,0,1,0,0,0\n", "unknown column 'gz_furlong'"),
    ("t_s,ax_g,ay_mps2,az_g,gx_dps,gy_dps,gz_dps\n0,0,0,1,0,0,0\n", "mixed units"),
    ("t_s,ax_g,ay_g,az_g,gx_dps,gy_dps,gz_dps\n0,0,0,1,0,0,0\n1,0,zero,1,0,0,0\n",
     "line 3 column 3 (ay_g): expected a number"),
    ("t_s,ax_g,ay_g,az_g,gx_dps,gy_dps,gz_dps\n0,0,0,1,0,0,0\n0,0,0,1,0,0,0\n", "line 3 column 1 (t_s): time must"),
    ("# colour: blue\nt_s,ax_g,ay_g,az_g,gx_dps,gy_dps,gz_dps\n0,0,0,1,0,0,0\n", "line 1: unknown metadata key"),
    ("ax_g,ay_g,az_g,gx_dps,gy_dps,gz_dps\n0,0,1,0,0,0\n", "no time column"),
    # raw counts written into an SI column would wrap the int32 store: refused, not imported wrong
    ("t_s,ax_mps2,ay_mps2,az_mps2,gx_dps,gy_dps,gz_dps\n0,0,0,9.8,0,0,0\n0.01,0,0,33000,0,0,0\n",
     "line 3 column 4 (az_mps2): value 33000 is out of range"),
])
def test_plain_csv_malformed(tmp_path, text, expect):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(RecordingError) as err:
        load(f, fmt="csv")
    assert expect in str(err.value) and "bad.csv" in str(err.value)


def test_csv_export_round_trip_si(tmp_path):
    from tests.test_recording import small_recording
    rec = small_recording(s=2, with_truth=False)
    out = write_csv(rec, tmp_path / "x.csv")
    back = load(out)
    a, b = rec.si(), back.si()
    assert np.allclose(np.nan_to_num(a.accel), np.nan_to_num(b.accel), atol=1e-6)
    assert np.allclose(a.mag, b.mag, atol=1e-3) and np.array_equal(back.status, rec.status)
