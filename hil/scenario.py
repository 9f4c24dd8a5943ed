"""HIL scenarios and suites as YAML data files (hil/scenarios/*.yaml, hil/suites/*.yaml).

Scenario file (one mapping; unknown keys are errors so typos do not silently disable a check):

    name: loop170_triad_serial          # unique; default = file stem
    description: "paper's ~170 m loop, triad mode, over serial"
    stream:                             # exactly one of synth / recording
      synth: {path: loop170, seed: 3}   # keyword arguments for the synthetic walk generator (bench.synth)
      recording: "${datasets}/openshoe/walk_100521_2.txt"   # any supported recording; ${datasets} and
                                        # ${repo} are expanded; a missing dataset makes the scenario SKIPPED
      format: auto                      # importer for `recording` (auto, native, openshoe, xio, csv)
      max_duration_s: 60                # optional: cut the stream
      faults: []                        # optional: injected into a synthetic walk (generator keyword `faults`)
    board: twin                         # twin | qemu | hardware:UNIT_ID   (or a mapping {kind: twin, ...})
    link: serial                        # serial | can
    rate_hz: 1000                       # stream sample rate (synthetic: generated at it; recording: checked)
    geometry: triad                     # paper | triad (sent to the device and used by the reference)
    closed_loop: false                  # true: the walk ends where it started (E_return from the start point)
    params: {nav_output_divider: 10}    # device parameters set before streaming (same config for the reference)
    replay: {mode: lockstep, window: 64}    # lockstep | realtime; window = device param flow_window
                                        # (frames in flight; default its maximum); format: full | compact
                                        # (compact = imu_compact frames, paper geometry, for QEMU's slow USART)
    inject: {crc_errors: 0}             # corrupt N frames on the wire (link-health criteria then expect them)
    timeout_s: 300                      # whole scenario; a board that stops answering for `stall_s` is hung
    stall_s: 10
    retries: 1                          # re-run after a board crash/hang (board restarted first)
    criteria:                           # every key optional; each becomes one checked figure
      device_vs_reference:
        max_position_m: 0.05            # max |p_dev - p_ref| over the common output samples
        max_attitude_deg: 1.0           # max rotation angle between q_dev and q_ref
        min_stance_agreement_pct: 99.5  # per-sample stance (device bitmap vs reference)
      device_vs_truth:                  # needs truth (synthetic) or closed_loop
        max_e_return_pct: 2.5
        max_e_dist_pct: 3.0
        max_end_error_m: 1.0
      link:
        max_crc_errors: 0               # device-side CRC error counter
        max_frame_errors: 0
        max_seq_gaps: 0                 # samples the device saw missing
        max_host_decode_errors: 0       # bench-side decode errors on the device's output
        max_lost_outputs: 0             # nav outputs expected (samples / divider) but not received
      fault:
        sensor: 2                       # index 0..3 of the faulty sensor
        at_s: 60.0                      # when the fault starts (stream time from its first sample)
        max_flag_delay_ms: 200          # fault_mask bit set within this many ms of at_s
        excluded: true                  # and it stays set to the end
        no_false_alarm: true            # no fault bit before at_s

Suite file:  {name: nightly, description: ..., scenarios: [loop170_triad_serial, ...]}  (names of scenario files)
"""

from __future__ import annotations

from common.errors import UserError

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

HIL_DIR = Path(__file__).resolve().parent
REPO = HIL_DIR.parent
SCENARIO_DIR = HIL_DIR / "scenarios"
SUITE_DIR = HIL_DIR / "suites"


class ScenarioError(UserError, ValueError):
    """A scenario or suite file is malformed; the message names the file and the field."""


CRITERIA_KEYS: dict[str, dict[str, type]] = {
    "device_vs_reference": {"max_position_m": float, "max_attitude_deg": float,
                            "min_stance_agreement_pct": float, "max_velocity_mps": float},
    "device_vs_truth": {"max_e_return_pct": float, "max_e_dist_pct": float, "max_end_error_m": float},
    "link": {"max_crc_errors": int, "max_frame_errors": int, "max_seq_gaps": int, "max_host_decode_errors": int,
             "max_lost_outputs": int, "min_crc_errors": int},
    "fault": {"sensor": int, "at_s": float, "max_flag_delay_ms": float, "excluded": bool, "no_false_alarm": bool},
}
TOP_KEYS = {"name", "description", "stream", "board", "link", "rate_hz", "geometry", "closed_loop", "params",
            "replay", "inject", "timeout_s", "stall_s", "retries", "criteria", "tags"}
STREAM_KEYS = {"synth", "recording", "format", "max_duration_s", "faults"}
REPLAY_KEYS = {"mode", "window", "chunk", "format"}
INJECT_KEYS = {"crc_errors"}


