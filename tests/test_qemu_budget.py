"""The instruction-budget measurement itself (the figures are a benchmark: `pyranav bench firmware`): under
-icount shift=0 it is deterministic, and its per-block attribution adds up."""

from __future__ import annotations

import pytest

from bench.boards import qemu_bench
from stm32_build import build_images


@pytest.fixture(scope="module")
def runs():
    build_images()
    return [qemu_bench.run_budget(seconds=7.0, seed=2, log=lambda s: None) for _ in range(2)]


def test_budget_is_deterministic(runs):
    a, b = runs
    assert a["blocks"] == b["blocks"]
    assert a["pipeline"] == b["pipeline"]
    assert a["nav_step"] == b["nav_step"]


def test_budget_attribution_adds_up(runs):
    r = runs[0]
    assert r["samples_processed"] == r["input"]["samples"] == 7000
    assert r["aligning_samples"] > 0 and r["navigating_samples"] > 1000
    assert r["aligning_samples"] + r["navigating_samples"] == r["samples_processed"]
    per = sum(r["blocks"][b]["instr_per_sample"] for b in qemu_bench.BLOCKS) + r["nav_output"]["instr_mean"]
    assert per == pytest.approx(r["nav_step"]["instr_mean"], rel=1e-4)
    for b in qemu_bench.BLOCKS:
        assert r["blocks"][b]["instr_per_sample"] > 0, b
    # the pipeline also decodes the frame and applies the calibration: more than nav_step, same order
    assert r["nav_step"]["instr_mean"] < r["pipeline"]["instr_mean"] < 2 * r["nav_step"]["instr_mean"]
    p = r["pipeline"]
    assert p["instr_p50"] <= p["instr_p99"] <= p["instr_max"]
    assert r["pipeline"]["pct_168mhz_1khz_mean"] == pytest.approx(100 * p["instr_mean"] * 1000 / 168e6, abs=0.01)
    # ZUPT updates run in stance only: the update block costs much more when it runs than on average
    assert r["blocks"]["ekf_update"]["instr_max"] > 2 * r["blocks"]["ekf_update"]["instr_per_sample"]
