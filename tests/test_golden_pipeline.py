"""The C core's whole per-sample pipeline (nav_step, float32) against reference.pipeline (float64) on the same
measurement rows, through the ctypes shim (build/core-tests/libpnshim.so): this isolates the algorithms from the
data path that tests/test_twin_replay.py covers. Cases exercise FDI exclusion of a dying sensor, a sample gap,
paper mode, the trapezoid/coning attitude update, the adaptive detector, lever-arm compensation and magnetometer
heading updates. Bounds: 5 cm position difference at every sample, >= 99.5 % stance agreement, identical fault
masks on >= 99 % of the samples."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "firmware" / "tests" / "golden"))

import cshim  # noqa: E402
from bench.navigation import geometry_of  # noqa: E402
from bench.recording import wire_status  # noqa: E402
from bench.synth.walk import walk  # noqa: E402
from reference.config import NavConfig  # noqa: E402
from reference.pipeline import run  # noqa: E402


@pytest.fixture(scope="module")
def lib():
    assert cshim.LIB.exists(), f"{cshim.LIB} missing: `make -C firmware all` builds it"
    return cshim.load()


CASES = {
    "triad_dying_sensor": (dict(path="straight", length_m=15.0, seed=11,
                                faults=[{"kind": "dying", "sensor": 2, "start_s": 8.0}]), "triad", {}),
    "triad_gap_ins_order1_adaptive": (dict(path="straight", length_m=12.0, seed=12,
                                           faults=[{"kind": "gap", "start_s": 9.0, "end_s": 9.2}]), "triad",
                                      {"ins_order": 1, "detector_adapt": 4.0}),
    "paper_lever_arm_mag": (dict(path="figure8", length_m=20.0, seed=13), "paper",
                            {"lever_arm_comp": 1, "mag_enable": 1}),
    # SPEC 3 stream status: clipped accel rows left out while saturated, a dead sensor flagged by its status
    "triad_status_saturation_dropout": (dict(path="straight", length_m=15.0, seed=14,
                                             faults=[{"kind": "saturation", "sensor": 1, "start_s": 8.0},
                                                     {"kind": "dropout", "sensor": 3, "start_s": 10.0,
                                                      "end_s": 11.0}]), "triad", {}),
    # SPEC 2.1 timing alignment at the fusion input: DLPF delays and staggered sensor reads, across a gap
    "triad_timing_align_gap": (dict(path="straight", length_m=12.0, seed=15, gyro_dlpf_cfg=1, accel_dlpf_cfg=1,
                                    sample_offsets_s=[0.0, 1.5e-4, 3.0e-4, 4.5e-4],
                                    faults=[{"kind": "gap", "start_s": 9.0, "end_s": 9.2}]), "triad",
                               {"timing_align": 1, "timing_offset1_s": 1.5e-4, "timing_offset2_s": 3.0e-4,
                                "timing_offset3_s": 4.5e-4}),
}


@pytest.mark.parametrize("name", list(CASES))
def test_c_pipeline_matches_reference(lib, name):
    spec, mode, over = CASES[name]
    rec = walk(**spec)
    si = rec.si()
    g = geometry_of(rec)
    t = si.t - si.t[0]
    cfg = NavConfig.from_params(**over)
    kw = dict(rate=float(rec.meta["rate_hz"]), mode=mode, mag_t=si.mag_t - si.t[0], status=wire_status(si.status),
              mag_status=wire_status(si.mag_status, mag=True))
    ref = run(t, si.gyro, si.accel, si.mag, g, cfg, **kw)
    c = cshim.run_c(t, si.gyro, si.accel, si.mag, g, cfg, t_us=rec.t_us - rec.t_us[0], lib=lib, **kw)
    assert c.n_align == ref.n_align
    d = np.linalg.norm(c.p - ref.p, axis=1)
    assert d.max() < 0.05, f"{name}: max |p_c - p_ref| = {d.max():.4f} m at sample {int(d.argmax())}"
    agree = float(np.mean(c.stance == ref.stance))
    assert agree >= 0.995, f"{name}: stance agreement {agree:.4%}"
    fault_agree = float(np.mean(c.fault == ref.fault))
    assert fault_agree >= 0.99, f"{name}: fault masks agree on {fault_agree:.4%}"
    if name == "triad_status_saturation_dropout":   # the status bits were exercised (16 + i, SPEC 3)
        st = (ref.fault >> 16) & 0xF
        assert np.any(st & 2) and np.any(st & 8) and not np.any(st & 5)
    assert np.linalg.norm(ref.p[-1, :2]) > 1.0 or name.startswith("paper")  # it moved
    if "dying" in name:
        # the dying sensor is excluded on the gyro or accel channel by both implementations
        excl = lambda f: ((f >> 2) & 1) | ((f >> 6) & 1)  # noqa: E731  sensor 2 on channel 0 / 1
        assert excl(ref.fault[-1]) and excl(c.fault[-1])


def test_c_pipeline_matches_reference_on_gaps(lib):
    """Rows deleted in stance (attitude kept), in swing and for a second from swing (tilt re-opened, SPEC 8.1): the
    C core holds its state, flags GAP / RELEVEL on the same samples and stays within 5 cm of the reference."""
    from gapped import drop_rows, phase_middle
    base = walk(path="straight", length_m=24.0, seed=7)
    sn, _ = phase_middle(base, True, 8.0)
    sw, _ = phase_middle(base, False, 12.0)
    sw2, _ = phase_middle(base, False, 17.0)
    rec = drop_rows(drop_rows(drop_rows(base, sn - 0.05, sn + 0.05), sw - 0.05, sw + 0.05), sw2 - 0.1, sw2 + 0.9)
    si = rec.si()
    g = geometry_of(rec)
    t = si.t - si.t[0]
    cfg = NavConfig.from_params()
    kw = dict(rate=float(rec.meta["rate_hz"]), mode="triad", mag_t=si.mag_t - si.t[0])
    ref = run(t, si.gyro, si.accel, si.mag, g, cfg, **kw)
    c = cshim.run_c(t, si.gyro, si.accel, si.mag, g, cfg, t_us=rec.t_us - rec.t_us[0], lib=lib, **kw)
    gap_bits = 32 | 64
    assert np.count_nonzero(ref.status & 32) == 3 and np.count_nonzero(ref.status & 64) == 2
    np.testing.assert_array_equal(c.status & gap_bits, ref.status & gap_bits)
    d = np.linalg.norm(c.p - ref.p, axis=1)
    assert d.max() < 0.05, f"max |p_c - p_ref| = {d.max():.4f} m at sample {int(d.argmax())}"
    assert float(np.mean(c.stance == ref.stance)) >= 0.995
    assert np.linalg.norm(ref.p[-1, :2]) > 15.0
