"""Exports: trajectories (bench.exporters.trajectory; `nav --trajectory`, `hil replay --trajectory`) and calibrations
(calibration.export; `calibrate export`). Each file is read back the way its own tools read it: TUM as whitespace
columns, GeoJSON with json, GPX/KML with xml.etree, tables with pandas, Kalibr YAML with a YAML parser, imu_tk files
as its loader does (21 whitespace-separated numbers), the C header through gcc -Wall -Wextra -Werror."""

from __future__ import annotations

import copy
import io
import json
import math
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from bench import recording as R
from bench.exporters import trajectory as T
from bench.navigation import run_recording
from bench.synth import walk
from pyranav.cli import main

REPO = Path(__file__).resolve().parents[1]
WGS84_A, WGS84_F = 6378137.0, 1 / 298.257223563
ORIGIN = T.Origin(59.3293, 18.0686, 20.0)


@pytest.fixture(scope="module")
def nav_walk(tmp_path_factory):
    rec = walk(path="straight", length_m=8, rate_hz=250, mag_rate_hz=50, seed=6, errors="residual")
    rec.meta["timing"] = {"t0_us": 1_700_000_000_000_000}       # as a ROS import keeps its first stamp
    path = R.save(rec, tmp_path_factory.mktemp("nav") / "w.rec")
    return path, rec, run_recording(rec)


def test_nav_trajectory_tum_and_tables(nav_walk, tmp_path, capsys):
    path, rec, res = nav_walk
    for suffix in (".tum", ".csv", ".parquet"):      # every sample (the default is --trajectory-rate 100)
        assert main(["nav", str(path), "--trajectory", str(tmp_path / f"t{suffix}"), "--trajectory-rate", "0",
                     "--quiet"]) == 0
    tum = np.loadtxt(tmp_path / "t.tum", comments="#")
    assert tum.shape == (rec.n_samples, 8)
    assert (tmp_path / "t.tum").read_text().splitlines()[0] == "# timestamp tx ty tz qx qy qz qw"
    assert np.all(np.diff(tum[:, 0]) > 0)
    np.testing.assert_allclose(tum[:, 0] - 1.7e9, rec.t_us * 1e-6, atol=1e-6)     # the source clock kept
    np.testing.assert_allclose(tum[:, 1:4], res.p, atol=6e-7)
    np.testing.assert_allclose(tum[:, 4:8], res.q[:, [1, 2, 3, 0]], atol=6e-10)     # scalar last
    np.testing.assert_allclose(np.linalg.norm(tum[:, 4:8], axis=1), 1.0, atol=1e-8)
    assert np.abs(res.q[:, 1:]).max() > 0.1             # the foot pitches: a scalar-first file would differ
    df = pd.read_csv(tmp_path / "t.csv")
    assert list(df.columns) == ["t_s", "px", "py", "pz", "qw", "qx", "qy", "qz", "stance"]
    np.testing.assert_array_equal(df[["px", "py", "pz"]].to_numpy(), res.p)
    np.testing.assert_array_equal(df[["qw", "qx", "qy", "qz"]].to_numpy(), res.q)
    np.testing.assert_array_equal(df["stance"].to_numpy(), res.stance)
    # .parquet without --origin is nav's streamed trajectory (bounded memory): the same columns and more, the
    # attitude in float32
    df = pd.read_parquet(tmp_path / "t.parquet")
    assert {"t_s", "px", "py", "pz", "qw", "qx", "qy", "qz", "stance", "vx", "status"} <= set(df.columns)
    np.testing.assert_array_equal(df[["px", "py", "pz"]].to_numpy(), res.p)
    np.testing.assert_allclose(df[["qw", "qx", "qy", "qz"]].to_numpy(), res.q, atol=1e-7)
    np.testing.assert_array_equal(df["stance"].to_numpy(), res.stance)
    # wrong requests stop before the pipeline runs, naming the option
    capsys.readouterr()
    assert main(["nav", str(path), "--trajectory", str(tmp_path / "t.kml")]) == 2
    assert "--origin lat,lon[,h]" in capsys.readouterr().err
    assert main(["nav", str(path), "--trajectory", str(tmp_path / "t.txt")]) == 2
    assert "unknown suffix '.txt'" in capsys.readouterr().err
    assert not (tmp_path / "t.kml").exists()