@dataclass
class Scenario:
    name: str
    path: str
    stream: dict[str, Any]
    board: dict[str, Any]
    link: str
    rate_hz: float | None = None
    geometry: str = "triad"
    closed_loop: bool = False
    params: dict[str, Any] = field(default_factory=dict)
    replay: dict[str, Any] = field(default_factory=lambda: {"mode": "lockstep", "window": None})
    inject: dict[str, Any] = field(default_factory=dict)
    timeout_s: float = 300.0
    stall_s: float = 10.0
    retries: int = 1
    criteria: dict[str, dict[str, Any]] = field(default_factory=dict)
    description: str = ""
    tags: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in ("name", "path", "description", "stream", "board", "link", "rate_hz",
                                              "geometry", "closed_loop", "params", "replay", "inject", "timeout_s",
                                              "stall_s", "retries", "criteria", "tags")}


def datasets_dir() -> Path:
    """The repository's datasets/, or $PYRANAV_DATASETS (bench.datasets)."""
    from bench import datasets
    return datasets.location()[0]


def expand(text: str) -> str:
    def sub(m: re.Match[str]) -> str:
        key = m.group(1)
        if key == "datasets":
            return str(datasets_dir())
        if key == "repo":
            return str(REPO)
        raise ScenarioError(f"unknown variable ${{{key}}} (known: ${{datasets}}, ${{repo}})")
    out = re.sub(r"\$\{(\w+)\}", sub, text)
    if "${datasets}" in text:  # walk.txt may be stored as walk.txt.xz (datasets/README.md)
        from bench import datasets
        out = str(datasets.resolve(out))
    return out


def _check_keys(where: str, got: dict[str, Any], allowed: set[str]) -> None:
    bad = sorted(set(got) - allowed)
    if bad:
        raise ScenarioError(f"{where}: unknown key(s) {', '.join(bad)} (allowed: {', '.join(sorted(allowed))})")


def parse_board(where: str, value: Any) -> dict[str, Any]:
    if isinstance(value, str):
        kind, _, unit = value.partition(":")
        d: dict[str, Any] = {"kind": kind}
        if unit:
            if not unit.isdigit():
                raise ScenarioError(f"{where}: board {value!r}: unit id after ':' must be a number")
            d["unit_id"] = int(unit)
    elif isinstance(value, dict):
        d = dict(value)
    else:
        raise ScenarioError(f"{where}: board must be a name (twin, qemu, hardware:UNIT) or a mapping")
    if d.get("kind") not in ("twin", "qemu", "hardware"):
        raise ScenarioError(f"{where}: board kind {d.get('kind')!r} is not one of twin, qemu, hardware")
    return d


def scenario_from_dict(data: Any, path: str = "<scenario>") -> Scenario:
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: a scenario file must hold one mapping, got {type(data).__name__}")
    _check_keys(path, data, TOP_KEYS)
    name = str(data.get("name") or Path(path).stem)
    stream = data.get("stream")
    if not isinstance(stream, dict):
        raise ScenarioError(f"{path}: 'stream' must be a mapping with 'synth' or 'recording'")
    _check_keys(f"{path}: stream", stream, STREAM_KEYS)
    if ("synth" in stream) == ("recording" in stream):
        raise ScenarioError(f"{path}: stream needs exactly one of 'synth' (generator spec) or 'recording' (a path)")
    if "synth" in stream and not isinstance(stream["synth"], dict):
        raise ScenarioError(f"{path}: stream.synth must be a mapping of generator arguments")
    link = data.get("link", "serial")
    if link not in ("serial", "can"):
        raise ScenarioError(f"{path}: link {link!r} is not 'serial' or 'can'")
    geometry = data.get("geometry", "triad")
    if geometry not in ("paper", "triad"):
        raise ScenarioError(f"{path}: geometry {geometry!r} is not 'paper' or 'triad'")
    replay = {"mode": "lockstep", "window": None, **(data.get("replay") or {})}
    _check_keys(f"{path}: replay", replay, REPLAY_KEYS)
    if replay["mode"] not in ("lockstep", "realtime"):
        raise ScenarioError(f"{path}: replay.mode {replay['mode']!r} is not 'lockstep' or 'realtime'")
    inject = dict(data.get("inject") or {})
    _check_keys(f"{path}: inject", inject, INJECT_KEYS)
    crit_in = data.get("criteria") or {}
    if not isinstance(crit_in, dict):
        raise ScenarioError(f"{path}: criteria must be a mapping")
    criteria: dict[str, dict[str, Any]] = {}
    for group, values in crit_in.items():
        if group not in CRITERIA_KEYS:
            raise ScenarioError(f"{path}: criteria group {group!r} unknown (known: {', '.join(CRITERIA_KEYS)})")
        if not isinstance(values, dict):
            raise ScenarioError(f"{path}: criteria.{group} must be a mapping")
        _check_keys(f"{path}: criteria.{group}", values, set(CRITERIA_KEYS[group]))
        conv = {}
        for k, v in values.items():
            typ = CRITERIA_KEYS[group][k]
            try:
                conv[k] = bool(v) if typ is bool else typ(v)
            except (TypeError, ValueError):
                raise ScenarioError(f"{path}: criteria.{group}.{k} = {v!r} is not a {typ.__name__}") from None
        criteria[group] = conv
    if "fault" in criteria and "sensor" not in criteria["fault"]:
        raise ScenarioError(f"{path}: criteria.fault needs 'sensor' (index of the faulty sensor)")
    if "fault" in criteria and "at_s" not in criteria["fault"]:
        raise ScenarioError(f"{path}: criteria.fault needs 'at_s' (fault start, s from the first sample)")
    if not criteria:
        raise ScenarioError(f"{path}: no criteria: a scenario that checks nothing cannot fail")
    try:
        scn = Scenario(
            name=name, path=str(path), stream=dict(stream), board=parse_board(path, data.get("board", "twin")),
            link=link, rate_hz=float(data["rate_hz"]) if data.get("rate_hz") is not None else None,
            geometry=geometry, closed_loop=bool(data.get("closed_loop", False)),
            params=dict(data.get("params") or {}), replay=replay, inject=inject,
            timeout_s=float(data.get("timeout_s", 300.0)), stall_s=float(data.get("stall_s", 10.0)),
            retries=int(data.get("retries", 1)), criteria=criteria,
            description=str(data.get("description", "")), tags=list(data.get("tags") or []))
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    return scn


