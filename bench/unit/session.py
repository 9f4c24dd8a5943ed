"""The simulated person at the bench during `calibrate capture`: moves the simulated unit through its poses.

    op = CaptureOperator(sim, auto=False, seed=1)     # guided: follows the capture guide
    capture(sess, out, operator=op)                   # calibration.capture drives it (prime, start, consumed, stop)

- guided (the default of `calibrate capture --board twin --unit SPEC`): the unit starts flat and still; each time
  the guide reports a pose ("pose N accepted ... missing: +Y up, ..."), a repeated pose or a rejected one, the
  operator turns it to the first orientation the guide says is missing (the six faces and eight corners of
  calibration.session.TARGETS, a few degrees off, any yaw), or, once none is missing, to a new tilt as far as
  possible from the poses so far. "Now turn to pose N" moves the unit.
- auto (`--auto-poses`, CI): a fixed script (bench.unit.motion.auto_script), holds of `hold_s`, turns of `move_s`.

Pacing: the stream stays `lead` samples ahead of what the guide has seen, and the guide sees fixed blocks of
`block` samples, so a lockstep session is deterministic: the same unit and seed give the same recording.
"""

from __future__ import annotations

import math

import numpy as np

from bench.unit.motion import PoseMotion, attitude_up, auto_script, jitter_up
from bench.unit.sim import SimUnit


class CaptureOperator:
    block = 1000         # samples per guide update (1 s at 1 kHz: the guide costs ~0.1 s per update)
    lead = 1500          # how far (samples) the unit moves ahead of what the guide has seen: the reaction time

    def __init__(self, sim: SimUnit, *, auto: bool = False, seed: int = 0, hold_s: float = 4.0,
                 init_s: float = 2.0, move_s: float = 2.0, patience_s: float = 15.0):
        self.sim = sim
        self.auto = auto
        self.rng = np.random.default_rng([int(sim.unit.spec["seed"]), int(seed), 17])
        sp = sim.unit.spec
        kw = {"gravity": sp["gravity"], "field_uT": sp["field_uT"], "inclination_deg": sp["inclination_deg"],
              "move_s": move_s, "w_max": math.radians(1500.0)}
        if auto:
            self.motion = PoseMotion.scripted(auto_script(self.rng), hold_s=hold_s, init_s=init_s, **kw)
        else:
            self.motion = PoseMotion(attitude_up(jitter_up(np.array([0.0, 0.0, 1.0]), self.rng),
                                                 self.rng.uniform(-math.pi, math.pi)), **kw)
        self.player = sim.player(self.motion, session=seed)
        self.patience = int(round(patience_s * self.motion.rate))
        self.consumed_k = 1            # motion samples the guide has seen (the prime sample is read before)
        self.held_since = 0
        self.turns_asked: list[dict] = []

    # ---- the protocol calibration.capture uses
    def prime(self) -> None:
        self.player.prime()

    def start(self) -> None:
        self.player.start_feeder(lambda: self.consumed_k + self.lead)

    def consumed(self, n_seen: int, events, guide) -> None:
        """The guide has seen n_seen streamed samples and said `events`: react, then let the stream go on."""
        k = n_seen + 1
        if not self.auto:
            with self.player.lock:
                self._react(k, events, guide)
        self.consumed_k = k
        self.player.check()

    def stop(self) -> None:
        self.player.stop()

    def meta(self) -> dict:
        """What the recording should say about how it was made (recording meta "simulated_unit")."""
        u = self.sim.unit
        return {"spec": str(u.path) if u.path else None, "unit_seed": u.spec["seed"], "unit_id": u.unit_id,
                "session": int(self.player.phys_session), "poses": "auto" if self.auto else "guided",
                "turns": self.motion.turns, "samples_streamed": self.player.k,
                "truth": str(u.truth_file) if u.truth_file else None}

    # ---- the guided operator
    def _react(self, k: int, events, guide) -> None:
        m = self.motion
        if not m.holding() or m.next_R is not None:
            return                                   # already turning, or a turn is decided
        told = any(ev.kind in ("pose", "repeat", "rejected") for ev in events)
        impatient = k - self.held_since > self.patience  # no word from the guide for long: try another pose
        if not (told or impatient):
            return
        d, why = self._next_direction(guide)
        R = attitude_up(d, self.rng.uniform(-math.pi, math.pi))
        at = k + self.lead
        m.turn_to(R, at)
        self.held_since = at + int(round(m.move_s * m.rate))
        self.turns_asked.append({"at_k": at, "up_body": d.tolist(), "why": why})

    def _next_direction(self, guide) -> tuple[np.ndarray, str]:
        from calibration.session import TARGETS
        missing = guide.missing() if guide is not None else []
        if missing:
            return jitter_up(np.asarray(TARGETS[missing[0]], float), self.rng), f"guide: missing {missing[0]}"
        done = np.array([p[2] for p in guide.poses]) if guide is not None and guide.poses else np.zeros((0, 3))
        cand = self.rng.normal(size=(64, 3))
        cand /= np.linalg.norm(cand, axis=1, keepdims=True)
        if len(done):
            best = cand[int(np.argmin((cand @ done.T).max(axis=1)))]
        else:
            best = cand[0]
        return best, "a new tilt, far from the poses so far"
