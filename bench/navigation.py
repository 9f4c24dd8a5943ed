"""The reference pipeline on recordings: geometry, chunked (bounded-memory) runs, gaps and the one metrics adaptor.

    from bench.navigation import navigate, run_recording, metrics_of
    run = navigate("walk.rec", cfg, sink=writer.write)    # streams a recording from disk in chunks (bounded memory)
    res = run_recording(rec, cfg)                          # an in-memory Recording -> reference.pipeline.NavResult
    m = metrics_of(rec, res)                               # reference.metrics.WalkMetrics against truth / the start

Every consumer (`pyranav nav`, `hil replay`, `hil run`, `bench nav`) gets its metrics from `track_metrics` here,
which places the track in the truth's frame and calls reference.metrics on the stance-to-stance path points
(SPEC 9), so a decimated device track and the full reference track are measured on the same grid. Library code:
errors are UserError subclasses (common.errors / reference), never CLI exits.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from bench.recording import wire_status
from common.errors import UserError
from reference import geometry as geo
from reference.gaps import Gap, find_gaps
from reference.metrics import PathPoints, WalkMetrics, path_length, walk_metrics
from reference.pipeline import NavResult, Navigator, check_alignable, hold_mag, hold_status, run, setup

CHUNK = 1 << 14            # samples per chunk of a streamed run: ~40 MB of working arrays for four sensors
MAX_GAP_S = 1.0            # nav refuses a recording with a longer gap unless told to navigate through (allow_gaps)
TRUTH_KEEP_HZ = 100.0      # truth rows kept for interpolation by a streamed run (the stance points are exact)


class GapError(UserError, ValueError):
    """A recording with a gap longer than the limit: the walker's path during it is unknown."""


# ------------------------------------------------------------------------------------------------ geometry

def geometry_of(rec) -> geo.ArrayGeometry:
    """reference.geometry.ArrayGeometry of a recording or source (anything with .meta, .n_sensors)."""
    from bench.recording import geometry_from_meta
    return geometry_from_meta(rec.meta, rec.n_sensors)


# ------------------------------------------------------------------------------------------------ sources

