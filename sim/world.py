"""The SITL world: the object's 3D DAE with C driven by where the robots actually are.

`World` knows no bus and no clock: the world service gives it the robots' measured positions,
velocities and accelerations with their times (`set_robots`) and asks it to advance to a time
(`advance`). C is where the robots put it for where the object is (`c_from_robots(positions,
c, g)` with the object's own C and contact point G: a cable team puts C where its rods meet
the sphere about G through C, which keeps the object's C on the rods). The DAE's C reference
is (x_C, y_C, v_x, v_y, a_x, a_y): the horizontal motion of C is the input of the paper's
model, its height follows the object; its acceleration is what pumps energy into the rocking.

Between robot updates C is extrapolated with its velocity and acceleration (at most
`max_extrapolation` seconds, then held). A new update never makes the reference jump: the
difference between the old reference and the new one (position and velocity, where the world
is) decays over `blend_s` as a critically damped offset, so C's path and velocity are
continuous and the DAE sees the input a robot really makes, not the sampling of its state. What
is left (a reference that jumps anyway) the DAE's projection absorbs by rolling, never by
sliding; the world counts it: `truth()` reports the rolling invariants (the contact point's path
on the floor against the arc its rim rolled, the largest constraint residual, any slide) and,
given `cable_stretch`, the cable invariant: the most the object's C got beyond a held cable's
length from its robot (the DAE takes C's horizontal motion only, so a robot that holds C at
the wrong height would pull it out of reach unseen by the rolling invariants).

Steps of `dt` (1 ms) with `dynamics.dae.rk4_run`. When the nutation passes `fall_nutation` the
object has fallen: the world freezes and says so.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from dynamics import dae
from dynamics.energy import oscillation_energy
from dynamics.kinematics import consistent_velocity, points
from dynamics.object import ObjectModel

# (robots' attachment points, the object's C, its contact point G) -> C
CFromRobots = Callable[[list[np.ndarray], np.ndarray, np.ndarray], np.ndarray]
# (robots' attachment points, the object's C) -> how far C is beyond its held cables (m)
CableStretch = Callable[[list[np.ndarray], np.ndarray], float]


@dataclass(frozen=True)
class Observation:
    """C as the robots put it at time t (c, v, a: 3-vectors), and the offset that joins the
    previous reference to it from t_blend on (e0, ed0: position and velocity)."""

    t: float
    c: np.ndarray
    v: np.ndarray
    a: np.ndarray
    t_blend: float
    e0: np.ndarray
    ed0: np.ndarray


def _blend(e0: np.ndarray, ed0: np.ndarray, s: np.ndarray, tau: float
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity and acceleration of the critically damped offset
    (e0 + (ed0 + e0 / tau) s) exp(-s / tau) at times s >= 0 after its start (broadcast:
    s (..., 1), e0 and ed0 (..., 3))."""
    s = np.maximum(s, 0.0)
    ex = np.exp(-s / tau)
    b = ed0 + e0 / tau
    pos = (e0 + b * s) * ex
    vel = (ed0 - b * s / tau) * ex
    acc = (-(b + ed0) / tau + b * s / (tau * tau)) * ex
    return pos, vel, acc


