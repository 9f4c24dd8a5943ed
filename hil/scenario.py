"""HIL scenarios and suites as YAML data files (hil/scenarios/*.yaml, hil/suites/*.yaml).

Scenario file (one mapping; unknown keys are errors so typos do not silently disable a check):

    name: loop170_triad_serial          # unique; default = file stem
    description: "paper's ~170 m loop, triad mode, over serial"
    stream:                             # exactly one of synth / recording
      synth: {path: loop170, seed: 3}   # keyword arguments for the synthetic walk generator (bench.synth)
      recording: "${datasets}/openshoe/walk_100521_2.txt"   # any supported recording; ${datasets} and
                                        # ${repo} are expanded; a missing recording is an ERROR
                                        # (`hil run --allow-skip`: SKIPPED, saying why)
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
    inject: {crc_errors: 0}             # corrupt N frames on the wire (serial only; link-health criteria then
                                        # expect them)
    timeout_s: 300                      # whole scenario (> 0); a board that stops answering for `stall_s` (> 0)
    stall_s: 10                         # is hung
    retries: 1                          # re-run after a board crash/hang (board restarted first); a pass on a
                                        # retry is reported FLAKY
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

Scenario kinds (`kind:`, default replay): replay (the above: a stream into a board, against the reference and
truth) and calibration_roundtrip ("calibrate a new unit" end to end on a simulated unit: `unit:` its spec,
`roundtrip:` the sessions and the walk, criteria group `roundtrip`; hil/roundtrip.py documents and checks them).

Suite file:  {name: nightly, description: ..., scenarios: [loop170_triad_serial, ...]}  (names of scenario files)

Everything is checked when the file is loaded, so nothing that cannot work reaches a board (ScenarioError, exit 2,
naming the file and field; invalid YAML names the line and column): unknown keys at every level (synth keys by the
generator's own check), numbers (timeouts > 0, retries >= 0, finite criteria), params against protocols/params.yaml
(known, integer for u32, within bounds), board kind, options and link (QEMU has no CAN), replay format and CRC
injection against the link, and flow control: the device credits every flow_credit_every samples and the bench
stops at flow_window frames in flight (magnetometer frames included), so the credit interval must fit in the window
(bench.replay.flow_plan; a recording's magnetometer rate is checked again before its board starts).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import yaml

from bench.boards import BoardSpecError, check_link
from bench.boards import parse_board as _parse_board
from common.errors import UserError
from protocols.spec import GEOMETRY_NAMES, LINK_KINDS, GeometryName, LinkKind

_S = TypeVar("_S", bound=str)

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
            "replay", "inject", "timeout_s", "stall_s", "retries", "criteria", "tags", "kind"}
KINDS = ("replay", "calibration_roundtrip")
ROUNDTRIP_KEYS = {"name", "description", "kind", "board", "link", "unit", "roundtrip", "timeout_s", "stall_s",
                  "retries", "criteria", "tags"}
STREAM_KEYS = {"synth", "recording", "format", "max_duration_s", "faults"}
REPLAY_KEYS = {"mode", "window", "format"}
INJECT_KEYS = {"crc_errors"}


@dataclass
class Scenario:
    name: str
    path: str
    stream: dict[str, Any]
    board: dict[str, Any]
    link: LinkKind
    rate_hz: float | None = None
    geometry: GeometryName = "triad"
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
    kind: str = "replay"
    unit: dict[str, Any] = field(default_factory=dict)        # calibration_roundtrip: the simulated unit's spec
    roundtrip: dict[str, Any] = field(default_factory=dict)   # calibration_roundtrip: sessions, walk, perturbation

    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in ("name", "path", "description", "stream", "board", "link", "rate_hz",
                                           "geometry", "closed_loop", "params", "replay", "inject", "timeout_s",
                                           "stall_s", "retries", "criteria", "tags")}
        if self.kind != "replay":   # the same dict loads back (run workers re-read it)
            d = {k: d[k] for k in ("name", "path", "description", "board", "link", "timeout_s", "stall_s", "retries",
                                   "criteria", "tags")}
            d.update(kind=self.kind, unit=self.unit, roundtrip=self.roundtrip)
        return d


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


def _board_of(where: str, value: Any) -> dict[str, Any]:
    """bench.boards.parse_board with its errors as ScenarioError."""
    try:
        return _parse_board(where, value)
    except BoardSpecError as exc:
        raise ScenarioError(str(exc)) from None


def _number(where: str, value: Any, *, integer: bool = False, minimum: float | None = None,
            positive: bool = False) -> float | int:
    """A YAML number (not a bool), finite, optionally an integer, > 0 or >= minimum. A string that reads as a
    number is one: YAML 1.1 (PyYAML) reads 1e-3, without a dot, as a string."""
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            pass
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and integer and float(value) != int(value):
        ok = False
    if not ok:
        raise ScenarioError(f"{where} = {value!r}: expected a finite {'integer' if integer else 'number'}")
    if positive and not value > 0:
        raise ScenarioError(f"{where} = {value!r}: must be > 0")
    if minimum is not None and value < minimum:
        raise ScenarioError(f"{where} = {value!r}: must be >= {minimum:g}")
    return int(value) if integer else float(value)


def _choice(where: str, value: Any, allowed: tuple[_S, ...]) -> _S:
    """value if it is one of allowed (typed as they are: a Literal stays a Literal), else ScenarioError."""
    for a in allowed:
        if value == a:
            return a
    raise ScenarioError(f"{where} {value!r} is not one of {', '.join(repr(a) for a in allowed)}")


def _mapping(where: str, value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ScenarioError(f"{where} must be a mapping, got {type(value).__name__}")
    return dict(value)


def check_params(path: str, params: dict[str, Any]) -> dict[str, Any]:
    """Device parameters: known in protocols/params.yaml, the right type, within its bounds."""
    from protocols import params as pparams
    out: dict[str, Any] = {}
    for k, v in params.items():
        where = f"{path}: params.{k}"
        if k not in pparams.BY_NAME:
            raise ScenarioError(f"{where}: not a device parameter (protocols/params.yaml; known: "
                                f"{', '.join(sorted(pparams.BY_NAME))})")
        p = pparams.BY_NAME[k]
        v = _number(where, v, integer=p.type == "u32")
        if pparams.check(k, v) != 0:
            raise ScenarioError(f"{where} = {v!r}: outside the parameter's bounds [{p.min:g}, {p.max:g}] {p.unit}")
        out[k] = v
    return out


def _synth_spec(path: str, stream: dict[str, Any], rate_hz: float | None) -> dict[str, Any]:
    """The generator spec as run() will give it, checked by the generator's own validation."""
    from bench.synth.walk import normalise_spec
    spec = _mapping(f"{path}: stream.synth", stream["synth"])
    if rate_hz is not None:
        spec.setdefault("rate_hz", rate_hz)
    if stream.get("faults"):
        spec.setdefault("faults", stream["faults"])
    try:
        return normalise_spec(spec)
    except UserError as exc:
        raise ScenarioError(f"{path}: stream.synth: {exc}") from None


