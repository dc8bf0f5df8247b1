"""The planner service: planner.gait.Gait on the estimated object state, one setpoint stream per
robot through planner.allocation.allocate, commands as queryables.

Each object state (`rw/1/object/state`) updates the gait and, at once, the C target sampled at
the current time is allocated to the robots and published on `rw/1/robot/<id>/setpoint` with the
state's measurement time and a deadline `deadline_s` ahead. Commands: queryables
`rw/1/ctl/planner/<cmd>` (start, stop, abort, reset, heading {deg}, waypoint {x, y},
circle {radius}, status), answered with the gait's own dict; the status message (`status_hz`)
carries C's last target (`c_target`) for the scene. Safety
(docs/architecture.md): while the
object state is stale (`stale_s`) no setpoint goes out (the robots hold on their watchdogs) and
a walking gait aborts to a hold; so does it when a robot's state goes stale (that robot is not
executing).
The gait is built at the first valid state with C where it is measured, so a restarted planner
never moves C back to where the run started.

Workspace edge (`ur` robots, a fixed base): every C target allocated to such a robot is measured
against its arm's reach shell (firmware_bridge.ur_kinematics.Workspace, in the base frame of the
robot's calibrated base pose); when the distance drops below the robot's `edge_margin_m` the
walk is stopped (STOP then RAISE) before the arm would leave its workspace (`edge_action`).
A robot that is down aborts the gait the moment it says so in a moving phase (any but IDLE and
ABORT), and the gait does not start while one is (`robot_down`): a state that says not ok
(protective or emergency stop, lost link, a vehicle whose autopilot took over), and for a robot
whose backend flies (`flies`, firmware_bridge.robot), one that is disarmed or not in the
air. Before start every robot of the team must have reported.

Flying robots (`px4`): planner.flight.FlightPlan wraps their targets: the slack formation, then
on `start` the pre-tension ramp (the gait starts once the cables are taut), and after the walk
(or an abort held `abort_hold_s`) slackening and setpoints of phase LAND, on which the robot
services land their vehicles. Parameters: the planner's `flight` table (FlightConfig).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from dynamics import dae
from dynamics.state import ObjectState
from services.base import ServiceBase
from services.bus import query_args, reply_json
from services.messages import (
    GaitEventMsg,
    GaitStatusMsg,
    Keys,
    ObjectStateMsg,
    RobotStateMsg,
    SetpointMsg,
)

COMMANDS = ("start", "stop", "abort", "reset", "heading", "waypoint", "circle", "status")
QUERY = "__query__"


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    return str(v)


WALKING = ("SWING_UP", "WALK", "TIP_FORWARD")
START_TOLERANCE_M = 0.05


def start_gap(team, c: np.ndarray, robot_positions: dict[str, Any]) -> float | None:
    """How far the object state's C is from where caging robots hold it (None for a cable
    team or before every robot has reported). The gait starts holding C where the state says
    it is: made from a state this far off, its first setpoint would jump the robot."""
    from planner.allocation import c_from_robots

    if team.cable or any(r.id not in robot_positions for r in team.robots):
        return None
    held, _ = c_from_robots(team, [np.asarray(robot_positions[r.id], float)
                                   for r in team.robots])
    return float(np.linalg.norm(np.asarray(c, float) - held))


MOVING = ("TIP_FORWARD", "SWING_UP", "WALK", "STOP", "RAISE")  # the gait carries the object


def robot_down(msg: RobotStateMsg, flies: bool) -> str | None:
    """Why a robot with this state cannot carry the object (None: it can): not ok, or for a
    flying robot disarmed or landed. Only the state's fields: no robot type is named here."""
    if not msg.ok:
        return f"not ok ({msg.mode})" if msg.mode else "not ok"
    if flies and not msg.armed:
        return "disarmed"
    if flies and not msg.in_air:
        return "landed"
    return None


