"""`pyranav` subcommands of the bench package (see pyranav/cli.py): synth, import, inspect, export."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path


def _cli_error(msg: str):
    from common.errors import UsageError
    return UsageError(msg)


def _parse_value(text: str):
    """A --set value: JSON if it parses (numbers, true/false, lists, objects), else the plain string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _write_json(path: str, data: dict) -> None:
    from common.files import write_json
    write_json(path, data)


def _check_out(out: str) -> None:
    """Refuse an --out that save() would refuse, before any long work."""
    p = Path(out)
    if p.exists() and (not p.is_dir() or not ((p / "meta.json").is_file() or not any(p.iterdir()))):
        raise _cli_error(f"{p}: exists and is not a recording directory; refusing to replace it")


def _save(rec, out):
    from bench.recording import RecordingError, save
    try:
        return save(rec, out)
    except RecordingError as exc:
        raise _cli_error(str(exc)) from None


def _summary(rec, path=None, gap_max_periods: float | None = None) -> dict:
    m = rec.meta
    out = {"path": str(path) if path else None, "source": m["source"], "n_sensors": rec.n_sensors,
           "n_samples": rec.n_samples, "duration_s": round(rec.duration_s, 6), "rate_hz": m["rate_hz"],
           "mag_rate_hz": m.get("mag_rate_hz"), "n_mag_samples": int(len(rec.mag_t_us)) if rec.mag is not None else 0,
           "count_dtype": m["count_dtype"], "geometry": m["geometry"]["mode"], "closed_loop": m["closed_loop"],
           "path_length_m": m.get("path_length_m"), "has_truth": rec.truth is not None,
           "faults": m.get("faults", []), "notes": m.get("notes", ""),
           "import_warnings": list(m.get("import_warnings") or []), "gaps": rec.gap_summary(gap_max_periods),
           "alignment": _alignment(rec)}
    return out


def _alignment(rec) -> dict:
    """Whether the recording is long enough for the still-start alignment (SPEC 4: at least
    round(init_time_s x rate) samples, then the sample that ends it), at the default init_time_s."""
    from protocols import params
    init_s = float(params.get("init_time_s").default)
    need = int(round(init_s * float(rec.meta["rate_hz"]))) + 1
    return {"init_time_s": init_s, "min_samples": need, "n_samples": rec.n_samples, "ok": rec.n_samples >= need}


def _print_summary(s: dict) -> None:
    L = f"{s['path_length_m']:.2f} m" if s["path_length_m"] else "unknown"
    print(f"{s['path'] or ''}: {s['source']}, {s['n_sensors']} sensor(s) ({s['geometry']}), {s['n_samples']} samples, "
          f"{s['duration_s']:.1f} s at {s['rate_hz']:.3f} Hz, mag {s['n_mag_samples']} samples, "
          f"closed loop {s['closed_loop']}, path length {L}, truth {'yes' if s['has_truth'] else 'no'}, "
          f"{len(s['faults'])} fault(s)")
    g = s["gaps"]
    if g["count"]:
        first = ", ".join(f"{x['duration_s']:.3f} s at {x['t_start_s']:.3f} s (sample {x['index']})"
                          for x in g["gaps"][:5])
        print(f"  GAPS: {g['count']} time gap(s) longer than {g['max_periods']:g} sample periods, "
              f"{g['total_s']:.3f} s in all (longest {g['longest_s']:.3f} s, {g['missing_samples']} samples "
              f"missing): {first}{', ...' if g['count'] > 5 else ''}")
    else:
        print(f"  gaps: none (no interval longer than {g['max_periods']:g} sample periods)")
    a = s["alignment"]
    if not a["ok"]:
        print(f"  TOO SHORT TO ALIGN: {a['n_samples']} samples; the still-start alignment needs at least "
              f"{a['min_samples']} ({a['init_time_s']:g} s, parameter init_time_s)")
    for w in s["import_warnings"]:
        print(f"  import warning: {w}")


# ----------------------------------------------------------------------------------------------------- synth

