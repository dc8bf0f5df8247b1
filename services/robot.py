"""The robot service: one process per robot, its backend chosen by type (`create_robot`).

It executes the planner's setpoints on `rw/1/robot/<id>/setpoint` and publishes the measured
state on `rw/1/robot/<id>/state` at `rate_hz`. Safety (docs/architecture.md): a setpoint past its
deadline is dropped (deadline miss); a NaN or out-of-fence or too-fast setpoint is rejected and
counted, it never reaches the backend; the staleness watchdog holds after `hold_after_s`
without a fresh setpoint and finishes (land / stop) after `finish_after_s`; after finishing, the
robot ignores setpoints until its service restarts.

What the service does depends on what the robot type says about itself (firmware_bridge.robot
capabilities), never on its name. A robot with hardware (a device emulator in SITL: a UR arm, a
PX4 vehicle) is connected with retries for up to `connect_timeout_s` (its controller may still
be starting) and then moved to its start position with `prepare()` (a blocking move, up to
`prepare_timeout_s`) before the first state is published: the gait starts from where the robot
really is. Backend config keys, both optional. A robot model without hardware (`sim`) starts
where the layout puts it, and where it is persists across a restart of its service.

A robot that `wants_mocap` gets its mocap pose (`rw/1/sensor/mocap/<robot_id>`) forwarded to
the backend's `push_mocap` (a PX4 vehicle: vision fusion in EKF2, on which its position
estimate and so arming depend). A robot that `flies` prepare()s by arming, taking off and
flying to the start, which for a cable robot is its slack formation point
(planner.flight.slack_point); a setpoint of phase LAND (the planner's flight plan, after
slackening) lands it: finish(). The vehicle fields of its state (thrust, attitude, armed, in
air, battery, link, watchdog) go into RobotStateMsg.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import threading
import time
from typing import Any

import numpy as np

from firmware_bridge.robot import (
    Robot,
    RobotError,
    Setpoint,
    SetpointRejected,
    create_robot,
    robot_class,
)
from services.base import ServiceBase
from services.messages import Keys, RobotStateMsg, SetpointMsg


class RobotService(ServiceBase):
    kind = "robot"

    def __init__(self, dep, svc) -> None:
        super().__init__(dep, svc)
        self.p = svc.params
        self.tick_hz = self.p.rate_hz
        self.robot_id = svc.robot_id
        self.caps = robot_class(svc.robot_type)  # what the robot type says about itself
        self.loop = asyncio.new_event_loop()
        self._loop_thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.robot: Robot | None = None
        self.last_sp_time = -1.0  # monotonic arrival of the last accepted setpoint
        self.last_sp: SetpointMsg | None = None
        self.last_sp_recv = 0.0
        self.watchdog = "idle"  # idle | tracking | hold | finished
        self.rejected = 0
        if not self.p.fence_breach_m > 0:
            raise ValueError(f"{svc.name}: fence_breach_m must be > 0 m, got "
                             f"{self.p.fence_breach_m}")

    def _call(self, coro, timeout: float = 5.0) -> Any:
        """Run a backend coroutine on the robot's loop; a timeout names the call."""
        name = getattr(coro, "__qualname__", "call")
        fut = asyncio.run_coroutine_threadsafe(coro, self.loop)
        try:
            return fut.result(timeout)
        except TimeoutError:
            fut.cancel()
            raise TimeoutError(f"{self.robot_id}: {name} did not finish within "
                               f"{timeout:g} s") from None

    def backend_config(self) -> dict[str, Any]:
        cfg = dict(self.p.backend)
        cfg.setdefault("fence_min", self.p.fence_min)
        cfg.setdefault("fence_max", self.p.fence_max)
        cfg.setdefault("max_speed", self.p.max_speed)
        cfg.setdefault("max_accel", self.p.max_accel)
        if not self.caps.emulator:  # a robot model in this process: where it is persists
            cfg.setdefault("state_file", str(self.dep.run_dir / f"robot-{self.robot_id}.json"))
            if "initial_position" not in cfg:
                from services.layout import initial_robot_positions

                cfg["initial_position"] = initial_robot_positions(self.dep)[self.robot_id]
        return cfg

    def warm_up(self) -> dict:
        """The start positions (services.layout: the allocation of C at rest), which setup
        computes: their kernels compiled or loaded before the backend connects."""
        from services.layout import initial_robot_positions

        return {"start": initial_robot_positions(self.dep)[self.robot_id]}

    def setup(self) -> None:
        self._loop_thread.start()
        cfg = self.backend_config()
        if self.caps.wants_mocap:  # mocap first: connect() may wait for a position estimate
            self.bus.subscribe(Keys.mocap(self.robot_id), self._on_mocap)
        if self.caps.emulator:  # hardware (or its emulator): reach it, move to the start
            self._connect_and_prepare(cfg)
        else:
            self.robot = create_robot(self.svc.robot_type, self.robot_id, cfg)
            self._call(self.robot.connect(), timeout=30.0)
        self.bus.subscribe(Keys.setpoint(self.robot_id), self.enqueue)

    def _connect_and_prepare(self, cfg: dict[str, Any]) -> None:
        from services.layout import initial_robot_positions

        t_end = time.monotonic() + float(cfg.get("connect_timeout_s", 90.0))
        while True:
            self.robot = create_robot(self.svc.robot_type, self.robot_id, cfg)
            try:
                self._call(self.robot.connect(), timeout=60.0)
                break
            except (RobotError, TimeoutError) as e:
                with contextlib.suppress(Exception):  # a failed attempt releases its driver
                    self._call(self.robot.close(), timeout=10.0)
                if time.monotonic() > t_end:
                    raise
                self.log.info("controller not reachable yet (%s); retrying", e)
                time.sleep(1.0)
        start = np.asarray(initial_robot_positions(self.dep)[self.robot_id], float)
        if self.caps.flies:  # a vehicle on a cable flies to its slack formation point
            start = self._slack_start(start)
        self.log.info("moving to the start %s", np.round(start, 3).tolist())
        self._call(self.robot.prepare(Setpoint(position=start)),
                   timeout=float(cfg.get("prepare_timeout_s", 120.0)))
        st = self._call(self.robot.state())
        if not st.ok:
            raise RobotError(f"{self.robot_id}: not ready after the move to the start "
                             f"(mode {st.mode})")
        self.log.info("at the start: %s", np.round(st.position, 3).tolist())

    def _slack_start(self, start: np.ndarray) -> np.ndarray:
        """A cable vehicle's start: its slack formation point (the planner pre-tensions)."""
        from planner.flight import FlightConfig, slack_point
        from services.layout import c_start, team

        spec = next(r for r in team(self.dep).robots if r.id == self.robot_id)
        if spec.attachment != "cable":
            return start
        flight = {}
        for s in self.dep.services.values():
            if s.kind == "planner":
                flight = dict(s.params.flight)
        slack = FlightConfig(**flight).slack_m
        return slack_point(c_start(self.dep), start, spec.cable_length, slack)

    def _on_mocap(self, key: str, msg) -> None:
        """The vehicle's mocap pose to the backend (a tuple store, on the zenoh thread)."""
        if self.robot is not None and hasattr(self.robot, "push_mocap"):
            self.robot.push_mocap(msg.t_meas, np.array(msg.position), np.array(msg.quat))

    def handle(self, key: str, msg: SetpointMsg) -> None:
        now = time.monotonic()
        if msg.robot_id != self.robot_id:
            self.count("wrong_robot")
            return
        if now > msg.deadline:
            self.deadline_misses += 1
            return
        if self.watchdog == "finished":
            self.count("after_finish")
            return
        if msg.phase == "LAND" and self.caps.flies:
            self.log.info("planner: land")
            try:
                self._call(self.robot.finish(), timeout=10.0)
            except (RobotError, TimeoutError) as e:
                self.log.warning("landing: %s", e)
            self.watchdog = "finished"
            self.count("landings")
            return
        sp = Setpoint(position=np.array(msg.position), velocity=np.array(msg.velocity),
                      acceleration=np.array(msg.acceleration), t_meas=msg.t_meas,
                      deadline=msg.deadline)
        try:
            self.robot.limits.check(sp)
            self._call(self.robot.send(sp))
        except SetpointRejected as e:
            self.rejected += 1
            self.count("rejected")
            if self.rejected <= 5 or self.rejected % 100 == 0:
                self.log.warning("rejected setpoint %d: %s", msg.seq, e)
            return
        except RobotError as e:
            self.count("backend_errors")
            n = self.extra_counters["backend_errors"]
            if n <= 5 or n % 100 == 0:
                self.log.warning("backend refused setpoint %d (%d so far): %s", msg.seq, n, e)
            return
        self.last_sp_time = now
        self.last_sp = msg
        self.last_sp_recv = now
        self.watchdog = "tracking"

    def tick(self, now: float) -> None:
        if self.watchdog in ("tracking", "hold"):
            silence = now - self.last_sp_time
            if self.watchdog == "tracking" and silence > self.p.hold_after_s:
                self.log.warning("no fresh setpoint for %.2f s: hold", silence)
                self._call(self.robot.hold())
                self.watchdog = "hold"
                self.count("holds")
            elif self.watchdog == "hold" and silence > self.p.finish_after_s:
                self.log.warning("no fresh setpoint for %.2f s: finish", silence)
                self._call(self.robot.finish())
                self.watchdog = "finished"
                self.count("finishes")
        st = self._call(self.robot.state())
        if not (np.all(np.isfinite(st.position)) and np.all(np.isfinite(st.velocity))):
            # a backend that lost its controller has no position: say nothing rather than NaN
            self.count("nonfinite_states")
            if self.extra_counters["nonfinite_states"] in (1, 100, 1000):
                self.log.warning("%s: no finite state from the backend (mode %s): not published",
                                 self.robot_id, st.mode)
            return
        self._fence_watch(st.position)
        sp = self.last_sp
        self.bus.put(Keys.robot_state(self.robot_id), RobotStateMsg(
            t_meas=st.t, robot_id=self.robot_id, position=[float(v) for v in st.position],
            velocity=[float(v) for v in st.velocity],
            acceleration=[float(v) for v in st.extras.get("acceleration", (0.0, 0.0, 0.0))],
            mode=st.mode, ok=st.ok,
            holding=self.watchdog in ("hold", "finished"),
            sp_seq=sp.seq if sp else -1, sp_t_meas=sp.t_meas if sp else 0.0,
            sp_t_recv=self.last_sp_recv, rejected=self.rejected, **_vehicle_fields(st.extras),
        ))

    def _fence_watch(self, position: np.ndarray) -> None:
        """A robot measured `fence_breach_m` outside its fence is finished: every setpoint was
        inside it, so what drove the robot out (a feed-forward, a wind, a fault in its
        firmware) is beyond what more setpoints can fix."""
        if self.watchdog == "finished":
            return
        out = self.robot.limits.outside(position)
        if out <= self.p.fence_breach_m:
            return
        self.log.error("%s measured at %s, %.2f m outside its geofence %s..%s: finish",
                       self.robot_id, np.round(position, 2).tolist(), out,
                       self.robot.limits.fence_min.tolist(), self.robot.limits.fence_max.tolist())
        self.count("fence_breaches")
        try:
            self._call(self.robot.finish(), timeout=10.0)
        except (RobotError, TimeoutError) as e:
            self.log.warning("finishing after the fence breach: %s", e)
        self.watchdog = "finished"

    def teardown(self) -> None:
        if self.robot is None:
            return
        try:
            if self.watchdog != "finished":
                try:
                    self._call(self.robot.hold())
                except Exception as e:  # noqa: BLE001 - a refused hold must not stop the close
                    self.log.warning("hold at shutdown: %s", e)
            self._call(self.robot.close())
        finally:
            self.loop.call_soon_threadsafe(self.loop.stop)


def _vehicle_fields(extras: dict[str, Any]) -> dict[str, Any]:
    """RobotStateMsg's vehicle fields from a backend state's extras (px4); none for others."""
    if "thrust_pct" not in extras:
        return {}

    def num(k: str) -> float:
        v = extras.get(k)
        return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else -1.0

    att = extras.get("attitude_q")
    att = [float(v) for v in att] if att is not None and len(att) == 4 and all(
        math.isfinite(v) for v in att) else []
    return {"thrust_pct": num("thrust_pct"), "attitude": att,
            "armed": bool(extras.get("armed", False)), "in_air": bool(extras.get("in_air", False)),
            "battery_pct": num("battery_pct"), "link": bool(extras.get("link", True)),
            "watchdog": str(extras.get("watchdog", ""))}
