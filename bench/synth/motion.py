"""Foot motion with exact derivatives: paths, footfalls, gait events and the rigid-body trajectory of the array.

Every channel of the trajectory (position x, y, z of the array centre in ENU; yaw, pitch, roll of R = Rz Ry Rx) is a
sum of smooth polynomial primitives in time (transitions and compact bumps, C^3 at their ends) and smooth functions
of them, evaluated together with its first and second time derivatives (the small forward-mode `Jet` below). So the
accelerations and angular rates fed to the sensors are the exact derivatives of the truth: a perfect INS fed with
them reproduces the truth up to its own integration error. During flat-foot stance every primitive is constant:
the foot is exactly still (v = 0, w = 0).

Gait (one instrumented foot; one stride = two steps; fractions of the stride time T = 120 / cadence):
  push-off 0.15 T: the heel rises, pitch 0 -> +pitch_toe_off (toe down), heading starts to turn, the foot starts
                   moving;
  swing    0.38 T: pitch -> -pitch_heel_strike (toe up), the foot is lifted by `clearance_m` and carried to the next
                   footfall (plateau-shaped speed profile, peak ~1.5x the mean), small roll excursion;
  loading  0.08 T: heel strike: an impact of `impact_g` (a 10 ms pulse) and the foot slaps flat (pitch -> 0);
  flat     0.39 T: the foot is still (the stance that ZUPTs use); + optional standing pauses.
Pitch sign: positive = toe down (right-handed about body Y = left; SPEC.md Euler angles).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# ----------------------------------------------------------------------------------------------------- jets


class Jet:
    """A value with its first and second time derivatives (arrays of one shape). dd may be None (first order)."""

    __slots__ = ("v", "d", "dd")

    def __init__(self, v, d, dd=None):
        self.v, self.d, self.dd = v, d, dd

    @staticmethod
    def const(c, like):
        z = np.zeros_like(like, dtype=float)
        return Jet(z + c, z.copy(), z.copy())

    def __add__(self, o):
        if isinstance(o, Jet):
            return Jet(self.v + o.v, self.d + o.d, None if self.dd is None or o.dd is None else self.dd + o.dd)
        return Jet(self.v + o, self.d, self.dd)

    __radd__ = __add__

    def __neg__(self):
        return Jet(-self.v, -self.d, None if self.dd is None else -self.dd)

    def __sub__(self, o):
        return self + (-o)

    def __rsub__(self, o):
        return (-self) + o

    def __mul__(self, o):
        if isinstance(o, Jet):
            dd = None
            if self.dd is not None and o.dd is not None:
                dd = self.dd * o.v + 2.0 * self.d * o.d + self.v * o.dd
            return Jet(self.v * o.v, self.d * o.v + self.v * o.d, dd)
        return Jet(self.v * o, self.d * o, None if self.dd is None else self.dd * o)

    __rmul__ = __mul__

    def apply(self, f, f1, f2):
        """Chain rule for a scalar function with derivatives f1, f2 (callables on values)."""
        a1 = f1(self.v)
        dd = None if self.dd is None else f2(self.v) * self.d ** 2 + a1 * self.dd
        return Jet(f(self.v), a1 * self.d, dd)

    def sin(self):
        return self.apply(np.sin, np.cos, lambda x: -np.sin(x))

    def cos(self):
        return self.apply(np.cos, lambda x: -np.sin(x), lambda x: -np.cos(x))

    def deriv(self):
        """The first-order jet of the time derivative (d, dd)."""
        return Jet(self.d, self.dd, None)


# -------------------------------------------------------------------------------------------- primitives

def _poly_int(coeffs_x: np.ndarray) -> np.polynomial.Polynomial:
    """S(u) on [0, 1] from a bump polynomial in x = 2u - 1, normalised so S(0) = 0, S(1) = 1."""
    P = np.polynomial.Polynomial
    bump_u = P(coeffs_x)(P([-1.0, 2.0]))  # substitute x = 2u - 1
    S = bump_u.integ()
    S = S - S(0.0)
    return S / S(1.0)


# plateau speed profile: (1 - x^4)^3 (zero with 2 derivatives at the ends -> S is C^3 there), peak/mean 1.52
_PLATEAU = _poly_int(np.array([1, 0, 0, 0, -3, 0, 0, 0, 3, 0, 0, 0, -1], float))
# minimum-snap-like profile (1 - x^2)^3: peak/mean 2.19, for attitude transitions
_BELL = _poly_int(np.array([1, 0, -3, 0, 3, 0, -1], float))
# compact bump (1 - x^2)^4 on x in [-1, 1] (value 1 at the centre, C^3 at the ends)
_BUMP = np.polynomial.Polynomial([1, 0, -4, 0, 6, 0, -4, 0, 1])
SHAPES = {"plateau": _PLATEAU, "bell": _BELL}


def _active(t, starts, ends):
    """Index of the last event started at or before t, and whether t lies inside it."""
    idx = np.searchsorted(starts, t, side="right") - 1
    ok = idx >= 0
    idc = np.clip(idx, 0, None)
    inside = ok & (t < ends[idc])
    return idx, idc, ok, inside


def transitions(t, starts, ends, deltas, base=0.0, shape="plateau") -> Jet:
    """base + sum_k deltas[k] S((t - start_k)/(end_k - start_k)) for sorted, non-overlapping events. deltas (K,)."""
    S = SHAPES[shape]
    S1, S2 = S.deriv(1), S.deriv(2)
    starts, ends, deltas = np.asarray(starts, float), np.asarray(ends, float), np.asarray(deltas, float)
    v = np.full(t.shape, float(base))
    d = np.zeros(t.shape)
    dd = np.zeros(t.shape)
    if len(starts) == 0:
        return Jet(v, d, dd)
    cum = np.concatenate([[0.0], np.cumsum(deltas)])
    idx, idc, ok, inside = _active(t, starts, ends)
    done = np.where(ok, cum[idc + 1], 0.0)
    v += np.where(inside, cum[idc], done)
    T = ends[idc] - starts[idc]
    u = np.clip((t - starts[idc]) / T, 0.0, 1.0)
    dl = deltas[idc]
    v += np.where(inside, dl * S(u), 0.0)
    d += np.where(inside, dl * S1(u) / T, 0.0)
    dd += np.where(inside, dl * S2(u) / T ** 2, 0.0)
    return Jet(v, d, dd)


def bumps(t, starts, ends, amps) -> Jet:
    """sum_k amps[k] B(x), x in [-1, 1] over [start_k, end_k]; B = (1 - x^2)^4 (peak 1 at the centre)."""
    B1, B2 = _BUMP.deriv(1), _BUMP.deriv(2)
    starts, ends, amps = np.asarray(starts, float), np.asarray(ends, float), np.asarray(amps, float)
    z = np.zeros(t.shape)
    if len(starts) == 0:
        return Jet(z, z.copy(), z.copy())
    idx, idc, ok, inside = _active(t, starts, ends)
    h = (ends[idc] - starts[idc]) / 2.0
    x = np.clip((t - starts[idc]) / h - 1.0, -1.0, 1.0)
    a = np.where(inside, amps[idc], 0.0)
    return Jet(a * _BUMP(x), a * B1(x) / h, a * B2(x) / h ** 2)


BUMP_CURVATURE = 8.0  # -B''(0) for B = (1 - x^2)^4: peak |accel| of a bump = 8 amp / h^2


# ------------------------------------------------------------------------------------------------- paths

@dataclass
class Segment:
    kind: str                 # "line" | "arc"
    length: float             # m along the path (horizontal)
    radius: float = 0.0       # arc radius, m
    turn: float = 0.0         # arc heading change, rad (+ = left / CCW)
    rise: float = 0.0         # height change over the segment, m (stairs)
    stride: float | None = None  # fixed stride length (stairs: two treads)


@dataclass
class Path:
    name: str
    segments: list[Segment]
    closed: bool = True

    @property
    def length(self) -> float:
        return sum(s.length for s in self.segments)

    def footfalls(self, stride_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Footfall positions (K,3) and headings (K,) along the path, starting at the origin heading East.
        Each segment holds an integer number of strides (its own stride if fixed, else ~stride_m)."""
        pos = np.zeros(3)
        hdg = 0.0
        P, H = [pos.copy()], [hdg]
        for seg in self.segments:
            n = max(1, int(round(seg.length / (seg.stride or stride_m))))
            for j in range(1, n + 1):
                f = j / n
                if seg.kind == "line":
                    xy = np.array([math.cos(hdg), math.sin(hdg)]) * seg.length * f
                    h = hdg
                else:
                    a = seg.turn * f
                    r = seg.radius * math.copysign(1.0, seg.turn)
                    # centre of the arc is to the left (+turn) or right (-turn) of the heading
                    xy = r * np.array([math.sin(hdg + a) - math.sin(hdg), -math.cos(hdg + a) + math.cos(hdg)])
                    h = hdg + a
                P.append(pos + np.array([xy[0], xy[1], seg.rise * f]))
                H.append(h)
            pos, hdg = P[-1].copy(), H[-1]
        return np.array(P), np.array(H)