def _check_stream(path: str, stream: Any, rate_hz: float | None) -> tuple[dict[str, Any], float | None]:
    """(stream, magnetometer frames per sample when known: synthetic streams)."""
    if not isinstance(stream, dict):
        raise ScenarioError(f"{path}: 'stream' must be a mapping with 'synth' or 'recording'")
    _check_keys(f"{path}: stream", stream, STREAM_KEYS)
    if ("synth" in stream) == ("recording" in stream):
        raise ScenarioError(f"{path}: stream needs exactly one of 'synth' (generator spec) or 'recording' (a path)")
    if stream.get("max_duration_s") is not None:
        _number(f"{path}: stream.max_duration_s", stream["max_duration_s"], positive=True)
    if stream.get("faults") and not isinstance(stream["faults"], list):
        raise ScenarioError(f"{path}: stream.faults must be a list of fault mappings")
    if "recording" in stream:
        if not isinstance(stream["recording"], str) or not stream["recording"]:
            raise ScenarioError(f"{path}: stream.recording must be a path (string)")
        if stream.get("faults"):
            raise ScenarioError(f"{path}: stream.faults are injected into synthetic walks only, not a recording")
        from bench.recording import FORMATS
        _choice(f"{path}: stream.format", stream.get("format", "auto") or "auto", ("auto", "pyranav", "rec") + FORMATS)
        return dict(stream), None
    if "format" in stream:
        raise ScenarioError(f"{path}: stream.format applies to a recording, not to a synthetic walk")
    spec = _synth_spec(path, stream, rate_hz)
    mag = float(spec["mag_rate_hz"] or 0.0)
    return dict(stream), mag / float(spec["rate_hz"])


def check_flow(path: str, params: dict[str, Any], replay: dict[str, Any], mag_ratio: float | None) -> None:
    """Flow-control settings that cannot work are refused before a board starts (bench.replay.flow_plan has the
    rule: the device credits every flow_credit_every samples, the bench stops at the window, so the credit
    interval must fit in the window). Sets replay.window to the window the device will use."""
    from bench.replay import FlowConfigError, flow_plan
    from protocols import params as pparams
    w_param, w_replay = params.get("flow_window"), replay.get("window")
    if w_replay is not None:
        lo, hi = pparams.bounds()["flow_window"]
        w_replay = _number(f"{path}: replay.window", w_replay, integer=True, minimum=lo)
        if w_replay > hi:
            raise ScenarioError(f"{path}: replay.window = {w_replay}: must be <= {hi} (param flow_window)")
    if w_param is not None and w_replay is not None and w_param != w_replay:
        raise ScenarioError(f"{path}: replay.window {w_replay} and params.flow_window {w_param} disagree "
                            "(they are the same device setting: give one)")
    window = w_param if w_param is not None else w_replay
    replay["window"] = window
    credit = params.get("flow_credit_every")
    if window is None and credit is None:
        return
    window = int(window if window is not None else pparams.get("flow_window").max)
    try:
        if credit is not None:
            flow_plan(window, int(credit), 0.0)      # any stream: the interval must fit in the window
        if mag_ratio is not None:
            flow_plan(window, int(credit) if credit is not None else 1, mag_ratio)
    except FlowConfigError as exc:
        raise ScenarioError(f"{path}: params: {exc}") from None