def load_scenario(path: str | Path) -> Scenario:
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read: {exc}") from None
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{p}: not valid YAML: {exc}") from None
    return scenario_from_dict(data, str(p))


def find_scenario(name: str, scenario_dir: Path = SCENARIO_DIR) -> Path:
    p = Path(name)
    if p.suffix in (".yaml", ".yml") and p.exists():
        return p
    cand = scenario_dir / f"{name}.yaml"
    if cand.exists():
        return cand
    known = sorted(x.stem for x in scenario_dir.glob("*.yaml"))
    raise ScenarioError(f"no scenario {name!r} in {scenario_dir} (known: {', '.join(known) or 'none'})")


def load_suite(suite: str, suite_dir: Path = SUITE_DIR, scenario_dir: Path = SCENARIO_DIR) -> tuple[str, list[Scenario]]:
    """A suite name (hil/suites/NAME.yaml), a suite file path, or a single scenario file/name."""
    p = Path(suite)
    if not (p.suffix in (".yaml", ".yml") and p.exists()):
        p = suite_dir / f"{suite}.yaml"
    if not p.exists():
        try:
            return suite, [load_scenario(find_scenario(suite, scenario_dir))]
        except ScenarioError:
            known = sorted(x.stem for x in suite_dir.glob("*.yaml"))
            raise ScenarioError(f"no suite or scenario {suite!r} (suites: {', '.join(known)})") from None
    data = yaml.safe_load(p.read_text())
    if isinstance(data, dict) and "stream" in data:
        return p.stem, [scenario_from_dict(data, str(p))]
    if not isinstance(data, dict) or not isinstance(data.get("scenarios"), list):
        raise ScenarioError(f"{p}: a suite file needs 'scenarios: [name, ...]'")
    _check_keys(str(p), data, {"name", "description", "scenarios"})
    scenarios = [load_scenario(find_scenario(str(n), scenario_dir)) for n in data["scenarios"]]
    names = [s.name for s in scenarios]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ScenarioError(f"{p}: scenario names repeated: {', '.join(dup)}")
    return str(data.get("name") or p.stem), scenarios


def parse_shard(text: str | None) -> tuple[int, int]:
    if not text:
        return 1, 1
    m = re.fullmatch(r"(\d+)/(\d+)", text.strip())
    if not m or not (1 <= int(m.group(1)) <= int(m.group(2))):
        raise ScenarioError(f"--shard {text!r}: expected K/N with 1 <= K <= N, e.g. 2/3")
    return int(m.group(1)), int(m.group(2))


def select_shard(scenarios: list[Scenario], k: int, n: int) -> list[Scenario]:
    """Deterministic split (like twister's --subset): sorted by name, every n-th starting at k-1."""
    ordered = sorted(scenarios, key=lambda s: s.name)
    return [s for i, s in enumerate(ordered) if i % n == k - 1]
