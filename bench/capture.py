"""Capture of everything a board sends: the raw byte log plus decoded tables.

`Capture` is fed received serial bytes (`feed_bytes`) or already assembled protocol frames (`feed_frame`, used by
the CAN path) and keeps:
    nav        every nav_solution (as arrays via nav_log())
    status     every status frame (dicts), credits (last flow_credit), acks / nacks, version, hello, log lines
    imu / mag  samples the board streams in LIVE mode (to_recording() turns them into a bench.recording.Recording)
    errors     decode errors of the bench's own decoder, by name
`save(DIR)` writes (atomically, one file each): raw.bin (bytes as received, serial only), nav.parquet,
status.parquet, events.json (acks, nacks, version, hello, logs, error counts) and, for live captures, a recording
DIR/live.rec (bench.recording format).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from protocols import serial as pserial
from common.files import atomic_path, atomic_write, write_json
from common.jsonio import to_jsonable


@dataclass
class NavLog:
    """Device navigation outputs. sample_seq is the 0-based index of the input sample each output reflects."""

    sample_seq: np.ndarray
    t_us: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    quat: np.ndarray
    cov: np.ndarray
    parity: np.ndarray
    stance: np.ndarray
    fault_mask: np.ndarray
    stance_samples: np.ndarray      # (N,) int8 per input sample from the stance bitmaps: 1, 0, -1 = not reported
    rx_time: np.ndarray             # host monotonic time each output arrived (s)

    @property
    def n_outputs(self) -> int:
        return int(self.sample_seq.size)

    def to_frame(self):
        import pandas as pd
        d = {"sample_seq": self.sample_seq, "t_us": self.t_us, "stance": self.stance,
             "fault_mask": self.fault_mask, "parity": self.parity, "rx_time": self.rx_time}
        for i, a in enumerate("xyz"):
            d[f"p{a}"] = self.pos[:, i]
            d[f"v{a}"] = self.vel[:, i]
        for i, a in enumerate("wxyz"):
            d[f"q{a}"] = self.quat[:, i]
        for i in range(9):
            d[f"cov{i}"] = self.cov[:, i]
        return pd.DataFrame(d)


def _atomic_bytes(path: Path, data: bytes) -> None:
    atomic_write(path, data)


class _NavStore:
    """nav_solution frames as growing columns (float32 as on the wire): ~120 bytes per output instead of a dict of
    Python objects (~1.5 kB), so a long replay's capture stays small. Rows are written before the count grows, so
    a reader (bench live) sees only complete rows."""

    WIDTH = {"pos": 3, "vel": 3, "quat": 4, "cov": 9}

    def __init__(self, capacity: int = 4096):
        self.n = 0
        self._alloc(capacity)

    def _alloc(self, cap: int) -> None:
        old = getattr(self, "cols", None)
        cols = {"sample_seq": np.zeros(cap, np.int64), "t_us": np.zeros(cap, np.int64),
                "rx_time": np.zeros(cap, np.float64), "parity": np.zeros(cap, np.float32),
                "stance_bitmap": np.zeros(cap, np.int64), "stance_count": np.zeros(cap, np.int64),
                "stance": np.zeros(cap, np.uint8), "fault_mask": np.zeros(cap, np.uint8)}
        for k, w in self.WIDTH.items():
            cols[k] = np.zeros((cap, w), np.float32)
        if old is not None:
            for k, a in old.items():
                cols[k][:self.n] = a[:self.n]
        self.cols = cols

    def append(self, rx_time: float, t_us: int, f: dict[str, Any]) -> None:
        i = self.n
        if i >= len(self.cols["t_us"]):
            self._alloc(2 * len(self.cols["t_us"]))
        c = self.cols
        c["rx_time"][i] = rx_time
        c["t_us"][i] = t_us
        for k in ("sample_seq", "parity", "stance_bitmap", "stance_count", "stance", "fault_mask"):
            c[k][i] = f[k]
        for k, w in self.WIDTH.items():
            c[k][i] = np.asarray(f[k], np.float32).reshape(w)
        self.n = i + 1

    def view(self) -> dict[str, np.ndarray]:
        k = self.n
        return {name: a[:k] for name, a in self.cols.items()}

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        """(rx_time, t_us, fields) per output, the fields as decoded (the earlier list-of-frames interface)."""
        c = self.view()
        for i in range(len(c["t_us"])):
            f = {k: int(c[k][i]) for k in ("sample_seq", "stance_bitmap", "stance_count", "stance", "fault_mask")}
            f["parity"] = float(c["parity"][i])
            for k in self.WIDTH:
                f[k] = c[k][i].tolist()
            yield float(c["rx_time"][i]), int(c["t_us"][i]), f


class Capture:
    def __init__(self, raw_log: BinaryIO | None = None, keep_raw: bool = False):
        # The feeder (the session's reader thread) records each frame under this lock; a reader in another thread
        # (bench live's view) takes its snapshot under it: nav_snapshot().
        self.lock = threading.Lock()
        self.decoder = pserial.Decoder()
        self.raw_log = raw_log
        self._raw = bytearray() if keep_raw else None
        self._nav = _NavStore()
        self.status: list[dict[str, Any]] = []
        self.acks: list[tuple[int, int]] = []
        self.nacks: list[tuple[int, int, int]] = []
        self.version: dict[str, Any] | None = None
        self.hello: list[dict[str, Any]] = []
        self.logs: list[str] = []
        self.params: dict[int, int] = {}
        self.calib_data: list[dict[str, Any]] = []
        self.stream_config: dict[str, Any] | None = None
        self.imu: list[tuple[int, int, dict[str, Any]]] = []
        self.mag: list[tuple[int, int, dict[str, Any]]] = []
        self.errors: dict[str, int] = {}
        self.credit_seq = -1          # last consumed sample seq announced by flow_credit
        self.credit_window = 0
        self.n_frames = 0
        self.other: dict[str, int] = {}
        self.bytes_rx = 0

    # ------------------------------------------------------------------ input
    def feed_bytes(self, data: bytes, rx_time: float | None = None) -> int:
        """Decode received serial bytes; returns the number of frames completed."""
        if not data:
            return 0
        self.bytes_rx += len(data)
        if self.raw_log is not None:
            self.raw_log.write(data)
        if self._raw is not None:
            self._raw += data
        t = time.monotonic() if rx_time is None else rx_time
        items = self.decoder.feed(data)
        for it in items:
            if isinstance(it, pserial.Frame):
                self.feed_frame(it.name, it.seq, it.t_us, it.fields, t)
            else:
                self.errors[it.name] = self.errors.get(it.name, 0) + 1
        return len(items)

    def feed_frame(self, name: str, seq: int, t_us: int, fields: dict[str, Any], rx_time: float | None = None) -> None:
        with self.lock:
            self._record(name, seq, t_us, fields, rx_time)

    def _record(self, name: str, seq: int, t_us: int, fields: dict[str, Any], rx_time: float | None) -> None:
        self.n_frames += 1
        t = time.monotonic() if rx_time is None else rx_time
        if name == "nav_solution":
            self._nav.append(t, t_us, fields)
        elif name == "flow_credit":
            self.credit_seq = int(fields["last_seq"])
            self.credit_window = int(fields["window"])
        elif name == "status":
            self.status.append({"seq": seq, "t_us": t_us, "rx_time": t, **fields})
        elif name == "ack":
            self.acks.append((int(fields["cmd_type"]), int(fields["cmd_seq"])))
        elif name == "nack":
            self.nacks.append((int(fields["cmd_type"]), int(fields["cmd_seq"]), int(fields["code"])))
        elif name == "version":
            self.version = dict(fields)
        elif name == "hello":
            self.hello.append(dict(fields))
        elif name == "log":
            self.logs.append(f"[{fields.get('level')}] {fields.get('text')}")
        elif name == "param_value":
            self.params[int(fields["param_id"])] = int(fields["value"])
        elif name == "calib_data":
            self.calib_data.append(dict(fields))
        elif name == "stream_config":
            self.stream_config = dict(fields)
        elif name in ("imu_sample", "imu_compact"):
            self.imu.append((seq, t_us, fields))
        elif name == "mag_sample":
            self.mag.append((seq, t_us, fields))
        else:
            self.other[name] = self.other.get(name, 0) + 1

    # ------------------------------------------------------------------ output
    @property
    def n_nav(self) -> int:
        return self._nav.n

    @property
    def host_decode_errors(self) -> int:
        return int(sum(self.errors.values()))

    def last_status(self) -> dict[str, Any] | None:
        return self.status[-1] if self.status else None

    def nav_snapshot(self, n_samples: int | None = None) -> NavLog:
        """nav_log() taken under the lock: consistent while another thread feeds the capture."""
        with self.lock:
            return self.nav_log(n_samples)

    def nav_log(self, n_samples: int | None = None) -> NavLog:
        c = self._nav.view()
        k = len(c["sample_seq"])
        seq = c["sample_seq"].copy()
        n = int(n_samples if n_samples is not None else (seq.max() + 1 if k else 0))
        stance_s = np.full(n, -1, np.int8)
        bitmaps, counts = c["stance_bitmap"], c["stance_count"]
        for j in range(32):
            sel = counts > j
            idx = seq[sel] - j
            ok = (idx >= 0) & (idx < n)
            stance_s[idx[ok]] = ((bitmaps[sel][ok] >> j) & 1).astype(np.int8)
        f8 = {name: c[name].astype(np.float64) for name in ("pos", "vel", "quat", "cov", "parity")}
        return NavLog(sample_seq=seq, t_us=c["t_us"].copy(), pos=f8["pos"], vel=f8["vel"], quat=f8["quat"],
                      cov=f8["cov"], parity=f8["parity"], stance=c["stance"].copy(), fault_mask=c["fault_mask"].copy(),
                      stance_samples=stance_s, rx_time=c["rx_time"].copy())

    def events(self) -> dict[str, Any]:
        return {"acks": self.acks, "nacks": self.nacks, "version": self.version, "hello": self.hello,
                "logs": self.logs, "params": self.params, "stream_config": to_jsonable(self.stream_config),
                "host_decode_errors": self.errors, "frames": self.n_frames, "bytes_rx": self.bytes_rx,
                "other_frames": self.other, "n_nav": self.n_nav, "n_imu": len(self.imu), "n_mag": len(self.mag)}

    def to_recording(self, *, source: str = "capture"):
        """Samples the board streamed (LIVE mode) as a bench.recording.Recording (needs a stream_config)."""
        from bench import recording as R
        if not self.imu:
            raise ValueError("capture holds no imu samples (the board streamed none)")
        cfg = self.stream_config
        if cfg is None:
            raise ValueError("capture holds no stream_config: cannot scale the samples (request get_config)")
        ns = int(cfg["n_sensors"])
        t = np.array([t for _, t, _ in self.imu], np.int64)
        # u32 microsecond counter: unwrap
        t = t + (np.cumsum(np.diff(t, prepend=t[0]) < 0) << 32)
        acc = np.stack([np.asarray(f["accel"]).reshape(-1, 3)[:ns] for _, _, f in self.imu]).astype(np.int16)
        gyr = np.stack([np.asarray(f["gyro"]).reshape(-1, 3)[:ns] for _, _, f in self.imu]).astype(np.int16)
        st = np.stack([np.asarray(f["status"])[:ns] for _, _, f in self.imu]).astype(np.uint8)
        sensors = [R.sensor_meta(f"s{i}", "MPU9250", float(cfg["accel_lsb"][i]), float(cfg["gyro_lsb"][i]),
                                 float(cfg["mag_lsb"][i]) or None, 32767 / float(cfg["accel_lsb"][i]),
                                 32767 / float(cfg["gyro_lsb"][i])) for i in range(ns)]
        meta = R.make_meta(source=source, sensors=sensors, rate_hz=float(cfg["sample_rate"]),
                           mag_rate_hz=float(cfg["mag_rate"]) or None, geometry=R.single_geometry() if ns == 1 else
                           {"mode": "array", "alpha_deg": float(np.degrees(cfg["alpha"])),
                            "azimuths_deg": [45.0, 135.0, 225.0, 315.0][:ns], "lever_arms_m": None,
                            "rotations": "nominal"})
        rec = R.Recording(t_us=t, seq=np.array([s for s, _, _ in self.imu], np.int64), accel=acc, gyro=gyr,
                          status=st, meta=meta)
        if self.mag:
            mt = np.array([t for _, t, _ in self.mag], np.int64)
            rec.mag_t_us = mt + (np.cumsum(np.diff(mt, prepend=mt[0]) < 0) << 32)
            rec.mag = np.stack([np.asarray(f["mag"]).reshape(-1, 3)[:ns] for _, _, f in self.mag]).astype(np.int16)
            rec.mag_status = np.stack([np.asarray(f["status"])[:ns] for _, _, f in self.mag]).astype(np.uint8)
        return rec

    def save(self, out_dir: str | Path, n_samples: int | None = None) -> Path:
        """Write the capture (call it when no thread feeds it any more, or hold `lock`)."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        if self._raw is not None:
            _atomic_bytes(out / "raw.bin", bytes(self._raw))
        nav = self.nav_log(n_samples)
        _parquet(nav.to_frame(), out / "nav.parquet")
        if self.status:
            import pandas as pd
            _parquet(pd.DataFrame(self.status), out / "status.parquet")
        write_json(out / "events.json", self.events(), indent=1)
        if self.imu and self.stream_config is not None:
            from bench import recording as R
            R.save(self.to_recording(), out / "live.rec")
        return out


def _parquet(df, path: Path) -> None:
    with atomic_path(path) as tmp:
        df.to_parquet(tmp, index=False)