class _Source(abc.ABC):
    """A recording as chunks of IMU samples (Recordings without magnetometer), its magnetometer in SI, and its
    truth in batches. meta / n_sensors / n_samples / rate describe it."""

    meta: dict
    n_sensors: int
    n_samples: int
    t0_us: int
    has_truth: bool
    closed_loop: bool
    path_length_m: float | None

    @property
    def rate(self) -> float:
        return float(self.meta["rate_hz"])

    @abc.abstractmethod
    def imu_chunks(self, chunk: int) -> Iterator[Any]:
        """Recordings of at most `chunk` IMU samples each, in order."""

    def times(self, chunk: int) -> Iterator[np.ndarray]:
        for r in self.imu_chunks(chunk):
            yield r.t_us

    @abc.abstractmethod
    def mag_si(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times, magnetometer in SI per sensor, its status) of the whole recording."""

    @abc.abstractmethod
    def truth_batches(self, chunk: int) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """The truth in batches of at most `chunk` rows."""


def _imu_only(rec, t_us, seq, accel, gyro, status):
    from bench.recording import Recording
    return Recording(t_us, seq, accel, gyro, status, rec.meta if hasattr(rec, "meta") else rec)


class MemorySource(_Source):
    """An in-memory bench.recording.Recording."""

    def __init__(self, rec):
        self.rec = rec
        self.meta = rec.meta
        self.n_sensors = rec.n_sensors
        self.n_samples = rec.n_samples
        self.t0_us = int(rec.t_us[0]) if rec.n_samples else 0
        self.has_truth = rec.truth is not None and len(rec.truth.t_us) > 0
        self.closed_loop = bool(rec.meta.get("closed_loop", False))
        self.path_length_m = rec.meta.get("path_length_m")

    def imu_chunks(self, chunk: int):
        r = self.rec
        for a in range(0, r.n_samples, chunk):
            b = a + chunk
            yield _imu_only(r, r.t_us[a:b], r.seq[a:b], r.accel[a:b], r.gyro[a:b], r.status[a:b])

    def times(self, chunk: int):
        yield self.rec.t_us

    def mag_si(self):
        r = self.rec
        if r.mag is None or not len(r.mag_t_us):
            return np.zeros(0), np.zeros((0, r.n_sensors, 3)), np.zeros((0, r.n_sensors), np.uint8)
        from bench.recording import Recording
        z = np.zeros(0, np.int64)
        e = np.zeros((0, r.n_sensors, 3), r.accel.dtype)
        si = Recording(z, z, e, e, np.zeros((0, r.n_sensors), np.uint8), r.meta, r.mag_t_us, r.mag,
                       r.mag_status).si()
        return si.mag_t, si.mag, si.mag_status

    def truth_batches(self, chunk: int):
        tr = self.rec.truth
        if tr is None:
            return
        for a in range(0, len(tr.t_us), chunk):
            b = a + chunk
            yield tr.t_us[a:b], tr.p[a:b], tr.q[a:b], np.asarray(tr.stance[a:b], bool)


class NativeSource(_Source):
    """A native NAME.rec directory read in row batches (pyarrow), so memory does not grow with its length.
    Checks what bench.recording.load_native checks on the way (meta, columns, integer counts, increasing time)."""

    def __init__(self, path):
        import pyarrow.parquet as pq
        from bench import recording as R
        self.path = Path(path)
        self._R = R
        mp = self.path / "meta.json"
        if not mp.is_file():
            raise R.RecordingError(self.path, None, "not a recording directory: meta.json is missing")
        import json
        try:
            meta = json.loads(mp.read_text())
        except json.JSONDecodeError as exc:
            raise R.RecordingError(mp, f"line {exc.lineno} column {exc.colno}", f"invalid JSON ({exc.msg})") from None
        R.validate_meta(meta, mp)
        self.meta = meta
        self.n_sensors = int(meta["n_sensors"])
        self.dtype = R.COUNT_DTYPES[meta["count_dtype"]]
        imu = self.path / "imu.parquet"
        if not imu.is_file():
            raise R.RecordingError(imu, None, "missing (every recording has imu.parquet)")
        try:
            self._imu = pq.ParquetFile(imu, pre_buffer=False)   # decode one row group at a time, no read-ahead
        except Exception as exc:  # pyarrow raises several types for corrupt files
            raise R.RecordingError(imu, None, f"not a readable parquet file ({exc})") from None
        self._cols = R.imu_columns(self.n_sensors)
        missing = [c for c in self._cols if c not in self._imu.schema_arrow.names]
        if missing:
            raise R.RecordingError(imu, f"column '{missing[0]}'", f"missing; expected columns {self._cols[:8]}...")
        self.n_samples = int(self._imu.metadata.num_rows)
        if self.n_samples == 0:
            raise R.RecordingError(imu, "imu", "expected at least one sample, got none")
        first = next(self._imu.iter_batches(batch_size=1, columns=["t_us"]))
        self.t0_us = int(first.column(0)[0].as_py())
        tp = self.path / "truth.parquet"
        self.has_truth = tp.is_file()
        if not self.has_truth and meta.get("has_truth"):
            raise R.RecordingError(tp, None, "missing (required by meta.json)")
        self.closed_loop = bool(meta.get("closed_loop", False))
        self.path_length_m = meta.get("path_length_m")

    def _batches(self, pf, cols, chunk, where):
        try:
            for b in pf.iter_batches(batch_size=chunk, columns=cols, use_threads=False):
                yield {c: b.column(i).to_numpy(zero_copy_only=False) for i, c in enumerate(cols)}
        except OSError as exc:
            raise self._R.RecordingError(where, None, f"not a readable parquet file ({exc})") from None

    def imu_chunks(self, chunk: int):
        s, dt = self.n_sensors, self.dtype
        last = None
        row = 0
        for d in self._batches(self._imu, self._cols, chunk, self.path / "imu.parquet"):
            for c in self._cols:
                if d[c].dtype.kind not in "iu":
                    raise self._R.RecordingError(self.path / "imu.parquet", f"column '{c}'",
                                                 f"expected integer values, got {d[c].dtype}")
            t_us = d["t_us"].astype(np.int64)
            n = t_us.size
            chk = t_us if last is None else np.r_[last, t_us]
            bad = np.flatnonzero(np.diff(chk) <= 0)
            if bad.size:
                i = int(bad[0]) + (1 if last is None else 0)
                raise self._R.RecordingError(self.path, f"imu t_us row {row + i}",
                                             "timestamps must strictly increase")
            last = int(t_us[-1])
            accel, gyro, status = self._R.imu_arrays(d, n, s, dt)
            row += n
            yield _imu_only(self.meta, t_us, d["seq"].astype(np.int64), accel, gyro, status)

    def times(self, chunk: int):
        for d in self._batches(self._imu, ["t_us"], max(chunk, 1 << 18), self.path / "imu.parquet"):
            yield d["t_us"].astype(np.int64)

    def mag_si(self):
        import pyarrow.parquet as pq
        R = self._R
        mp = self.path / "mag.parquet"
        s = self.n_sensors
        if not mp.is_file():
            if self.meta.get("has_mag"):
                raise R.RecordingError(mp, None, "missing (required by meta.json)")
            return np.zeros(0), np.zeros((0, s, 3)), np.zeros((0, s), np.uint8)
        cols = R.mag_columns(s)
        try:
            tab = pq.read_table(mp, columns=cols)
        except Exception as exc:
            raise R.RecordingError(mp, None, f"not a readable parquet file ({exc})") from None
        m = tab.num_rows
        mag = np.empty((m, s, 3), self.dtype)
        mst = np.empty((m, s), np.uint8)
        for i in range(s):
            for k, ax in enumerate("xyz"):
                mag[:, i, k] = tab.column(f"m{ax}{i}").to_numpy()
            mst[:, i] = tab.column(f"status{i}").to_numpy()
        mt = tab.column("t_us").to_numpy().astype(np.int64)
        z = np.zeros(0, np.int64)
        e = np.zeros((0, s, 3), self.dtype)
        si = R.Recording(z, z, e, e, np.zeros((0, s), np.uint8), self.meta, mt, mag, mst).si()
        return si.mag_t, si.mag, si.mag_status

    def truth_batches(self, chunk: int):
        import pyarrow.parquet as pq
        if not self.has_truth:
            return
        tp = self.path / "truth.parquet"
        cols = ["t_us", "px", "py", "pz", "qw", "qx", "qy", "qz", "stance"]
        pf = pq.ParquetFile(tp, pre_buffer=False)
        missing = [c for c in cols if c not in pf.schema_arrow.names]
        if missing:
            raise self._R.RecordingError(tp, f"column '{missing[0]}'", f"missing; expected columns {cols}")
        for d in self._batches(pf, cols, chunk, tp):
            yield (d["t_us"].astype(np.int64), np.c_[d["px"], d["py"], d["pz"]].astype(float),
                   np.c_[d["qw"], d["qx"], d["qy"], d["qz"]].astype(float), d["stance"].astype(bool))


def open_source(source, fmt: str | None = None) -> _Source:
    """A Recording, a native .rec path (streamed) or any other supported file (loaded whole: they are small)."""
    if isinstance(source, _Source):
        return source
    if isinstance(source, (str, Path)):
        from bench.recording import detect_format, load
        fmt = fmt or detect_format(source)
        if fmt in ("native", "pyranav", "rec"):
            return NativeSource(source)
        return MemorySource(load(source, fmt))
    return MemorySource(source)


# ------------------------------------------------------------------------------------------------ gaps

def scan_gaps(src: _Source, max_periods: float, chunk: int = CHUNK) -> list[Gap]:
    """Every gap of the recording (reference.gaps rule), indices from its first sample."""
    gaps: list[Gap] = []
    last = None
    row = 0
    for t_us in src.times(chunk):
        t = t_us * 1e-6
        tt = t if last is None else np.r_[last, t]
        off = row - (0 if last is None else 1)
        for g in find_gaps(tt, src.rate, max_periods):
            gaps.append(Gap(g.index + off, g.t_start_s - src.t0_us * 1e-6, g.duration_s, g.missing))
        row += t.size
        last = t[-1] if t.size else last
    return gaps


def check_gaps(gaps: list[Gap], max_gap_s: float = MAX_GAP_S, where: str = "recording") -> None:
    """GapError if a gap is longer than max_gap_s (the limit beyond which the result cannot be trusted)."""
    long = [g for g in gaps if g.duration_s > max_gap_s]
    if long:
        g = max(long, key=lambda x: x.duration_s)
        raise GapError(f"{where}: {len(long)} gap(s) longer than {max_gap_s:g} s, the longest {g.duration_s:.3f} s "
                       f"at t = {g.t_start_s:.3f} s (sample {g.index}); the path walked during a gap is unknown "
                       f"(about the walking speed x its duration). Pass --allow-gaps to navigate anyway (the state "
                       "is held across gaps, the output is flagged GAP) or --max-gap S to raise the limit")


# ------------------------------------------------------------------------------------------------ running

@dataclass
class _Prepared:
    setup: Any
    sensors: list[int] | None
    mag_t: np.ndarray | None       # SI magnetometer (times relative to the first IMU sample) or None
    mag: np.ndarray | None
    t0_s: float
    mag_status: np.ndarray | None = None   # (M, N) wire sensor_status bits of the magnetometer samples


def _prepare(src: _Source, cfg, mode, use_mag: bool, sensors, nominal: bool = False) -> _Prepared:
    """nominal: the nominal geometry of the configuration (what a board knows), not the recording's."""
    geom = geometry_of(src)
    if sensors is not None:
        sensors = geo.check_sensor_indices(sensors, src.n_sensors)
        geom = geom.subset(sensors)
    s = setup(cfg, None if nominal else geom, geom.n, src.rate, mode)
    mag_t = mag = mst = None
    if use_mag:
        mt, m, ms = src.mag_si()
        if len(mt):
            mag_t, mag = mt - src.t0_us * 1e-6, (m[:, sensors] if sensors is not None else m)
            mst = wire_status(ms[:, sensors] if sensors is not None else ms, mag=True)
    return _Prepared(s, sensors, mag_t, mag, src.t0_us * 1e-6, mst)