def cmd_synth(args) -> int:
    from bench.synth import SpecError, load_spec, normalise_spec, walk

    try:
        spec = load_spec(args.spec) if args.spec else normalise_spec({})
        over = {}
        for key, val in (("path", args.path), ("mode", args.mode), ("seed", args.seed),
                         ("duration_s", args.duration), ("laps", args.laps), ("errors", args.errors),
                         ("rate_hz", args.rate), ("mag_rate_hz", args.mag_rate), ("length_m", args.length)):
            if val is not None:
                over[key] = val
        if args.no_noise:
            over["noise"] = False
        if args.no_quantise:
            over["quantise"] = False
        if args.no_mag:
            over["mag_rate_hz"] = 0
        for item in args.set or []:
            if "=" not in item:
                raise SpecError(f"--set expects KEY=VALUE, got {item!r}")
            k, v = item.split("=", 1)
            if k.startswith("gait."):
                over.setdefault("gait", dict(spec["gait"]))[k[5:]] = _parse_value(v)
            else:
                over[k] = _parse_value(v)
        if args.fault:
            faults = list(spec["faults"])
            for f in args.fault:
                val = _parse_value(f)
                if not isinstance(val, dict):
                    raise SpecError(f"--fault expects a JSON object, got {f!r}")
                faults.append(val)
            over["faults"] = faults
        spec = normalise_spec({**spec, **over})
    except SpecError as exc:
        raise _cli_error(str(exc)) from None

    _check_out(args.out)
    bar = None
    t0 = time.perf_counter()
    if not args.quiet:
        from tqdm import tqdm
        bar = tqdm(total=0, unit="sample", unit_scale=True, desc="synth", file=sys.stderr, leave=False)

    def progress(done, total):
        if bar is not None:
            bar.total = total
            bar.n = done
            bar.refresh()

    rec = walk(progress=progress, **spec)
    gen_s = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    out = _save(rec, args.out)
    s = _summary(rec, out)
    s["generate_s"] = round(gen_s, 3)
    s["total_s"] = round(time.perf_counter() - t0, 3)
    if not args.quiet and args.json != "-":
        _print_summary(s)
        print(f"generated in {gen_s:.2f} s ({rec.n_samples * rec.n_sensors / gen_s / 1e6:.2f} M sensor-samples/s), "
              f"written in {s['total_s'] - gen_s:.2f} s")
    if args.json:
        _write_json(args.json, s)
    return 0


# ---------------------------------------------------------------------------------------------- import / info

def _load(path, fmt, **opts):
    """Load any recording; import warnings (a dropped final line, ...) go to stderr once, as "warning: ..."."""
    import warnings

    from bench.importers.text import RecordingWarning
    from bench.recording import RecordingError, load
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RecordingWarning)
            rec = load(path, None if fmt in (None, "auto") else fmt, **opts)
    except RecordingError as exc:
        raise _cli_error(str(exc)) from None
    for w in caught:
        if issubclass(w.category, RecordingWarning):
            print(f"pyranav: warning: {w.message}", file=sys.stderr)
        else:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    return rec


# which `pyranav import` options each format takes (option dest -> importer keyword)
IMPORT_OPTIONS = {
    "csv": ("accel_counts_per_mps2", "gyro_counts_per_radps", "mag_counts_per_uT", "rate_hz", "mag_axes", "columns",
            "units"),
    "ros": ("topics", "mag_topics", "mag_file", "stamp", "geometry"),
    "canlog": ("accel_counts_per_mps2", "gyro_counts_per_radps", "mag_counts_per_uT", "rate_hz", "geometry"),
    "capture": ("accel_counts_per_mps2", "gyro_counts_per_radps", "mag_counts_per_uT", "rate_hz", "geometry"),
}
_OPTION_FLAGS = {"accel_counts_per_mps2": "--accel-scale", "gyro_counts_per_radps": "--gyro-scale",
                 "mag_counts_per_uT": "--mag-scale", "rate_hz": "--rate", "mag_axes": "--mag-axes",
                 "columns": "--columns", "units": "--units", "topics": "--topic", "mag_topics": "--mag-topic",
                 "mag_file": "--mag-file", "stamp": "--stamp", "geometry": "--geometry"}