def _rounded_rect(a: float, b: float, r: float) -> list[Segment]:
    q = math.pi / 2
    arc = Segment("arc", q * r, r, q)
    return [Segment("line", a - 2 * r), arc, Segment("line", b - 2 * r), arc,
            Segment("line", a - 2 * r), arc, Segment("line", b - 2 * r), arc]


def make_path(name: str, length_m: float | None = None) -> Path:
    """Preset paths (all start at the origin heading East and, being closed, end there):
    loop170 (rounded rectangle 61.6 x 26 m, r = 3 m, 170 m), figure8 (two 13.5 m circles, 170 m),
    corridor (40 m out and back with 1.5 m turnarounds, 89 m), stairs (10 m, 12 steps up (2.04 m), landing, turn,
    back down, 57 m horizontal), straight (open, 50 m). length_m scales loop170/figure8/corridor/straight."""
    if name == "loop170":
        L = length_m or 170.0
        b, r = 26.0 * L / 170.0, 3.0
        a = (L + (8 - 2 * math.pi) * r) / 2 - b
        return Path(name, _rounded_rect(a, b, r))
    if name == "figure8":
        R = (length_m or 170.0) / (4 * math.pi)
        return Path(name, [Segment("arc", 2 * math.pi * R, R, 2 * math.pi), Segment("arc", 2 * math.pi * R, R, -2 * math.pi)])
    if name == "corridor":
        r = 1.5
        leg = ((length_m or 89.4) - 2 * math.pi * r) / 2
        turn = Segment("arc", math.pi * r, r, math.pi)
        return Path(name, [Segment("line", leg), turn, Segment("line", leg), turn])
    if name == "stairs":
        tread, riser, steps = 0.30, 0.17, 12
        up = Segment("line", tread * steps, rise=riser * steps, stride=2 * tread)
        down = Segment("line", tread * steps, rise=-riser * steps, stride=2 * tread)
        turn = Segment("arc", math.pi * 1.0, 1.0, math.pi)
        land = Segment("line", 3.0)
        return Path(name, [Segment("line", 10.0), up, land, turn, land, down, Segment("line", 10.0), turn])
    if name == "straight":
        return Path(name, [Segment("line", length_m or 50.0)], closed=False)
    raise ValueError(f"unknown path {name!r}; expected one of {PATHS}")