def _chunk_inputs(pr: _Prepared, chunk_rec):
    """(t, Zg, Za, Zm, St, Sm) of one chunk: SI via Recording.si(), the sensor subset, the held magnetometer, the
    stream status of the samples and of their held magnetometer samples (as the wire carries them, SPEC 3)."""
    si = chunk_rec.si()
    t = si.t - pr.t0_s
    gyro, acc, st = si.gyro, si.accel, si.status
    if pr.sensors is not None:
        gyro, acc, st = gyro[:, pr.sensors], acc[:, pr.sensors], st[:, pr.sensors]
    St = wire_status(st)
    M = None if pr.mag is None else hold_mag(t, pr.mag_t, pr.mag, pr.setup.cfg.mag_max_age_s)
    Sm = (np.zeros_like(St) if pr.mag is None
          else hold_status(t, pr.mag_t, pr.mag_status, pr.setup.cfg.mag_max_age_s))
    return (t, *pr.setup.rows(gyro, acc, M), St, Sm)


def run_recording(rec, cfg=None, mode: str | None = None, use_mag: bool = True, sensors=None,
                  record: bool = False) -> NavResult:
    """The reference pipeline on a whole in-memory Recording (every output kept). sensors: subset of indices.
    record: keep the forward record of the offline smoother (reference.smoother; ~3.8 kB per sample)."""
    src = MemorySource(rec)
    pr = _prepare(src, cfg, mode, use_mag, sensors)
    check_alignable(src.n_samples, pr.setup, "the recording")
    si = rec.si()
    gyro, acc, st = si.gyro, si.accel, si.status
    mag, mst = si.mag, si.mag_status
    if pr.sensors is not None:
        gyro, acc, st = gyro[:, pr.sensors], acc[:, pr.sensors], st[:, pr.sensors]
        if len(si.mag_t):
            mag, mst = mag[:, pr.sensors], mst[:, pr.sensors]
    t = si.t - si.t[0]
    has_mag = pr.mag is not None
    return run(t, gyro, acc, mag if has_mag else None, pr.setup.geometry, pr.setup.cfg, rate=src.rate,
               mode=pr.setup.mode, mag_t=(si.mag_t - si.t[0]) if has_mag else None, status=wire_status(st),
               mag_status=wire_status(mst, mag=True) if has_mag else None, record=record)


