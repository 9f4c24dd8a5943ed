"""`pyranav nav` as a user runs it (subprocess, the real CLI): bad input exits 2 with a message and no traceback,
gaps are refused above the limit and flagged otherwise, and `nav` and `hil replay` report the same reference
metrics on the same recording (one metrics definition) while the decimated device track gives the same L."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from bench.recording import save
from bench.synth.walk import walk
from gapped import drop_rows
from reference.pipeline import ST_GAP

REPO = Path(__file__).resolve().parents[1]


def pyranav(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pyranav", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


@pytest.fixture(scope="module")
def recs(tmp_path_factory):
    d = tmp_path_factory.mktemp("navcli")
    base = walk(path="straight", length_m=20.0, seed=3)
    out = {"walk": save(base, d / "walk.rec"), "gap4": save(drop_rows(base, 12.0, 16.0), d / "gap4.rec"),
           "gap03": save(drop_rows(base, 12.0, 12.3), d / "gap03.rec"), "dir": d}
    (d / "one.csv").write_text("t_s,ax_mps2,ay_mps2,az_mps2,gx_radps,gy_radps,gz_radps\n0.0,0,0,9.81,0,0,0\n")
    lines = ["", "Inertial data.", "",
             "Header:      a_x [g]:      a_y [g]:      a_z [g]: ar_x [rad/s]: ar_y [rad/s]: ar_z [rad/s]:      "
             "Counter: Checksum:     Nr:   Filtered ts[s]: Unfiltered ts[s]:      Pred. ts[s]: Freq. [Hz]:      "
             "m_x [G]:      m_y [G]:      m_z [G]:"]
    for i in range(6):   # an OpenShoe data_inert.txt log stopped after 6 samples (24 ms at 250 Hz)
        ts = 1274434048.503018 + 0.004 * i
        lines.append(f"   0xcb   -0.10581776   +0.15830289   +0.99007481   +0.00535047   -0.01242570   +0.00101861"
                     f"     {130516848 + 78720 * i}    0x15fd       {i + 1} {ts:.6f} {ts:.6f} {ts + 0.004:.6f}  "
                     "250.000001   -0.12299968   -0.01066045   -0.46057537 ")
    (d / "six.txt").write_text("\n".join(lines) + "\n")
    (d / "afile.png").write_bytes(b"not a directory")
    return out


BAD = {
    "one-row CSV": (["{dir}/one.csv"], "too short to align"),
    "6-row OpenShoe log": (["{dir}/six.txt"], "too short to align"),
    "sensor out of range": (["{walk}", "--sensors", "7"], "out of range"),
    "sensor not an integer": (["{walk}", "--sensors", "a,b"], "--sensors"),
    "duplicate sensors": (["{walk}", "--sensors", "0,0,1"], "more than once"),
    "paper mode, one sensor": (["{walk}", "--mode", "paper", "--sensors", "0"], "cannot observe all three axes"),
    "paper mode, two sensors": (["{walk}", "--mode", "paper", "--sensors", "0,1"], "cannot observe all three axes"),
    "plot into an existing file": (["{walk}", "--plot", "{dir}/afile.png"], "not a directory"),
    "4 s gap": (["{gap4}"], "longer than 1 s"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_exits_2_with_a_message(recs, case):
    args, expect = BAD[case]
    r = pyranav("nav", *[a.format(**recs) for a in args], "--quiet")
    assert r.returncode == 2, (case, r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr + r.stdout
    assert expect in r.stderr, r.stderr


def test_geometry_that_observes_three_axes_runs(recs, tmp_path):
    r = pyranav("nav", recs["walk"], "--mode", "paper", "--sensors", "0,1,2", "--json", tmp_path / "p.json", "--quiet")
    assert r.returncode == 0, r.stderr
    out = json.loads((tmp_path / "p.json").read_text())
    assert out["sensors"] == [0, 1, 2] and out["mode"] == "paper"
    assert np.linalg.norm(out["end_position_m"][:2]) > 15     # the position is not frozen


def test_gaps_are_flagged_and_navigated_on_request(recs, tmp_path):
    js = tmp_path / "g.json"
    r = pyranav("nav", recs["gap4"], "--allow-gaps", "--json", js, "--quiet")
    assert r.returncode == 0, r.stderr
    out = json.loads(js.read_text())
    g = out["gaps"]
    assert g["count"] == 1 and abs(g["longest_s"] - 4.0) < 0.01 and 11990 < g["gaps"][0]["index"] < 12010
    assert g["flagged_samples"] == 1 and g["allowed"] is True
    traj = pq.read_table(out["trajectory"]["file"]).to_pandas()
    flagged = traj[(traj["status"] & ST_GAP) != 0]
    assert len(flagged) == 1 and abs(flagged["t_s"].iloc[0] - 16.0) < 0.002
    # the state was held across the gap: no jump of the position at the flagged sample
    i = int(flagged.index[0])
    assert np.hypot(*(traj.loc[i, ["px", "py"]].to_numpy(float) - traj.loc[i - 1, ["px", "py"]].to_numpy(float))) < 0.05
    # raising the limit is the other way to accept it
    assert pyranav("nav", recs["gap4"], "--max-gap", "5", "--quiet").returncode == 0


def test_nav_and_hil_replay_report_the_same_metrics(recs, tmp_path):
    """The same (gapped) recording through `nav` and through `hil replay` on the twin: the reference's E_return and
    e_dist agree within 0.01 percentage points; the device's decimated track gives the same L."""
    nav_js, rep_js = tmp_path / "nav.json", tmp_path / "replay.json"
    r = pyranav("nav", recs["gap03"], "--json", nav_js, "--quiet")
    assert r.returncode == 0, r.stderr
    r = pyranav("hil", "replay", recs["gap03"], "--board", "twin", "--link", "serial", "--json", rep_js,
                "--divider", "10")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    nav = json.loads(nav_js.read_text())
    rep = json.loads(rep_js.read_text())
    a, b, dev = nav["metrics"], rep["reference"], rep["device"]
    for k in ("E_return_pct", "e_dist_pct"):
        assert abs(a[k] - b[k]) <= 0.01, (k, a[k], b[k])
    assert a["L_m"] == pytest.approx(b["L_m"], abs=1e-9) and a["grid"] == b["grid"] == "stance-to-stance"
    assert abs(dev["L_meas_m"] - b["L_meas_m"]) < 0.01          # 1 output in 10, the same stance-to-stance L
    assert abs(dev["E_return_pct"] - b["E_return_pct"]) < 0.05
    for m in (a, b, dev):
        assert m["height_error_m"] is not None and m["end_error_3d_m"] >= m["return_error_m"]
    assert nav["gaps"]["count"] == rep["gaps"]["count"] == 1
    assert abs(rep["gaps"]["longest_s"] - 0.3) < 0.005       # the missing 0.3 s plus one sample interval