def edge_action(phase: str, distance_m: float, margin_m: float) -> str | None:
    """What the gait must do for a target `distance_m` inside the arm's workspace shell:
    "stop" (STOP + RAISE) while walking within `margin_m` of the edge, "abort" for a target
    outside it (distance < 0) in any moving phase, else None."""
    if not math.isfinite(distance_m) or distance_m < 0.0:
        return "abort" if phase not in ("IDLE", "ABORT") else None
    if distance_m < margin_m and phase in WALKING:
        return "stop"
    return None


class ArmReach:
    """The reach shell of one fixed-base arm in the world: distance of a point to its edge."""

    def __init__(self, backend: dict[str, Any]) -> None:
        from firmware_bridge import ur_kinematics as K
        from firmware_bridge.robots.ur import BasePose

        self.base = BasePose.from_config(backend)
        self.workspace = K.Workspace(K.get_model(str(backend.get("model", "ur10"))),
                                     margin=float(backend.get("reach_margin", 0.05)))
        self.margin_m = float(backend.get("edge_margin_m", 0.15))

    def distance(self, p_world: np.ndarray) -> float:
        from firmware_bridge.robots.ur import world_to_base

        return float(self.workspace.distance_to_edge(world_to_base(self.base, p_world)))


def formation_heading(team, fixed_base: set[str], heading: float):
    """The formation heading filter of a team (planner.allocation.FormationHeading). A cable
    formation held only by fixed-base arms (ids in `fixed_base`) keeps its start heading: its
    bases cannot follow a V that turns with the precession (the anchors would swing about C and
    out of the arms' workspace), and each anchor then moves exactly as the shaped C target
    does. Every other team follows the lean heading slowly (the default)."""
    from planner.allocation import FormationHeading

    if team.cable and all(r.id in fixed_base for r in team.robots):
        return FormationHeading(heading, max_rate=0.0)
    return FormationHeading(heading)