@dataclass
class NavRun:
    """What a streamed run keeps: counts, the alignment, the solution's path points, gaps. Bounded memory."""
    n_samples: int
    rate_hz: float
    mode: str
    sensors: list[int] | None
    cfg: Any
    n_align: int
    aligned: bool
    t_align: float
    p_align: np.ndarray
    yaw_align: float
    n_stance: int
    end_position: np.ndarray
    points_t: np.ndarray           # the solution's path points (SPEC 9), in its own frame
    points_p: np.ndarray
    gaps: list[Gap]
    n_gap_flags: int               # samples flagged GAP by the pipeline (== len(gaps) after the alignment)
    n_relevel: int
    status_counts: dict = field(default_factory=dict)

    @property
    def stance_fraction(self) -> float:
        return self.n_stance / max(1, self.n_samples)


def navigate(source, cfg=None, mode: str | None = None, use_mag: bool = True, sensors=None, *, fmt=None,
             chunk: int = CHUNK, sink: Callable[[NavResult], None] | None = None,
             progress: Callable[[int, int], None] | None = None, gaps: list[Gap] | None = None,
             nominal_geometry: bool = False) -> NavRun:
    """Run the reference pipeline over a recording chunk by chunk; `sink(part)` sees every chunk's NavResult
    (e.g. a trajectory writer). Memory does not grow with the recording's length beyond its path points.
    nominal_geometry: use the configuration's nominal pyramid (what a board knows) instead of the recording's."""
    from reference.ins import quat_to_rot, rot_to_euler
    from reference.pipeline import ST_GAP, ST_RELEVEL
    src = open_source(source, fmt)
    pr = _prepare(src, cfg, mode, use_mag, sensors, nominal_geometry)
    check_alignable(src.n_samples, pr.setup, "the recording")
    if gaps is None:
        gaps = scan_gaps(src, pr.setup.cfg.gap_max_periods, chunk)
    nav = Navigator(pr.setup)
    pts = PathPoints()
    n_stance = n_gap = n_rel = 0
    align = None
    end = np.zeros(3)
    done = 0
    for crec in src.imu_chunks(chunk):
        t, Zg, Za, Zm, St, Sm = _chunk_inputs(pr, crec)
        part = nav.step(t, Zg, Za, Zm, St, Sm)
        pts.add(part.t, part.p, part.stance)
        n_stance += int(part.stance.sum())
        n_gap += int(np.count_nonzero(part.status & ST_GAP))
        n_rel += int(np.count_nonzero(part.status & ST_RELEVEL))
        if align is None and nav.aligned and done <= nav.n_align < done + t.size:
            k = nav.n_align - done
            align = (float(part.t[k]), part.p[k].copy(), float(rot_to_euler(quat_to_rot(part.q[k]))[2]))
        end = part.p[-1].copy()
        done += t.size
        if sink is not None:
            sink(part)
        if progress is not None:
            progress(done, src.n_samples)
    if align is None:   # never left the alignment: the solution is its origin
        align = (0.0, np.zeros(3), 0.0)
    pt, pp = pts.points()
    return NavRun(done, src.rate, pr.setup.mode, pr.sensors, pr.setup.cfg, nav.n_align, nav.aligned, align[0],
                  align[1], align[2], n_stance, end, pt, pp, gaps, n_gap, n_rel)