def cmd_import(args) -> int:

    opts = {}
    if args.closed_loop is not None:
        opts["closed_loop"] = args.closed_loop
    if args.path_length is not None:
        opts["path_length_m"] = args.path_length
    fmt = args.format
    if fmt in (None, "auto"):
        fmt = "csv" if args.columns else _detect(args.input)
    allowed = IMPORT_OPTIONS.get(fmt, ())
    for key, flag in _OPTION_FLAGS.items():
        val = getattr(args, key, None)
        if val is None:
            continue
        if key not in allowed:
            takes = sorted(f for f, keys in IMPORT_OPTIONS.items() if key in keys)
            raise _cli_error(f"{flag} applies to {' / '.join(takes)} input only; {args.input} is {fmt}")
        opts[key] = val
    if fmt == "native" and opts:
        raise _cli_error("--closed-loop/--path-length: a native recording keeps its metadata (edit meta.json)")
    _check_out(args.out)
    rec = _load(args.input, fmt, **opts)
    if args.int16:
        rec = rec.requantise()
    out = _save(rec, args.out)
    s = _summary(rec, out)
    if not args.quiet and args.json != "-":
        _print_summary(s)
    if args.json:
        _write_json(args.json, s)
    return 0


def _detect(path):
    from bench.recording import RecordingError, detect_format
    try:
        return detect_format(path)
    except RecordingError as exc:
        raise _cli_error(str(exc)) from None


def cmd_inspect(args) -> int:
    from reference.gaps import DEFAULT_MAX_PERIODS
    if args.gap_max_periods is not None and not args.gap_max_periods > 1:
        raise _cli_error(f"--gap-max-periods: expected a number of periods > 1, got {args.gap_max_periods}")
    rec = _load(args.recording, args.format)
    s = _summary(rec, args.recording, args.gap_max_periods or DEFAULT_MAX_PERIODS)
    s["format"] = _detect(args.recording) if args.format in (None, "auto") else args.format
    s["sensors"] = rec.meta["sensors"]
    s["calibration_id"] = rec.meta.get("calibration_id")
    s["timing"] = rec.meta.get("timing")
    if args.json != "-":  # '-': the JSON alone on stdout
        _print_inspect(s)
    if args.json:
        _write_json(args.json, s)
    return 0


def _print_inspect(s: dict) -> None:
    _print_summary(s)
    print(f"format {s['format']}, counts {s['count_dtype']}, calibration {s['calibration_id']}")
    for i, sens in enumerate(s["sensors"]):
        print(f"  sensor {i} {sens['id']} ({sens.get('model', '?')}): {sens['accel_counts_per_mps2']:.6g} counts/(m/s^2), "
              f"{sens['gyro_counts_per_radps']:.6g} counts/(rad/s), mag {sens.get('mag_counts_per_uT')} counts/uT "
              f"({sens.get('mag_axes', 'sensor')} axes)")
    if s["notes"]:
        print(f"  notes: {s['notes']}")


def cmd_export(args) -> int:
    from bench.importers.csv import write_csv
    rec = _load(args.recording, args.format)
    out = write_csv(rec, args.csv, si_units=not args.raw)
    if not args.quiet:
        print(f"wrote {out} ({rec.n_samples} rows, {'raw counts' if args.raw else 'SI units'})")
    return 0


def cmd_datasets(args) -> int:
    from bench import datasets
    root, source = datasets.location()
    checks = datasets.verify(root) if root.is_dir() else []
    ok = root.is_dir() and all(c["ok"] for c in checks)
    out = {"root": str(root), "source": source, "exists": root.is_dir(), "files": checks, "ok": ok}
    if args.json != "-":
        print(f"datasets: {root} ({source})" + ("" if root.is_dir() else ": NOT A DIRECTORY"))
        for c in checks:
            state = "ok" if c["ok"] else ("MISSING" if c["path"] is None else "SHA-256 DIFFERS")
            print(f"  {c['name']}: {state}" + (f" ({c['path']})" if c["path"] else ""))
    if args.json:
        _write_json(args.json, out)
    if not ok:
        raise _cli_error(f"datasets in {root} ({source}): " + ("not a directory" if not root.is_dir() else
                         ", ".join(c["name"] for c in checks if not c["ok"]) + " missing or not the original bytes"))
    return 0


