"""The calibration round trip (hil/roundtrip.py) without its long capture sessions: the scenario is in nightly and
release and checked at load; a deliberately perturbed calibration (every gyro matrix x 1.01, calib_id renewed so
host and unit accept it) is caught by verify on a fresh session AND by the navigation limits of a live walk on the
real twin with the simulated unit; the scenario's criteria fail when either check would let it through.
(The whole scenario, with its guided captures, runs in `make hil`: `pyranav hil run nightly --only
calibration_roundtrip_serial`.)"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from bench.boards.twin import default_binary
from bench.synth.calibration import calibration_session
from bench.synth.walk import normalise_spec as walk_spec
from bench.unit.spec import load_unit
from calibration import calfile, device
from calibration.session import SolveOptions, solve
from calibration.verify import verify
from hil import roundtrip as RT
from hil.scenario import ScenarioError, load_suite, scenario_from_dict

REPO = Path(__file__).resolve().parents[1]
NAME = "calibration_roundtrip_serial"
SEED = 31


def _scenario_dict():
    return yaml.safe_load((REPO / f"hil/scenarios/{NAME}.yaml").read_text())


def test_the_round_trip_is_in_nightly_and_release_and_checked_at_load():
    for suite in ("nightly", "release"):
        _, scns = load_suite(suite)
        rt = [s for s in scns if s.name == NAME]
        assert len(rt) == 1 and rt[0].kind == RT.KIND and rt[0].link == "serial", suite
        assert rt[0].criteria["roundtrip"]["max_crb_ratio"] == 2.0 and rt[0].criteria["roundtrip"]["perturbed_caught"]
    bad = [({"link": "can"}, "ISO-TP"),
           ({"roundtrip": {"sessions": [1, 1, 2]}}, "three different session numbers"),
           ({"roundtrip": {"min_pose": 12}}, "min_pose"),
           ({"unit": {"seed": 1, "faults": [{"kind": "drdy", "sensor": 7, "at_s": 1}]}}, "sensors 0..3"),
           ({"criteria": {"roundtrip": {"max_crb_ratio": "two"}}}, "max_crb_ratio"),
           ({"board": "qemu"}, "twin")]
    for over, want in bad:
        d = _scenario_dict()
        d.update(over)
        with pytest.raises(ScenarioError, match=want):
            scenario_from_dict(d, f"{NAME}.yaml")


@pytest.fixture(scope="module")
def caught(tmp_path_factory):
    """A calibration of the simulated unit solved from a synthetic session of the same unit (one error model: the
    same seed draws the same sensors), its perturbed copy, verify of both on a fresh session, and live walks on the
    twin with the truth, the solved and the perturbed calibration."""
    assert default_binary().exists(), "build/twin/pyranav-twin missing: `make -C firmware all` (make test does)"
    d = tmp_path_factory.mktemp("rt")
    spec = d / "unit.yaml"
    spec.write_text(f"unit_id: {SEED}\nseed: {SEED}\n")
    unit = load_unit(spec)
    kw = dict(accel_fs_g=16, gyro_fs_dps=2000, unit_seed=SEED, accel_density_g=300e-6, gyro_density_dps=0.01)
    res = solve(calibration_session(12, seed=1, **kw), SolveOptions())
    assert res.accepted
    doc = calfile.build_document(res, unit_id=str(SEED))
    crit = _scenario_dict()["criteria"]["roundtrip"]
    bad = RT.perturbed(doc, 0.01)
    fresh = calibration_session(8, seed=2, **kw)
    fig = {"perturb_gyro_scale": 0.01, "verify": verify(doc, fresh), "perturbed_verify": verify(bad, fresh),
           "walks": {}, "truth_calib_id": unit.truth["truth_calib_id"]}
    walk = walk_spec({"path": "loop170", "length_m": 40.0, "seed": 5})
    for label, blob in (("truth", bytes.fromhex(unit.truth["truth_blob_hex"])), ("solved", device.doc_to_blob(doc)),
                        ("perturbed", device.doc_to_blob(bad))):
        fig["walks"][label] = RT.live_walk(spec, None, blob, walk, 3, {"nav_output_divider": 10}, lambda s: None,
                                           label)
    return doc, bad, fig, crit


def test_a_perturbed_upload_is_caught_by_verify_and_by_navigation(caught):
    doc, bad, fig, crit = caught
    assert bad["calib_id"] != doc["calib_id"] and bad["calib_id"] == calfile.calib_id(bad)
    device.doc_to_blob(bad)                       # the host's checks accept it: only verify and the walk can tell
    assert fig["verify"]["pass"] and not fig["perturbed_verify"]["pass"]
    # verify names the gyro: each sensor's best-fit scale is off by the perturbation (-1 / 1.01 - 1 = -0.99 %)
    bad_lines = [ln for ln in fig["perturbed_verify"]["lines"] if ln.strip().endswith("FAIL")]
    assert sum(" gyro: " in ln for ln in bad_lines) == 4, bad_lines
    w = fig["walks"]
    # each walk ran on the calibration it was given (the unit's status), with every sensor in the fusion
    want = {"truth": fig["truth_calib_id"], "solved": doc["calib_id"], "perturbed": bad["calib_id"]}
    assert {k: v["calib_id"] for k, v in w.items()} == want
    assert all(v["fault_outputs"] == 0 and v["late"] == 0 for v in w.values())
    # the solved calibration navigates like the truth; the perturbed one turns ~1 % too far and misses the loop
    assert w["truth"]["E_return_pct"] < 0.05 and w["solved"]["E_return_pct"] < 0.05
    assert w["perturbed"]["E_return_pct"] > 10 * max(w["truth"]["E_return_pct"], 0.01)
    assert all(c.passed for c in RT.nav_checks(crit, w, "solved"))
    assert not all(c.passed for c in RT.nav_checks(crit, w, "perturbed"))
    got = {c.name: c for c in RT.evaluate({k: crit[k] for k in ("perturbed_caught",) + RT.NAV_CRITERIA}, fig)}
    assert got["roundtrip.perturbed_caught_by_verify"].passed
    assert got["roundtrip.perturbed_caught_by_navigation"].passed
    assert got["roundtrip.max_e_return_pct"].passed


def test_the_scenario_fails_when_a_wrong_calibration_goes_through(caught):
    _, _, fig, crit = caught
    # the same figures, but the perturbed calibration verified and walked as well as the truth: both checks FAIL
    lax = copy.deepcopy(fig)
    lax["perturbed_verify"] = lax["verify"]
    lax["walks"]["perturbed"] = lax["walks"]["truth"]
    got = {c.name: c for c in RT.evaluate(crit, lax)}
    assert not got["roundtrip.perturbed_caught_by_verify"].passed
    assert not got["roundtrip.perturbed_caught_by_navigation"].passed
    # an accuracy beyond 2x the CRB fails its class; a step that never ran (no figure) fails as not measured
    acc = {k: {"ratio": 1.0, "rms_error": 1.0, "rms_crb": 1.0, "unit": u} for k, _, _, u in RT.CLASSES}
    acc["scale_ppm"]["ratio"] = 2.5
    got = {c.name: c for c in RT.evaluate(crit, {**lax, "accuracy": acc})}
    assert not got["roundtrip.crb_ratio.scale"].passed and got["roundtrip.crb_ratio.bias"].passed
    none = RT.evaluate(crit, {})
    assert none and not any(c.passed for c in none)
    assert np.all([c.value is None for c in none if c.name.startswith("roundtrip.crb_ratio")])



def test_calibrate_solve_against_the_truth_within_2x_the_crb(tmp_path, capsys):
    import json
    from pyranav.cli import main
    rec = str(tmp_path / "s.rec")
    assert main(["calibrate", "synth", "-o", rec, "--poses", "12", "--hold-s", "3", "--seed", "4"]) == 0
    # bad truth input is refused before the solve, naming the file and what was expected
    bad = tmp_path / "bad.json"
    bad.write_text('{"unit_id": 3}')
    for arg, want in ((str(tmp_path / "nope.json"), "nope.json: cannot read"),
                      (str(bad), "bad.json: expected a unit truth file")):
        capsys.readouterr()
        assert main(["calibrate", "solve", rec, "--truth", arg, "-o", str(tmp_path / "x.cal.json")]) == 2
        assert want in capsys.readouterr().err
        assert not (tmp_path / "x.cal.json").exists()
    js = tmp_path / "s.json"
    assert main(["calibrate", "solve", rec, "--truth", "meta", "--json", str(js), "-o", str(tmp_path / "s.cal.json"),
                 "--quiet"]) == 0
    tr = json.loads(js.read_text())["truth"]
    assert tr["pass"] and tr["max_crb_ratio"] == 2.0 and not tr["failed"]
    ratios = {k: tr["accuracy"][k]["ratio"] for k, *_ in RT.CLASSES}
    assert set(ratios) == {"bias_mg", "scale_ppm", "nonorth_mrad", "mount_err_mrad"}
    assert all(0.2 < v <= 2.0 for v in ratios.values()), ratios
    # a limit below what this session reached: exit 1 naming every class beyond it (the file is still written)
    lim = sorted(ratios.values())[1] * 0.999
    capsys.readouterr()
    assert main(["calibrate", "solve", rec, "--truth", "meta", "--max-crb-ratio", f"{lim}", "-o",
                 str(tmp_path / "t.cal.json"), "--quiet"]) == 1
    beyond = [k for k, *_ in RT.CLASSES if ratios[k] > lim]
    assert len(beyond) == 3 and f"FAIL against the truth: {', '.join(beyond)} beyond" in capsys.readouterr().err
    assert (tmp_path / "t.cal.json").exists()