@dataclass
class Track:
    """The per-sample reference track a device comparison needs (hil): nothing else is kept of a long run."""
    t: np.ndarray          # (K,) s, the recording's time base (t_us * 1e-6)
    p: np.ndarray          # (K, 3) float64
    v: np.ndarray          # (K, 3) float32
    q: np.ndarray          # (K, 4) float32
    stance: np.ndarray     # (K,) bool
    status: np.ndarray     # (K,) uint8 ST_* bits
    fault: np.ndarray      # (K,) int32 SPEC 3 fault mask
    n_align: int
    aligned: bool


def reference_track(rec, cfg=None, mode: str | None = None, *, use_mag: bool = True, nominal_geometry: bool = True,
                    chunk: int = CHUNK) -> Track:
    """The reference pipeline on a recording, chunked, keeping only t, p, v, q, stance, status and fault per sample
    (about 70 bytes per sample instead of the ~1 kB a whole run holds)."""
    src = open_source(rec)
    n = src.n_samples
    out = Track(np.empty(n), np.empty((n, 3)), np.empty((n, 3), np.float32), np.empty((n, 4), np.float32),
                np.empty(n, bool), np.empty(n, np.uint8), np.empty(n, np.int32), 0, False)
    at = [0]

    def keep(part: NavResult) -> None:
        a, b = at[0], at[0] + len(part.t)
        out.t[a:b] = part.t + src.t0_us * 1e-6
        out.p[a:b] = part.p
        out.v[a:b] = part.v
        out.q[a:b] = part.q
        out.stance[a:b] = part.stance
        out.status[a:b] = part.status
        out.fault[a:b] = part.fault
        at[0] = b
    run_ = navigate(src, cfg, mode, use_mag, chunk=chunk, sink=keep, nominal_geometry=nominal_geometry, gaps=[])
    out.n_align, out.aligned = run_.n_align, run_.aligned
    return out


