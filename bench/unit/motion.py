"""Motion of the simulated unit: rigid-body chunks the physics (bench.unit.physics) turns into register values.

- PoseMotion: static poses with turns between them, like a person with the unit at a bench. Its attitudes come
  from a script (`auto_script`: the six faces, the eight corners, then a Fibonacci set, each with a random yaw;
  fixed hold and turn times, for CI) or from an operator who follows `calibrate capture`'s guidance
  (`turn_to(R, at_k)`: the guide said "pose N accepted, missing: ..." and the operator turns to a missing
  orientation; bench.unit.session.GuidedOperator). Turns follow the geodesic with a raised-cosine speed profile
  about the array centre (bench.synth.calibration's profile, lever-arm accelerations included).
- WalkMotion: a synthetic foot-mounted walk (bench.synth.motion: the same gait, path and seed as `pyranav synth`),
  with its truth (position, velocity, attitude).

A chunk: t (n,) s from the motion's start, R (n,3,3) body -> nav, w, dw (n,3) body rate and angular acceleration,
f (n,3) specific force at the array centre (body), m (n,3) magnetic field (body, uT), and for walks p, v, q.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class Chunk:
    t: np.ndarray
    R: np.ndarray
    w: np.ndarray
    dw: np.ndarray
    f: np.ndarray
    m: np.ndarray
    p: np.ndarray | None = None
    v: np.ndarray | None = None
    q: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t.shape[0])


def field_nav(field_uT: float, inclination_deg: float) -> np.ndarray:
    """Geomagnetic field in ENU: north-pointing, dipping `inclination` below the horizon."""
    inc = math.radians(inclination_deg)
    return field_uT * np.array([0.0, math.cos(inc), -math.sin(inc)])


class PoseMotion:
    """Holds and turns; k counts samples from the start. A hold with no end lasts until turn_to() ends it; a
    scripted motion (`scripted`) turns to its next attitude when each hold ends."""

    def __init__(self, R0: np.ndarray, *, rate_hz: float = 1000.0, gravity: float = 9.80665,
                 field_uT: float = 50.0, inclination_deg: float = 60.0, move_s: float = 2.0, w_max: float = 20.0):
        self.rate = float(rate_hz)
        self.g = np.array([0.0, 0.0, float(gravity)])
        self.m_n = field_nav(field_uT, inclination_deg)
        self.move_s = float(move_s)
        self.w_max = float(w_max)
        self.k = 0
        self.R = np.asarray(R0, float)
        self.hold_until: int | None = None     # end of the current hold (None: until turn_to)
        self.next_R: np.ndarray | None = None  # where the next turn goes
        self.next_hold: float | None = None    # how long to hold there (None: until turn_to)
        self.plan: list[tuple[np.ndarray, float | None]] = []   # scripted attitudes and holds after that
        self._turn: tuple | None = None        # (Ra, phi, s, sd, sdd, i)
        self.turns = 0

    @classmethod
    def scripted(cls, attitudes: list[np.ndarray], *, hold_s: float, init_s: float, **kw) -> "PoseMotion":
        m = cls(attitudes[0], **kw)
        m.hold_until = int(round((init_s + hold_s) * m.rate))
        m.plan = [(R, hold_s) for R in attitudes[1:]]
        return m

    @property
    def t(self) -> float:
        return self.k / self.rate

    def holding(self) -> bool:
        return self._turn is None

    def turn_to(self, R_next: np.ndarray, at_k: int, hold_s: float | None = None) -> None:
        """Hold the current attitude until sample at_k (at least until now), then turn to R_next and hold it
        (hold_s seconds, or until the next turn_to)."""
        self.hold_until = max(int(at_k), self.k)
        self.next_R = np.asarray(R_next, float)
        self.next_hold = hold_s

    def _turn_due(self) -> bool:
        if self._turn is not None or self.hold_until is None or self.k < self.hold_until:
            return False
        if self.next_R is None and self.plan:
            self.next_R, self.next_hold = self.plan.pop(0)
        return self.next_R is not None

    def _start_turn(self) -> None:
        from bench.synth.calibration import _matrix_to_rotvec, _turn_profile
        phi = _matrix_to_rotvec(self.R.T @ self.next_R)
        s, sd, sdd = _turn_profile(float(np.linalg.norm(phi)), self.move_s, self.w_max, self.rate)
        self._turn = (self.R, phi, s, sd, sdd, 0)
        self.turns += 1

    def _turn_samples(self, n: int):
        from bench.synth.calibration import _rotvec_to_matrix
        Ra, phi, s, sd, sdd, i = self._turn
        j = min(len(s), i + n)
        R = Ra[None] @ _rotvec_to_matrix(s[i:j, None] * phi[None])
        w, dw = sd[i:j, None] * phi[None], sdd[i:j, None] * phi[None]
        if j < len(s):
            self._turn = (Ra, phi, s, sd, sdd, j)
        else:   # arrived: hold there
            self._turn = None
            self.R, self.next_R = self.next_R, None
            end = self.k + (j - i)
            self.hold_until = None if self.next_hold is None else end + int(round(self.next_hold * self.rate))
        return R, w, dw

    def chunk(self, n: int) -> Chunk:
        """The next samples (at most n; fewer at the end of a turn or a hold)."""
        n = max(1, int(n))
        if self._turn_due():
            self._start_turn()
        if self._turn is not None:
            R, w, dw = self._turn_samples(n)
        else:
            bounded = self.hold_until is not None and (self.next_R is not None or self.plan)
            m = max(1, min(n, self.hold_until - self.k)) if bounded else n
            R = np.broadcast_to(self.R, (m, 3, 3)).copy()
            w = np.zeros((m, 3))
            dw = np.zeros((m, 3))
        cnt = R.shape[0]
        t = (self.k + np.arange(cnt)) / self.rate
        self.k += cnt
        f = np.einsum("nji,j->ni", R, self.g)
        mb = np.einsum("nji,j->ni", R, self.m_n)
        return Chunk(t, R, w, dw, f, mb)


def attitude_up(up_body: np.ndarray, yaw: float) -> np.ndarray:
    """R_nb whose body-frame up direction is up_body, turned by yaw about the vertical."""
    from bench.synth.calibration import _attitude_for_up
    return _attitude_for_up(np.asarray(up_body, float), yaw)


def jitter_up(d: np.ndarray, rng: np.random.Generator, deg: float = 6.0) -> np.ndarray:
    """A direction near d (a hand does not put the unit down exactly on a face)."""
    d = np.asarray(d, float) / np.linalg.norm(d)
    e = d + rng.normal(0.0, math.radians(deg) / math.sqrt(2.0), 3)
    return e / np.linalg.norm(e)


def auto_script(rng: np.random.Generator, n_extra: int = 4) -> list[np.ndarray]:
    """Pose attitudes: the six faces, the eight corners (calibration.session.TARGETS, the guide's targets), then
    `n_extra` Fibonacci directions; each a little off the target with a random yaw. Turns between faces and
    corners go about every axis (the gyro coverage the solver needs)."""
    from bench.synth.calibration import fibonacci_dirs
    from calibration.session import TARGETS
    dirs = [np.asarray(v, float) for v in TARGETS.values()]
    # +X, +Y, -X, -Y, -Z (the start is +Z up), then the corners
    dirs = [dirs[i] for i in (0, 2, 1, 3, 5)] + dirs[6:]
    if n_extra:
        extra = fibonacci_dirs(n_extra + 2)[1:-1]
        dirs += list(extra)
    ups = [jitter_up(d, rng) for d in dirs]
    # start flat-ish (+Z up is what a person does first), then the script
    ups = [jitter_up(np.array([0.0, 0.0, 1.0]), rng)] + ups
    return [attitude_up(u, rng.uniform(-math.pi, math.pi)) for u in ups]


class WalkMotion:
    """A synthetic walk's rigid-body motion (bench.synth.walk's gait, path and seed), chunk by chunk, with truth."""

    def __init__(self, spec: dict):
        from bench.synth import motion as M
        from bench.synth.walk import normalise_spec
        self.spec = normalise_spec(spec)
        ss = np.random.SeedSequence(int(self.spec["seed"]))
        rng_gait = np.random.default_rng(ss.spawn(4)[0])       # the same gait stream as bench.synth.walk
        gait = M.GaitParams(**self.spec["gait"])
        path = M.make_path(self.spec["path"], self.spec["length_m"])
        self.closed = bool(path.closed)
        self.ev = M.schedule(path, gait, rng_gait, laps=int(self.spec["laps"]), min_duration_s=self.spec["duration_s"])
        self.traj = M.Trajectory.build(self.ev, gait, rng_gait)
        self.rate = float(self.spec["rate_hz"])
        self.n = int(math.floor(self.ev.duration * self.rate)) + 1
        self.k = 0

    @property
    def done(self) -> bool:
        return self.k >= self.n

    def chunk(self, n: int) -> Chunk:
        from bench.synth import motion as M
        from bench.synth.walk import _field
        j = min(self.n, self.k + max(1, int(n)))
        t = np.arange(self.k, j) / self.rate
        pj, ej = self.traj.evaluate(t)
        p, v, a, R, q, w_b, dw_b, f_b = M.kinematics(pj, ej, self.spec["gravity"])
        m_b = np.einsum("nji,nj->ni", R, _field(self.spec, p))
        self.k = j
        return Chunk(t, R, w_b, dw_b, f_b, m_b, p, v, q)