def _radii(lat_deg: float) -> tuple[float, float]:
    """WGS-84 meridian (M) and prime-vertical (N) radii of curvature: an independent check of the conversion."""
    e2 = WGS84_F * (2 - WGS84_F)
    s2 = math.sin(math.radians(lat_deg)) ** 2
    return WGS84_A * (1 - e2) / (1 - e2 * s2) ** 1.5, WGS84_A / math.sqrt(1 - e2 * s2)


def _expected(points_true_enu):
    M, N = _radii(ORIGIN.lat_deg)
    e, n, u = np.asarray(points_true_enu, float).T
    return (ORIGIN.lat_deg + np.degrees(n / M), ORIGIN.lon_deg + np.degrees(e / (N * math.cos(math.radians(ORIGIN.lat_deg)))),
            ORIGIN.h_m + u)


@pytest.mark.parametrize("heading", [0.0, 90.0, -30.0])
def test_geographic_formats_have_the_expected_coordinates(tmp_path, heading):
    p = np.array([[0, 0, 0], [0, 100, 0], [100, 0, 0], [0, 0, 10], [30, 40, -2]], float)
    t = 1_700_000_000.0 + np.arange(5) * 0.5
    q = np.tile([1.0, 0, 0, 0], (5, 1))
    h = math.radians(heading)             # the solution's y axis points at `heading`, clockwise from North
    true = np.c_[p[:, 0] * math.cos(h) + p[:, 1] * math.sin(h), -p[:, 0] * math.sin(h) + p[:, 1] * math.cos(h), p[:, 2]]
    lat, lon, hh = _expected(true)
    for suffix in (".geojson", ".gpx", ".kml", ".csv"):
        T.write(tmp_path / f"g{suffix}", t, p, q, origin=ORIGIN, heading_deg=heading)
    g = json.loads((tmp_path / "g.geojson").read_text())
    assert g["type"] == "FeatureCollection"
    line = next(f for f in g["features"] if f["geometry"]["type"] == "LineString")
    c = np.array(line["geometry"]["coordinates"])
    got = {"geojson": (c[:, 1], c[:, 0], c[:, 2])}
    gpx = ET.parse(tmp_path / "g.gpx").getroot()
    ns = {"g": "http://www.topografix.com/GPX/1/1"}
    pts = gpx.findall(".//g:trkpt", ns)
    got["gpx"] = (np.array([float(x.get("lat")) for x in pts]), np.array([float(x.get("lon")) for x in pts]),
                  np.array([float(x.find("g:ele", ns).text) for x in pts]))
    assert pts[1].find("g:time", ns).text == "2023-11-14T22:13:20.500000Z"
    kml = ET.parse(tmp_path / "g.kml").getroot()
    coords = kml.find(".//{http://www.opengis.net/kml/2.2}coordinates").text.split()
    k = np.array([[float(v) for v in s.split(",")] for s in coords])
    got["kml"] = (k[:, 1], k[:, 0], k[:, 2])
    df = pd.read_csv(tmp_path / "g.csv")
    got["csv"] = (df["lat_deg"].to_numpy(), df["lon_deg"].to_numpy(), df["h_m"].to_numpy())
    for name, (la, lo, he) in got.items():
        np.testing.assert_allclose(la, lat, atol=1e-7, err_msg=name)     # 1e-7 deg ~ 1 cm
        np.testing.assert_allclose(lo, lon, atol=1e-7, err_msg=name)
        np.testing.assert_allclose(he, hh, atol=2e-3, err_msg=name)      # earth curvature: 0.8 mm at 100 m


def test_recording_tables_load_with_pandas(nav_walk, tmp_path):
    path, rec, _ = nav_walk
    assert main(["export", str(path), "--csv", str(tmp_path / "r.csv"), "--raw", "-q"]) == 0
    df = pd.read_csv(tmp_path / "r.csv", comment="#")      # the '# key: value' lines are comments to pandas
    assert len(df) == rec.n_samples and np.array_equal(df["ax0"].to_numpy(), rec.accel[:, 0, 0])
    imu = pd.read_parquet(path / "imu.parquet")
    assert np.array_equal(imu["t_us"].to_numpy(), rec.t_us)
    tum = pd.read_csv(io.StringIO(T.tum_text(rec.t_us * 1e-6, np.zeros((rec.n_samples, 3)),
                                             np.tile([1.0, 0, 0, 0], (rec.n_samples, 1)))),
                      sep=" ", comment="#", header=None)
    assert tum.shape == (rec.n_samples, 8) and (tum[7] == 1.0).all()