class World:
    """The object (DAE) plus the latest measured C, stepped at dt."""

    def __init__(self, obj: ObjectModel, q0: np.ndarray, c_from_robots: CFromRobots,
                 dt: float = 1e-3, c_spin: float = 0.0, t0: float = 0.0,
                 fall_nutation: float = math.radians(80.0), max_extrapolation: float = 0.1,
                 phi_dot0: float = 0.0, history: int = 400, blend_s: float = 0.02,
                 cable_stretch: CableStretch | None = None) -> None:
        if not blend_s > 0:
            raise ValueError(f"blend_s must be > 0, got {blend_s}")
        self.obj = obj
        self.p = np.array(obj.params, dtype=float)
        self.dt = dt
        self.c_spin = c_spin
        self.c_from_robots = c_from_robots
        self.fall_nutation = fall_nutation
        self.max_extrapolation = max_extrapolation
        self.blend_s = blend_s
        qd0 = consistent_velocity(obj, np.asarray(q0, float), phi_dot0)
        self.y = np.concatenate([np.asarray(q0, float), qd0])
        self.t = t0
        # the recent observations of C, so a world that fell behind real time catches up
        # along the motion the robots really made, not along the latest sample
        self.history: deque[Observation] = deque(maxlen=history)
        self.lam = np.zeros(4)
        self.lam_mean = np.zeros(4)  # lam averaged over the last advance's steps
        self.fell = False
        self.steps = 0
        self.stats = np.zeros(dae.N_STATS)
        self.c_robots = points(obj, self.y[:5])["C"]
        self.cable_stretch = cable_stretch
        self.stretch_max = 0.0  # the most the object's C was beyond a held cable (m)
        self.stretch_checks = 0

    def set_robots(self, t: float, positions: Sequence[np.ndarray],
                   velocities: Sequence[np.ndarray],
                   accelerations: Sequence[np.ndarray] | None = None) -> None:
        """The robots' measured attachment points at time t: C, its velocity and acceleration
        from them (central differences of c_from_robots along the robots' and the object's
        motion), joined to the reference so far without a jump."""
        pos = [np.asarray(p, float) for p in positions]
        vel = [np.asarray(v, float) for v in velocities]
        acc = [np.zeros(3) for _ in pos] if accelerations is None else [
            np.asarray(a, float) for a in accelerations]
        eps = 1e-3
        pts = points(self.obj, self.y[:5])  # the object's C and its contact point G (at rest)

        def c_at(s: float) -> np.ndarray:
            return np.asarray(self.c_from_robots(
                [p + s * v + 0.5 * s * s * a for p, v, a in zip(pos, vel, acc, strict=True)],
                pts["C"], pts["G"]), float)

        if self.cable_stretch is not None and abs(self.t - t) <= self.max_extrapolation:
            # the object's C now against where the robots are now: a held cable never
            # lets it go farther than the cable's length
            s = self.t - t
            at_now = [p + s * v + 0.5 * s * s * a for p, v, a in zip(pos, vel, acc, strict=True)]
            self.stretch_max = max(self.stretch_max, float(self.cable_stretch(at_now, pts["C"])))
            self.stretch_checks += 1
        cm, c, cp = c_at(-eps), c_at(0.0), c_at(eps)
        v_obs = (cp - cm) / (2 * eps)
        a_obs = (cp - 2 * c + cm) / (eps * eps)
        self.c_robots = c
        if self.history and t < self.history[-1].t:
            self.history.clear()  # time went back (a restart): the old motion does not apply
        # the offset that joins the reference so far to this observation, where the world is
        t_b = max(t, self.t)
        raw = Observation(t, c, v_obs, a_obs, t_b, np.zeros(3), np.zeros(3))
        new_p, new_v, _ = self._eval(raw, np.array([t_b]))
        if self.history:
            old_p, old_v, _ = self._eval(self.history[-1], np.array([t_b]))
        else:  # the first observation: from where the object holds C now
            old_p, old_v = self._c_now()
        e0 = np.asarray(old_p, float).reshape(3) - new_p.reshape(3)
        ed0 = np.asarray(old_v, float).reshape(3) - new_v.reshape(3)
        e0[2] = ed0[2] = 0.0  # only C's horizontal motion is the DAE's input
        self.history.append(Observation(t, c, v_obs, a_obs, t_b, e0, ed0))

    def _c_now(self) -> tuple[np.ndarray, np.ndarray]:
        """The object's C and its velocity now."""
        from dynamics.kinematics import jacobians

        q, qd = self.y[:5], self.y[5:]
        return points(self.obj, q)["C"], jacobians(self.obj, q)["C"] @ qd

    def _eval(self, ob: Observation, ts: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The reference (position, velocity, acceleration; (..., 3)) of one observation at
        the times ts (any shape)."""
        ts = np.asarray(ts, float)[..., None]
        age = np.maximum(ts - ob.t, 0.0)
        stale = age > self.max_extrapolation
        sx = np.minimum(age, self.max_extrapolation)
        p = ob.c + ob.v * sx + 0.5 * ob.a * sx * sx
        v = np.where(stale, 0.0, ob.v + ob.a * sx)
        a = np.where(stale, 0.0, np.broadcast_to(ob.a, p.shape))
        bp, bv, ba = _blend(ob.e0, ob.ed0, ts - ob.t_blend, self.blend_s)
        return p + bp, np.where(stale, 0.0, v + bv), np.where(stale, 0.0, a + ba)

    def _ref_at(self, ts: np.ndarray) -> np.ndarray:
        """The DAE's C references (x, y, vx, vy, ax, ay) at the times ts: each from the latest
        observation at or before it (from the history); before any, C held where it is."""
        ts = np.asarray(ts, float)
        out = np.empty((*ts.shape, 6))
        if not self.history:
            c = dae.c_position(self.y[:5], tuple(self.p))
            out[..., 0], out[..., 1] = c[0], c[1]
            out[..., 2:] = 0.0
            return out
        obs = list(self.history)
        if len(obs) > 1 and ts.min() < obs[-1].t:
            ht = np.array([o.t for o in obs])
            idx = np.clip(np.searchsorted(ht, ts, side="right") - 1, 0, len(obs) - 1)
        else:
            idx = np.full(ts.shape, len(obs) - 1)
        for k in np.unique(idx):
            sel = idx == k
            p, v, a = self._eval(obs[int(k)], ts[sel])
            out[sel, 0:2] = p[..., :2]
            out[sel, 2:4] = v[..., :2]
            out[sel, 4:6] = a[..., :2]
        return out

    def _refs(self, n: int, dt: float | None = None) -> np.ndarray:
        """The references at t_k, t_k + dt/2, t_k + dt for n steps: (n, 3, 6)."""
        dt = self.dt if dt is None else dt
        ts = self.t + dt * (np.arange(n)[:, None] + np.array([0.0, 0.5, 1.0])[None, :])
        return self._ref_at(ts)

    def reset_state(self, y: np.ndarray) -> None:
        """Put the object in state y (a restarted world resuming its persisted state): the
        observations so far no longer apply."""
        self.y = np.asarray(y, float).copy()
        self.history.clear()
        self.c_robots = points(self.obj, self.y[:5])["C"]

    def advance(self, t_to: float, max_steps: int = 200, exact: bool = False) -> int:
        """Step the DAE up to t_to (at most max_steps steps of dt; returns the number taken).
        exact: end at t_to itself with one shorter last step (the state published is the state
        now, not up to dt old)."""
        if self.fell:
            self.t = max(self.t, t_to)
            return 0
        n = min(int((t_to - self.t) / self.dt + 1e-6), max_steps)
        rest = t_to - self.t - n * self.dt if exact and n < max_steps else 0.0
        if n <= 0 and rest <= 1e-7:
            return 0
        y = self.y.copy()
        lam = np.empty((max(n, 1), 4))
        stats = self.stats.copy()
        if n > 0:
            dae.rk4_run(y, self.p, self._refs(n), np.zeros(3), self.c_spin, self.dt,
                        np.empty((0, 10)), lam, stats)
            self.t += n * self.dt
        if rest > 1e-7:
            dae.rk4_run(y, self.p, self._refs(1, rest), np.zeros(3), self.c_spin, rest,
                        np.empty((0, 10)), lam[-1:], stats)
            self.t += rest
        self.steps += n
        if not np.all(np.isfinite(y)) or abs(y[3]) > self.fall_nutation:
            self.fell = True
            if np.all(np.isfinite(y)):
                self.y = y
            return n
        self.y = y
        self.lam = lam[-1]
        self.lam_mean = lam.mean(axis=0)
        self.stats = stats
        return n

    def invariants(self) -> dict:
        """The rolling invariants so far: the contact point's path on the floor and the arc
        its rim rolled (m; equal while it rolls without slipping), their ratio, the largest
        constraint residual the projection found (C's position, m; the velocity rows, m/s) and
        the translation it had to make (slide, m); with cables, the most the object's C was
        beyond a held cable's length from its robot (cable_stretch_max_m; 0 while it never was,
        or without cables)."""
        s = self.stats
        arc = float(s[dae.STAT_ARC])
        return {"contact_path_m": float(s[dae.STAT_PATH]), "rim_arc_m": arc,
                "slip_ratio": float(s[dae.STAT_PATH]) / arc if arc > 0 else math.nan,
                "constraint_residual_max": float(s[dae.STAT_RES_C]),
                "velocity_residual_max": float(s[dae.STAT_RES_V]),
                "slide_m": float(s[dae.STAT_SLIDE]),
                "cable_stretch_max_m": self.stretch_max}

    def truth(self) -> dict:
        """Ground truth: q, qd, the points, the energies, lam, whether it fell, and the
        rolling invariants."""
        q, qd = self.y[:5], self.y[5:]
        pts = points(self.obj, q)
        T, V = dae.energy(self.y, tuple(self.p))
        return {
            "t": self.t, "q": q.copy(), "qd": qd.copy(), "G": pts["G"], "D": pts["D"],
            "C": pts["C"], "CM": pts["CM"], "energy": T + V,
            "energy_osc": oscillation_energy(self.obj, q, qd), "lam": self.lam.copy(),
            "fell": self.fell, "c_robots": self.c_robots.copy(), **self.invariants(),
        }


def common_time(states: Sequence[tuple[float, np.ndarray, np.ndarray, np.ndarray]],
                max_extrapolation: float) -> tuple[float, list[np.ndarray], list[np.ndarray],
                                                   list[np.ndarray]]:
    """The robots' (t, position, velocity, acceleration) brought to their oldest time along
    their own motion, each moved by at most `max_extrapolation` of it: a state held back by a
    starved process would otherwise rewind the others by as long (in one starved SITL run by
    ~1 s, along velocities and accelerations that put two arms 3.5 m apart on 1 m cables).
    Returns (t, positions, velocities, accelerations)."""
    t = min(float(st[0]) for st in states)
    pos, vel, acc = [], [], []
    for tr, p, v, a in states:
        s = min(max(t - float(tr), -max_extrapolation), max_extrapolation)
        p, v, a = (np.asarray(x, float) for x in (p, v, a))
        pos.append(p + v * s + 0.5 * a * s * s)
        vel.append(v + a * s)
        acc.append(a)
    return t, pos, vel, acc
