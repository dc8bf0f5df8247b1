"""The object's load on emulated vehicles: cable tension or caging force, for a SITL world.

The world (sim.world.World) prescribes C from the robots' attachment points and gives the force
F the robots must apply at C (planner.allocation.force_at_c of the DAE's multipliers). This
module turns F into one force per vehicle, along the vehicles' *actual* geometry:

- cable: the taut cables (attachment point at its cable's length from C) share F up to the
  ground share along GC (planner.cables.solve_tensions on the actual directions); the object
  pulls each vehicle toward C with its tension. A slack cable carries nothing.
- caging: the U-shaped end-effector holds C rigidly in the horizontal and slides along the
  rod, so the vehicle and the object move together there: the vehicle feels the reaction of
  the DAE's horizontal multiplier at C, which is affine in C's horizontal acceleration a,
  f_C = f0 + K a (`caging_response`; K is the object's effective mass at C). The vehicle gets
  it as a `multirotor.Load` (force -f0, added mass K) and its physics step solves
  (m + K) a = forces: the coupled system vehicle + object, implicit. Fed back as a plain force
  of the last tick's a, the loop vehicle -> a -> reaction -> vehicle would have gain K / m
  (0.4-0.8 for a 0.25 kg vehicle on large-steel) and ring; the world takes the vehicle's own
  acceleration for C's, unfiltered (`acceleration_filter`).

A cable (or the U-shaped end-effector) is *hooked* only once its vehicle has come within reach
of C (cable: |a - C| <= length - hook_margin_m, slack; caging: within `caging_catch_m`), and
*released* when the
vehicle lands or disarms: vehicles take off from the ground far from C and land away from it.
Until hooked and after release the vehicle neither feels nor moves the object. `c_of` is where
the world puts C: a taut cable is a rod (bilateral) until the statics would make it push, then
it is slack until its vehicle pulls it to its length again; C is where the rods meet the
sphere about the object's contact point G through its C (the rim point at G is at rest while
it rolls), so a smooth function of the vehicles' positions between those events (the world
differentiates it for C's velocity).

`load(i, position)` is what an emulator's force hook calls (250 Hz, its own thread); `update`
and `update_caging` are called by the world's tick. They only swap immutable values, so no
lock is needed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim.px4_emulator.multirotor import Load

TAUT_TOL_M = 0.002  # a slack cable within this of its length becomes taut
EZ = np.array([0.0, 0.0, 1.0])


def signed_tensions(directions: np.ndarray, force: np.ndarray, g_hat: np.ndarray | None
                    ) -> np.ndarray:
    """Tensions T (N, signed) with sum T_k u_k = F + s g_hat for a free ground share s (least
    squares where it is not unique or not exact); a negative T means the cable would push."""
    cols = [np.asarray(directions, float).T]
    if g_hat is not None:
        cols.append(-np.asarray(g_hat, float).reshape(3, 1))
    K = np.hstack(cols)
    x = np.linalg.lstsq(K, np.asarray(force, float), rcond=None)[0]
    return x[: K.shape[1] - (1 if g_hat is not None else 0)]


def caging_response(params: np.ndarray, y: np.ndarray, c_spin: float = 0.0
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(f0, K): the horizontal force the robots apply at C in state y (the DAE's multipliers
    lam[2:4]) as the affine function f0 + K a of C's horizontal acceleration a (3-vector and
    3x3, zero vertical row and column: the U slides along the rod). K is the object's
    effective mass at C (symmetric, positive semi-definite). The DAE is linear in a for a
    given state, so three solves give the map exactly."""
    from dynamics import dae

    p = np.asarray(params, float)
    y = np.asarray(y, float)
    ref = np.zeros(6)
    f = []
    for a in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0)):
        ref[4], ref[5] = a
        _, lam = dae.accelerations(y, p, ref, np.zeros(3), c_spin, 0.0)
        f.append(np.array([lam[2], lam[3], 0.0]))
    K = np.zeros((3, 3))
    K[:, 0], K[:, 1] = f[1] - f[0], f[2] - f[0]
    return f[0], K


class AccelerationFilter:
    """The vehicles' accelerations for the world's C reference, low-passed per vehicle.

    The world's DAE needs C's acceleration with its position and velocity: it is what rocks
    the object (without it C's velocity steps at every world tick). A cable vehicle's tension
    is explicit (the last tick's, low-passed 30 ms), so its raw acceleration would close a loop
    acceleration -> the object's reaction -> acceleration; `tau_s` (30 ms, the tension's own
    filter) damps it. A caging vehicle's load is implicit in its own step (`Load`): its
    acceleration is already the coupled system's and passes unfiltered (tau 0)."""

    def __init__(self, n: int, tau_s: float | Sequence[float] = 0.03) -> None:
        taus = [float(tau_s)] * n if np.isscalar(tau_s) else [float(t) for t in tau_s]
        if len(taus) != n or not all(t >= 0 for t in taus):
            raise ValueError(f"tau_s must be >= 0 s for each of the {n} vehicles, got {tau_s}")
        self.tau_s = taus  # 0: that vehicle's acceleration passes unfiltered
        self.value = [np.zeros(3) for _ in range(n)]

    def update(self, accelerations: Sequence[np.ndarray], dt: float) -> list[np.ndarray]:
        """Feed the vehicles' accelerations (world, m/s^2) of one tick of dt; a non-finite one
        leaves its vehicle's filter as it was. Returns copies of the filtered values."""
        for i, a in enumerate(accelerations):
            a = np.asarray(a, float)
            if a.shape == (3,) and np.all(np.isfinite(a)):
                tau = self.tau_s[i]
                k = min(1.0, dt / tau) if tau > 0 else 1.0
                self.value[i] = self.value[i] + k * (a - self.value[i])
        return [v.copy() for v in self.value]