PATHS = ("loop170", "figure8", "corridor", "stairs", "straight")


# ---------------------------------------------------------------------------------------------------- gait

@dataclass
class GaitParams:
    cadence_spm: float = 110.0        # steps per minute (a stride of one foot = 2 steps)
    speed_mps: float = 1.3            # walking speed on the level (sets the stride length)
    pitch_toe_off_deg: float = 35.0   # toe down at toe-off
    pitch_heel_strike_deg: float = 20.0  # toe up at heel strike
    clearance_m: float = 0.10         # foot lift in swing (stairs: + the riser)
    roll_deg: float = 4.0             # roll excursion in swing (random sign)
    impact_g: float = 4.0             # heel-strike impact, peak |a| in g (randomised +-30 %)
    impact_ms: float = 10.0           # impact pulse duration
    pivot_m: float = 0.10             # distance of the toe/heel pivot from the array centre (couples pitch to height)
    timing_jitter: float = 0.02       # relative stride-time variation (1 sigma)
    still_start_s: float = 5.0
    still_end_s: float = 3.0
    pauses: list = field(default_factory=list)  # [[after_s, duration_s], ...]: stand still at the first stance after
    phases: tuple = (0.15, 0.38, 0.08, 0.39)    # push-off, swing, loading, flat (fractions of the stride time)
    stance_sway_deg: float = 0.0      # optional micro-motion of the planted foot: rocking amplitude (pitch, roll)
    stance_sway_mm: float = 0.0       # ... and displacement amplitude (the foot is then not perfectly still)


