"""The object's load on emulated vehicles: cable tension or caging force, for a SITL world.

The world (sim.world.World) prescribes C from the robots' attachment points and gives the force
F the robots must apply at C (planner.allocation.force_at_c of the DAE's multipliers). This
module turns F into one force per vehicle, along the vehicles' *actual* geometry:

- cable: the taut cables (attachment point at its cable's length from C) share F up to the
  ground share along GC (planner.cables.solve_tensions on the actual directions); the object
  pulls each vehicle toward C with its tension. A slack cable carries nothing.
- caging: the U-shaped end-effector slides along the rod, so it pushes the object with F's
  member without a part along GC (planner.allocation); the vehicle feels the reaction.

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

`force(i, position)` is what an emulator's force hook calls (250 Hz, its own thread); `update`
is called by the world's tick. Both only swap immutable tuples, so no lock is needed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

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


class AccelerationFilter:
    """Low-passed accelerations of the vehicles, for the world's C reference.

    The world's DAE needs C's acceleration with its position and velocity: without it C's
    velocity steps at every world tick and the DAE's velocity projection (least-norm, not the
    object's inertia) absorbs the steps, so a tilt of C turns the object about the vertical
    instead of rocking it, and the swing-up stalls at ~1 deg. A vehicle's raw acceleration
    closes an explicit loop (acceleration -> the object's reaction -> the vehicle's acceleration)
    with the object's effective mass at C, several times a light vehicle's; low-passed with
    `tau_s` (30 ms, about the load's own filter) the loop is damped."""

    def __init__(self, n: int, tau_s: float = 0.03) -> None:
        if not tau_s > 0:
            raise ValueError(f"tau_s must be > 0, got {tau_s}")
        self.tau_s = tau_s
        self.value = [np.zeros(3) for _ in range(n)]

    def update(self, accelerations: Sequence[np.ndarray], dt: float) -> list[np.ndarray]:
        """Feed the vehicles' accelerations (world, m/s^2) of one tick of dt; a non-finite one
        leaves its vehicle's filter as it was. Returns copies of the filtered values."""
        k = min(1.0, dt / self.tau_s)
        for i, a in enumerate(accelerations):
            a = np.asarray(a, float)
            if a.shape == (3,) and np.all(np.isfinite(a)):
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
                 tau_s: float = 0.03, push_n: float = 0.2, hook_margin_m: float = 0.05,
                 caging_tau_s: float = 0.3) -> None:
        for a in attachments:
            if a.kind not in ("cable", "caging"):
                raise ValueError(f"attachment kind must be cable or caging, got {a.kind!r}")
            if a.kind == "cable" and not a.length > 0:
                raise ValueError(f"cable length must be > 0, got {a.length}")
        self.att = list(attachments)
        self.catch_m = caging_catch_m
        n = len(self.att)
        self.tau_s = tau_s
        self.caging_tau_s = caging_tau_s
        self.hook_margin_m = hook_margin_m
        self.push_n = push_n
        self.hooked = [False] * n
        self.taut = [False] * n
        self.paid_out = [False] * n
        self.released = [False] * n
        self._c = np.full(3, math.nan)
        self._tension = np.zeros(n)  # cable tensions (N); caging: unused
        self._caging_force = np.zeros(3)

    def attachment_point(self, i: int, vehicle_position: np.ndarray) -> np.ndarray:
        return np.asarray(vehicle_position, float) + self.att[i].offset

    def engaged(self, i: int) -> bool:
        return self.hooked[i] and not self.released[i]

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
        vehicles feel are low-passed with `tau_s`. Returns the tensions (N)."""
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
        caging = any(self.engaged(i) and a.kind == "caging" for i, a in enumerate(self.att))
        fh = F  # caging: the end-effector slides along the rod, so it pushes horizontally
        if g_hat is not None and abs(float(g_hat[2])) > 1e-9:  # (planner.allocation's member)
            fh = F - (F[2] / float(g_hat[2])) * np.asarray(g_hat, float)
        k = min(1.0, dt / self.tau_s)
        self._tension = self._tension + k * (tension - self._tension)
        # the caging reaction, low-passed slower: C rigidly on one light vehicle closes an
        # explicit added-mass loop (vehicle -> C acceleration -> reaction -> vehicle)
        kc = min(1.0, dt / self.caging_tau_s)
        self._caging_force = self._caging_force + kc * ((-fh if caging else 0.0)
                                                       - self._caging_force)
        self._c = c.copy()
        return self._tension.copy()

    def slacken(self, i: int) -> None:
        """Vehicle i pays its cable out (it flies toward C): slack, and it tightens again only
        after having come `hook_margin_m` inside its length."""
        self.taut[i] = False
        self.paid_out[i] = True

    def force(self, i: int, vehicle_position: np.ndarray) -> np.ndarray:
        """The object's force on vehicle i (world, N) at its current position: toward C along
        its cable while taut, the reaction of the caging force, or zero."""
        if not self.engaged(i) or not np.all(np.isfinite(self._c)):
            return np.zeros(3)
        a = self.att[i]
        if a.kind == "caging":
            return self._caging_force.copy()
        r = self._c - self.attachment_point(i, vehicle_position)
        d = float(np.linalg.norm(r))
        if not self.taut[i] or d < 1e-6:
            return np.zeros(3)
        return float(self._tension[i]) * r / d

    def hook(self, i: int):
        """The emulator force hook of vehicle i: `hook(t, position, velocity) -> force`."""
        def fn(t: float, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
            del t, velocity
            return self.force(i, position)

        return fn