@dataclass(frozen=True)
class Attachment:
    """How vehicle i holds C: `cable` of `length` m, or `caging` (C = vehicle + offset);
    `offset` is the world-frame offset from the vehicle to its attachment point."""

    kind: str
    offset: np.ndarray
    length: float = 0.0


class ObjectLoad:
    """Per-vehicle load of the object, for vehicles listed in team order."""

    def __init__(self, attachments: Sequence[Attachment], caging_catch_m: float = 0.03,
                 tau_s: float = 0.03, push_n: float = 0.2, hook_margin_m: float = 0.05
                 ) -> None:
        for a in attachments:
            if a.kind not in ("cable", "caging"):
                raise ValueError(f"attachment kind must be cable or caging, got {a.kind!r}")
            if a.kind == "cable" and not a.length > 0:
                raise ValueError(f"cable length must be > 0, got {a.length}")
        self.att = list(attachments)
        self.catch_m = caging_catch_m
        n = len(self.att)
        self.tau_s = tau_s
        self.hook_margin_m = hook_margin_m
        self.push_n = push_n
        self.hooked = [False] * n
        self.taut = [False] * n
        self.paid_out = [False] * n
        self.released = [False] * n
        self._c = np.full(3, math.nan)
        self._tension = np.zeros(n)  # cable tensions (N); caging: unused
        # the caging vehicles' share of the object's load: Load(-f0, K) / n (update_caging)
        self._caging = Load(np.zeros(3), np.zeros((3, 3)))

    def attachment_point(self, i: int, vehicle_position: np.ndarray) -> np.ndarray:
        return np.asarray(vehicle_position, float) + self.att[i].offset

    def engaged(self, i: int) -> bool:
        return self.hooked[i] and not self.released[i]

    def acceleration_filter(self, tau_s: float = 0.03) -> AccelerationFilter:
        """The filter of the vehicles' accelerations for C's reference: `tau_s` for a cable
        vehicle (its tension is explicit), none for a caging one (its load is implicit in its
        own step, so its acceleration is already the coupled system's)."""
        return AccelerationFilter(len(self.att), [0.0 if a.kind == "caging" else tau_s
                                                  for a in self.att])

    def update_hooks(self, c: np.ndarray, vehicle_positions: Sequence[np.ndarray],
                     can_hook: Sequence[bool], flying: Sequence[bool]) -> None:
        """Hook each vehicle that may hook (flying the formation) and came within reach of C;
        release each hooked one that stopped flying (landing, landed or disarmed)."""
        c = np.asarray(c, float)
        for i, p in enumerate(vehicle_positions):
            d = float(np.linalg.norm(self.attachment_point(i, p) - c))
            a = self.att[i]
            if not self.hooked[i] and can_hook[i]:
                # a cable is hooked slack (a margin inside its length), never straight taut
                reach = a.length - self.hook_margin_m if a.kind == "cable" else self.catch_m
                if d <= reach:
                    self.hooked[i] = True
            elif self.hooked[i] and not flying[i]:
                self.released[i] = True

    def c_of(self, points: Sequence[np.ndarray], hint: np.ndarray,
             contact: np.ndarray | None = None) -> np.ndarray:
        """Where C is for the vehicles' attachment points: a taut cable is a rod of its length
        and the object turns about its contact point G (`contact`; `hint` is the object's C),
        so C is where the taut rods meet the sphere about G through the hint, the point nearer
        to the hint (planner.cables.locate_c_taut); a caging vehicle holds C at its point; with
        neither C stays where it was at the last `update` (held). Smooth in the points (no
        slack test inside: the taut/slack state changes only in `update`), so the world can
        differentiate it along the vehicles' motion."""
        from planner.cables import locate_c_taut

        h = np.asarray(hint, float)
        cage = [np.asarray(points[i], float) for i, a in enumerate(self.att)
                if a.kind == "caging" and self.engaged(i)]
        if cage:
            return np.mean(cage, axis=0)
        taut = [i for i in range(len(self.att)) if self.taut[i] and self.engaged(i)][:2]
        if not taut:
            return self._c.copy() if np.all(np.isfinite(self._c)) else h.copy()
        P = np.array([points[i] for i in taut], float)
        L = np.array([self.att[i].length for i in taut])
        return locate_c_taut(P, L, h, contact=contact)[0]

    def stretch(self, points: Sequence[np.ndarray], c: np.ndarray) -> float:
        """How far C is beyond the held cables' lengths from their attachment points (m;
        planner.cables.stretch; -inf with none held). A cable is held while it is hooked and
        not released, and not paid out (a paid-out cable is longer than its length)."""
        from planner.cables import stretch

        held = [i for i, a in enumerate(self.att)
                if a.kind == "cable" and self.engaged(i) and not self.paid_out[i]]
        return stretch(np.array([points[i] for i in held], float).reshape(-1, 3),
                       np.array([self.att[i].length for i in held]), c)

    def update(self, c: np.ndarray, force_at_c: np.ndarray, g_hat: np.ndarray | None,
               vehicle_positions: Sequence[np.ndarray], dt: float = 0.005) -> np.ndarray:
        """New C and force the robots apply at C (world, N). A slack cable becomes taut when
        its attachment point reaches its length from C; a taut one goes slack when holding C
        would need it to push (the statics give it a negative tension) or when its vehicle
        pays it out (`slacken`). The taut cables share
        F up to the ground share (solve_tensions on the actual directions); the tensions the
        vehicles feel are low-passed with `tau_s`. Returns the tensions (N). (Caging
        vehicles: `update_caging`.)"""
        c = np.asarray(c, float)
        F = np.asarray(force_at_c, float)
        n = len(self.att)
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(F))):
            return self._tension
        dirs = {}
        for i, p in enumerate(vehicle_positions):
            if not self.engaged(i) or self.att[i].kind != "cable":
                self.taut[i] = False
                continue
            r = self.attachment_point(i, p) - c
            d = float(np.linalg.norm(r))
            if d > 1e-6:
                dirs[i] = r / d
            if self.paid_out[i] and d < self.att[i].length - self.hook_margin_m:
                self.paid_out[i] = False  # really slack now: it may tighten again later
            if not self.taut[i] and not self.paid_out[i] and (
                    d >= self.att[i].length - TAUT_TOL_M):
                self.taut[i] = True
        taut = [i for i in range(n) if self.taut[i] and i in dirs]
        tension = np.zeros(n)
        if taut:
            U = np.array([dirs[i] for i in taut])
            raw = signed_tensions(U, F, g_hat)  # < 0: the cable would have to push
            for k, i in enumerate(taut):
                if raw[k] < -self.push_n:
                    self.taut[i] = False  # a cable cannot push: it goes slack
                else:
                    tension[i] = max(float(raw[k]), 0.0)
        k = min(1.0, dt / self.tau_s)
        self._tension = self._tension + k * (tension - self._tension)
        self._c = c.copy()
        return self._tension.copy()

    def update_caging(self, params: np.ndarray, y: np.ndarray, c_spin: float = 0.0) -> None:
        """The caging vehicles' load from the object's state y (the world's, now): the
        reaction of `caging_response`, shared by the engaged caging vehicles. A non-finite
        state keeps the last load."""
        n = sum(1 for i, a in enumerate(self.att) if a.kind == "caging" and self.engaged(i))
        if n == 0:
            self._caging = Load(np.zeros(3), np.zeros((3, 3)))
            return
        f0, K = caging_response(params, y, c_spin)
        if np.all(np.isfinite(f0)) and np.all(np.isfinite(K)):
            self._caging = Load(-f0 / n, K / n)

    def slacken(self, i: int) -> None:
        """Vehicle i pays its cable out (it flies toward C): slack, and it tightens again only
        after having come `hook_margin_m` inside its length."""
        self.taut[i] = False
        self.paid_out[i] = True

    def load(self, i: int, vehicle_position: np.ndarray) -> Load:
        """The object's load on vehicle i at its current position: a caging vehicle's is the
        reaction at C with the object's effective mass (update_caging), a cable's its
        tension (`force`, no added mass)."""
        if self.att[i].kind == "caging":
            if not self.engaged(i):
                return Load(np.zeros(3), np.zeros((3, 3)))
            return self._caging
        return Load(self.force(i, vehicle_position), np.zeros((3, 3)))

    def force(self, i: int, vehicle_position: np.ndarray) -> np.ndarray:
        """The object's force on vehicle i (world, N) at its current position: toward C along
        its cable while taut; a caging vehicle's at zero acceleration (its `load` is
        affine in its acceleration); or zero."""
        if not self.engaged(i) or not np.all(np.isfinite(self._c)):
            return np.zeros(3)
        a = self.att[i]
        if a.kind == "caging":
            return self._caging.force.copy()
        r = self._c - self.attachment_point(i, vehicle_position)
        d = float(np.linalg.norm(r))
        if not self.taut[i] or d < 1e-6:
            return np.zeros(3)
        return float(self._tension[i]) * r / d

    def hook(self, i: int):
        """The emulator force hook of vehicle i: `hook(t, position, velocity) -> Load`."""
        def fn(t: float, position: np.ndarray, velocity: np.ndarray) -> Load:
            del t, velocity
            return self.load(i, position)

        return fn