FORMAT_CHOICES = ("auto", "native", "openshoe", "xio", "csv", "ros", "canlog", "capture")


def _bool(text: str) -> bool:
    t = text.lower()
    if t in ("1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true/false, got {text!r}")


SYNTH_FAULT_KINDS = ("stuck", "bias_jump", "dropout", "saturation", "dying", "gap")  # = bench.synth.FAULT_KINDS (a
# test keeps them equal; not imported here so that building the parser stays cheap for every command)


def register(sub) -> None:
    _register_synth(sub)
    _register_import(sub)
    _register_inspect_export_datasets(sub)


def _register_synth(sub) -> None:
    p = sub.add_parser(
        "synth", help="generate a synthetic walk with truth (a recording)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Generate a seeded synthetic foot-mounted walk: the gait/path motion with exact derivatives, "
                    "every sensor's signals at its lever arm and mounting, the MPU9250/AK8963 error model, "
                    "injected faults, int16 counts, and the truth (trajectory, stance, fault mask).",
        epilog="Spec keys (YAML/JSON --spec, or --set KEY=VALUE; see docs/recordings.md): path, length_m, laps, "
               "duration_s, mode, present, alpha_deg, azimuth0_deg, radius_m, height_m, seed, rate_hz, mag_rate_hz, "
               "errors, noise, quantise, accel_fs_g, gyro_fs_dps, gravity, field_uT, dip_deg, declination_deg, "
               "disturbances, faults, gait (gait.cadence_spm, gait.speed_mps, gait.pauses, ...), truth_every, "
               "unit_id.\n\nExamples:\n"
               "  pyranav synth --path loop170 --mode array --seed 1 --out walk.rec\n"
               "  pyranav synth --path figure8 --mode single --errors residual --out f8.rec\n"
               "  pyranav synth --duration 1800 --out long.rec          (30-min walk: repeated loops)\n"
               "  pyranav synth --fault '{\"kind\": \"dying\", \"sensor\": 2, \"start_s\": 60}' --out dying.rec\n"
               "  pyranav synth --set gait.pauses='[[30, 10]]' --set gait.cadence_spm=120 --out w.rec")
    p.add_argument("--spec", metavar="FILE", help="YAML/JSON spec file (options below override it)")
    p.add_argument("--path", choices=("loop170", "figure8", "corridor", "stairs", "straight"),
                   help="path preset (default loop170: the paper's ~170 m closed loop)")
    p.add_argument("--mode", choices=("array", "single"), help="four-sensor pyramid (default) or one orthogonal IMU")
    p.add_argument("--seed", type=int, help="random seed (default 0): the same seed gives identical files")
    p.add_argument("--duration", type=float, metavar="S", help="walk at least S seconds (more laps)")
    p.add_argument("--laps", type=int, help="laps of the path (default 1)")
    p.add_argument("--length", type=float, metavar="M", help="scale the path to about M metres")
    p.add_argument("--errors", choices=("datasheet", "residual", "ideal"),
                   help="sensor error profile: uncalibrated datasheet tolerances (default), residual after "
                        "calibration, or ideal (no errors, no noise)")
    p.add_argument("--rate", type=float, metavar="HZ", help="accel/gyro sample rate (default 1000)")
    p.add_argument("--mag-rate", type=float, metavar="HZ", help="magnetometer rate (default 100)")
    p.add_argument("--no-mag", action="store_true", help="no magnetometer stream")
    p.add_argument("--no-noise", action="store_true", help="switch off white noise, bias instability, random walk")
    p.add_argument("--no-quantise", action="store_true", help="int32 counts at 1e-6 SI (no int16 quantisation)")
    p.add_argument("--fault", action="append", metavar="JSON",
                   help="add a fault, e.g. '{\"kind\": \"stuck\", \"sensor\": 1, \"start_s\": 40, \"channel\": \"gyro\"}' "
                        f"(kinds: {', '.join(SYNTH_FAULT_KINDS)}; 'gap' removes whole rows: "
                        "{\"kind\": \"gap\", \"start_s\": 30, \"end_s\": 30.5}; keys in docs/recordings.md)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="any spec key (JSON values), gait.X for gait")
    p.add_argument("--out", required=True, metavar="DIR.rec", help="output recording directory (written atomically)")
    p.add_argument("--json", metavar="FILE", help="write a JSON summary (incl. generation time; '-': stdout, alone)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=cmd_synth)


def _register_import(sub) -> None:
    p = sub.add_parser(
        "import", help="convert OpenShoe / x-io / CSV / ROS / CAN logs / captures (or a recording) into a recording",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Read any supported input (format detected, or --format) and write a NAME.rec recording "
                    "(docs/recordings.md). Float sources become int32 counts at 1e-6 SI per count (lossless); "
                    "--int16 requantises to MPU9250 scales (+-16 g, +-2000 deg/s) e.g. for replay to a board. "
                    "Time stamps are kept as the source has them; gaps are found and reported.",
        epilog="examples:\n"
               "  pyranav import log.csv --columns ax,ay,az,gx,gy,gz --units si --rate 820 --out log.rec\n"
               "  pyranav import imu.csv --mag-file mag.csv --out r.rec          # rostopic echo -p CSVs\n"
               "  pyranav import walk_bag/ --topic /imu0 --topic /imu1 --geometry pyramid --out r.rec\n"
               "  pyranav import replay.blf --out r.rec                          # python-can log of the CAN frames\n"
               "  pyranav import capture_dir/ --out r.rec                        # bench capture (live.rec / raw.bin)")
    p.add_argument("input", help="OpenShoe data_inert.txt, x-io CSV file or log directory, plain CSV, ROS bag or "
                                 "topic CSV, python-can log (.asc .blf .log .trc .mf4), capture directory or raw.bin, "
                                 "or NAME.rec")
    p.add_argument("--format", choices=FORMAT_CHOICES, default="auto")
    p.add_argument("--out", required=True, metavar="DIR.rec")
    p.add_argument("--closed-loop", type=_bool, metavar="BOOL",
                   help="the walk ends where it started (OpenShoe default true, others false)")
    p.add_argument("--path-length", type=float, metavar="M", help="true path length if known")
    g = p.add_argument_group("plain CSV (also: no header, no time column)")
    g.add_argument("--columns", metavar="NAMES",
                   help="the file's columns in order, comma separated, with the plain-CSV names (t_s, t_us, seq, "
                        "ax ay az gx gy gz [mx my mz] per sensor, e.g. ax1; '_' skips a column); for a file without "
                        "a header (a first line that is not numbers is then ignored)")
    g.add_argument("--units", choices=("counts", "si", "g-dps"),
                   help="unit of columns named without a suffix: counts (default; needs the scales), si (m/s^2, "
                        "rad/s, uT) or g-dps (g, deg/s, uT)")
    g.add_argument("--rate", dest="rate_hz", type=float, metavar="HZ",
                   help="sample rate: the time base of a file without a time column (sample k at k / HZ); else the "
                        "nominal rate (CSV, CAN log, capture)")
    g.add_argument("--accel-scale", dest="accel_counts_per_mps2", metavar="C",
                   help="raw counts: counts per m/s^2 (one number, or one per sensor separated by spaces); also for "
                        "CAN logs and captures without a stream_config")
    g.add_argument("--gyro-scale", dest="gyro_counts_per_radps", metavar="C", help="raw counts: counts per rad/s")
    g.add_argument("--mag-scale", dest="mag_counts_per_uT", metavar="C", help="raw counts: counts per uT")
    g.add_argument("--mag-axes", choices=("sensor", "ak8963"), help="plain CSV: magnetometer axis convention")
    g = p.add_argument_group("ROS bags and topic CSV (sensor_msgs/Imu, sensor_msgs/MagneticField)")
    g.add_argument("--topic", dest="topics", action="append", metavar="NAME",
                   help="Imu topic; repeat for an array (sensor 0, 1, ... in this order); default: the only one")
    g.add_argument("--mag-topic", dest="mag_topics", action="append", metavar="NAME",
                   help="MagneticField topic, one per --topic in the same order ('none': no magnetometer); "
                        "default: the only one, with a single IMU")
    g.add_argument("--mag-file", metavar="CSV", help="topic CSV of the MagneticField messages beside an Imu CSV")
    g.add_argument("--stamp", choices=("header", "receive"),
                   help="time of a message: its header stamp (default) or when it was recorded")
    p.add_argument("--geometry", metavar="G",
                   help="several sensors (ROS, CAN log, capture): aligned (sensors = body axes at the origin; the "
                        "ROS default), pyramid (this project's array; the CAN default), or a file: a recording "
                        "(NAME.rec) or JSON/YAML with rotations (S 3x3) and lever_arms_m")
    p.add_argument("--int16", action="store_true", help="requantise to int16 MPU9250 scales")
    p.add_argument("--json", metavar="FILE", help="write a JSON summary ('-': stdout, alone)")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=cmd_import)


def _register_inspect_export_datasets(sub) -> None:
    p = sub.add_parser("inspect", help="summarise a recording (any supported format)",
                       description="Print what a recording holds: sensors, scales, rates, duration, truth, faults; "
                                   "its time gaps, whether it is long enough to align, and what the import "
                                   "dropped (a final line cut mid-write).")
    p.add_argument("recording")
    p.add_argument("--format", choices=FORMAT_CHOICES, default="auto")
    p.add_argument("--gap-max-periods", type=float, metavar="P",
                   help="a gap is an interval longer than P nominal sample periods (default: parameter "
                        "gap_max_periods, 5)")
    p.add_argument("--json", metavar="FILE", help="write the summary as JSON ('-': stdout, alone)")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("export", help="write a recording as plain CSV",
                       description="Plain CSV (docs/recordings.md): SI columns (default) or raw counts with the "
                                   "scales as '# key: value' lines (--raw). Readable back with `pyranav import`.")
    p.add_argument("recording")
    p.add_argument("--format", choices=FORMAT_CHOICES, default="auto")
    p.add_argument("--csv", required=True, metavar="FILE")
    p.add_argument("--raw", action="store_true", help="raw counts instead of SI units")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("datasets", help="where the real walks are, and check them",
                       description="The real datasets (OpenShoe walks): the repository's datasets/ folder, or "
                                   "$PYRANAV_DATASETS when set. Lists the walks and checks the SHA-256 of every "
                                   "decompressed file against datasets/SHA256SUMS; exit 2 when one is missing or "
                                   "differs.")
    p.add_argument("--json", metavar="FILE", help="write the listing and checks as JSON ('-' for stdout)")
    p.set_defaults(func=cmd_datasets)


# ------------------------------------------------------------------------------------------------- benchmark

def cmd_bench_synth(args) -> int:
    """Generation (and write) speed of a long four-sensor walk."""
    from bench import recording
    from bench.synth import walk

    results = []
    for mode in ("array", "single"):
        t0 = time.perf_counter()
        rec = walk(path="loop170", mode=mode, seed=1, duration_s=args.duration)
        gen = time.perf_counter() - t0
        with tempfile.TemporaryDirectory() as tmp:
            t1 = time.perf_counter()
            out = recording.save(rec, Path(tmp) / "bench.rec")
            wr = time.perf_counter() - t1
            size = sum(f.stat().st_size for f in out.iterdir())
        row = {"mode": mode, "n_sensors": rec.n_sensors, "duration_s": round(rec.duration_s, 3),
               "n_samples": rec.n_samples, "generate_s": round(gen, 3), "write_s": round(wr, 3),
               "samples_per_s": round(rec.n_samples / gen), "bytes": size}
        results.append(row)
        print(f"{mode:6s} {rec.n_sensors} sensor(s), {rec.duration_s / 60:.1f} min at 1 kHz: generate {gen:.2f} s "
              f"({row['samples_per_s'] / 1e3:.0f} k samples/s), write {wr:.2f} s, {size / 1e6:.0f} MB")
    if args.json:
        _write_json(args.json, {"benchmark": "synth", "results": results})
    return 0


def register_bench(sub) -> None:
    p = sub.add_parser("synth", help="speed of the synthetic walk generator",
                       description="Generate and write a long 1 kHz walk (four-sensor array and single IMU) and "
                                   "report the time taken.")
    p.add_argument("--duration", type=float, default=1800.0, metavar="S", help="walk duration (default 1800 s)")
    p.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    p.set_defaults(func=cmd_bench_synth)
