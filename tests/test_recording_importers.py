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


# ------------------------------------------------------------- cut final lines, BOM, compression, gaps (issue 10)

from bench.importers.text import RecordingWarning  # noqa: E402

CSV_SI = ("t_s,ax_g,ay_g,az_g,gx_dps,gy_dps,gz_dps,mx_uT,my_uT,mz_uT\n"
          + "".join(f"{i * 0.004:.3f},0.01,-0.02,1.001,0.5,-0.25,{i * 0.125},12.5,-3.25,-45.5\n" for i in range(12)))


def _openshoe(n=12):
    from tests.test_recording import openshoe_text
    return openshoe_text(n=n)


TEXTS = {"openshoe": _openshoe, "xio": lambda: ngimu_rows(12), "csv": lambda: CSV_SI}


def _last_line_start(text: str) -> int:
    return text.rstrip("\n").rfind("\n") + 1


def _load_warned(path, fmt):
    with pytest.warns(RecordingWarning) as rec_w:
        rec = load(path, fmt=fmt)
    return rec, [str(w.message) for w in rec_w]


@pytest.mark.parametrize("fmt", sorted(TEXTS))
def test_cut_final_line_is_dropped_with_a_warning(tmp_path, fmt):
    """A logger stopped mid-write: the file ends inside its last line. That line (only that one) is dropped, with a
    warning naming file and line that is also in meta["import_warnings"]; everything before is imported as is."""
    text = TEXTS[fmt]()
    full = load(_write(tmp_path / "full.txt", text), fmt=fmt)
    start = _last_line_start(text)
    last_line_no = text[:start].count("\n") + 1
    last = text[start:].rstrip("\n")
    # cut positions in every field but the last (for CSV/x-io a number cut short inside the last column still
    # parses and cannot be told from a complete one; OpenShoe's fixed decimals show it, tested separately)
    sep = " " if fmt == "openshoe" else ","
    cuts = [k for k in range(1, len(last)) if sep in last[k:].strip()]
    assert len(cuts) > 20
    for k in cuts:
        f = _write(tmp_path / f"cut_{fmt}.txt", text[:start + k])
        rec, msgs = _load_warned(f, fmt)
        assert rec.n_samples == full.n_samples - 1, (fmt, k)
        assert np.array_equal(rec.accel, full.accel[:-1]) and np.array_equal(rec.seq, full.seq[:-1])
        assert fmt == "openshoe" or np.array_equal(rec.t_us, full.t_us[:-1])  # OpenShoe: period fitted to the rows
        assert msgs == rec.meta["import_warnings"] and len(msgs) == 1
        assert msgs[0].startswith(f"{f}: line {last_line_no}: final line cut mid-write") and "dropped" in msgs[0]
    # the complete file, with or without its final newline, keeps every row and warns about nothing
    for t in (text, text.rstrip("\n")):
        rec = load(_write(tmp_path / "whole.txt", t), fmt=fmt)
        assert rec.n_samples == full.n_samples and rec.meta["import_warnings"] == []


def test_openshoe_cut_inside_the_last_number(tmp_path):
    """OpenShoe prints every number with fixed decimals: a last line cut anywhere before the end of its last number
    is dropped, however it is cut; cut after it (trailing blank, CR LF lost) it is complete and kept."""
    text = _openshoe(12).replace("\n", " \r\n")  # the real logger's line ends
    full = load(_write(tmp_path / "full.txt", text))
    start = _last_line_start(text)
    last = text[start:].rstrip("\r\n")
    end_of_number = len(last.rstrip())
    for k in range(1, len(last) + 2):
        f = _write(tmp_path / "cut.txt", text[:start + k])
        if k < end_of_number:
            with pytest.warns(RecordingWarning, match="line 16: final line cut mid-write"):
                rec = load(f, fmt="openshoe")
            assert rec.n_samples == full.n_samples - 1, k
        else:
            rec = load(f, fmt="openshoe")
            assert rec.n_samples == full.n_samples and rec.meta["import_warnings"] == [], k


