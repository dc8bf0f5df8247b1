"""The SITL world: the object's 3D DAE with C driven by where the robots actually are.

`World` knows no bus and no clock: the world service gives it the robots' measured positions
and velocities with their times (`set_robots`) and asks it to advance to a time (`advance`).
Between robot updates C is extrapolated with the robots' velocity and acceleration (at most
`max_extrapolation` seconds, then held); the DAE's C reference is (x_C, y_C, v_x, v_y, a_x, a_y)
(the horizontal motion of C is the input of the paper's model, its height follows the object;
its acceleration is what pumps energy into the rocking). Steps of `dt` (1 ms)
with `dynamics.dae.rk4_run`. When the nutation passes `fall_nutation` the object has fallen:
the world freezes and says so.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence

import numpy as np

from dynamics import dae
from dynamics.energy import oscillation_energy
from dynamics.kinematics import consistent_velocity, points
from dynamics.object import ObjectModel

CFromRobots = Callable[[list[np.ndarray]], np.ndarray]


class World:
    """The object (DAE) plus the latest measured C, stepped at dt."""

    def __init__(self, obj: ObjectModel, q0: np.ndarray, c_from_robots: CFromRobots,
                 dt: float = 1e-3, c_spin: float = 0.0, t0: float = 0.0,
                 fall_nutation: float = math.radians(80.0), max_extrapolation: float = 0.1,
                 phi_dot0: float = 0.0, history: int = 400) -> None:
        self.obj = obj
        self.p = np.array(obj.params, dtype=float)
        self.dt = dt
        self.c_spin = c_spin
        self.c_from_robots = c_from_robots
        self.fall_nutation = fall_nutation
        self.max_extrapolation = max_extrapolation
        qd0 = consistent_velocity(obj, np.asarray(q0, float), phi_dot0)
        self.y = np.concatenate([np.asarray(q0, float), qd0])
        self.t = t0
        c = points(obj, self.y[:5])["C"]
        self.c_obs = c.copy()
        self.v_obs = np.zeros(3)
        self.a_obs = np.zeros(3)
        self.t_obs = t0
        # the recent observations of C (t, c, v, a), so a world that fell behind real time
        # catches up along the motion the robots really made, not along the latest sample
        self.history: deque[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = deque(
            maxlen=history)
        self.lam = np.zeros(4)
        self.fell = False
        self.steps = 0
        self.c_robots = c.copy()

    def set_robots(self, t: float, positions: Sequence[np.ndarray],
                   velocities: Sequence[np.ndarray],
                   accelerations: Sequence[np.ndarray] | None = None) -> None:
        """The robots' measured attachment points at time t: C, its velocity and acceleration
        from them (central differences of c_from_robots along the robots' motion)."""
        pos = [np.asarray(p, float) for p in positions]
        vel = [np.asarray(v, float) for v in velocities]
        acc = [np.zeros(3) for _ in pos] if accelerations is None else [
            np.asarray(a, float) for a in accelerations]
        eps = 1e-3

        def c_at(s: float) -> np.ndarray:
            return np.asarray(self.c_from_robots(
                [p + s * v + 0.5 * s * s * a for p, v, a in zip(pos, vel, acc, strict=True)]),
                float)

        c, cp, cm = c_at(0.0), c_at(eps), c_at(-eps)
        self.c_obs = c
        self.c_robots = c
        self.v_obs = (cp - cm) / (2 * eps)
        self.a_obs = (cp - 2 * c + cm) / (eps * eps)
        self.t_obs = t
        if self.history and t < self.history[-1][0]:
            self.history.clear()  # time went back (a restart): the old motion does not apply
        self.history.append((t, c, self.v_obs.copy(), self.a_obs.copy()))

    def _ref(self, t: float) -> np.ndarray:
        age = t - self.t_obs
        a = self.a_obs
        if age > self.max_extrapolation:  # robots silent: C stays where it was last seen
            s = self.max_extrapolation
            c = self.c_obs + self.v_obs * s + 0.5 * a * s * s
            return np.array([c[0], c[1], 0.0, 0.0, 0.0, 0.0])
        s = max(age, 0.0)
        c = self.c_obs + self.v_obs * s + 0.5 * a * s * s
        v = self.v_obs + a * s
        return np.array([c[0], c[1], v[0], v[1], a[0], a[1]])

    def _refs(self, n: int, dt: float | None = None) -> np.ndarray:
        """_ref at t_k, t_k + dt/2, t_k + dt for n steps, vectorised: (n, 3, 6); each time
        extrapolates from the latest observation at or before it (from the history)."""
        dt = self.dt if dt is None else dt
        ts = self.t + dt * (np.arange(n)[:, None] + np.array([0.0, 0.5, 1.0])[None, :])
        if len(self.history) > 1 and ts[0, 0] < self.t_obs:
            ht = np.array([h[0] for h in self.history])
            idx = np.clip(np.searchsorted(ht, ts, side="right") - 1, 0, len(ht) - 1)
            t_o = ht[idx]
            c_o = np.array([h[1] for h in self.history])[idx]
            v_o = np.array([h[2] for h in self.history])[idx]
            a_o = np.array([h[3] for h in self.history])[idx]
        else:
            t_o, c_o, v_o, a_o = self.t_obs, self.c_obs, self.v_obs, self.a_obs
        age = np.maximum(ts - t_o, 0.0)
        stale = age > self.max_extrapolation
        sx = np.minimum(age, self.max_extrapolation)[..., None]
        c_o = np.broadcast_to(c_o, (n, 3, 3))
        v_o = np.broadcast_to(v_o, (n, 3, 3))
        a = np.broadcast_to(a_o, (n, 3, 3))[..., :2]
        refs = np.empty((n, 3, 6))
        refs[..., 0:2] = c_o[..., :2] + v_o[..., :2] * sx + 0.5 * a * sx * sx
        v = v_o[..., :2] + a * sx
        refs[..., 2:4] = np.where(stale[..., None], 0.0, v)
        refs[..., 4:6] = np.where(stale[..., None], 0.0, a)
        return refs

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
        if n > 0:
            dae.rk4_run(y, self.p, self._refs(n), np.zeros(3), self.c_spin, self.dt,
                        np.empty((0, 10)), lam)
            self.t += n * self.dt
        if rest > 1e-7:
            dae.rk4_run(y, self.p, self._refs(1, rest), np.zeros(3), self.c_spin, rest,
                        np.empty((0, 10)), lam[-1:])
            self.t += rest
        self.steps += n
        if not np.all(np.isfinite(y)) or abs(y[3]) > self.fall_nutation:
            self.fell = True
            if np.all(np.isfinite(y)):
                self.y = y
            return n
        self.y = y
        self.lam = lam[-1]
        return n

    def truth(self) -> dict:
        """Ground truth: q, qd, the points, the energies, lam and whether it fell."""
        q, qd = self.y[:5], self.y[5:]
        pts = points(self.obj, q)
        T, V = dae.energy(self.y, tuple(self.p))
        return {
            "t": self.t, "q": q.copy(), "qd": qd.copy(), "G": pts["G"], "D": pts["D"],
            "C": pts["C"], "CM": pts["CM"], "energy": T + V,
            "energy_osc": oscillation_energy(self.obj, q, qd), "lam": self.lam.copy(),
            "fell": self.fell, "c_robots": self.c_robots.copy(),
        }
