"""The `px4` robot type: one PX4 multirotor driven through MAVSDK 4.x (native binding).

The control point C (caging) or the cable anchor sits at the vehicle position plus a fixed
world-frame `attachment_offset`; setpoints and states of this robot are those of the attachment
point, converted to the vehicle and to PX4's NED frame here (through firmware_bridge.frames only).

Flow: connect (one Mavsdk instance per vehicle, connection string from config) -> wait for the
link and the sensors -> set the parameters we rely on (vision fusion, offboard-loss action) and
read them back -> the mocap pose is forwarded as vision position estimates at 30-50 Hz ->
arm -> take off -> offboard with position + velocity (+ acceleration) feed-forward setpoints,
streamed by us at >= 30 Hz -> land -> disarm.

Safety: every setpoint passes `Limits.check` (finite, in the fence, under the speed limit) and
its deadline before it is stored, so nothing else can reach the vehicle. MAVSDK re-sends the
last setpoint at 20 Hz on its own, which hides a dead producer from PX4's failsafe; so this
backend has its own watchdog: no fresh setpoint for `hold_after_s` (0.3 s) -> hold where it is,
for `land_after_s` (3 s) -> land. Before the planner's first setpoint the vehicle holds at its
start for up to `await_planner_s` (90 s) instead: a planner still loading its kernels on a busy
machine is not a dead one (on 2 cores, beside two emulated vehicles taking off, loading its
seven cached kernels once took 36 s).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from firmware_bridge.frames import (
    ned_to_world,
    quat_ned_to_world,
    quat_to_euler,
    quat_world_to_ned,
    world_to_ned,
    yaw_ned_to_world,
    yaw_world_to_ned,
)
from firmware_bridge.robot import (
    Robot,
    RobotError,
    RobotState,
    Setpoint,
    SetpointRejected,
    register,
)
from firmware_bridge.robots.acceleration import VelocityDifferentiator

# Parameters the backend sets and verifies by default (PX4 names and types).
DEFAULT_PX4_PARAMS: dict[str, int | float] = {
    "EKF2_EV_CTRL": 11,  # fuse vision horizontal position (1), vertical position (2), yaw (8)
    "EKF2_HGT_REF": 3,  # height reference: vision
    "COM_OF_LOSS_T": 0.5,  # s without offboard setpoints before PX4's own failsafe
    "COM_OBL_RC_ACT": 4,  # offboard-loss action: land
}
INT_PARAMS = {"EKF2_EV_CTRL", "EKF2_HGT_REF", "COM_OBL_RC_ACT", "EKF2_GPS_CTRL", "NAV_DLL_ACT",
              "COM_RC_IN_MODE"}

TRACK, HOLD, LAND, IDLE = "track", "hold", "land", "idle"


def _vec(config: Mapping[str, Any], key: str, default: list[float]) -> np.ndarray:
    v = np.asarray(config.get(key, default), dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise RobotError(f"px4 config '{key}' must be three finite numbers, got {v.tolist()}")
    return v


@register("px4")
class Px4Robot(Robot):
    """One PX4 vehicle over MAVSDK.

    Config keys: connection (required, e.g. "udpin://0.0.0.0:14540"), attachment_offset,
    fence_min, fence_max, max_speed, takeoff_altitude_m, approach_speed, setpoint_rate_hz,
    vision_rate_hz, mocap_max_age_s, telemetry_rate_hz, hold_after_s, land_after_s,
    await_planner_s, hold_brake_s, yaw_deg, px4_params, connect_timeout_s, health_timeout_s.
    Feed the mocap with push_mocap() (indoors the position estimate, and so arming, depends
    on it)."""

    config_keys = frozenset({
        "connection", "attachment_offset", "takeoff_altitude_m", "approach_speed",
        "setpoint_rate_hz", "vision_rate_hz", "vision", "mocap_max_age_s", "telemetry_rate_hz",
        "hold_after_s", "land_after_s", "await_planner_s", "hold_brake_s", "yaw_deg", "px4_params",
        "health_timeout_s"})
    flies = True
    wants_mocap = True
    emulator = "px4"

    @classmethod
    def sitl_endpoint(cls, config: Mapping[str, Any], index: int, ports: Any
                      ) -> dict[str, Any]:
        """SITL: MAVSDK listens on a free loopback UDP port, where the PX4 emulator sends."""
        del config, index
        return {"connection": f"udpin://127.0.0.1:{ports('udp')}"}

    def __init__(self, robot_id: str, config: Mapping[str, Any]) -> None:
        super().__init__(robot_id, config)
        c = self.config
        self.connection = str(c.get("connection", ""))
        if not self.connection:
            raise RobotError(f"robot {robot_id}: px4 needs 'connection', e.g. "
                             "'udpin://127.0.0.1:14540'")
        self.offset = _vec(c, "attachment_offset", [0.0, 0.0, 0.0])
        self.setpoint_rate_hz = float(c.get("setpoint_rate_hz", 50.0))
        self.vision_rate_hz = float(c.get("vision_rate_hz", 40.0))
        if not 30.0 <= self.setpoint_rate_hz <= 200.0:
            raise RobotError(f"setpoint_rate_hz must be 30..200, got {self.setpoint_rate_hz}")
        if not 30.0 <= self.vision_rate_hz <= 50.0:
            raise RobotError(f"vision_rate_hz must be 30..50, got {self.vision_rate_hz}")
        self.hold_after_s = float(c.get("hold_after_s", 0.3))
        self.land_after_s = float(c.get("land_after_s", 3.0))
        self.hold_brake_s = float(c.get("hold_brake_s", 0.3))
        if not 0 < self.hold_after_s < self.land_after_s:
            raise RobotError("need 0 < hold_after_s < land_after_s")
        self.await_planner_s = float(c.get("await_planner_s", 90.0))
        if not self.land_after_s <= self.await_planner_s <= 600.0:
            raise RobotError("need land_after_s <= await_planner_s <= 600 s, got "
                             f"{self.await_planner_s}")
        self._awaiting_planner = False
        self.takeoff_altitude_m = float(c.get("takeoff_altitude_m", 1.5))
        self.approach_speed = float(c.get("approach_speed", 0.5))
        self.connect_timeout_s = float(c.get("connect_timeout_s", 10.0))
        self.health_timeout_s = float(c.get("health_timeout_s", 20.0))
        self.yaw_world = float(c["yaw_deg"]) * math.pi / 180 if "yaw_deg" in c else math.nan
        self.px4_params: dict[str, int | float] = dict(DEFAULT_PX4_PARAMS)
        self.px4_params.update(c.get("px4_params", {}))
        self.vision = bool(c.get("vision", True))
        self.mocap_max_age_s = float(c.get("mocap_max_age_s", 0.2))
        self.telemetry_rate_hz = float(c.get("telemetry_rate_hz", 50.0))
        # runtime
        self._sdk: Any = None
        self._system: Any = None
        self._plugins: dict[str, Any] = {}
        self._tasks: list[asyncio.Task[Any]] = []
        self._inflight: set[asyncio.Future[Any]] = set()
        self._finisher: asyncio.Task[None] | None = None
        self._connected = False
        self._acc = np.zeros(3)
        self._accel = VelocityDifferentiator(tau_s=0.1)
        self._tel: dict[str, Any] = {}
        self._tel_t: dict[str, float] = {}
        self._statustexts: deque[str] = deque(maxlen=20)
        self.watchdog = IDLE
        self._planner_sp: Setpoint | None = None
        self._planner_t = -math.inf
        self._vehicle_sp: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._hold_pos: np.ndarray | None = None
        self._offboard = False
        self._internal = False  # True while prepare() feeds its own approach setpoints
        self._mocap: tuple[float, np.ndarray, np.ndarray] | None = None
        self._mocap_sent_t = -math.inf
        self._ground_z = math.nan
        self.counters: dict[str, int] = {
            "setpoints_in": 0, "setpoints_rejected": 0, "setpoints_expired": 0,
            "setpoints_sent": 0, "vision_sent": 0, "watchdog_holds": 0, "watchdog_lands": 0,
            "send_errors": 0,
        }
        self.last_reject = ""

    # ---- connection ----------------------------------------------------------------------
    async def connect(self) -> None:
        """Reach the vehicle, start the telemetry pumps, set the parameters. A connect that
        fails releases what it made (a MAVSDK instance left to the garbage collector can abort
        the process wherever the collection runs)."""
        try:
            await self._connect()
        except BaseException:
            await self.close()
            raise

    async def _connect(self) -> None:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.mocap import MocapAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        self._sdk = Mavsdk(Configuration.create_with_component_type(
            ComponentType.GROUND_STATION))
        try:
            await self._sdk.add_any_connection(self.connection)
        except Exception as e:
            raise RobotError(f"robot {self.robot_id}: cannot open '{self.connection}': {e}") from e
        system = await self._sdk.first_autopilot(self.connect_timeout_s)
        if system is None:
            raise RobotError(f"robot {self.robot_id}: no PX4 autopilot on '{self.connection}' "
                             f"within {self.connect_timeout_s:.0f} s (is the vehicle or the "
                             "emulator running and sending to this port?)")
        self._system = system
        # is_connected_state() only reports changes: read the current state first
        self._connected = bool(await system.is_connected())
        self._tasks.append(asyncio.create_task(self._pump_connection(system)))
        # Plugin objects must stay referenced: a collected OffboardAsync stops its stream.
        self._plugins = {
            "action": ActionAsync(system), "telemetry": TelemetryAsync(system),
            "offboard": OffboardAsync(system), "param": ParamAsync(system),
            "mocap": MocapAsync(system),
        }
        tel = self._plugins["telemetry"]
        for name, gen in (
            ("pv", tel.subscribe_position_velocity_ned),
            ("q", tel.subscribe_attitude_quaternion),
            ("mode", tel.subscribe_flight_mode),
            ("armed", tel.subscribe_armed),
            ("landed", tel.subscribe_landed_state),
            ("in_air", tel.subscribe_in_air),
            ("battery", tel.subscribe_battery),
            ("health", tel.subscribe_health),
            ("actuators", tel.subscribe_actuator_output_status),
            ("status_text", tel.subscribe_status_text),
        ):
            self._tasks.append(asyncio.create_task(self._pump(name, gen)))
        self._tasks.append(asyncio.create_task(self._vision_loop()))
        # the state of the attachment point feeds the world / the planner: ask for 50 Hz
        for setter in (tel.set_rate_position_velocity_ned, tel.set_rate_attitude_quaternion):
            try:
                await self._io(setter(self.telemetry_rate_hz))
            except Exception as e:  # noqa: BLE001 - PX4 keeps its default rate; not fatal
                self._statustexts.append(f"telemetry rate not set: {e!r}")
        await self._wait(lambda: "health" in self._tel, self.health_timeout_s,
                         "telemetry (health)")
        h = self._tel["health"]
        if not (h.is_gyrometer_calibration_ok and h.is_accelerometer_calibration_ok):
            raise RobotError(f"robot {self.robot_id}: sensors not healthy: {h}")
        await self.configure_params()
        # with vision fusion configured, the local position appears once mocap flows
        await self._wait(lambda: "pv" in self._tel, self.health_timeout_s,
                         "a local position estimate (is the mocap pose being pushed?)")
        self._tasks.append(asyncio.create_task(self._setpoint_loop()))

    async def configure_params(self) -> dict[str, int | float]:
        """Set every parameter in `px4_params` and read it back; a mismatch is an error."""
        par = self._plugins["param"]
        got: dict[str, int | float] = {}
        for name, value in self.px4_params.items():
            is_int = name in INT_PARAMS or isinstance(value, int) and not isinstance(value, bool)
            try:
                if is_int:
                    await self._io(par.set_param_int(name, int(value)))
                    back: int | float = await self._io(par.get_param_int(name))
                else:
                    await self._io(par.set_param_float(name, float(value)))
                    back = await self._io(par.get_param_float(name))
            except Exception as e:
                raise RobotError(f"robot {self.robot_id}: setting PX4 parameter {name}={value} "
                                 f"failed: {e}") from e
            if (is_int and back != int(value)) or (
                    not is_int and not math.isclose(float(back), float(value), rel_tol=1e-6,
                                                    abs_tol=1e-6)):
                raise RobotError(f"robot {self.robot_id}: PX4 parameter {name} reads back "
                                 f"{back}, expected {value}")
            got[name] = back
        self.params_read_back = got
        return got

    def _io(self, coro: Any) -> Any:
        """Run one MAVSDK call (a blocking C call in an executor thread) so that close() can
        wait for it: a call still running when the Mavsdk instance is destroyed never returns."""
        task = asyncio.ensure_future(coro)
        self._inflight.add(task)
        task.add_done_callback(self._inflight.discard)
        return asyncio.shield(task)

    async def _pump_connection(self, system: Any) -> None:
        try:
            async for c in system.is_connected_state():
                self._connected = bool(c)
                if not c:
                    self._statustexts.append("MAVSDK: link to the vehicle lost")
        except asyncio.CancelledError:
            raise
        except Exception as e:  # noqa: BLE001 - then only the telemetry age tells the link
            self._statustexts.append(f"connection state stream ended: {e!r}")

    async def _pump(self, name: str, gen: Any) -> None:
        try:
            async for v in gen():
                self._tel[name] = v
                self._tel_t[name] = time.monotonic()
                if name == "pv":
                    self._update_acceleration(self._tel_t[name], v)
                if name == "status_text":
                    self._statustexts.append(str(v.text))
        except asyncio.CancelledError:
            raise
        except Exception as e:  # noqa: BLE001 - a dead stream shows as a stale link, not a crash
            self._statustexts.append(f"telemetry {name} ended: {e!r}")

    def _update_acceleration(self, t: float, pv: Any) -> None:
        """Acceleration from successive velocities, low-passed (tau 0.1 s)."""
        v = ned_to_world([pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s])
        self._acc = self._accel.update(t, v)

    async def _wait(self, cond: Any, timeout: float, what: str) -> None:
        t_end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > t_end:
                raise RobotError(f"robot {self.robot_id}: timed out after {timeout:.0f} s "
                                 f"waiting for {what}; last PX4 messages: "
                                 f"{list(self._statustexts)[-3:]}")
            await asyncio.sleep(0.02)

    # ---- mocap -> vision ---------------------------------------------------------------------
    def push_mocap(self, t: float, position: np.ndarray, quaternion: np.ndarray) -> None:
        """The vehicle's mocap pose (world frame, FLU body attitude (w, x, y, z)) at monotonic
        time t. Forwarded as VISION_POSITION_ESTIMATE at `vision_rate_hz`."""
        p = np.asarray(position, dtype=float)
        q = np.asarray(quaternion, dtype=float)
        if p.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(p))
                                                      and np.all(np.isfinite(q))):
            self.counters["mocap_rejected"] = self.counters.get("mocap_rejected", 0) + 1
            return
        self._mocap = (float(t), p.copy(), q.copy())

    async def _vision_loop(self) -> None:
        from mavsdk.asyncio.plugins.mocap import (
            AngleBody,
            Covariance,
            PositionBody,
            VisionPositionEstimate,
        )

        period = 1.0 / self.vision_rate_hz
        mocap = self._plugins["mocap"]
        nxt = time.monotonic()
        while True:
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))
            m = self._mocap
            now = time.monotonic()
            if m is None or m[0] <= self._mocap_sent_t or now - m[0] > self.mocap_max_age_s:
                continue
            t, p, q = m
            n, e, d = world_to_ned(p)
            roll, pitch, yaw = quat_to_euler(quat_world_to_ned(q))
            est = VisionPositionEstimate(
                int(t * 1e6), PositionBody(float(n), float(e), float(d)),
                AngleBody(roll, pitch, yaw), Covariance([math.nan]), 0)
            try:
                fast = _sync_plugin(mocap)
                if fast is not None:
                    fast.set_vision_position_estimate(est)  # only queues a message
                else:
                    await self._io(mocap.set_vision_position_estimate(est))
                self._mocap_sent_t = t
                self.counters["vision_sent"] += 1
            except Exception:  # noqa: BLE001 - counted; the link state shows the cause
                self.counters["send_errors"] += 1

    # ---- flight ------------------------------------------------------------------------------
    def _vehicle_world(self) -> tuple[np.ndarray, np.ndarray]:
        pv = self._tel["pv"]
        p = ned_to_world([pv.position.north_m, pv.position.east_m, pv.position.down_m])
        v = ned_to_world([pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s])
        return p, v

    async def _armable(self) -> None:
        await self._wait(lambda: self._tel.get("health") is not None
                         and self._tel["health"].is_armable
                         and self._tel["health"].is_local_position_ok,
                         self.health_timeout_s, "PX4 to be armable (position estimate, checks)")

    async def arm(self, attempts: int = 3) -> None:
        """Arm; a refusal for the position estimate (a vision stream that just had a gap) is
        retried once it is armable again, any other refusal is final."""
        for k in range(attempts):
            try:
                await self._io(self._plugins["action"].arm())
                return
            except Exception as e:
                why = " ".join(list(self._statustexts)[-2:])
                if k + 1 < attempts and "position" in why.lower():
                    await asyncio.sleep(1.0)
                    await self._armable()
                    continue
                raise RobotError(f"robot {self.robot_id}: PX4 refused to arm: {e}; "
                                 f"{list(self._statustexts)[-2:]}") from e

    async def takeoff(self, altitude_m: float | None = None) -> None:
        alt = self.takeoff_altitude_m if altitude_m is None else float(altitude_m)
        act = self._plugins["action"]
        if self._tel.get("in_air"):
            return  # already flying (prepare() again after a hold): nothing to take off
        p0, _ = self._vehicle_world()
        self._ground_z = float(p0[2])
        try:
            await self._io(act.set_takeoff_altitude(alt))
            await self._io(act.takeoff())
        except Exception as e:
            raise RobotError(f"robot {self.robot_id}: takeoff refused: {e}; "
                             f"{list(self._statustexts)[-2:]}") from e
        await self._wait(lambda: self._vehicle_world()[0][2] > self._ground_z + alt - 0.15
                         and abs(self._vehicle_world()[1][2]) < 0.3, 30.0,
                         f"takeoff to {alt:.2f} m")

    async def start_offboard(self) -> None:
        """Stream a hold setpoint at the current position, then switch to offboard."""
        p, _ = self._vehicle_world()
        if math.isnan(self.yaw_world):
            q = self._tel.get("q")
            self.yaw_world = yaw_ned_to_world(quat_to_euler([q.w, q.x, q.y, q.z])[2]) if q else 0
        self._vehicle_sp = (p, np.zeros(3), np.zeros(3))
        self._internal = True
        self.watchdog = TRACK
        await self._send_vehicle_sp()
        await asyncio.sleep(0.3)  # PX4 wants the stream alive before the switch
        try:
            await self._io(self._plugins["offboard"].start())
        except Exception as e:
            self.watchdog = IDLE
            raise RobotError(f"robot {self.robot_id}: PX4 refused offboard: {e}; "
                             f"{list(self._statustexts)[-2:]}") from e
        self._offboard = True

    async def goto(self, target_vehicle: np.ndarray, speed: float | None = None,
                   tol: float = 0.08, timeout: float = 60.0) -> None:
        """Fly the vehicle in a straight line at `speed` to `target_vehicle` (world) in offboard."""
        v = self.approach_speed if speed is None else speed
        p0 = self._vehicle_sp[0].copy() if self._vehicle_sp else self._vehicle_world()[0]
        tgt = np.asarray(target_vehicle, float)
        self.limits.check(Setpoint(tgt + self.offset))
        d = float(np.linalg.norm(tgt - p0))
        dur = d / v if d > 0 else 0.0
        t0 = time.monotonic()
        self._internal = True
        while True:
            s = min(1.0, (time.monotonic() - t0) / dur) if dur > 0 else 1.0
            vel = (tgt - p0) / dur if (dur > 0 and s < 1.0) else np.zeros(3)
            self._vehicle_sp = (p0 + s * (tgt - p0), vel, np.zeros(3))
            if s >= 1.0 and np.linalg.norm(self._vehicle_world()[0] - tgt) < tol:
                break
            if time.monotonic() - t0 > dur + timeout:
                raise RobotError(f"robot {self.robot_id}: did not reach {tgt.round(2).tolist()}")
            await asyncio.sleep(1.0 / self.setpoint_rate_hz)

    async def prepare(self, start: Setpoint) -> None:
        """Arm, take off, enter offboard and fly the attachment point to `start`."""
        self.limits.check(start)
        await self._armable()
        await self.arm()
        await self.takeoff()
        await self.start_offboard()
        await self.goto(np.asarray(start.position, float) - self.offset)
        self._planner_t = time.monotonic()  # the planner gets a fresh grace period
        self._awaiting_planner = True
        self._internal = False

    async def send(self, sp: Setpoint) -> None:
        """Accept one planner setpoint for the attachment point; rejected ones raise and never
        reach the vehicle."""
        self.counters["setpoints_in"] += 1
        try:
            self.limits.check(sp)
        except SetpointRejected as e:
            self.counters["setpoints_rejected"] += 1
            self.last_reject = str(e)
            raise
        now = time.monotonic()
        if sp.deadline < now:
            self.counters["setpoints_expired"] += 1
            raise SetpointRejected(f"setpoint expired {now - sp.deadline:.3f} s ago")
        if self.watchdog == LAND:
            raise RobotError(f"robot {self.robot_id}: landing after a setpoint silence; "
                             "prepare() again")
        self._planner_sp = sp
        self._planner_t = now
        self._awaiting_planner = False
        if not self._internal:
            self._vehicle_sp = (np.asarray(sp.position, float) - self.offset,
                                np.asarray(sp.velocity, float).copy(),
                                np.asarray(sp.acceleration, float).copy())
            if self.watchdog == HOLD:
                self.watchdog = TRACK

    async def _send_vehicle_sp(self) -> None:
        from mavsdk.asyncio.plugins.offboard import AccelerationNed, PositionNedYaw, VelocityNedYaw

        if self._vehicle_sp is None:
            return
        p, v, a = self._vehicle_sp
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(a))):
            self.counters["setpoints_rejected"] += 1  # belt and braces: never send a NaN
            return
        yaw = math.degrees(yaw_world_to_ned(self.yaw_world if math.isfinite(self.yaw_world)
                                            else 0.0))
        n, e, d = (float(x) for x in world_to_ned(p))
        vn, ve, vd = (float(x) for x in world_to_ned(v))
        an, ae, ad = (float(x) for x in world_to_ned(a))
        args = (PositionNedYaw(n, e, d, yaw), VelocityNedYaw(vn, ve, vd, yaw),
                AccelerationNed(an, ae, ad))
        off = self._plugins["offboard"]
        fast = _sync_plugin(off)
        if fast is not None:
            fast.set_position_velocity_acceleration_ned(*args)  # only queues a message
        else:
            await self._io(off.set_position_velocity_acceleration_ned(*args))
        self.counters["setpoints_sent"] += 1

    async def _setpoint_loop(self) -> None:
        """Streams the current vehicle setpoint at setpoint_rate_hz and runs the watchdog."""
        period = 1.0 / self.setpoint_rate_hz
        nxt = time.monotonic()
        while True:
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))
            if time.monotonic() - nxt > 1.0:
                nxt = time.monotonic()
            if self.watchdog not in (TRACK, HOLD):
                continue
            age = time.monotonic() - self._planner_t
            if self.watchdog in (TRACK, HOLD) and not self._internal and self._offboard:
                if age > (self.await_planner_s if self._awaiting_planner
                          else self.land_after_s):
                    self.counters["watchdog_lands"] += 1
                    self._statustexts.append(f"watchdog: no setpoint for {age:.1f} s, landing")
                    await self._land_now()
                    continue
                if age > self.hold_after_s and self.watchdog == TRACK:
                    self.counters["watchdog_holds"] += 1
                    self._statustexts.append(f"watchdog: no setpoint for {age:.2f} s, holding")
                    self._enter_hold()
            try:
                await self._send_vehicle_sp()
            except Exception:  # noqa: BLE001 - counted; the link state shows the cause
                self.counters["send_errors"] += 1

    def _enter_hold(self) -> None:
        p, v = self._vehicle_world()
        p = p + v * self.hold_brake_s  # where a braking vehicle comes to rest
        self._hold_pos = p
        self._vehicle_sp = (p, np.zeros(3), np.zeros(3))
        self.watchdog = HOLD

    async def hold(self) -> None:
        """Stop where it is: a stationary offboard setpoint (PX4 Hold if not in offboard)."""
        if self._offboard:
            self._internal = False
            self._enter_hold()
            self._planner_t = time.monotonic()  # restart the silence clock toward landing
        else:
            try:
                await self._io(self._plugins["action"].hold())
            except Exception as e:
                raise RobotError(f"robot {self.robot_id}: hold refused: {e}") from e

    async def _land_now(self) -> None:
        self.watchdog = LAND
        self._offboard = False
        try:
            await self._io(self._plugins["action"].land())
        except Exception as e:  # noqa: BLE001 - retried by the loop through finish()
            self._statustexts.append(f"land command failed: {e!r}")

    async def finish(self, wait: bool = False, timeout: float = 60.0) -> None:
        """Land and disarm. By default it returns once the land command is accepted (a robot
        service must not block for the descent): a background task then makes sure the vehicle
        ends disarmed (PX4 auto-disarms COM_DISARM_LAND after touchdown; we disarm if not).
        `wait=True` returns only when the vehicle is on the ground and disarmed."""
        if "armed" not in self._tel:
            return
        if self._finisher is None or self._finisher.done():
            self._finisher = asyncio.create_task(self._finish(timeout))
            self._tasks.append(self._finisher)
        if wait:
            await asyncio.shield(self._finisher)
            return
        # the land command itself (or a lost link) is reported to the caller at once
        t_end = time.monotonic() + 5.0
        while not self._finisher.done() and self.watchdog != LAND and time.monotonic() < t_end:
            await asyncio.sleep(0.02)
        if self._finisher.done() and self._finisher.exception() is not None:
            raise self._finisher.exception()
        if not self.link_ok():
            raise RobotError(f"robot {self.robot_id}: link lost: the vehicle's own offboard-loss "
                             "failsafe lands it; landing is retried when the link returns")

    async def wait_finished(self, timeout: float = 60.0) -> None:
        """Until a finish() is complete: on the ground and disarmed."""
        if self._finisher is not None:
            await asyncio.wait_for(asyncio.shield(self._finisher), timeout)

    async def _finish(self, timeout: float) -> None:
        if not self.link_ok():
            await self._wait(self.link_ok, timeout,
                             "the link to come back (the vehicle's own offboard-loss failsafe "
                             "lands it meanwhile)")
            await asyncio.sleep(0.5)  # fresh armed / in-air telemetry
        if self._tel.get("armed"):
            if self.watchdog != LAND:
                await self._land_now()
            await self._wait(lambda: not self._tel.get("in_air", True), timeout, "landing")
            t_end = time.monotonic() + 5.0
            while self._tel.get("armed") and time.monotonic() < t_end:
                await asyncio.sleep(0.2)
                if self._tel.get("armed") and time.monotonic() > t_end - 2.5:
                    with contextlib.suppress(Exception):  # PX4 did not auto-disarm: we do
                        await self._io(self._plugins["action"].disarm())
            if self._tel.get("armed"):
                raise RobotError(f"robot {self.robot_id}: still armed after landing")
        self.watchdog = IDLE
        self._offboard = False

    # ---- state -------------------------------------------------------------------------------
    def link_ok(self) -> bool:
        t = self._tel_t.get("pv")
        connected = self._connected
        return connected and t is not None and time.monotonic() - t < 1.0

    async def state(self) -> RobotState:
        if "pv" not in self._tel:
            raise RobotError(f"robot {self.robot_id}: no telemetry yet (connect first)")
        p, v = self._vehicle_world()
        q = self._tel.get("q")
        q_world = quat_ned_to_world([q.w, q.x, q.y, q.z]).tolist() if q else None
        act = self._tel.get("actuators")
        thrust = float(np.mean(act.actuator[:4])) * 100 if act and len(act.actuator) >= 4 \
            else math.nan
        bat = self._tel.get("battery")
        mode = self._tel.get("mode")
        link = self.link_ok()
        # streaming offboard setpoints while PX4 flies another mode: its own failsafe (offboard
        # loss, battery, position loss, a land switch) has taken the vehicle over
        taken_over = self._offboard and mode is not None and mode.name != "OFFBOARD"
        return RobotState(
            t=self._tel_t["pv"],
            position=p + self.offset,
            velocity=v,
            mode=mode.name if mode is not None else "",
            ok=link and self.watchdog != LAND and not taken_over,
            extras={
                "vehicle_position": p, "acceleration": self._acc.copy(),
                "attitude_q": q_world, "thrust_pct": thrust,
                "armed": bool(self._tel.get("armed", False)),
                "in_air": bool(self._tel.get("in_air", False)),
                "battery_pct": float(bat.remaining_percent) if bat else math.nan,
                "battery_v": float(bat.voltage_v) if bat else math.nan,
                "link": link, "watchdog": self.watchdog, "offboard": self._offboard,
                "counters": dict(self.counters),
                "status_text": list(self._statustexts)[-3:],
            },
        )

    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks.clear()
        if self._inflight:  # MAVSDK commands time out after ~2 s (4 sends 0.5 s apart)
            await asyncio.wait(set(self._inflight), timeout=6.0)
        if self._sdk is not None:
            self._sdk.destroy()
            self._sdk = None
        self._plugins = {}


def _sync_plugin(async_plugin: Any) -> Any:
    """The native plugin inside MAVSDK's asyncio wrapper. The streaming calls (offboard
    setpoints, vision estimates) only queue a MAVLink message, so they run on the event loop
    directly: an executor hand-off per message starves the streams on a loaded machine. The
    same plugin instance must be used (offboard.start() needs its setpoint)."""
    return getattr(async_plugin, "_plugin", None)