@pytest.mark.parametrize("fmt, mutate, expect", [
    # a short line in the middle is malformed, not cut: still an error naming it, nothing dropped
    ("openshoe", lambda t: _cut_line(t, 7, 30), "line 8: expected 17 whitespace-separated columns, got"),
    ("xio", lambda t: _cut_line(t, 5, 20), "line 6: expected 11 comma-separated values (as the header), got"),
    ("csv", lambda t: _cut_line(t, 4, 12), "line 5: expected 10 values (as the header), got"),
    # a final line with a bad field before its end was not cut mid-write: an error too
    ("openshoe", lambda t: t[:_last_line_start(t)] + t[_last_line_start(t):].replace("+0.15", "+0.1x5", 1),
     "line 16 column 3 (a_y): expected a number"),
    ("xio", lambda t: t[:_last_line_start(t)] + t[_last_line_start(t):].replace(",-2.0,", ",-2.x,", 1),
     "line 14 column 3 (Gyroscope Y (deg/s)): expected a number"),
    ("csv", lambda t: t[:_last_line_start(t)] + t[_last_line_start(t):].replace(",-0.02,", ",-0.0.2,", 1),
     "line 13 column 3 (ay_g): expected a number"),
    # more fields than a row has: not a cut either
    ("csv", lambda t: t.rstrip("\n") + ",7,8", "line 13: expected 10 values (as the header), got 12"),
])
def test_malformed_line_elsewhere_is_still_an_error(tmp_path, fmt, mutate, expect):
    f = _write(tmp_path / "bad.txt", mutate(TEXTS[fmt]()))
    with pytest.raises(RecordingError) as err:
        load(f, fmt=fmt)
    assert str(err.value).startswith(f"{f}, ") and expect in str(err.value)


def _cut_line(text: str, index: int, keep: int) -> str:
    lines = text.split("\n")
    lines[index] = lines[index][:keep]
    return "\n".join(lines)


def _write(path, text, prefix=b""):
    path.write_bytes(prefix + (text.encode() if isinstance(text, str) else text))
    return path


@pytest.mark.parametrize("fmt", sorted(TEXTS))
def test_bom_compression_and_a_crash_tail(tmp_path, fmt):
    """A UTF-8 BOM (spreadsheet export) is accepted; xz/gzip/bzip2 files are read directly whatever their name; NUL
    bytes after a crash are the cut tail of the file."""
    import bz2
    import gzip
    import lzma
    text = TEXTS[fmt]()
    ref = load(_write(tmp_path / "plain.txt", text))
    variants = {"bom.txt": b"\xef\xbb\xbf" + text.encode(), "w.txt.xz": lzma.compress(text.encode()),
                "w.gz": gzip.compress(text.encode()), "w.bz2": bz2.compress(b"\xef\xbb\xbf" + text.encode()),
                "named.txt": lzma.compress(text.encode())}
    for name, data in variants.items():
        f = _write(tmp_path / name, data)
        assert detect_format(f) == fmt, name
        rec = load(f)
        assert np.array_equal(rec.accel, ref.accel) and np.array_equal(rec.t_us, ref.t_us), name
        assert rec.meta["import_warnings"] == []
    f = _write(tmp_path / "crash.txt", text.encode() + b"\x00" * 512)
    rec, msgs = _load_warned(f, fmt)
    assert rec.n_samples == ref.n_samples  # the NULs follow a complete line: nothing is cut
    assert msgs == [f"{f}: 512 NUL bytes after the last line (a crash while writing?) ignored"]
    start = _last_line_start(text)
    f = _write(tmp_path / "crash2.txt", text[:start + 9].encode() + b"\x00" * 512)
    rec, msgs = _load_warned(f, fmt)
    assert rec.n_samples == ref.n_samples - 1 and "final line cut mid-write" in msgs[0]
    broken = lzma.compress(text.encode())[:-40]
    with pytest.raises(RecordingError, match="xz-compressed, but cannot be decompressed"):
        load(_write(tmp_path / "broken.txt.xz", broken), fmt=fmt)


def test_not_utf8_in_the_middle_names_the_line(tmp_path):
    lines = CSV_SI.encode().split(b"\n")
    lines[4] = lines[4].replace(b"12.5", b"12\xff5")
    data = b"\n".join(lines)
    with pytest.raises(RecordingError, match=r"x.csv, line 5: not UTF-8 text"):
        load(_write(tmp_path / "x.csv", data))
    # a multi-byte character cut at the very end is a cut final line
    data = CSV_SI.encode() + "0.048,0.01,\u00b5".encode()[:-1]
    rec, msgs = _load_warned(_write(tmp_path / "y.csv", data), "csv")
    assert rec.n_samples == 12 and "line 14: final line cut mid-write" in msgs[0]