class PlannerService(ServiceBase):
    kind = "planner"
    tick_hz = 50.0

    def __init__(self, dep, svc) -> None:
        super().__init__(dep, svc)
        self.p = svc.params
        self.obj = dep.load_object()
        self.params = np.array(self.obj.params, float)
        self.gait = None
        self.team = None
        self.seq = 0
        self.n_events = 0
        self.n_steps = 0
        self.t_state = -math.inf
        self.last_state: ObjectState | None = None
        self.t_status = 0.0
        self.stale = False
        self.c_target: list[float] | None = None  # C's last target, in the status (the scene)

    def warm_up(self) -> dict:
        """The per-state chain on a synthetic walk through every gait phase (planner.warmup),
        with this deployment's object, gait, team and flight plan (fresh ones)."""
        from planner.warmup import warm_up
        from services.layout import q_start, team

        tm = team(self.dep)
        return warm_up(self.obj, self.dep.gait_config(), tm, q_start(self.dep),
                       flight=self._flight_plan(tm))

    def _flight_plan(self, tm):
        """planner.flight.FlightPlan of the deployment's flying robots (None without)."""
        from firmware_bridge.robot import robot_class

        flyers = {s.robot_id for s in self.dep.robots() if robot_class(s.robot_type).flies}
        if not flyers:
            return None
        from planner.flight import FlightConfig, FlightPlan

        ids = [r.id for r in tm.robots if r.id in flyers]
        lengths = [r.cable_length if r.attachment == "cable" else None
                   for r in tm.robots if r.id in flyers]
        return FlightPlan(ids, lengths, FlightConfig(**dict(self.p.flight)))

    def setup(self) -> None:
        from services.layout import team

        self.team = team(self.dep)
        self.bus.subscribe(Keys.OBJECT_STATE, self.enqueue)
        from firmware_bridge.robot import robot_class

        self.robot_seen: dict[str, float] = {}
        self.robot_bad: dict[str, str] = {}  # robot id -> why it is down (robot_down)
        self.reach = {s.robot_id: ArmReach(dict(s.params.backend)) for s in self.dep.robots()
                      if robot_class(s.robot_type).fixed_base}
        self.edge_stopped = False
        self.robot_pos: dict[str, np.ndarray] = {}
        self.flyers = {s.robot_id for s in self.dep.robots() if robot_class(s.robot_type).flies}
        self.flight = self._flight_plan(self.team)
        self.start_pending = False
        for r in self.team.robots:
            self.bus.subscribe(Keys.robot_state(r.id), self._on_robot)
        for cmd in COMMANDS:
            self.bus.queryable(Keys.ctl("planner", cmd),
                               lambda q, c=cmd: self.queue.put((QUERY, (c, q))))

    def _make_gait(self, state: ObjectState) -> None:
        from planner.gait import Gait

        self.gait = Gait(self.obj, self.dep.gait_config(), np.asarray(state.C, float).copy())
        self.formation = formation_heading(self.team, set(self.reach),
                                           self._start_heading(state))
        self.log.info("gait ready, C at %s", np.round(state.C, 3).tolist())

    def _start_heading(self, state: ObjectState) -> float:
        """The formation heading the gait starts from: for cable robots on arms or the ground,
        the one they hold (near upright the precession is undefined, and a V turned to it
        would swing every anchor about C at the first setpoint); else the lean heading."""
        from planner.allocation import heading_from_psi, heading_from_robots
        from planner.cables import CableError

        if self.team.cable and self.flight is None:
            try:
                return heading_from_robots(self.team, state.C, [
                    np.asarray(self.robot_pos[r.id], float) for r in self.team.robots])
            except (KeyError, CableError):
                pass
        return heading_from_psi(state.psi)

    def _on_robot(self, key: str, msg: RobotStateMsg) -> None:
        """Robot liveness and whether it is down: dict writes on the zenoh thread, nothing
        queued."""
        self.robot_seen[msg.robot_id] = time.monotonic()
        self.robot_pos[msg.robot_id] = msg.position
        why = robot_down(msg, msg.robot_id in self.flyers)
        if why is not None:
            self.robot_bad[msg.robot_id] = why
        else:
            self.robot_bad.pop(msg.robot_id, None)

    def not_ready(self) -> str | None:
        """Why the gait must not start now (a robot of the team silent or down), or None."""
        missing = [r.id for r in self.team.robots if r.id not in self.robot_seen]
        if missing:
            return f"no state yet from robot(s) {', '.join(missing)}"
        down = {r.id: self.robot_bad[r.id] for r in self.team.robots if r.id in self.robot_bad}
        if down:
            return "robot(s) down: " + ", ".join(f"{k} {v}" for k, v in down.items())
        return None

    def _abort(self, now: float, reason: str) -> None:
        if self.gait is not None and str(self.gait.phase) not in ("IDLE", "ABORT"):
            self.log.warning("abort: %s", reason)
            self.gait.command("abort", now, reason=reason)
            self.count("aborts")

    # --- messages ----------------------------------------------------------------------------
    def handle(self, key: str, msg: Any) -> None:
        if key == QUERY:
            self._command(*msg)
            return
        m: ObjectStateMsg = msg
        if not m.valid:
            self.count("invalid_states")
            return
        state = ObjectState(t=m.t_meas, q=np.array(m.q), qd=np.array(m.qd), G=np.array(m.G),
                            D=np.array(m.D), C=np.array(m.C), energy=m.energy,
                            energy_osc=m.energy_osc, energy_std=m.energy_std, valid=m.valid)
        if self.gait is None:
            # flying robots are not at C before the flight plan brings them (from where they are)
            gap = None if self.flight else start_gap(self.team, state.C, self.robot_pos)
            if gap is not None and gap > START_TOLERANCE_M:
                if not self.extra_counters.get("start_mismatch"):
                    self.log.warning("object state's C is %.3f m from where the robots hold "
                                     "it: waiting for the estimate to agree before the gait "
                                     "is made (check the estimator's calibration)", gap)
                self.count("start_mismatch")
                return
            self._make_gait(state)
        now = time.monotonic()
        if now - m.t_meas > self.p.max_state_age_s:
            self.deadline_misses += 1  # too old to act on
            return
        self.t_state = now
        self.last_state = state
        if self.stale:
            self.log.info("object state fresh again")
            self.stale = False
        self.gait.update(state)
        self._publish_events(m.t_meas)
        self._setpoints(state, m.t_meas, now)

    def _setpoints(self, state: ObjectState, t_meas: float, now: float) -> None:
        from planner.allocation import allocate, force_at_c

        c = self.gait.sample(now)
        self.c_target = [float(v) for v in c.position]
        y = np.concatenate([state.q, state.qd])
        ref = np.array([c.position[0], c.position[1], c.velocity[0], c.velocity[1],
                        c.acceleration[0], c.acceleration[1]])
        _, lam = dae.accelerations(y, self.params, ref, np.zeros(3), 0.0, 0.0)
        force = force_at_c(self.obj, state.q, state.qd, lam)
        heading = self.formation.update(now, state.psi, float(state.q[3]))
        targets = allocate(self.team, c, force, heading, g_point=state.G)
        self.seq += 1
        phase = str(self.gait.phase)
        for tg in targets:
            arm = self.reach.get(tg.id)
            if arm is None:
                continue
            d = arm.distance(np.asarray(tg.position, float))
            act = edge_action(phase, d, arm.margin_m)
            if act == "stop" and not self.edge_stopped:
                self.edge_stopped = True
                self.log.warning("%s: C target %.3f m from the workspace edge: stop and raise",
                                 tg.id, d)
                self.gait.command("stop", now)
                self.count("edge_stops")
            elif act == "abort":
                self._abort(now, f"{tg.id}: C target outside the workspace ({d:.3f} m)")
        phase = str(self.gait.phase)
        flown = self._flight_targets(now, c, targets, state, force)
        for tg in targets:
            pos, vel = np.asarray(tg.position, float), np.asarray(tg.velocity, float)
            sp_phase = phase
            acc = np.zeros(3)
            if self.flight is not None and tg.id in self.flight.ids:
                if tg.id not in flown:
                    continue  # DONE: landed, nothing more to fly
                pos, vel, acc = flown[tg.id]
                if self.flight.phase != "TAUT":
                    sp_phase = self.flight.phase
            if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))
                    and np.all(np.isfinite(acc))):
                self.count("nonfinite_targets")  # never put a NaN on the bus
                continue
            self.bus.put(Keys.setpoint(tg.id), SetpointMsg(
                t_meas=t_meas, robot_id=tg.id, position=pos.tolist(), velocity=vel.tolist(),
                acceleration=acc.tolist(), deadline=now + self.p.deadline_s,
                t_pub=time.monotonic(), seq=self.seq, phase=sp_phase))

    def _flight_targets(self, now: float, c, targets: list, state: ObjectState,
                        force: np.ndarray) -> dict:
        """The flying robots' targets through the flight plan (empty without flying robots);
        starts the gait once a pending start's pre-tension is done. With the flight's
        `feedforward = "measured"` each vehicle's acceleration feed-forward balances the load
        of the object's current state on its measured cable (FlightPlan.loads), plus C's
        planned acceleration."""
        if self.flight is None:
            return {}
        fl = self.flight
        fl.on_gait(now, str(self.gait.phase))
        loads, c_acc = fl.feedforward(state.C, state.G, force, c.acceleration, self.robot_pos)
        clipped = fl.accel_clipped
        out = fl.targets(now, c.position, {tg.id: (tg.position, tg.velocity) for tg in targets},
                         self.robot_pos, {tg.id: tg.tension_n for tg in targets},
                         c_acceleration=c_acc, loads=loads)
        if fl.accel_clipped > clipped:
            self.count("ff_accel_clipped", fl.accel_clipped - clipped)
            if clipped == 0:
                self.log.warning("a vehicle's acceleration feed-forward exceeded %.0f m/s^2 "
                                 "(the object estimate's force at C: %s N); bounded",
                                 fl.config.max_accel, np.round(force, 1).tolist())
        if self.start_pending and fl.phase == "TAUT":
            self.start_pending = False
            why = self.not_ready()
            if why is not None:  # the team cannot carry the object: give the slack back, land
                self.log.warning("cables taut, but the gait does not start: %s; slackening",
                                 why)
                self.count("start_refused")
                fl.slacken(now)
            else:
                ans = self.gait.command("start", now)
                self.log.info("cables taut: gait start -> %s", ans)
        return out

    def _publish_events(self, t: float) -> None:
        """New detector events (kind end/middle) and new step records (kind step: what the
        gait did at an end of step, with C there; the report counts these as in simulate)."""
        records = getattr(self.gait, "steps", [])
        while self.n_steps < len(records):
            r = records[self.n_steps]
            self.n_steps += 1
            data = _jsonable(dataclasses.asdict(r) if dataclasses.is_dataclass(r) else dict(r))
            self.bus.put(Keys.GAIT_EVENT, GaitEventMsg(
                t_meas=float(data.get("t", t)), kind="step", step=int(data.get("step", 0)),
                phase=str(data.get("phase", "")), data=data))
        events = self.gait.events
        while self.n_events < len(events):
            e = events[self.n_events]
            self.n_events += 1
            data = _jsonable({k: v for k, v in e.items() if k not in ("t", "kind")})
            self.bus.put(Keys.GAIT_EVENT, GaitEventMsg(
                t_meas=float(e.get("t", t)), kind=str(e.get("kind", "")),
                step=int(e.get("step", 0) or 0), phase=str(self.gait.phase), data=data))

    def _command(self, cmd: str, query) -> None:
        now = time.monotonic()
        try:
            args = query_args(query)
            why = self.not_ready() if cmd == "start" else None
            if self.gait is None:
                answer = {"ok": False, "error": "no object state yet: is the estimator up?"}
            elif why is not None:
                answer = {"ok": False, "error": why}
            elif self.flight is not None and cmd == "start" and self.flight.phase != "TAUT":
                answer = self._flight_start(now)
            else:
                answer = _jsonable(self.gait.command(cmd, now, **args))
                if self.flight is not None:
                    answer["flight"] = self.flight.status()
            if cmd == "status" and self.gait is not None:  # how fresh the state acted on is
                age = now - self.t_state
                answer["state_age_s"] = age if math.isfinite(age) else None
        except (ValueError, TypeError) as e:
            answer = {"ok": False, "error": str(e)}
        (self.log.debug if cmd == "status" else self.log.info)("command %s -> %s", cmd, answer)
        try:
            reply_json(query, answer)
        except Exception as e:  # noqa: BLE001 - the caller may have gone
            self.log.warning("could not answer %s: %s", cmd, e)

    def _flight_start(self, now: float) -> dict:
        """start with flying robots: pre-tension the cables first, the gait starts when taut."""
        fl = self.flight
        missing = [r for r in fl.ids if r not in self.robot_pos]
        if missing:
            return {"ok": False, "error": f"no state yet from the vehicle(s) {missing}"}
        if not fl.pretension(now):
            return {"ok": False, "error": f"the vehicles are in flight phase {fl.phase}",
                    "flight": fl.status()}
        self.start_pending = True
        self.log.info("start: pre-tensioning the cables (%.1f s)", fl.config.pretension_s)
        return {"ok": True, "phase": str(self.gait.phase), "flight": fl.status()}

    # --- periodic ----------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        if self.gait is None:
            return
        silence = now - self.t_state
        if silence > self.p.stale_s and not self.stale:
            self.stale = True
            self.count("stale")
            self.log.warning("object state stale (%.2f s): no setpoints", silence)
            self._abort(now, f"object state stale ({silence:.2f} s)")
        for r in self.team.robots:
            seen = self.robot_seen.get(r.id)
            if seen is not None and now - seen > self.p.stale_s:
                self._abort(now, f"robot {r.id} state stale ({now - seen:.2f} s)")
            why = self.robot_bad.get(r.id)
            if why is not None and str(self.gait.phase) in MOVING:
                self._abort(now, f"robot {r.id} {why}")
        if now - self.t_status >= 1.0 / self.p.status_hz:
            self.t_status = now
            st = self.gait.status()
            st["c_target"] = self.c_target
            if self.flight is not None:
                st["flight"] = self.flight.status()
            self.bus.put(Keys.GAIT_STATUS, GaitStatusMsg(
                t_meas=now, phase=str(self.gait.phase), steps=int(st.get("steps", 0) or 0),
                data=_jsonable(st)))
