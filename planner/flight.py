"""The flight phases of a team of flying robots around the gait (dual-quad-cable,
single-quad-caging): the formation with slack cables, pre-tension, the gait with taut cables,
slackening and landing.

    FORMATION -> PRETENSION -> TAUT (the gait runs) -> SLACKEN -> LAND -> DONE

Take-off and the flight to the slack formation are the robot backend's prepare(); the landing
itself is its finish() (the robot service calls it on a setpoint of phase LAND). Here, pure and
with time as an argument:
- the slack formation: each cable robot on the ray from C through its taut formation target,
  `slack_m` closer to C than its cable is long (the cable hangs slack);
- PRETENSION / SLACKEN: the slack is taken up / given back with a minimum-jerk ramp;
- never a jump: whenever a robot's target starts being followed (the first target, after a
  restart of the planner), the difference between where the vehicle is and the target is
  blended out with a minimum-jerk ramp over `catch_s`;
- after the gait has walked and is back to IDLE (STOP, RAISE done), or after it aborted and
  held for `abort_hold_s`, the cables are slackened and the vehicles land.
Caging robots (no cable) follow their target in every phase; once one holds C (measured
within CAGE_M of it) the load of the object it holds is fed forward in every phase
(`caging_loads`), as the cables' is while they are tensioned.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from dynamics.object import ObjectModel
from planner.allocation import allocate, static_force, team_for_setting
from planner.gait import CSample

FLIGHT_PHASES = ("FORMATION", "PRETENSION", "TAUT", "SLACKEN", "LAND", "DONE")
TIGHT_M = 0.01  # a vehicle this close to its cable's length from C holds a tight cable
TAUT_SLACK_M = 0.05  # with the cables taut (TAUT), a cable counts as tight unless this slack
CAGE_M = 0.05  # a caging robot measured this close to C (horizontally) holds it
WALKING = ("TIP_FORWARD", "SWING_UP", "WALK", "STOP", "RAISE")


@dataclass
class FlightConfig:
    """slack_m: cable slack in the formation (m); pretension_m: how far beyond its cable's
    length a taut vehicle's target lies (m), so the cable surely tightens; pretension_s /
    slacken_s: ramp durations (s);
    catch_s: blend from a vehicle's position to its target (s); abort_hold_s: hold after an
    abort before slackening (s); land_s: how long LAND setpoints are sent (s); max_speed: the
    fastest a target may move (m/s): a faster allocation (the formation turning with the
    object's precession) is followed at this speed, never jumped to; vehicle_mass_kg > 0: the
    expected cable tension (a caging robot: the load on the C it holds) is fed forward as the
    acceleration that balances it (a light vehicle's position loop alone would sag by metres
    under a load of half its weight)."""

    slack_m: float = 0.15
    pretension_m: float = 0.02
    pretension_s: float = 4.0
    slacken_s: float = 3.0
    catch_s: float = 2.0
    abort_hold_s: float = 3.0
    land_s: float = 1.0
    max_speed: float = 2.0
    vehicle_mass_kg: float = 0.0
    feedforward: str = "planned"
    # the largest acceleration fed forward (m/s^2): the feed-forward balancing a leaning
    # object's load on a 0.25 kg vehicle peaks at ~20 m/s^2, and the vehicle can make at most
    # its thrust over its mass (12.3 N / 0.25 kg = 49 m/s^2); a diverged object estimate (its
    # force at C hundreds of N) fed forward unbounded flies the vehicles off at full tilt,
    # bounded it leaves them within max_accel / (MPC_XY_P MPC_XY_VEL_P_ACC) of their targets
    max_accel: float = 30.0

    # feedforward: "planned" feeds the allocation's planned tension while the vehicle is
    # measured at its cable's length from the planned C; "measured" feeds the load of the
    # current object state on the measured cables (FlightPlan.loads) plus C's planned
    # acceleration: the object's tension grows as it leans, and only a feed-forward that
    # follows the current state cancels that negative stiffness (a caging robot: the
    # horizontal load on the C it holds, `caging_loads`, which grows as the object rights
    # itself)

    def validate(self) -> None:
        for k in ("pretension_s", "slacken_s", "catch_s", "land_s", "max_speed"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{k} must be > 0 s, got {v}")
        for k in ("slack_m", "pretension_m"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{k} must be >= 0 m, got {v}")
        if self.feedforward not in ("planned", "measured"):
            raise ValueError(f"feedforward must be 'planned' or 'measured', got "
                             f"{self.feedforward!r}")
        if not (self.max_accel > 0):  # inf: unbounded
            raise ValueError(f"max_accel must be > 0 m/s^2, got {self.max_accel}")
        if not (math.isfinite(self.abort_hold_s) and self.abort_hold_s >= 0):
            raise ValueError(f"abort_hold_s must be >= 0 s, got {self.abort_hold_s}")


def cable_loads(c: np.ndarray, force: np.ndarray, g_hat: np.ndarray | None,
                measured: Mapping[str, np.ndarray | None],
                lengths: Mapping[str, float], slack_tol: float = TIGHT_M
                ) -> dict[str, np.ndarray]:
    """The force (world, N) the object puts on each robot now: the force `force` the robots
    must apply at C (force_at_c of the current state) shared by the tight cables, those whose
    robot is measured within `slack_tol` of its cable's length from C, along their *measured*
    directions, up to the ground share along `g_hat` (tensions >= 0). A robot on a slack cable
    feels nothing. This is what the vehicle's position loop would otherwise have to discover
    as a position error: the object's tension grows as it leans (a negative stiffness)."""
    c = np.asarray(c, float)
    ids, dirs = [], []
    for rid, length in lengths.items():
        m = measured.get(rid)
        if m is None:
            continue
        r = np.asarray(m, float) - c
        d = float(np.linalg.norm(r))
        if d > 1e-6 and np.all(np.isfinite(r)) and d >= length - slack_tol:
            ids.append(rid)
            dirs.append(r / d)
    out = {rid: np.zeros(3) for rid in lengths}
    F = np.asarray(force, float)
    if not ids or not np.all(np.isfinite(F)):
        return out
    U = np.array(dirs)
    cols = [U.T]
    if g_hat is not None:
        cols.append(-np.asarray(g_hat, float).reshape(3, 1))
    x = np.linalg.lstsq(np.hstack(cols), F, rcond=None)[0]
    for k, rid in enumerate(ids):
        out[rid] = -max(float(x[k]), 0.0) * U[k]  # the cable pulls its robot toward C
    return out


def caging_loads(c: np.ndarray, force: np.ndarray, g_hat: np.ndarray | None,
                 measured: Mapping[str, np.ndarray | None], ids: Sequence[str],
                 reach_m: float = CAGE_M) -> dict[str, np.ndarray]:
    """The force (world, N) the object puts on each caging robot of `ids` now: the U-shaped
    end-effector slides along the rod, so it carries the horizontal member of `force` (the
    force the robots must apply at C, force_at_c of the current state: the part along GC
    `g_hat` goes to the ground), shared by the robots measured within `reach_m` of C
    horizontally (those that hold it); the others feel nothing."""
    c = np.asarray(c, float)
    F = np.asarray(force, float)
    out = {rid: np.zeros(3) for rid in ids}
    holding = []
    for rid in ids:
        m = measured.get(rid)
        if m is not None and np.all(np.isfinite(m)) and float(np.hypot(
                *(np.asarray(m, float)[:2] - c[:2]))) <= reach_m:
            holding.append(rid)
    if not holding or not np.all(np.isfinite(F)):
        return out
    fh = F.copy()
    if g_hat is not None and abs(float(g_hat[2])) > 1e-9:
        fh = F - (F[2] / float(g_hat[2])) * np.asarray(g_hat, float)
    fh[2] = 0.0
    for rid in holding:
        out[rid] = -fh / len(holding)
    return out


def min_jerk(x: float) -> tuple[float, float]:
    """h(x) = 10x^3 - 15x^4 + 6x^5 on [0, 1] (clamped) and dh/dx."""
    x = min(max(x, 0.0), 1.0)
    return x ** 3 * (10 - 15 * x + 6 * x * x), 30 * x * x * (1 - x) ** 2


def slack_point(c: np.ndarray, taut_target: np.ndarray, length: float, slack: float
                ) -> np.ndarray:
    """The point on the ray from C through the taut target at `length - slack` from C."""
    c = np.asarray(c, float)
    r = np.asarray(taut_target, float) - c
    n = float(np.linalg.norm(r))
    u = r / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])
    return c + (length - slack) * u