def _check_replay(path: str, data: dict[str, Any], link: str, geometry: str) -> dict[str, Any]:
    replay = {"mode": "lockstep", "window": None, **_mapping(f"{path}: replay", data.get("replay"))}
    _check_keys(f"{path}: replay", replay, REPLAY_KEYS)
    _choice(f"{path}: replay.mode", replay["mode"], ("lockstep", "realtime"))
    fmt = _choice(f"{path}: replay.format", replay.get("format", "full"), ("full", "compact"))
    if fmt == "compact" and (geometry != "paper" or link != "serial"):
        raise ScenarioError(f"{path}: replay.format compact carries the face-normal axis only: it needs "
                            f"geometry paper and link serial (got {geometry}, {link})")
    return replay


def _check_inject(path: str, data: dict[str, Any], link: str) -> dict[str, Any]:
    inject = _mapping(f"{path}: inject", data.get("inject"))
    _check_keys(f"{path}: inject", inject, INJECT_KEYS)
    if "crc_errors" in inject:
        inject["crc_errors"] = _number(f"{path}: inject.crc_errors", inject["crc_errors"], integer=True, minimum=0)
        if inject["crc_errors"] and link != "serial":
            raise ScenarioError(f"{path}: inject.crc_errors corrupts serial frames: it needs link serial, not {link}")
    return inject


def _check_criteria(path: str, crit_in: Any) -> dict[str, dict[str, Any]]:
    if not isinstance(crit_in, dict):
        raise ScenarioError(f"{path}: criteria must be a mapping")
    criteria: dict[str, dict[str, Any]] = {}
    for group, values in crit_in.items():
        if group not in CRITERIA_KEYS:
            raise ScenarioError(f"{path}: criteria group {group!r} unknown (known: {', '.join(CRITERIA_KEYS)})")
        if not isinstance(values, dict):
            raise ScenarioError(f"{path}: criteria.{group} must be a mapping")
        _check_keys(f"{path}: criteria.{group}", values, set(CRITERIA_KEYS[group]))
        conv: dict[str, Any] = {}
        for k, v in values.items():
            typ = CRITERIA_KEYS[group][k]
            if typ is bool:
                if not isinstance(v, bool):
                    raise ScenarioError(f"{path}: criteria.{group}.{k} = {v!r} is not a bool (true / false)")
                conv[k] = v
            else:   # an int criterion given 2.5 is refused, not truncated
                try:
                    conv[k] = _number(f"{path}: criteria.{group}.{k}", v, integer=typ is int)
                except ScenarioError:
                    raise ScenarioError(f"{path}: criteria.{group}.{k} = {v!r} is not a finite "
                                        f"{'integer' if typ is int else 'number'}") from None
        criteria[group] = conv
    fault = criteria.get("fault")
    if fault is not None:
        for key, what in (("sensor", "index of the faulty sensor"), ("at_s", "fault start, s from the first sample")):
            if key not in fault:
                raise ScenarioError(f"{path}: criteria.fault needs '{key}' ({what})")
        if not 0 <= fault["sensor"] <= 3:
            raise ScenarioError(f"{path}: criteria.fault.sensor = {fault['sensor']}: expected 0..3")
    if not criteria:
        raise ScenarioError(f"{path}: no criteria: a scenario that checks nothing cannot fail")
    return criteria


def _check_run_limits(path: str, data: dict[str, Any]) -> dict[str, Any]:
    """timeout_s, stall_s (> 0: a negative timeout would fail at once and be retried), retries (>= 0)."""
    return {"timeout_s": _number(f"{path}: timeout_s", data.get("timeout_s", 300.0), positive=True),
            "stall_s": _number(f"{path}: stall_s", data.get("stall_s", 10.0), positive=True),
            "retries": _number(f"{path}: retries", data.get("retries", 1), integer=True, minimum=0)}