@dataclass
class Events:
    """Per stride k (from footfall k to k+1): heel-off, toe-off, heel-strike, foot-flat times (s)."""

    t_ho: np.ndarray
    t_to: np.ndarray
    t_hs: np.ndarray
    t_ff: np.ndarray
    P: np.ndarray       # footfalls (K+1, 3)
    H: np.ndarray       # headings at the footfalls (K+1,)
    duration: float


def schedule(path: Path, gait: GaitParams, rng: np.random.Generator, laps: int = 1,
             min_duration_s: float | None = None) -> Events:
    """Footfalls along `laps` laps of the path (more laps until min_duration_s is reached) and the event times."""
    T = 120.0 / gait.cadence_spm
    stride = gait.speed_mps * T
    P1, H1 = path.footfalls(stride)
    P, H = [P1[:1]], [H1[:1]]
    lap = 0
    t_lap = (len(P1) - 1) * T
    while lap < laps or (min_duration_s and gait.still_start_s + (lap * t_lap) + gait.still_end_s < min_duration_s):
        off = P[-1][-1] - P1[0]
        P.append(P1[1:] + off)
        H.append(H1[1:] + (H[-1][-1] - H1[0]))
        lap += 1
        if not path.closed:
            break
    P, H = np.concatenate(P), np.concatenate(H)
    K = len(P) - 1
    fr = np.array(gait.phases, float)
    jit = np.clip(1.0 + gait.timing_jitter * rng.standard_normal(K), 0.8, 1.2)
    # stairs and sharp turns: shorter strides take the same time (cadence), so no speed change is needed
    t_ho = np.empty(K)
    t = gait.still_start_s
    pauses = sorted((float(a), float(b)) for a, b in gait.pauses)
    pi = 0
    for k in range(K):
        while pi < len(pauses) and t >= pauses[pi][0]:
            t += pauses[pi][1]
            pi += 1
        t_ho[k] = t
        t += T * jit[k]
    Tk = T * jit
    t_to = t_ho + fr[0] * Tk
    t_hs = t_to + fr[1] * Tk
    t_ff = t_hs + fr[2] * Tk
    return Events(t_ho, t_to, t_hs, t_ff, P, H, float(t_ff[-1] + gait.still_end_s))