# ------------------------------------------------------------------------------------------------ metrics

@dataclass
class TruthSummary:
    """What the metrics need of a truth, gathered in one pass over its rows (times from the recording start)."""
    p0: np.ndarray               # truth position at its first row (the origin of the metrics frame)
    end: np.ndarray              # truth end - p0
    L_m: float                   # the truth's path length on its own path points (SPEC 9)
    p_align: np.ndarray          # truth position at t_align (interpolated) - p0
    yaw_align: float             # truth yaw at the first row at or after t_align
    at_query: np.ndarray         # truth positions - p0 at the query times (interpolated), (Q, 3)


def summarise_truth(batches, t0_us: int, t_align: float, query_t: np.ndarray) -> TruthSummary | None:
    """One pass over truth batches (t_us, p, q, stance): path length, end, the state at t_align and positions at
    query_t (s from the recording start, increasing), interpolated linearly between truth rows."""
    from reference.ins import quat_to_rot, rot_to_euler
    pts = PathPoints()
    q_t = np.asarray(query_t, float)
    at_q = np.full((q_t.size, 3), np.nan)
    ta = np.array([t_align])
    p_al = np.full((1, 3), np.nan)
    yaw = math.nan
    last = None            # (t, p) of the previous batch's last row
    p0 = None
    for t_us, p, q, st in batches:
        if not len(t_us):
            continue
        t = (np.asarray(t_us, np.int64) - t0_us) * 1e-6
        if p0 is None:
            p0 = p[0].copy()
        pts.add(t, p, st)
        tt, ppp = (t, p) if last is None else (np.r_[last[0], t], np.vstack([last[1][None], p]))
        for qq, out in ((q_t, at_q), (ta, p_al)):
            sel = (qq >= tt[0]) & (qq <= tt[-1]) if last is not None else (qq <= tt[-1])
            if sel.any():
                for i in range(3):
                    out[sel, i] = np.interp(qq[sel], tt, ppp[:, i])
        if math.isnan(yaw) and t[-1] >= t_align:
            j = int(np.searchsorted(t, t_align))
            yaw = float(rot_to_euler(quat_to_rot(q[min(j, len(t) - 1)]))[2])
        last = (t[-1], p[-1].copy())
    if p0 is None:
        return None
    after = q_t > last[0]
    at_q[after] = last[1]
    if t_align > last[0]:
        p_al[0] = last[1]
    _, tp = pts.points()
    return TruthSummary(p0, tp[-1] - p0, path_length(tp), p_al[0] - p0, yaw if math.isfinite(yaw) else 0.0,
                        at_q - p0)


