"""Live operator guidance during `pyranav calibrate capture`.

Fed with blocks of samples as they arrive, the guide runs the same still detector as the solver
(calibration.static, threshold from the initial still period) over the recent tail of the data and reports:
pose accepted (after the hold time), the count so far, the orientations still missing on the sphere, a warning for
a repeated pose (same orientation as an earlier one: it adds no information), and when the session is sufficient
(enough poses, no missing target orientation, directions spanning 3-D) - then `done` is set and capture stops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from calibration.errors import CalibrationError
from calibration.session import TARGETS, body_directions, missing_orientations, spread
from calibration.static import StaticParams, detect_static, still_baseline


@dataclass
class GuideEvent:
    kind: str          # "info" | "pose" | "repeat" | "rejected" | "done"
    t: float
    text: str


@dataclass
class CaptureGuide:
    nominal: np.ndarray                    # (S,3,3) sensor -> body
    min_poses: int = 12
    params: StaticParams = field(default_factory=StaticParams)
    repeat_deg: float = 10.0
    min_spread: float = 0.12
    require_targets: int = 6               # the 6 face targets must be covered; corners are advice
    tail_s: float = 30.0
    events: list[GuideEvent] = field(default_factory=list)
    poses: list[tuple[float, float, np.ndarray]] = field(default_factory=list)   # (t0, t1, body up direction)
    done: bool = False

    def __post_init__(self):
        self._t = []
        self._a = []
        self._g = []
        self._base = None
        self._seen_rejects: set[int] = set()
        self._last_check = -1e9
        self._cut = False

    def _emit(self, kind: str, t: float, text: str) -> GuideEvent:
        ev = GuideEvent(kind, t, text)
        self.events.append(ev)
        return ev

    def missing(self) -> list[str]:
        d = np.array([p[2] for p in self.poses]) if self.poses else np.zeros((0, 3))
        return missing_orientations(d)

    def feed(self, t: np.ndarray, acc: np.ndarray, gyro: np.ndarray | None = None) -> list[GuideEvent]:
        """t (n,) s; acc (n,S,3) and gyro (n,S,3) raw. Returns the new events."""
        t = np.asarray(t, float)
        if len(t) > 1 and t[-1] - t[0] > 1.0:
            # a big block (a fast link, a replayed file): take it a second at a time, as if it were live
            cuts = np.searchsorted(t, np.arange(t[0] + 1.0, t[-1], 1.0))
            out = []
            for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(t)]):
                if b > a and not self.done:
                    out += self.feed(t[a:b], acc[a:b], None if gyro is None else gyro[a:b])
            return out
        out: list[GuideEvent] = []
        self._t.append(np.asarray(t, float))
        self._a.append(np.asarray(acc, float).reshape(len(t), -1))
        if gyro is not None:
            self._g.append(np.asarray(gyro, float).reshape(len(t), -1))
        T = np.concatenate(self._t)
        if len(T) < 2:
            return out
        if self._base is None:
            if T[-1] - T[0] < self.params.init_s:
                return out
            A = np.concatenate(self._a)
            G = np.concatenate(self._g) if self._g else None
            try:
                self._base = still_baseline(T, A, G, self.params)
            except CalibrationError as exc:
                out.append(self._emit("info", float(T[-1]), f"{exc}; keep the unit still"))
                # start over: drop what we have
                self._t, self._a, self._g = [], [], []
                return out
            out.append(self._emit("info", float(T[-1]), "initial still period done: threshold set. "
                                                       f"Hold each pose {self.params.hold_s:g} s."))
        if T[-1] - self._last_check < 0.25:
            return out
        self._last_check = T[-1]
        # keep only the tail
        keep = T >= T[-1] - self.tail_s
        if not keep.all():
            i0 = int(np.argmax(keep))
            self._t = [T[i0:]]
            self._a = [np.concatenate(self._a)[i0:]]
            if self._g:
                self._g = [np.concatenate(self._g)[i0:]]
            T = self._t[0]
            self._cut = True
        A = np.concatenate(self._a)
        G = np.concatenate(self._g) if self._g else None
        if len(T) < 10:
            return out
        ivs = detect_static(T, A, G, self.params, baseline=self._base)
        S = A.shape[1] // 3
        for iv in ivs:
            t0 = float(T[iv.start])
            if iv.start == 0 and self._cut:
                continue     # began before the tail we keep: already judged when it was whole
            if any(p[0] - 0.5 <= t0 <= p[1] + 0.5 for p in self.poses):
                continue
            if not iv.accepted:
                # report a too-short hold only once it has ended (the unit moved again)
                if iv.stop < len(T) - 2 and "creep" not in iv.reason and int(t0 * 10) not in self._seen_rejects \
                        and iv.duration > 0.5:
                    self._seen_rejects.add(int(t0 * 10))
                    out.append(self._emit("rejected", float(T[iv.stop - 1]),
                                          f"pose at t={t0:.1f} s not accepted: {iv.reason}"))
                continue
            m = A[iv.start:iv.stop][iv.mask].mean(axis=0).reshape(1, S, 3).transpose(1, 0, 2)
            d = body_directions(m, self.nominal)[0]
            near = [k for k, p in enumerate(self.poses) if float(p[2] @ d) > math.cos(math.radians(self.repeat_deg))]
            if near:
                self.poses.append((t0, float(T[iv.stop - 1]), d))
                self.poses.pop()   # not counted
                key = int(t0 * 10)
                if key not in self._seen_rejects:
                    self._seen_rejects.add(key)
                    out.append(self._emit("repeat", float(T[iv.stop - 1]),
                                          f"repeated pose: same orientation as pose {near[0] + 1} (within "
                                          f"{self.repeat_deg:g} deg), not counted. Try: "
                                          f"{', '.join(self.missing()[:3]) or 'a new tilt'}"))
                continue
            self.poses.append((t0, float(T[iv.stop - 1]), d))
            miss = self.missing()
            out.append(self._emit("pose", float(T[iv.stop - 1]),
                                  f"pose {len(self.poses)} accepted ({iv.duration + self.params.window_s + 2 * self.params.trim_s:.1f} s still, body "
                                  f"[{d[0]:+.2f} {d[1]:+.2f} {d[2]:+.2f}] up); {len(self.poses)}/{self.min_poses} "
                                  f"poses; missing: {', '.join(miss) if miss else 'none'}"))
        if not self.done and self.sufficient():
            self.done = True
            out.append(self._emit("done", float(T[-1]), f"session sufficient: {len(self.poses)} poses covering the "
                                                       "sphere; capture stops"))
        return out

    def sufficient(self) -> bool:
        if len(self.poses) < self.min_poses:
            return False
        faces = list(TARGETS)[:self.require_targets]
        if any(m in faces for m in self.missing()):
            return False
        d = np.array([p[2] for p in self.poses])
        return spread(d)[0] >= self.min_spread