@dataclass
class _Catch:
    t0: float
    offset: np.ndarray


@dataclass
class FlightPlan:
    """Flight phases of the robots `ids`; `lengths[i]` is robot i's cable length, None for a
    caging robot."""

    ids: Sequence[str]
    lengths: Sequence[float | None]
    config: FlightConfig = field(default_factory=FlightConfig)
    phase: str = "FORMATION"
    t_phase: float = 0.0
    walked: bool = False
    t_abort: float | None = None
    _catch: dict[str, _Catch] = field(default_factory=dict)
    _last: dict[str, tuple[float, np.ndarray]] = field(default_factory=dict)
    accel_clipped: int = 0  # targets whose acceleration was bounded to config.max_accel

    def __post_init__(self) -> None:
        if len(self.ids) != len(self.lengths):
            raise ValueError(f"{len(self.ids)} ids for {len(self.lengths)} lengths")
        self.config.validate()

    # --- phase changes ------------------------------------------------------------------------
    def _set(self, phase: str, t: float) -> None:
        self.phase, self.t_phase = phase, t

    def pretension(self, t: float) -> bool:
        """Start taking up the slack (from FORMATION only); returns whether it started."""
        if self.phase != "FORMATION":
            return False
        self._set("PRETENSION", t)
        return True

    def slacken(self, t: float) -> bool:
        """Give the slack back and then land (from PRETENSION or TAUT)."""
        if self.phase not in ("PRETENSION", "TAUT"):
            return False
        self._set("SLACKEN", t)
        return True

    def land(self, t: float) -> None:
        """Land now (from any phase before LAND)."""
        if self.phase not in ("LAND", "DONE"):
            self._set("LAND", t)

    def on_gait(self, t: float, gait_phase: str) -> None:
        """Follow the gait: once it has walked and is IDLE again, or has been in ABORT for
        abort_hold_s, slacken and land."""
        self.advance(t)
        if gait_phase in WALKING:
            self.walked = True
        if gait_phase == "ABORT":
            if self.t_abort is None:
                self.t_abort = t
            if t - self.t_abort >= self.config.abort_hold_s:
                if not self.slacken(t) and self.phase == "FORMATION":
                    self.land(t)
        else:
            self.t_abort = None
            if gait_phase == "IDLE" and self.walked:
                self.slacken(t)

    def advance(self, t: float) -> None:
        el = t - self.t_phase
        c = self.config
        if self.phase == "PRETENSION" and el >= c.pretension_s:
            self._set("TAUT", t)
        elif self.phase == "SLACKEN" and el >= c.slacken_s:
            self._set("LAND", t)
        elif self.phase == "LAND" and el >= c.land_s:
            self._set("DONE", t)

    def tension_fraction(self, t: float) -> tuple[float, float]:
        """s in [0, 1] (0 slack, 1 taut) and ds/dt at t."""
        c = self.config
        el = t - self.t_phase
        if self.phase == "PRETENSION":
            h, dh = min_jerk(el / c.pretension_s)
            return h, dh / c.pretension_s
        if self.phase == "TAUT":
            return 1.0, 0.0
        if self.phase == "SLACKEN":
            h, dh = min_jerk(el / c.slacken_s)
            return 1.0 - h, -dh / c.slacken_s
        return 0.0, 0.0

    # --- targets ------------------------------------------------------------------------------
    def loads(self, c: np.ndarray, force: np.ndarray, g_hat: np.ndarray | None,
              measured: Mapping[str, np.ndarray | None]) -> dict[str, np.ndarray]:
        """cable_loads for this team's cable robots and caging_loads for its caging robots
        (for `targets(loads=...)`), from the object's estimated C and force at C now: with the
        cables taut (TAUT) a cable counts as tight unless TAUT_SLACK_M slack (the measured
        vehicle lags), else within TIGHT_M."""
        lengths = {rid: float(n) for rid, n in zip(self.ids, self.lengths, strict=True)
                   if n is not None}
        cage = [rid for rid, n in zip(self.ids, self.lengths, strict=True) if n is None]
        tol = TAUT_SLACK_M if self.phase == "TAUT" else TIGHT_M
        out = cable_loads(c, force, g_hat, measured, lengths, tol) if lengths else {}
        if cage:
            out.update(caging_loads(c, force, g_hat, measured, cage))
        return out

    def feedforward(self, c: np.ndarray, g: np.ndarray, force: np.ndarray,
                    c_acceleration: np.ndarray, measured: Mapping[str, np.ndarray | None]
                    ) -> tuple[dict[str, np.ndarray] | None, np.ndarray | None]:
        """(loads, c_acceleration) for `targets` from the object state now (C, the contact
        point G, the force at C) and C's planned acceleration: both None unless the config's
        `feedforward` is "measured" (then the planned tensions are fed instead)."""
        if self.config.feedforward != "measured":
            return None, None
        gh = np.asarray(c, float) - np.asarray(g, float)
        n = float(np.linalg.norm(gh))
        loads = self.loads(c, force, gh / n if n > 1e-9 else None, measured)
        return loads, np.asarray(c_acceleration, float)

    def targets(self, t: float, c: np.ndarray,
                taut: Mapping[str, tuple[np.ndarray, np.ndarray]],
                measured: Mapping[str, np.ndarray | None],
                tensions: Mapping[str, float] | None = None,
                c_acceleration: np.ndarray | None = None,
                loads: Mapping[str, np.ndarray] | None = None
                ) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Each robot's (position, velocity, acceleration) target at t from its taut formation
        target (the allocation's) and C, with the catch blend from where the vehicle was
        measured when its target was first followed; the acceleration is C's (the formation
        translates with C) while tensioned, plus the expected
        tension forward while the vehicle is measured at its cable's length from C (a slack
        vehicle fed forward would fly off). `loads` (cable_loads of the current object state
        and the measured vehicles), when given, replaces the planned `tensions`: the
        acceleration that balances the load the vehicle feels now (a caging robot's in every
        phase: it holds C from its arrival to its landing). DONE: no targets."""
        self.advance(t)
        if self.phase == "DONE":
            return {}
        s, ds = self.tension_fraction(t)
        c = np.asarray(c, float)
        out: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        for rid, length in zip(self.ids, self.lengths, strict=True):
            if rid not in taut:
                continue
            pos, vel = (np.asarray(v, float) for v in taut[rid])
            acc = np.zeros(3)
            if c_acceleration is not None and s > 0:
                acc = s * np.asarray(c_acceleration, float)
            if length is None and self.config.vehicle_mass_kg > 0 and loads is not None:
                # a caging robot holding C: the load it holds, in every phase
                acc = acc - np.asarray(loads.get(rid, np.zeros(3)), float) / (
                    self.config.vehicle_mass_kg)
            if length is not None:
                cf = self.config
                extra = cf.pretension_m * s - cf.slack_m * (1.0 - s)
                r = pos - c
                n = float(np.linalg.norm(r))
                u = r / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])
                pos = c + (length + extra) * u
                vel = vel + (cf.slack_m + cf.pretension_m) * ds * u
                m = measured.get(rid)
                tight = m is not None and float(np.linalg.norm(np.asarray(m, float) - c)) >= (
                    length - TIGHT_M)
                if cf.vehicle_mass_kg > 0 and loads is not None:
                    if self.phase in ("PRETENSION", "TAUT"):  # SLACKEN: paid out, no load
                        acc = acc - np.asarray(loads.get(rid, np.zeros(3)), float) / (
                            cf.vehicle_mass_kg)
                elif cf.vehicle_mass_kg > 0 and tensions is not None and tight and s > 0:
                    acc = acc + float(tensions.get(rid, 0.0)) / cf.vehicle_mass_kg * u
            ct = self._catch.get(rid)
            if ct is None:
                m = measured.get(rid)
                off = (np.asarray(m, float) - pos) if m is not None else np.zeros(3)
                if not np.all(np.isfinite(off)):
                    off = np.zeros(3)
                ct = self._catch[rid] = _Catch(t, off)
            h, dh = min_jerk((t - ct.t0) / self.config.catch_s)
            if h < 1.0:
                pos = pos + (1.0 - h) * ct.offset
                vel = vel - dh / self.config.catch_s * ct.offset
            pos, vel = self._limit(rid, t, pos, vel)
            a = float(np.linalg.norm(acc))
            if a > self.config.max_accel:  # counted: the planner's health says how often
                acc = acc * (self.config.max_accel / a)
                self.accel_clipped += 1
            out[rid] = (pos, vel, acc)
        return out

    def _limit(self, rid: str, t: float, pos: np.ndarray, vel: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """The target moved at most max_speed since the last one (a slew-rate limit)."""
        last = self._last.get(rid)
        if last is not None and t > last[0]:
            step = pos - last[1]
            d = float(np.linalg.norm(step))
            lim = self.config.max_speed * (t - last[0])
            if d > lim:
                u = step / d
                pos = last[1] + lim * u
                vel = self.config.max_speed * u
        elif last is not None:
            pos = last[1]
        self._last[rid] = (t, pos.copy())
        return pos, vel

    def status(self) -> dict:
        return {"phase": self.phase, "t_phase": self.t_phase, "walked": self.walked}


def static_thrust(obj: ObjectModel, setting: str, nutation: float, mass_kg: float,
                  max_thrust_n: float, angle_deg: float | None = None) -> list[float]:
    """Each cable vehicle's thrust (fraction of its maximum) holding the object at rest at
    `nutation` (rad): its weight plus its cable's tension from the allocation of the force at
    C, the least a walk at that nutation can ask of it (rocking adds to it). The budget
    behind a setting's vehicle and object."""
    if not (mass_kg > 0 and max_thrust_n > mass_kg * 9.81):
        raise ValueError(f"a vehicle needs mass > 0 and max_thrust_n > m g, got {mass_kg} kg, "
                         f"{max_thrust_n} N")
    opts = {} if angle_deg is None else {"angle_deg": angle_deg}
    team = team_for_setting(setting, obj, nutation, **opts)
    F, C, _ = static_force(obj, nutation)
    out = []
    targets = allocate(team, CSample(0.0, C, np.zeros(3), np.zeros(3)), F, math.pi / 2)
    for r, tg in zip(team.robots, targets, strict=True):
        if r.attachment != "cable":
            continue
        u = np.asarray(tg.position, float) - C
        f = mass_kg * 9.81 * np.array([0.0, 0.0, 1.0]) + tg.tension_n * u / np.linalg.norm(u)
        out.append(float(np.linalg.norm(f)) / max_thrust_n)
    return out