def _roundtrip_from_dict(data: dict[str, Any], path: str, name: str) -> Scenario:
    """A calibration_roundtrip scenario (hil/roundtrip.py): its unit, sessions and criteria, checked."""
    from hil import roundtrip
    _check_keys(path, data, ROUNDTRIP_KEYS)
    board = _board_of(path, data.get("board", "twin"))
    if board.get("kind") != "twin":
        raise ScenarioError(f"{path}: board: a {roundtrip.KIND} runs on a simulated unit, i.e. the twin (got "
                            f"{board.get('kind')})")
    unit, rt = roundtrip.check(path, data)
    crit = _mapping(f"{path}: criteria", data.get("criteria"))
    _check_keys(f"{path}: criteria", crit, {"roundtrip"})
    values = _mapping(f"{path}: criteria.roundtrip", crit.get("roundtrip"))
    _check_keys(f"{path}: criteria.roundtrip", values, set(roundtrip.CRITERIA))
    conv: dict[str, Any] = {}
    for k, v in values.items():
        if roundtrip.CRITERIA[k] is bool:
            if not isinstance(v, bool):
                raise ScenarioError(f"{path}: criteria.roundtrip.{k} = {v!r} is not a bool (true / false)")
            conv[k] = v
        else:
            conv[k] = _number(f"{path}: criteria.roundtrip.{k}", v, positive=True)
    if not any(conv.values()):
        raise ScenarioError(f"{path}: no criteria: a scenario that checks nothing cannot fail")
    tags = data.get("tags") or []
    if not isinstance(tags, list) or not all(isinstance(t, str) for t in tags):
        raise ScenarioError(f"{path}: tags must be a list of strings")
    return Scenario(name=name, path=str(path), stream={}, board=board, link="serial", criteria={"roundtrip": conv},
                    description=str(data.get("description", "")), tags=list(tags), kind=roundtrip.KIND, unit=unit,
                    roundtrip=rt, **_check_run_limits(path, data))


def scenario_from_dict(data: Any, path: str = "<scenario>") -> Scenario:
    """A checked Scenario: every value is validated here, so nothing that cannot work reaches a board."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: a scenario file must hold one mapping, got {type(data).__name__}")
    kind = _choice(f"{path}: kind", data.get("kind", "replay"), KINDS)
    if kind != "replay":
        name = str(data.get("name") or Path(path).stem)
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", name) or name.startswith("."):
            raise ScenarioError(f"{path}: name {name!r}: letters, digits, '_', '-', '.' only (it names a report "
                                "folder)")
        return _roundtrip_from_dict(data, path, name)
    _check_keys(path, data, TOP_KEYS)
    name = str(data.get("name") or Path(path).stem)
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", name) or name.startswith("."):
        raise ScenarioError(f"{path}: name {name!r}: letters, digits, '_', '-', '.' only (it names a report folder)")
    link = _choice(f"{path}: link", data.get("link", "serial"), LINK_KINDS)
    geometry = _choice(f"{path}: geometry", data.get("geometry", "triad"), GEOMETRY_NAMES)
    board = _board_of(path, data.get("board", "twin"))
    try:
        check_link(path, board, link)
    except BoardSpecError as exc:
        raise ScenarioError(str(exc)) from None
    rate = data.get("rate_hz")
    rate_hz = None if rate is None else _number(f"{path}: rate_hz", rate, positive=True)
    stream, mag_ratio = _check_stream(path, data.get("stream"), rate_hz)
    params = check_params(path, _mapping(f"{path}: params", data.get("params")))
    replay = _check_replay(path, data, link, geometry)
    check_flow(path, params, replay, mag_ratio)
    closed_loop = data.get("closed_loop", False)
    if not isinstance(closed_loop, bool):
        raise ScenarioError(f"{path}: closed_loop = {closed_loop!r}: expected true or false")
    tags = data.get("tags") or []
    if not isinstance(tags, list) or not all(isinstance(t, str) for t in tags):
        raise ScenarioError(f"{path}: tags must be a list of strings")
    return Scenario(name=name, path=str(path), stream=stream, board=board, link=link, rate_hz=rate_hz,
                    geometry=geometry, closed_loop=closed_loop, params=params, replay=replay,
                    inject=_check_inject(path, data, link), criteria=_check_criteria(path, data.get("criteria") or {}),
                    description=str(data.get("description", "")), tags=list(tags), **_check_run_limits(path, data))


def load_yaml(path: str | Path) -> Any:
    """A YAML file's data; unreadable or invalid YAML is a ScenarioError naming the file, line and column."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{p}: cannot read: {exc}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{p}:{mark.line + 1}:{mark.column + 1}" if mark is not None else str(p)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        context = getattr(exc, "context", None)
        raise ScenarioError(f"{where}: not valid YAML: {problem}" + (f" ({context})" if context else "")) from None


def load_scenario(path: str | Path) -> Scenario:
    return scenario_from_dict(load_yaml(path), str(path))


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
    data = load_yaml(p)
    if isinstance(data, dict) and ("stream" in data or "kind" in data):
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
