"""The trajectory of the control point C: a held base point plus superposed point-to-point moves.

Every control action of the gait (a tilt, a nutation correction, the tip-forward and the raise)
is a displacement of C along a quintic in time with given end velocities and accelerations
(zero for a plain point-to-point move, i.e. the minimum-jerk profile). Moves add up, so a
nutation correction may start while a tilt is finishing; a finished move folds into the base.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba as nb
import numpy as np

# peak |s''| of the minimum-jerk profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5: 10 / sqrt(3)
MIN_JERK_PEAK_ACC = 10.0 / math.sqrt(3.0)
# peak s' of the same profile: 15 / 8
MIN_JERK_PEAK_VEL = 15.0 / 8.0


@dataclass
class Move:
    """Displacement d(t) of C from t0 over duration T: a quintic with d(t0) = 0, d'(t0) = v0,
    d''(t0) = a0 and d(t0+T) = delta, d'(t0+T) = 0, d''(t0+T) = 0 (per axis)."""

    t0: float
    duration: float
    delta: np.ndarray
    v0: np.ndarray = field(default_factory=lambda: np.zeros(3))
    a0: np.ndarray = field(default_factory=lambda: np.zeros(3))
    kind: str = "move"

    def __post_init__(self) -> None:
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise ValueError(f"move duration must be finite and > 0, got {self.duration}")
        T = self.duration
        d = np.asarray(self.delta, float)
        v0 = np.asarray(self.v0, float)
        a0 = np.asarray(self.a0, float)
        # d(tau*T) = c0 + c1 t + ... + c5 t^5 with c0 = 0, c1 = v0, c2 = a0/2
        self._c = np.zeros((6, 3))
        self._c[1] = v0
        self._c[2] = 0.5 * a0
        r0 = d - v0 * T - 0.5 * a0 * T**2
        r1 = -v0 - a0 * T
        r2 = -a0
        # solve for c3, c4, c5 from the end conditions
        m = np.array([[T**3, T**4, T**5], [3 * T**2, 4 * T**3, 5 * T**4],
                      [6 * T, 12 * T**2, 20 * T**3]])
        self._c[3:] = np.linalg.solve(m, np.vstack([r0, r1, r2]))
        self.delta = d

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration

    def eval_many(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised `eval` over times ts (n,): arrays (n, 3)."""
        s = np.clip(np.asarray(ts, float) - self.t0, 0.0, self.duration)[:, None]
        c = self._c
        p = ((((c[5] * s + c[4]) * s + c[3]) * s + c[2]) * s + c[1]) * s
        v = (((5 * c[5] * s + 4 * c[4]) * s + 3 * c[3]) * s + 2 * c[2]) * s + c[1]
        a = ((20 * c[5] * s + 12 * c[4]) * s + 6 * c[3]) * s + 2 * c[2]
        outside = ((np.asarray(ts) <= self.t0) | (np.asarray(ts) >= self.t_end))[:, None]
        v = np.where(outside, 0.0, v)
        a = np.where(outside, 0.0, a)
        p = np.where(np.asarray(ts)[:, None] >= self.t_end, self.delta, p)
        return p, v, a

    def eval(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(displacement, velocity, acceleration) of the move at time t."""
        if t <= self.t0:
            return np.zeros(3), np.zeros(3), np.zeros(3)
        if t >= self.t_end:
            return self.delta.copy(), np.zeros(3), np.zeros(3)
        s = t - self.t0
        c = self._c
        p = ((((c[5] * s + c[4]) * s + c[3]) * s + c[2]) * s + c[1]) * s
        v = (((5 * c[5] * s + 4 * c[4]) * s + 3 * c[3]) * s + 2 * c[2]) * s + c[1]
        a = ((20 * c[5] * s + 12 * c[4]) * s + 6 * c[3]) * s + 2 * c[2]
        return p, v, a


def min_jerk_duration(distance: float, a_max: float, v_max: float = math.inf,
                      t_min: float = 0.0) -> float:
    """Shortest duration of a minimum-jerk move of `distance` whose peak acceleration stays
    below a_max and peak velocity below v_max (time scaling of Sec. V-C), at least t_min."""
    if a_max <= 0:
        raise ValueError(f"a_max must be > 0, got {a_max}")
    d = abs(distance)
    t_acc = math.sqrt(MIN_JERK_PEAK_ACC * d / a_max)
    t_vel = MIN_JERK_PEAK_VEL * d / v_max if math.isfinite(v_max) and v_max > 0 else 0.0
    return max(t_acc, t_vel, t_min, 1e-3)


@nb.njit(cache=True)
def _eval_moves(base, t0s, durs, coefs, deltas, ts):
    n = ts.shape[0]
    p = np.empty((n, 3))
    v = np.zeros((n, 3))
    a = np.zeros((n, 3))
    for k in range(n):
        for i in range(3):
            p[k, i] = base[i]
    for m in range(t0s.shape[0]):
        t0 = t0s[m]
        T = durs[m]
        for k in range(n):
            s = ts[k] - t0
            if s <= 0.0:
                continue
            if s >= T:
                for i in range(3):
                    p[k, i] += deltas[m, i]
                continue
            for i in range(3):
                c1, c2, c3 = coefs[m, 1, i], coefs[m, 2, i], coefs[m, 3, i]
                c4, c5 = coefs[m, 4, i], coefs[m, 5, i]
                p[k, i] += ((((c5 * s + c4) * s + c3) * s + c2) * s + c1) * s
                v[k, i] += (((5 * c5 * s + 4 * c4) * s + 3 * c3) * s + 2 * c2) * s + c1
                a[k, i] += ((20 * c5 * s + 12 * c4) * s + 6 * c3) * s + 2 * c2
    return p, v, a


class CTrajectory:
    """C(t) = base + sum of moves; moves that ended before a sampled time fold into the base."""

    def __init__(self, c0: np.ndarray) -> None:
        self.base = np.array(c0, dtype=float).reshape(3)
        self.moves: list[Move] = []
        self._packed: tuple[np.ndarray, ...] | None = None

    def add(self, move: Move) -> Move:
        self.moves.append(move)
        self._packed = None
        return move

    def add_limited(self, move: Move, a_max: float, v_max: float = math.inf,
                    grow: float = 1.12, max_iter: int = 16, samples: int = 48) -> Move:
        """Add `move`, stretched in time (same t0, delta and start conditions) until the
        superposed horizontal acceleration of C over its span stays within a_max and the speed
        within v_max: a robot with a fixed acceleration limit (an arm's drives) can then follow
        every move, also where a tilt and a nutation correction overlap. The stretch stops
        after `max_iter` growths (the other moves may hold the peak by themselves)."""
        if not (a_max > 0 and math.isfinite(a_max)):
            raise ValueError(f"a_max must be finite and > 0, got {a_max}")
        m = move
        for _ in range(max_iter):
            self.moves.append(m)
            self._packed = None
            ts = np.linspace(m.t0, m.t_end, samples)
            _, v, a = self.eval_many(ts)
            self.moves.pop()
            self._packed = None
            a_pk = float(np.max(np.hypot(a[:, 0], a[:, 1])))
            v_pk = float(np.max(np.hypot(v[:, 0], v[:, 1])))
            if a_pk <= a_max * 1.001 and v_pk <= v_max * 1.001:
                break
            m = Move(m.t0, m.duration * grow, m.delta, v0=m.v0, a0=m.a0, kind=m.kind)
        return self.add(m)

    def peak(self, t0: float, t1: float, samples: int = 200) -> tuple[float, float]:
        """Largest horizontal (speed, acceleration) of C over [t0, t1]."""
        _, v, a = self.eval_many(np.linspace(t0, t1, samples))
        return (float(np.max(np.hypot(v[:, 0], v[:, 1]))),
                float(np.max(np.hypot(a[:, 0], a[:, 1]))))

    def _pack(self) -> tuple[np.ndarray, ...]:
        if getattr(self, "_packed", None) is None:
            k = len(self.moves)
            t0s = np.array([m.t0 for m in self.moves], float).reshape(k)
            durs = np.array([m.duration for m in self.moves], float).reshape(k)
            coefs = np.array([m._c for m in self.moves], float).reshape(k, 6, 3)
            deltas = np.array([m.delta for m in self.moves], float).reshape(k, 3)
            self._packed = (t0s, durs, coefs, deltas)
        return self._packed

    def eval_many(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration) of C at the times ts (n,): arrays (n, 3)."""
        t0s, durs, coefs, deltas = self._pack()
        return _eval_moves(self.base, t0s, durs, coefs, deltas,
                           np.ascontiguousarray(ts, dtype=float))

    def eval(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration) of C at time t."""
        p, v, a = self.eval_many(np.array([t], float))
        return p[0], v[0], a[0]

    def end_position(self) -> np.ndarray:
        """Where C comes to rest once every move has finished."""
        return self.base + sum((m.delta for m in self.moves), np.zeros(3))

    def busy(self, t: float, kind: str | None = None) -> bool:
        """Whether a move (of the given kind) is still running at t."""
        return any(m.t_end > t and (kind is None or m.kind == kind) for m in self.moves)

    def fold(self, t: float) -> None:
        """Fold the moves finished by time t into the base (keeps evaluation cheap)."""
        if not self.moves or min(m.t_end for m in self.moves) > t:
            return
        done = [m for m in self.moves if m.t_end <= t]
        if done:
            for m in done:
                self.base += m.delta
            self.moves = [m for m in self.moves if m.t_end > t]
            self._packed = None

    def halt(self, t: float, duration: float, a_max: float = 0.0) -> None:
        """Replace every move by one that brings C to rest from its current velocity and
        acceleration within `duration` (the safe hold of ABORT); with a_max > 0 lengthened
        until its acceleration stays within a_max (unless C already accelerates harder)."""
        p, v, a = self.eval(t)
        self.base = p
        self.moves = []
        self._packed = None
        move = Move(t, duration, v * duration * 0.5, v0=v, a0=a, kind="halt")
        for _ in range(24 if a_max > 0 else 0):
            _, _, acc = move.eval_many(np.linspace(t, move.t_end, 48))
            if float(np.max(np.hypot(acc[:, 0], acc[:, 1]))) <= a_max * 1.001 or \
                    float(np.hypot(a[0], a[1])) > a_max:  # already beyond: no longer helps
                break
            duration *= 1.12
            move = Move(t, duration, v * duration * 0.5, v0=v, a0=a, kind="halt")
        self.add(move)
