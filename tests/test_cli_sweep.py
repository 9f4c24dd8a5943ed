"""A sweep of bad command lines across every `pyranav` subcommand: each must exit 2 with a message and never show
a traceback. Each case is one test id. Cases whose fix lives on another engineer's branch are strict xfails naming
the branch (an unexpected pass fails, so the marks cannot outlive the fix).

The cases run in-process through pyranav.cli.main (fast); SUBPROCESS cases go through `python -m pyranav` to prove
the real entry point (and `pyranav twin`, which execs the twin binary)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bench import recording as R
from bench.synth import walk
from pyranav.cli import main

W = "{W}"          # the workspace (a directory), substituted in the argv


# (id, argv, xfail reason or None). Paths are relative to the workspace, which is the working directory.
CASES: list[tuple[str, list[str], str | None]] = [
    # top level
    ("unknown-command", ["nosuchcommand"], None),
    ("unknown-top-option", ["--nosuchoption"], None),
    ("bench-unknown", ["bench", "nosuch"], None),
    # protocol
    ("protocol-unknown-action", ["protocol", "nosuch"], None),
    ("protocol-decode-directory", ["protocol", "decode", W], None),
    ("protocol-decode-missing", ["protocol", "decode", "nosuch.bin"], None),
    ("protocol-decode-can-directory", ["protocol", "decode", "--can", W], None),
    ("protocol-decode-can-not-a-log", ["protocol", "decode", "--can", "one.csv"], None),
    ("protocol-decode-only-unknown", ["protocol", "decode", "raw.bin", "--only", "nosuchmsg"], None),
    ("protocol-decode-port-missing", ["protocol", "decode", "--port", "/nonexistent/tty", "--duration", "0.1"], None),
    ("protocol-decode-port-refused", ["protocol", "decode", "--port", "socket://127.0.0.1:1", "--duration", "0.1"],
     None),
    ("protocol-decode-baud-not-int", ["protocol", "decode", "raw.bin", "--baud", "fast"], None),
    ("protocol-decode-negative-count", ["protocol", "decode", "raw.bin", "--count", "-1"], None),
    ("protocol-decode-two-inputs", ["protocol", "decode", "raw.bin", "--can", "bus.log"], None),
    ("protocol-decode-json-directory", ["protocol", "decode", "raw.bin", "--json", W], None),
    ("protocol-budget-json-directory", ["protocol", "budget", "--json", W], None),
    ("protocol-vectors-unknown-option", ["protocol", "vectors", "--bogus"], None),
    ("protocol-generate-unknown-option", ["protocol", "generate", "--bogus"], None),
    ("protocol-check-extra-argument", ["protocol", "check", "messages.yaml"], None),
    ("protocol-list-extra-argument", ["protocol", "list", "imu_sample"], None),
    ("bench-protocol-negative-samples", ["bench", "protocol", "--samples", "-5"], None),
    ("bench-protocol-json-directory", ["bench", "protocol", "--samples", "10", "--json", W], None),
    # synth
    ("synth-fault-gap-ends-before-start", ["synth", "--out", "x.rec", "-q",
                                           "--fault", '{"kind": "gap", "start_s": 2, "end_s": 1}'], None),
    ("synth-fault-not-json", ["synth", "--out", "x.rec", "--fault", "notjson"], None),
    ("synth-fault-unknown-kind", ["synth", "--out", "x.rec", "--fault", '{"kind": "nosuch"}'], None),
    ("synth-fault-time-not-a-number", ["synth", "--path", "straight", "--length", "4", "--out", "x.rec", "-q",
                                       "--fault", '{"kind": "stuck", "sensor": 1, "start_s": "x"}'], None),
    ("synth-set-unknown-key", ["synth", "--out", "x.rec", "--set", "nope=1"], None),
    ("synth-set-without-value", ["synth", "--out", "x.rec", "--set", "novalue"], None),
    ("synth-path-unknown", ["synth", "--out", "x.rec", "--path", "nosuch"], None),
    ("synth-seed-not-int", ["synth", "--out", "x.rec", "--seed", "abc"], None),
    ("synth-rate-zero", ["synth", "--out", "x.rec", "--rate", "0"], None),
    ("synth-duration-negative", ["synth", "--path", "straight", "--length", "4", "--out", "x.rec", "-q",
                                 "--duration", "-5"], None),
    ("synth-laps-zero", ["synth", "--path", "straight", "--length", "4", "--out", "x.rec", "-q", "--laps", "0"],
     None),
    ("datasets-json-directory", ["datasets", "--json", W], None),
    ("synth-spec-missing", ["synth", "--out", "x.rec", "--spec", "nosuch.yaml"], None),
    ("synth-spec-invalid-yaml", ["synth", "--out", "x.rec", "--spec", "bad.yaml"], None),
    ("synth-out-is-a-file", ["synth", "--out", "one.csv"], None),
    ("synth-out-dash", ["synth", "--out", "-"], None),
    ("bench-synth-duration-not-a-number", ["bench", "synth", "--duration", "long"], None),
    # import / inspect / export
    ("import-missing", ["import", "nosuch.csv", "--out", "y.rec"], None),
    ("import-csv-without-time", ["import", "notime.csv", "--out", "y.rec"], None),
    ("import-directory", ["import", W, "--out", "y.rec"], None),
    ("import-out-is-a-file", ["import", "small.rec", "--out", "one.csv"], None),
    ("import-csv-as-openshoe", ["import", "one.csv", "--out", "y.rec", "--format", "openshoe"], None),
    ("import-rate-for-openshoe", ["import", "six.txt", "--out", "y.rec", "--rate", "100"], None),
    ("import-closed-loop-not-bool", ["import", "small.rec", "--out", "y.rec", "--closed-loop", "maybe"], None),
    ("inspect-missing", ["inspect", "nosuch.rec"], None),
    ("inspect-yaml", ["inspect", "bad.yaml"], None),
    ("inspect-directory", ["inspect", W], None),
    ("inspect-recording-as-openshoe", ["inspect", "small.rec", "--format", "openshoe"], None),
    ("export-csv-directory", ["export", "small.rec", "--csv", W], None),
    ("export-missing", ["export", "nosuch.rec", "--csv", "out.csv"], None),
    # nav
    ("nav-one-row-csv", ["nav", "one.csv"], None),
    # tune (refused before any walk is run)
    ("tune-grid-unknown-param", ["tune", "--no-shared", "--grid", "nosuch=1,2"], None),
    ("tune-grid-not-numbers", ["tune", "--no-shared", "--grid", "ekf_sigma_zupt=a,b"], None),
    ("tune-grid-out-of-bounds", ["tune", "--no-shared", "--grid", "ekf_sigma_zupt=0.01,100"], None),
    ("tune-negative-synth", ["tune", "--no-shared", "--synth", "-1"], None),
    ("nav-openshoe-six-rows", ["nav", "six.txt"], None),
    ("nav-sensors-out-of-range", ["nav", "small.rec", "--sensors", "7"], None),
    ("nav-sensors-not-numbers", ["nav", "small.rec", "--sensors", "a,b"], None),
    ("nav-plot-is-a-file", ["nav", "small.rec", "--plot", "existing.png", "--quiet"], None),
    ("nav-missing", ["nav", "nosuch.rec"], None),
    ("nav-set-unknown", ["nav", "small.rec", "--set", "nope=1"], None),
    ("nav-mode-unknown", ["nav", "small.rec", "--mode", "nosuch"], None),
    ("nav-format-unknown", ["nav", "small.rec", "--format", "nosuch"], None),
    ("nav-directory", ["nav", W], None),
    ("nav-json-directory", ["nav", "small.rec", "--json", W, "--quiet"], None),
    ("nav-plot-dash", ["nav", "small.rec", "--plot", "-"], None),
    # calibrate
    ("calibrate-unknown-action", ["calibrate", "nosuch"], None),
    ("calibrate-solve-missing", ["calibrate", "solve", "nosuch.rec"], None),
    ("calibrate-solve-too-few-poses", ["calibrate", "solve", "small.rec", "-o", "c.json", "--quiet"], None),
    ("calibrate-solve-sensors-not-numbers", ["calibrate", "solve", "small.rec", "--sensors", "a"], None),
    ("calibrate-solve-sensor-missing", ["calibrate", "solve", "small.rec", "--sensors", "9", "--quiet"], None),
    ("calibrate-solve-scale-not-a-number", ["calibrate", "solve", "small.rec", "--accel-scale", "abc"], None),
    ("calibrate-report-missing", ["calibrate", "report", "nosuch.json", "--out", "r"], None),
    ("calibrate-report-not-json", ["calibrate", "report", "bad.yaml", "--out", "r"], None),
    ("calibrate-report-out-is-a-file", ["calibrate", "report", "cal.json", "--out", "existing.png"], None),
    ("calibrate-synth-zero-poses", ["calibrate", "synth", "-o", "x.rec", "--poses", "0"], None),
    ("calibrate-synth-nine-sensors", ["calibrate", "synth", "-o", "x.rec", "--sensors", "9"], None),
    ("calibrate-upload-no-device", ["calibrate", "upload", "cal.json"], None),
    ("calibrate-upload-missing", ["calibrate", "upload", "nosuch.json", "--board", "twin"], None),
    ("calibrate-upload-not-json", ["calibrate", "upload", "bad.yaml", "--board", "twin"], None),
    ("bench-faults-unknown-part", ["bench", "faults", "--json", "o.json", "--only", "nosuch"], None),
    ("bench-faults-zero-kills", ["bench", "faults", "--json", "o.json", "--only", "save", "--kills", "0"], None),
    ("bench-faults-no-json", ["bench", "faults", "--only", "save"], None),
    ("calibrate-upload-huge-unit-id", ["calibrate", "upload", "hugeunit.json", "--board", "twin"], None),
    ("calibrate-upload-port-missing", ["calibrate", "upload", "cal.json", "--port", "/nonexistent/tty"], None),
    ("calibrate-upload-two-devices", ["calibrate", "upload", "cal.json", "--board", "twin", "--port", "x"], None),
    ("calibrate-download-no-device", ["calibrate", "download", "-o", "x.bin"], None),
    ("calibrate-download-port-missing", ["calibrate", "download", "-o", "x.bin", "--port", "/nonexistent/tty"], None),
    ("calibrate-capture-no-device", ["calibrate", "capture", "-o", "x.rec"], None),
    ("calibrate-capture-partial-scaling", ["calibrate", "capture", "-o", "x.rec", "--board", "twin",
                                           "--accel-lsb", "1"], None),
    ("calibrate-verify-missing-recording", ["calibrate", "verify", "cal.json", "nosuch.rec"], None),
    ("calibrate-verify-missing-calibration", ["calibrate", "verify", "nosuch.json", "small.rec"], None),
    ("calibrate-verify-not-json", ["calibrate", "verify", "bad.yaml", "small.rec"], None),
    ("bench-calibration-poses-not-numbers", ["bench", "calibration", "--json", "o.json", "--poses", "a,b"], None),
    # hil
    ("hil-unknown-action", ["hil", "nosuch"], None),
    ("hil-run-invalid-yaml", ["hil", "run", "bad.yaml"], None),
    ("hil-run-unknown-suite", ["hil", "run", "nosuchsuite"], None),
    ("hil-run-zero-jobs", ["hil", "run", "quick", "--jobs", "0"], None),
    ("hil-run-bad-shard", ["hil", "run", "quick", "--shard", "3/2"], None),
    ("hil-run-only-unknown", ["hil", "run", "quick", "--only", "nosuch"], None),
    ("hil-merge-not-a-report", ["hil", "merge", W, "--report", "m"], None),
    ("hil-list-unknown", ["hil", "list", "nosuch"], None),
    ("hil-replay-missing", ["hil", "replay", "nosuch.rec", "--json", "o.json"], None),
    ("hil-replay-hardware-without-bench-config", ["hil", "replay", "small.rec", "--json", "o.json", "--board",
                                                  "hardware:3"], None),
    ("hil-replay-qemu-over-can", ["hil", "replay", "small.rec", "--json", "o.json", "--board", "qemu", "--link",
                                  "can"], None),
    ("hil-replay-unknown-board", ["hil", "replay", "small.rec", "--json", "o.json", "--board", "nosuch"], None),
    ("hil-replay-unit-not-a-number", ["hil", "replay", "small.rec", "--json", "o.json", "--board", "hardware:x"],
     None),
    ("hil-validate-missing", ["hil", "validate", "nosuch.elf"], None),
    ("hil-validate-not-firmware", ["hil", "validate", "one.csv"], None),
    # bench live
    ("live-replay-missing", ["bench", "live", "--no-gui", "--replay", "nosuch.rec"], None),
    ("live-replay-not-a-recording", ["bench", "live", "--no-gui", "--replay", "notime.csv"], None),
    ("live-hardware-without-bench-config", ["bench", "live", "--no-gui", "--board", "hardware:3"], None),
    ("live-qemu-over-can", ["bench", "live", "--no-gui", "--board", "qemu", "--link", "can"], None),
    ("live-unknown-board", ["bench", "live", "--no-gui", "--board", "nosuch"], None),
    ("live-port-missing", ["bench", "live", "--no-gui", "--port", "/nonexistent/tty", "--duration", "1"], None),
    ("live-negative-duration", ["bench", "live", "--no-gui", "--duration", "-1"], None),
    ("live-zero-divider", ["bench", "live", "--no-gui", "--divider", "0"], None),
    ("live-out-is-a-file", ["bench", "live", "--no-gui", "--out", "one.csv", "--duration", "1"], None),
    ("live-snapshot-directory", ["bench", "live", "--no-gui", "--snapshot", W, "--duration", "1"], None),
    ("live-out-dash", ["bench", "live", "--no-gui", "--out", "-"], None),
    ("live-snapshot-dash", ["bench", "live", "--no-gui", "--snapshot", "-"], None),
    # benchmarks
    ("bench-nav-seeds-not-int", ["bench", "nav", "--seeds", "x"], None),
    ("bench-nav-errors-unknown", ["bench", "nav", "--errors", "nosuch"], None),
    ("bench-firmware-n-not-int", ["bench", "firmware", "--n", "many"], None),
    ("bench-hil-without-json", ["bench", "hil"], None),
    ("bench-hil-seconds-not-a-number", ["bench", "hil", "--json", "o.json", "--serial-seconds", "long"], None),
    ("bench-farm-without-json", ["bench", "farm"], None),
    # hil baseline / compare
    ("hil-baseline-update-without-from", ["hil", "baseline", "update", "quick"], None),
    ("hil-baseline-update-missing-report", ["hil", "baseline", "update", "quick", "--from", "nosuch_report"], None),
    ("hil-compare-missing-reports", ["hil", "compare", "nosuch_a", "nosuch_b"], None),
    ("hil-compare-one-argument", ["hil", "compare", "nosuch_a"], None),
    ("bench-farm-repeat-not-int", ["bench", "farm", "--json", "o.json", "--repeat", "x"], None),
    # calibrate export
    ("calibrate-export-unknown-format", ["calibrate", "export", "cal.json", "--format", "nosuch", "-o", "x"], None),
    ("calibrate-export-missing-file", ["calibrate", "export", "nosuch.json", "--format", "kalibr", "-o", "x.yaml"],
     None),
    ("calibrate-export-sensor-not-int", ["calibrate", "export", "cal.json", "--format", "kalibr", "-o", "x.yaml",
                                         "--sensor", "a"], None),
    # farm (no coordinator needed to refuse these)
    ("farm-unknown-action", ["farm", "nosuch"], None),
    ("farm-worker-without-coordinator", ["farm", "worker", "nosuch.yaml"], None),
    ("farm-places-without-labgrid", ["farm", "places", "nosuch.yaml"], None),
    ("farm-places-missing-file", ["farm", "places", "nosuch.yaml", "--dry-run"], None),
    ("farm-status-without-labgrid", ["farm", "status"], None),
    ("farm-release-without-labgrid", ["farm", "release"], None),
]

# through the real entry point: `pyranav twin` execs the twin (it would replace the test process in-process)
SUBPROCESS: list[tuple[str, list[str], str | None]] = [
    ("twin-unknown-option", ["twin", "--nosuch-option"], None),
    ("twin-after-dashdash-unknown-option", ["twin", "--", "--nosuch-option"], None),
    ("entry-protocol-decode-directory", ["protocol", "decode", W], None),
    ("entry-synth-out-dash", ["synth", "--out", "-", "-q"], None),
    ("entry-nav-sensors-not-numbers", ["nav", "small.rec", "--sensors", "a,b"], None),
    ("entry-hil-run-invalid-yaml", ["hil", "run", "bad.yaml"], None),
]


def _params(cases):
    return [pytest.param(argv, id=cid, marks=[pytest.mark.xfail(strict=True, reason=why)] if why else [])
            for cid, argv, why in cases]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """Inputs the bad command lines point at: a one-row CSV, a 6-row OpenShoe log, a small recording, a
    calibration file (and one with a unit id too big for the blob), invalid YAML, an existing PNG, a raw log."""
    from bench.synth.calibration import calibration_session
    from calibration import calfile
    from calibration.session import SolveOptions, solve
    from protocols import serial
    w = tmp_path_factory.mktemp("sweep")
    (w / "one.csv").write_text("t_s,ax_mps2,ay_mps2,az_mps2,gx_radps,gy_radps,gz_radps\n0,0,0,9.81,0,0,0\n")
    (w / "notime.csv").write_text("ax,ay,az\n1,2,3\n")
    (w / "six.txt").write_text(_openshoe_six_rows())
    R.save(walk(path="straight", length_m=4, seed=2), w / "small.rec")
    doc = calfile.build_document(solve(calibration_session(12, seed=5, rate_hz=200), SolveOptions()))
    calfile.save(doc, w / "cal.json")
    # written as plain JSON: calfile.save itself refuses a unit id that does not fit the blob
    (w / "hugeunit.json").write_text(json.dumps({**json.loads((w / "cal.json").read_text()), "unit_id_u32": 2 ** 40}))
    (w / "bad.yaml").write_text("name: x\nstream: [unclosed\n")
    (w / "existing.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    (w / "raw.bin").write_bytes(b"".join(serial.encode("flow_credit", i, i, last_seq=i, window=16) for i in range(3)))
    (w / "bus.log").write_text("")
    return w


def _openshoe_six_rows() -> str:
    """The head of an OpenShoe data_inert.txt: its preamble and six samples (250 Hz, g and rad/s)."""
    lines = ["", "Inertial data.", "",
             "Header:      a_x [g]:      a_y [g]:      a_z [g]: ar_x [rad/s]: ar_y [rad/s]: ar_z [rad/s]:      "
             "Counter: Checksum:     Nr:   Filtered ts[s]: Unfiltered ts[s]:      Pred. ts[s]: Freq. [Hz]:      "
             "m_x [G]:      m_y [G]:      m_z [G]:"]
    for i in range(6):
        t = 1274434048.503018 + 0.004 * i
        lines.append(f"   0xcb   -0.10581776   +0.15830289   +0.99007481   +0.00535047   -0.01242570   +0.00101861"
                     f"     {130516848 + 78720 * i}    0x15fd       {i + 1} {t:.6f} {t:.6f} {t + 0.004:.6f}  "
                     f"250.000001   -0.12299968   -0.01066045   -0.46057537 ")
    return "\n".join(lines) + "\n"


def _argv(argv: list[str], w: Path) -> list[str]:
    return [str(w) if a == W else a for a in argv]


def _check(code: int, out: str, err: str, w: Path) -> None:
    assert code == 2, f"exit {code}\n--- stdout\n{out}\n--- stderr\n{err}"
    assert "Traceback" not in out + err and "internal error" not in err, err
    assert "error" in err.lower(), f"no message on stderr: {err!r}"
    assert not (w / "-").exists(), "'-' must never become a file"


@pytest.mark.parametrize("argv", _params(CASES))
def test_bad_command_line_exits_2_without_traceback(argv, workspace, capsys, monkeypatch):
    monkeypatch.chdir(workspace)
    monkeypatch.setenv("XDG_STATE_HOME", str(workspace / "state"))
    code = main(_argv(argv, workspace))
    out, err = capsys.readouterr()
    _check(code, out, err, workspace)


@pytest.mark.parametrize("argv", _params(SUBPROCESS))
def test_bad_command_line_through_the_entry_point(argv, workspace):
    env = {**os.environ, "XDG_STATE_HOME": str(workspace / "state")}
    r = subprocess.run([sys.executable, "-m", "pyranav", *_argv(argv, workspace)], cwd=workspace, env=env,
                       capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    _check(r.returncode, r.stdout, r.stderr, workspace)


def test_the_sweep_covers_every_subcommand():
    from pyranav.cli import build_parser
    leaves = set()

    def walk_parser(p, name):
        subs = [a for a in p._actions if a.__class__.__name__ == "_SubParsersAction"]
        if not subs:
            leaves.add(name)
        for a in subs:
            for sub, sp in a.choices.items():
                walk_parser(sp, f"{name} {sub}".strip())
    walk_parser(build_parser(), "")
    covered = set()
    for _, argv, _ in CASES + SUBPROCESS:
        words = [a for a in argv if not a.startswith("-") and a != W]
        for k in (3, 2, 1):
            if " ".join(words[:k]) in leaves:
                covered.add(" ".join(words[:k]))
                break
    assert leaves - covered == set(), sorted(leaves - covered)
    assert len(CASES) + len(SUBPROCESS) >= 50


def test_synth_makes_a_documented_gap_fault(workspace, monkeypatch, capsys):
    """The inverse check of the sweep: `--fault '{"kind": "gap", ...}'` is documented, so it must work."""
    monkeypatch.chdir(workspace)
    assert main(["synth", "--path", "straight", "--length", "4", "--out", "gap.rec", "-q",
                 "--fault", json.dumps({"kind": "gap", "start_s": 1.0, "end_s": 1.5})]) == 0, capsys.readouterr().err