def test_origin_and_times_are_checked(tmp_path):
    for bad in ("59.3", "91,0", "a,b", "1,2,3,4"):
        with pytest.raises(Exception, match="--origin"):
            T.parse_origin(bad)
    p, q = np.zeros((3, 3)), np.tile([1.0, 0, 0, 0], (3, 1))
    with pytest.raises(ValueError, match="strictly increase"):
        T.write(tmp_path / "x.tum", [0.0, 1.0, 1.0], p, q)
    T.write(tmp_path / "rel.gpx", [0.0, 1.0, 2.0], p, q, origin="1,2")
    assert b"<time>" not in (tmp_path / "rel.gpx").read_bytes()     # relative times are not dates


def test_hil_replay_writes_the_device_trajectory(tmp_path):
    from bench.boards.twin import default_binary
    assert default_binary().exists(), "twin not built: `make build` (make test does)"
    rec = walk(path="loop170", seed=5, errors="residual", rate_hz=250, mag_rate_hz=50).head(2500)   # 10 s
    path = R.save(rec, tmp_path / "w.rec")
    out = tmp_path / "dev.parquet"
    p = subprocess.run([sys.executable, "-m", "pyranav", "hil", "replay", str(path), "--board", "twin", "--json",
                        str(tmp_path / "r.json"), "--trajectory", str(out)], cwd=REPO, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    df = pd.read_parquet(out)
    assert len(df) == 250                                # one row per nav output (divider 10)
    k = np.rint(df["t_s"].to_numpy() * 1e6).astype(np.int64)
    idx = np.searchsorted(rec.t_us, k)
    assert np.array_equal(rec.t_us[idx], k)            # each row at the time of the sample it reflects
    ref = run_recording(rec.requantise())
    d = np.linalg.norm(df[["px", "py", "pz"]].to_numpy() - ref.p[idx], axis=1)
    assert d.max() < 0.05 and np.linalg.norm(ref.p[idx][-1, :2]) > 1.0


# ------------------------------------------------------------------------------------------------ calibration

KALIBR_KEYS = {"accelerometer_noise_density", "accelerometer_random_walk", "gyroscope_noise_density",
               "gyroscope_random_walk", "rostopic", "update_rate"}


@pytest.fixture(scope="module")
def cal(tmp_path_factory):
    from bench.synth.calibration import calibration_session
    from calibration import calfile
    from calibration.session import SolveOptions, solve
    res = solve(calibration_session(12, seed=41, unit_seed=42, rate_hz=100), SolveOptions())
    doc = calfile.build_document(res, software="test")
    d = tmp_path_factory.mktemp("cal")
    calfile.save(doc, d / "cal.json")
    rw = copy.deepcopy(doc)          # the short session has no random walk: give it one, in the file's units
    for s in rw["sensors"]:
        s["noise"]["accel"]["random_walk"] = [3e-4, 4e-4, 5e-4]
        s["noise"]["gyro"]["random_walk"] = [2e-5, 1e-5, 3e-5]
    calfile.save(rw, d / "rw.json")
    return d, doc


def test_kalibr_yaml_keys_and_units(cal, tmp_path, capsys):
    d, doc = cal
    assert main(["calibrate", "export", str(d / "rw.json"), "--format", "kalibr", "-o", str(tmp_path / "imu.yaml"),
                 "--sensor", "1", "--rostopic", "/imu"]) == 0
    y = yaml.safe_load((tmp_path / "imu.yaml").read_text())
    assert set(y) == KALIBR_KEYS and y["rostopic"] == "/imu" and y["update_rate"] == pytest.approx(100.0)
    # continuous-time densities: the generator's 300 ug/sqrt(Hz) and 0.01 deg/s/sqrt(Hz) one-sided densities are
    # N = n / sqrt(2) in Allan's (and Kalibr's) convention; m/s^2 and rad/s, not g or deg/s
    assert y["accelerometer_noise_density"] == pytest.approx(300e-6 * R.G0 / math.sqrt(2), rel=0.1)
    assert y["gyroscope_noise_density"] == pytest.approx(math.radians(0.01) / math.sqrt(2), rel=0.1)
    nz = doc["sensors"][1]["noise"]
    assert y["accelerometer_noise_density"] == pytest.approx(max(nz["accel"]["white_density"]), rel=1e-6)
    assert y["accelerometer_random_walk"] == pytest.approx(5e-4) and y["gyroscope_random_walk"] == pytest.approx(3e-5)
    assert main(["calibrate", "export", str(d / "rw.json"), "--format", "kalibr", "-o", str(tmp_path / "k")]) == 0
    files = sorted(p.name for p in (tmp_path / "k").iterdir())
    assert files == ["imu0.yaml", "imu1.yaml", "imu2.yaml", "imu3.yaml"]
    assert yaml.safe_load((tmp_path / "k" / "imu3.yaml").read_text())["rostopic"] == "/imu3"
    capsys.readouterr()
    assert main(["calibrate", "export", str(d / "cal.json"), "--format", "kalibr", "-o", str(tmp_path / "n.yaml"),
                 "--sensor", "0"]) == 2
    assert "sensors[0].noise.accel.random_walk: not estimated" in capsys.readouterr().err
    assert not (tmp_path / "n.yaml").exists()
    assert main(["calibrate", "export", str(d / "cal.json"), "--format", "kalibr", "-o", str(tmp_path / "n.yaml"),
                 "--sensor", "0", "--accel-random-walk", "1e-3", "--gyro-random-walk", "1e-4"]) == 0
    assert yaml.safe_load((tmp_path / "n.yaml").read_text())["gyroscope_random_walk"] == pytest.approx(1e-4)


def test_imutk_files_reproduce_the_calibration(cal, tmp_path):
    d, doc = cal
    assert main(["calibrate", "export", str(d / "cal.json"), "--format", "imutk", "-o", str(tmp_path / "tk")]) == 0
    rng = np.random.default_rng(3)
    for s, sens in enumerate(doc["sensors"]):
        for part, key in (("acc", "accel"), ("gyro", "gyro")):
            vals = np.array((tmp_path / "tk" / f"imu{s}_{part}.calib").read_text().split(), float)
            assert vals.size == 21                   # imu_tk's loader: 9 + 9 + 3 numbers
            Tm, K, b = vals[:9].reshape(3, 3), vals[9:18].reshape(3, 3), vals[18:]
            assert np.allclose(np.diag(Tm), 1.0) and np.count_nonzero(K - np.diag(np.diag(K))) == 0
            M = np.asarray(sens[key]["matrix"])
            # float64 round-off of the factorisation, relative to the matrix's (and the output vector's) size: an
            # entry or component near zero has no relative precision of its own
            np.testing.assert_allclose(Tm @ K, M, rtol=1e-13, atol=1e-13 * np.abs(M).max())
            raw = rng.normal(0, 3000, 3)
            want = M @ (raw - np.asarray(sens[key]["bias"]["value"]))
            np.testing.assert_allclose(Tm @ K @ (raw - b), want, rtol=1e-12, atol=1e-12 * np.linalg.norm(want))


def test_c_header_compiles_and_holds_the_blob(cal, tmp_path):
    from calibration.device import doc_to_blob
    from protocols import calib_blob as cb
    d, doc = cal
    h = tmp_path / "unit_cal.h"
    assert main(["calibrate", "export", str(d / "cal.json"), "--format", "c-header", "-o", str(h), "--name",
                 "unit7_cal"]) == 0
    main_c = tmp_path / "main.c"
    main_c.write_text('#include <stdio.h>\n#include "unit_cal.h"\n#include "unit_cal.h"\n'
                      "int main(void)\n{\n"
                      "    if (sizeof unit7_cal != UNIT7_CAL_LEN) { return 1; }\n"
                      '    fprintf(stderr, "%lu %lu\\n", (unsigned long)UNIT7_CAL_ID, (unsigned long)UNIT7_CAL_CRC32);\n'
                      "    return fwrite(unit7_cal, 1, UNIT7_CAL_LEN, stdout) == UNIT7_CAL_LEN ? 0 : 2;\n}\n")
    exe = tmp_path / "m"
    cc = subprocess.run(["gcc", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-o", str(exe), str(main_c)],
                        capture_output=True, text=True)
    assert cc.returncode == 0, cc.stderr
    run = subprocess.run([str(exe)], capture_output=True)
    assert run.returncode == 0
    blob = doc_to_blob(doc)
    assert run.stdout == blob and len(blob) == cb.BLOB_LEN
    cid, crc = (int(x) for x in run.stderr.split())
    assert cid == doc["calib_id"] and crc == cb.unpack(run.stdout)["crc32"]
    assert cb.unpack(run.stdout)["calib_id"] == doc["calib_id"]