def to_truth_frame(points_p: np.ndarray, p_align: np.ndarray, yaw_align: float, truth: TruthSummary) -> np.ndarray:
    """The solution (its origin = its position at the end of the alignment) placed at the truth's position and
    heading at that instant: heading is unobservable without a magnetometer, and an initial heading offset is not
    navigation error. Returns points relative to the truth's first position."""
    d = truth.yaw_align - yaw_align
    c, s_ = math.cos(d), math.sin(d)
    p = np.asarray(points_p, float) - np.asarray(p_align, float)
    rot = np.c_[c * p[:, 0] - s_ * p[:, 1], s_ * p[:, 0] + c * p[:, 1], p[:, 2]]
    return rot + truth.p_align


@dataclass
class TrackMetrics:
    metrics: WalkMetrics | None
    points_t: np.ndarray             # the solution's path points (truth frame when there is truth)
    points_p: np.ndarray
    error_at_points_m: np.ndarray | None   # horizontal error vs truth at the path points
    frame: tuple | None = None       # (p_align, yaw_align, TruthSummary) of the placement in the truth frame

    def as_dict(self) -> dict | None:
        return None if self.metrics is None else self.metrics.as_dict()

    def to_frame(self, p: np.ndarray) -> np.ndarray:
        """Any positions of the same track in the frame of points_p (e.g. a decimated trajectory for a plot)."""
        return np.asarray(p, float) if self.frame is None else to_truth_frame(p, *self.frame)


def track_metrics(src, points_t, points_p, *, t_align: float, p_align, yaw_align: float,
                  closed_loop: bool | None = None) -> TrackMetrics:
    """THE metrics of a track (its path points, SPEC 9) for a recording (Recording or a source): with truth, the
    true end and L come from the truth and the track is placed in its frame; else a closed loop's true end is its
    start and L the recording's given path length or the solution's own; else no metrics (None)."""
    src = open_source(src)
    closed = src.closed_loop if closed_loop is None else bool(closed_loop)
    pt = np.asarray(points_t, float)
    pp = np.asarray(points_p, float)
    if src.has_truth:
        tr = summarise_truth(src.truth_batches(CHUNK), src.t0_us, t_align, pt)
        if tr is not None:
            sol = to_truth_frame(pp, p_align, yaw_align, tr)
            m = walk_metrics(sol, tr.end, tr.L_m, "truth")
            err = np.hypot(sol[:, 0] - tr.at_query[:, 0], sol[:, 1] - tr.at_query[:, 1])
            return TrackMetrics(m, pt, sol, err, (np.asarray(p_align, float), float(yaw_align), tr))
    if closed:
        L = src.path_length_m
        m = walk_metrics(pp, np.zeros(3), L, "given" if L is not None else "solution")
        return TrackMetrics(m, pt, pp, None)
    return TrackMetrics(None, pt, pp, None)


def result_points(res: NavResult) -> tuple[np.ndarray, np.ndarray]:
    from reference.metrics import path_points
    return path_points(res.t, res.p, res.stance)


def result_alignment(res: NavResult) -> tuple[float, np.ndarray, float]:
    """(t, p, yaw) of a whole-run result at the end of its alignment (its first sample if it never aligned)."""
    from reference.ins import quat_to_rot, rot_to_euler
    k = min(res.n_align, len(res.t) - 1) if res.aligned else 0
    return float(res.t[k]), res.p[k].copy(), float(rot_to_euler(quat_to_rot(res.q[k]))[2])


def metrics_of(rec, res: NavResult, closed_loop: bool | None = None) -> WalkMetrics | None:
    """WalkMetrics of a whole-run result (run_recording) against the recording's truth or its start."""
    return track_metrics_of(rec, res, closed_loop).metrics


def track_metrics_of(rec, res: NavResult, closed_loop: bool | None = None) -> TrackMetrics:
    ta, pa, ya = result_alignment(res)
    pt, pp = result_points(res)
    return track_metrics(rec, pt, pp, t_align=ta, p_align=pa, yaw_align=ya, closed_loop=closed_loop)


def run_metrics(src, run_: NavRun, closed_loop: bool | None = None) -> TrackMetrics:
    """The metrics of a streamed run (navigate)."""
    return track_metrics(src, run_.points_t, run_.points_p, t_align=run_.t_align, p_align=run_.p_align,
                         yaw_align=run_.yaw_align, closed_loop=closed_loop)