@dataclass
class Trajectory:
    """The analytic trajectory of the array centre: evaluate(t) gives jets of position and Euler angles."""

    ev: Events
    gait: GaitParams
    roll_amp: np.ndarray    # (K,) rad
    impact_amp: np.ndarray  # (K,) m (vertical displacement pulse amplitude)
    sway: np.ndarray | None = None  # (K+1, 5): stance micro-motion amplitudes pitch, roll (rad), x, y, z (m)

    @classmethod
    def build(cls, ev: Events, gait: GaitParams, rng: np.random.Generator) -> "Trajectory":
        K = len(ev.t_ho)
        roll = math.radians(gait.roll_deg) * rng.choice([-1.0, 1.0], K) * rng.uniform(0.6, 1.0, K)
        h = gait.impact_ms * 1e-3 / 2.0
        a_peak = gait.impact_g * 9.80665 * rng.uniform(0.7, 1.3, K)
        sway = None
        if gait.stance_sway_deg or gait.stance_sway_mm:
            sway = np.concatenate([rng.uniform(-1, 1, (K + 1, 2)) * math.radians(gait.stance_sway_deg),
                                   rng.uniform(-1, 1, (K + 1, 3)) * gait.stance_sway_mm * 1e-3], axis=1)
        return cls(ev, gait, roll, a_peak * h ** 2 / BUMP_CURVATURE, sway)

    def _stances(self):
        """Flat-foot stance intervals (start, end): the standing start, between strides, the standing end."""
        ev = self.ev
        starts = np.r_[0.0, ev.t_ff]
        ends = np.r_[ev.t_ho, ev.duration]
        return starts, ends

    def evaluate(self, t: np.ndarray):
        """(p jets [x, y, z], euler jets [roll, pitch, yaw]) at times t (s)."""
        ev, g = self.ev, self.gait
        P, H = ev.P, ev.H
        dP = np.diff(P, axis=0)
        x = transitions(t, ev.t_ho, ev.t_ff, dP[:, 0], P[0, 0])
        y = transitions(t, ev.t_ho, ev.t_ff, dP[:, 1], P[0, 1])
        z = transitions(t, ev.t_ho, ev.t_ff, dP[:, 2], P[0, 2])
        # clearance: lift over the swing (+ the step height on stairs, so the toe clears the nosing)
        lift = g.clearance_m + np.abs(dP[:, 2]) * 0.5
        z = z + bumps(t, ev.t_to, ev.t_hs, lift)
        # heel-strike impact: a short downward pulse right after the strike, and a forward shock half as large
        h = g.impact_ms * 1e-3
        imp = bumps(t, ev.t_hs, ev.t_hs + h, -self.impact_amp)
        z = z + imp
        fwd = bumps(t, ev.t_hs, ev.t_hs + h, 0.5 * self.impact_amp)
        # heading at the strike: the heading the foot lands with; forward shock along it
        idx = np.clip(np.searchsorted(ev.t_hs, t, side="right") - 1, 0, len(H) - 2)
        ch, sh = np.cos(H[1:][idx]), np.sin(H[1:][idx])
        x = x + fwd * ch
        y = y + fwd * sh
        # attitude
        th_to, th_hs = math.radians(g.pitch_toe_off_deg), -math.radians(g.pitch_heel_strike_deg)
        K = len(ev.t_ho)
        pitch = (transitions(t, ev.t_ho, ev.t_to, np.full(K, th_to), 0.0, "bell")
                 + transitions(t, ev.t_to, ev.t_hs, np.full(K, th_hs - th_to), 0.0, "bell")
                 + transitions(t, ev.t_hs, ev.t_ff, np.full(K, -th_hs), 0.0, "bell"))
        yaw = transitions(t, ev.t_ho, ev.t_hs, np.diff(H), H[0], "bell")
        roll = bumps(t, ev.t_to, ev.t_hs, self.roll_amp)
        if self.sway is not None:
            # micro-motion in the middle 80 % of every stance (compact bumps: the foot is still at its ends)
            s0, s1 = self._stances()
            d = s1 - s0
            a0, a1 = s0 + 0.1 * d, s1 - 0.1 * d
            pitch_sway = bumps(t, a0, a1, self.sway[:, 0])
            roll = roll + bumps(t, a0, a1, self.sway[:, 1])
            x = x + bumps(t, a0, a1, self.sway[:, 2])
            y = y + bumps(t, a0, a1, self.sway[:, 3])
        else:
            pitch_sway = None
        # pitching about the toe (push-off) or heel (loading) lifts the centre by ~pivot |sin(pitch)|
        eps = math.sin(math.radians(3.0))
        r = g.pivot_m

        def f(th):
            return r * (np.sqrt(np.sin(th) ** 2 + eps ** 2) - eps)

        def f1(th):
            s, c = np.sin(th), np.cos(th)
            return r * s * c / np.sqrt(s * s + eps ** 2)

        def f2(th):
            s, c = np.sin(th), np.cos(th)
            D = np.sqrt(s * s + eps ** 2)
            return r * ((c * c - s * s) / D - (s * c) ** 2 / D ** 3)

        z = z + pitch.apply(f, f1, f2)
        if pitch_sway is not None:
            pitch = pitch + pitch_sway
            z = z + bumps(t, a0, a1, self.sway[:, 4])
        return [x, y, z], [roll, pitch, yaw]

    def stance(self, t: np.ndarray) -> np.ndarray:
        """True where the foot is flat on the ground (still, unless stance sway is on): flat-foot stance, standing
        start/end and pauses."""
        ev = self.ev
        idx = np.searchsorted(ev.t_ho, t, side="right") - 1
        moving = (idx >= 0) & (t < ev.t_ff[np.clip(idx, 0, None)])
        return ~moving


