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


def test_budget_phases_add_up(runs):
    r = runs[0]
    ph = r["phases"]
    nav, ali, every = ph["navigating"], ph["aligning"], ph["all"]
    assert nav["samples"] == r["navigating_samples"] and ali["samples"] == r["aligning_samples"]
    assert every["samples"] == r["samples_processed"]
    assert every["instr_total"] == nav["instr_total"] + ali["instr_total"]
    assert nav["instr_mean"] == pytest.approx(r["pipeline"]["instr_mean"], abs=0.051)
    assert ali["instr_mean"] == pytest.approx(r["pipeline"]["aligning_instr_mean"], abs=0.051)
    # the alignment is cheaper (no INS, no EKF): averaging it in lowers the mean
    assert ali["instr_mean"] < every["instr_mean"] < nav["instr_mean"]
    worst = r["worst_sample"]
    assert worst["instr"] == max(nav["instr_max"], ali["instr_max"]) == every["instr_max"]
    assert ph[worst["phase"]]["instr_max"] == worst["instr"]
    br = r["breakdown_navigating"]
    assert sum(br.values()) == pytest.approx(nav["instr_mean"], abs=1.0)
    assert all(v > 0 for v in br.values()), br
    assert br["fusion"] == pytest.approx(r["blocks"]["fusion"]["instr_per_sample"], abs=0.1)
    # one magnetometer frame per 10 samples (100 Hz against 1 kHz), each in no sample's figure
    inp = r["input"]
    assert r["mag_frame"]["frames"] == round(inp["samples"] * inp["mag_rate_hz"] / inp["rate_hz"])
    assert 0 < r["mag_frame"]["instr_mean"] <= r["mag_frame"]["instr_max"]
    assert [g["name"] for g in r["goals"]] == ["navigating_instr_mean", "worst_sample_instr"]
    assert r["goals"][0]["value"] == nav["instr_mean"] and r["goals"][1]["value"] == worst["instr"]


def test_bench_firmware_exits_nonzero_naming_a_failed_goal(monkeypatch, tmp_path, capsys):
    import argparse
    import json

    from bench import twin_cli

    def measure(progress):
        b = qemu_bench.run_budget(seconds=6.0, seed=2, log=lambda s: None)
        return {"budget": b, "goals": b["goals"], "ok": b["ok"]}

    monkeypatch.setattr(qemu_bench, "measure", measure)
    args = argparse.Namespace(json=str(tmp_path / "fw.json"), n=200, path="loop170", no_callgrind=True,
                              no_accuracy=True, no_qemu=False)
    assert twin_cli._cmd_bench_firmware(args) == 0
    assert "goal failed" not in capsys.readouterr().err
    monkeypatch.setattr(qemu_bench, "GOAL_NAVIGATING_MEAN", 1000)
    assert twin_cli._cmd_bench_firmware(args) == 1
    err = capsys.readouterr().err
    assert "goal failed: navigating_instr_mean" in err and "worst_sample_instr" not in err
    written = json.loads((tmp_path / "fw.json").read_text())
    assert [g["passed"] for g in written["qemu"]["goals"]] == [False, True]
    assert written["qemu"]["budget"]["ok"] is False