def _head_and_rows(fmt: str, n: int) -> tuple[str, list[str]]:
    """A fixture file of format fmt as its head (up to the header line) and n data rows (no duplicate rows)."""
    if fmt == "openshoe":
        lines = _openshoe(n).splitlines()
        return "\n".join(lines[:-n]) + "\n", lines[-n:]
    if fmt == "xio":
        lines = ngimu_rows(n).splitlines()
        rows = lines[1:]
        del rows[3]  # the fixture's duplicate row
        return lines[0] + "\n", rows
    lines = ("t_s,ax_g,ay_g,az_g,gx_dps,gy_dps,gz_dps\n"
             + "".join(f"{i * 0.004:.3f},0.01,-0.02,1.001,0.5,-0.25,{i * 0.125}\n" for i in range(n))).splitlines()
    return lines[0] + "\n", lines[1:]


@pytest.mark.parametrize("fmt", sorted(TEXTS))
def test_gaps_found_on_import(tmp_path, fmt):
    """Rows missing for more than gap_max_periods (5) nominal periods are a gap in meta["gaps"]; fewer are not."""
    head, rows = _head_and_rows(fmt, 40)
    # samples 12, 13 lost (3 periods: no gap), then 20..25 (7 periods: a gap)
    kept = [r for i, r in enumerate(rows) if i not in (12, 13) and not 20 <= i <= 25]
    rec = load(_write(tmp_path / "g.txt", head + "\n".join(kept) + "\n"), fmt=fmt)
    g = rec.meta["gaps"]
    period = 1.0 / rec.meta["rate_hz"]
    assert g["count"] == 1 and g["max_periods"] == 5.0, g
    assert g["gaps"][0]["duration_s"] == pytest.approx(7 * period, rel=0.01) and g["gaps"][0]["missing"] == 6
    assert g["gaps"][0]["index"] == 18 and rec.gaps()[0].index == 18
    assert fmt == "csv" or rec.seq[18] - rec.seq[17] == 7  # a plain CSV without a seq column numbers its rows
    assert [x.index for x in rec.gaps(2.5)] == [12, 18] and rec.gaps(8.0) == []


def test_inspect_reports_gaps_cut_lines_and_too_short(tmp_path, capsys):
    import json

    from pyranav.cli import main
    head, rows = _head_and_rows("openshoe", 40)
    kept = [r for i, r in enumerate(rows) if not 20 <= i <= 25]
    f = _write(tmp_path / "data_inert.txt", head + "\n".join(kept) + "\n" + rows[0][:25])
    assert main(["inspect", str(f), "--json", str(tmp_path / "i.json")]) == 0
    cap = capsys.readouterr()
    line = len(head.splitlines()) + len(kept) + 1
    assert f"pyranav: warning: {f}: line {line}: final line cut mid-write" in cap.err
    assert "GAPS: 1 time gap(s) longer than 5 sample periods" in cap.out and "6 samples missing" in cap.out
    assert f"import warning: {f}: line {line}: final line cut mid-write" in cap.out
    info = json.loads((tmp_path / "i.json").read_text())
    assert info["n_samples"] == 34 and info["gaps"]["count"] == 1 and info["gaps"]["gaps"][0]["missing"] == 6
    assert len(info["import_warnings"]) == 1 and f"line {line}" in info["import_warnings"][0]
    rate = info["rate_hz"]
    need = round(0.5 * rate) + 1  # SPEC 4: round(init_time_s x rate) samples, then the one that ends it
    assert info["alignment"] == {"init_time_s": 0.5, "min_samples": need, "n_samples": 34, "ok": False}
    assert f"TOO SHORT TO ALIGN: 34 samples; the still-start alignment needs at least {need}" in cap.out
    # the gap threshold is a parameter: at 10 periods this is no gap
    assert main(["inspect", str(f), "--gap-max-periods", "10", "--json", str(tmp_path / "j.json")]) == 0
    assert "gaps: none (no interval longer than 10 sample periods)" in capsys.readouterr().out
    assert json.loads((tmp_path / "j.json").read_text())["gaps"]["count"] == 0
    assert main(["inspect", str(f), "--gap-max-periods", "0.5"]) == 2
    assert "--gap-max-periods: expected a number of periods > 1" in capsys.readouterr().err