# ------------------------------------------------------------------------------------- rigid-body kinematics

def kinematics(p_jets, e_jets, gravity: float):
    """Exact rigid-body quantities from the jets: p, v, a (n,3) nav; R (n,3,3) body->nav; q (n,4);
    w_b, dw_b (n,3) body angular rate and acceleration; f_b (n,3) specific force at the body origin."""
    roll, pitch, yaw = e_jets
    p = np.stack([j.v for j in p_jets], axis=1)
    v = np.stack([j.d for j in p_jets], axis=1)
    a = np.stack([j.dd for j in p_jets], axis=1)
    cr, sr = np.cos(roll.v), np.sin(roll.v)
    cp, sp = np.cos(pitch.v), np.sin(pitch.v)
    cy, sy = np.cos(yaw.v), np.sin(yaw.v)
    n = len(cr)
    R = np.empty((n, 3, 3))
    R[:, 0, 0] = cy * cp
    R[:, 0, 1] = cy * sp * sr - sy * cr
    R[:, 0, 2] = cy * sp * cr + sy * sr
    R[:, 1, 0] = sy * cp
    R[:, 1, 1] = sy * sp * sr + cy * cr
    R[:, 1, 2] = sy * sp * cr - cy * sr
    R[:, 2, 0] = -sp
    R[:, 2, 1] = cp * sr
    R[:, 2, 2] = cp * cr
    # body rates of ZYX Euler angles, as first-order jets so that their .d is the angular acceleration
    dr, dp, dy = roll.deriv(), pitch.deriv(), yaw.deriv()
    sR, cR, sP, cP = roll.sin(), roll.cos(), pitch.sin(), pitch.cos()
    wx = dr - dy * sP
    wy = dp * cR + dy * cP * sR
    wz = dy * cP * cR - dp * sR
    w_b = np.stack([wx.v, wy.v, wz.v], axis=1)
    dw_b = np.stack([wx.d, wy.d, wz.d], axis=1)
    f_n = a + np.array([0.0, 0.0, gravity])
    f_b = np.einsum("nji,nj->ni", R, f_n)
    q = euler_to_quat(roll.v, pitch.v, yaw.v)
    return p, v, a, R, q, w_b, dw_b, f_b


def euler_to_quat(roll, pitch, yaw) -> np.ndarray:
    """Vectorised quaternion of Rz(yaw) Ry(pitch) Rx(roll), [w, x, y, z], w >= 0 not enforced (continuous)."""
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    return np.stack([cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr,
                     cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr], axis=1)
