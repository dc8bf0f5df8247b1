"""A MAVLink endpoint that behaves like PX4 for what rockwalk uses, over UDP on 127.0.0.1.

Like PX4 SITL it sends from its own UDP port to the client's port (14540 for MAVSDK); the client
answers to the address the packets came from. Behind the endpoint: PX4's commander logic
(modes, arming checks, COMMAND_ACK results as PX4 gives them, the offboard entry rule and the
offboard-loss failsafe: COM_OF_LOSS_T -> hold for COM_FAIL_ACT_T -> COM_OBL_RC_ACT), takeoff and
land with auto-disarm, the parameter protocol with the bytewise integer encoding, the telemetry
streams MAVSDK reads, vision position input (VISION_POSITION_ESTIMATE, ODOMETRY) feeding the
position-estimate validity, and a Multirotor model that an outside world can push with
`set_external_force`.

One thread runs the socket and a fixed-step physics loop (default 250 Hz) in real time.
"""

from __future__ import annotations

import bisect
import math
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge.frames import (
    ned_to_world,
    quat_ned_to_world,
    quat_to_euler,
    quat_world_to_ned,
    world_to_ned,
    yaw_ned_to_world,
    yaw_world_to_ned,
)
from sim.px4_emulator.multirotor import Load, Multirotor, MultirotorParams, PositionTarget
from sim.px4_emulator.params import INT32, ParamTable, apply_gains, wire_to_int

# PX4 custom modes: (main, sub) -> custom_mode = main << 16 | sub << 24
MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "AUTO.READY": (4, 1),
    "AUTO.TAKEOFF": (4, 2),
    "AUTO.LOITER": (4, 3),
    "AUTO.MISSION": (4, 4),
    "AUTO.RTL": (4, 5),
    "AUTO.LAND": (4, 6),
    "OFFBOARD": (6, 0),
}
MODE_BY_NUMBERS = {v: k for k, v in MODES.items()}

# MAV_SYS_STATUS_SENSOR bits
S_GYRO, S_ACCEL, S_MAG, S_BARO = 0x1, 0x2, 0x4, 0x8
S_GPS, S_VISION = 0x20, 0x80
S_MOTORS, S_AHRS, S_BATTERY, S_PREARM = 0x8000, 0x200000, 0x2000000, 0x10000000

# default stream rates (Hz) by message id
DEFAULT_RATES: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 30.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 30.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET: 30.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
}

EARTH_R = 6378137.0
FORCE_MAGIC = 21196
STALL_S = 0.1  # a gap in the emulator's loop longer than this is the host not scheduling it


@dataclass
class Setpoint:
    """The last offboard setpoint, in the world frame (NaN = not given)."""

    t: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw: float


class _UdpWriter:
    """File-like object for pymavlink: each write is one datagram to the client."""

    def __init__(self, sock: socket.socket, addr: tuple[str, int]) -> None:
        self.sock, self.addr = sock, addr
        self.up = True

    def write(self, buf: bytes) -> None:
        if not self.up:
            return  # radio link cut: nothing leaves the vehicle
        try:
            self.sock.sendto(buf, self.addr)
        except OSError:
            pass  # nobody listening yet: like PX4, keep going


class Px4Emulator:
    """One emulated PX4 vehicle. `start()` runs it in a thread; `stop()` ends it."""

    def __init__(
        self,
        client_port: int = 14540,
        sysid: int = 1,
        *,
        host: str = "127.0.0.1",
        bind_port: int = 0,
        params: MultirotorParams | None = None,
        position: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
        yaw: float = 0.0,
        gps: bool = True,
        home: tuple[float, float, float] = (47.397742, 8.545594, 488.0),
        px4_params: dict[str, float | int] | None = None,
        physics_hz: float = 250.0,
        log: Callable[[str], None] | None = None,
    ) -> None:
        if host not in ("127.0.0.1", "localhost"):
            raise ValueError("the PX4 emulator only talks to 127.0.0.1")
        if not 1 <= sysid <= 254:
            raise ValueError(f"sysid must be 1..254, got {sysid}")
        self.sysid = sysid
        self.client = ("127.0.0.1", int(client_port))
        self.gps = gps
        self.home_geo = home
        self.params = ParamTable(px4_params)
        self.params.set("MPC_THR_HOVER", (params or MultirotorParams()).hover_thrust)
        self.model = Multirotor(params, position=np.asarray(position, float), yaw=yaw)
        self.dt = 1.0 / physics_hz
        self._log = log or (lambda s: None)
        self._lock = threading.RLock()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", bind_port))
        self._sock.setblocking(False)
        self.local_port = self._sock.getsockname()[1]
        self._writer = _UdpWriter(self._sock, self.client)
        self.mav = mavlink.MAVLink(self._writer, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self._thread: threading.Thread | None = None
        self._running = False
        self.t0 = time.monotonic()
        # commander state
        self.mode = "AUTO.LOITER"
        self.armed = False
        self.failsafe: str = ""
        self._failsafe_since = math.nan
        self._hold_target = self.model.position.copy()
        self._takeoff_alt = math.nan
        self._takeoff_ramp = math.nan
        self._land_xy = self.model.position[:2].copy()
        self._landed_since: float | None = self.t0
        self._armed_at = math.nan
        self._took_off = False
        self._prearm_failure: str | None = None
        self.setpoint: Setpoint | None = None
        self._sp_times: deque[float] = deque(maxlen=50)
        self._vision_times: deque[float] = deque(maxlen=100)
        self._vision_last: tuple[float, np.ndarray, float] | None = None
        # time this emulator's own loop was not scheduled (the SITL machine starved): its
        # estimator's timeouts skip it, as lockstep SITL stops PX4's clock with the world's
        self.stalled_s = 0.0
        self._stalled_at_vision = 0.0
        self._last_clock = self.t0
        self.home_local = self.model.position.copy()
        self._rates = dict(DEFAULT_RATES)
        self._next_send: dict[int, float] = {}
        self._time_boot_offset = 0.0
        self.counters: dict[str, int] = {
            "rx_messages": 0, "commands": 0, "setpoints": 0, "setpoints_rejected": 0,
            "vision": 0, "params_set": 0, "failsafes": 0, "unsupported_commands": 0,
        }
        self.vision_error_max_m = 0.0
        self.vision_yaw_error_max = 0.0
        self.vision_latency_max_s = 0.0
        self._t_state = self.t0
        self._truth_hist: deque[tuple[float, np.ndarray, float]] = deque(maxlen=500)
        self._truth_t: deque[float] = deque(maxlen=500)
        self.statustexts: list[str] = []
        self.acks: list[tuple[int, int]] = []
        self._sender_map = self._senders()
        self._force_hook: Callable[[float, np.ndarray, np.ndarray], np.ndarray] | None = None

    # ---- public API --------------------------------------------------------------------------
    def start(self) -> Px4Emulator:
        self._running = True
        self._thread = threading.Thread(target=self._run, name=f"px4-emulator-{self.sysid}",
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._sock.close()

    def __enter__(self) -> Px4Emulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def set_external_force(self, f_world: np.ndarray | list[float]) -> None:
        """Force of the object on the vehicle (cable tension, caging contact); world frame, N."""
        f = np.asarray(f_world, dtype=float)
        if f.shape != (3,) or not np.all(np.isfinite(f)):
            raise ValueError(f"external force must be a finite 3-vector, got {f_world!r}")
        with self._lock:
            self.model.set_load(f)

    def set_force_hook(
        self, hook: Callable[[float, np.ndarray, np.ndarray], np.ndarray] | None
    ) -> None:
        """Couple a world in lockstep: `hook(t, position, velocity)` (world frame, t monotonic)
        is called before every physics step and returns the object's load on the vehicle: a
        force (N) or a `multirotor.Load` (a force and the added mass of an object the vehicle
        holds rigidly, solved with the vehicle's own mass in the step). A non-finite or
        malformed load is dropped (counted) and the previous one kept."""
        with self._lock:
            self._force_hook = hook

    def set_link(self, up: bool) -> None:
        """Cut (False) or restore (True) the radio link: while cut, nothing is sent or received,
        so the vehicle sees the offboard stream stop and its own failsafe acts."""
        with self._lock:
            self._writer.up = bool(up)

    @property
    def link_up(self) -> bool:
        return self._writer.up

    def force_land(self, reason: str = "land failsafe") -> None:
        """Land now on the commander's own decision, as PX4's failsafes do (low battery, an RC
        land switch, a geofence breach): fault injection. The vehicle leaves offboard for
        AUTO.LAND, touches down and auto-disarms."""
        with self._lock:
            if self.armed and not self._landed() and self.mode != "AUTO.LAND":
                self.failsafe = "land"
                self.counters["failsafes"] += 1
                self._statustext(2, f"Failsafe: {reason}, landing")
                self._set_mode("AUTO.LAND", reason)

    def set_prearm_failure(self, reason: str | None) -> None:
        """Make the arming checks fail with `reason` (None clears it), e.g. a sensor fault."""
        with self._lock:
            self._prearm_failure = reason

    def snapshot(self) -> dict[str, Any]:
        """The true state of the vehicle and the commander (thread-safe copy)."""
        with self._lock:
            m = self.model
            return {
                "t": self._t_state,  # the time of the last physics step (the state's time)
                "position": m.position.copy(),
                "velocity": m.velocity.copy(),
                "acceleration": m.acceleration.copy(),
                "load_n": m.f_load.copy(),  # the object's load felt in the last step
                "quaternion": m.quaternion(),
                "thrust_pct": m.thrust_pct,
                "mode": self.mode,
                "armed": self.armed,
                "landed": self._landed(),
                "failsafe": self.failsafe,
                "armable": self.prearm_reason() is None,
                "battery": m.battery_remaining,
                "vision_rate_hz": self.vision_rate(),
                "counters": dict(self.counters),
            }

    def prearm_reason(self) -> str | None:
        """Why arming would be refused now, or None."""
        if self._prearm_failure:
            return self._prearm_failure
        if not self._position_valid(time.monotonic()):
            return "No valid local position estimate"
        if self.model.battery_remaining < float(self.params["BAT_LOW_THR"]):
            return "Low battery"
        return None

    def stream_rate(self, msg_id: int) -> float:
        """The current rate (Hz) of a telemetry stream (after SET_MESSAGE_INTERVAL)."""
        with self._lock:
            return float(self._rates.get(msg_id, 0.0))

    def vision_rate(self) -> float:
        """Vision position messages per second over the last second."""
        now = time.monotonic()
        n = sum(1 for t in self._vision_times if now - t <= 1.0)
        return float(n)

    # ---- estimator validity --------------------------------------------------------------------
    def _vision_fresh(self, now: float) -> bool:
        # EKF2 keeps a position estimate ~1 s without aiding (dead reckoning), then drops it;
        # a stall of this loop (and of the world feeding the mocap) does not age it
        if self._vision_last is None:
            return False
        age = now - self._vision_last[0] - (self.stalled_s - self._stalled_at_vision)
        return age < 1.0

    def _position_valid(self, now: float) -> bool:
        ev = int(self.params["EKF2_EV_CTRL"])
        gps_ok = self.gps and int(self.params["EKF2_GPS_CTRL"]) & 1
        vis = self._vision_fresh(now)
        horiz = bool(gps_ok) or (vis and ev & 1)
        hgt = int(self.params["EKF2_HGT_REF"])
        if hgt == 3:
            vert = vis and bool(ev & 2)
        elif hgt == 1:
            vert = bool(self.gps)
        else:
            vert = True  # baro / range
        return bool(horiz and vert)

    def _landed(self) -> bool:
        return self._landed_since is not None

    # ---- main loop ---------------------------------------------------------------------------
    def _run(self) -> None:
        next_tick = self._last_clock = time.monotonic()
        while self._running:
            now = self._clock()
            timeout = max(0.0, next_tick - now)
            try:
                r, _, _ = select.select([self._sock], [], [], timeout)
            except (OSError, ValueError):
                break
            if r:
                self._receive()
            now = self._clock()
            steps = 0
            while now >= next_tick and steps < 10:
                with self._lock:
                    self._tick(next_tick)
                next_tick += self.dt
                steps += 1
            if now - next_tick > 0.5:  # fell far behind (machine busy): resynchronize
                next_tick = now
            now = self._clock()
            with self._lock:
                self._send_streams(now)

    def _clock(self) -> float:
        """The monotonic time; a gap since the last reading longer than STALL_S (this loop not
        scheduled, or kept from its lock) is added to `stalled_s`."""
        now = time.monotonic()
        if now - self._last_clock > STALL_S:
            self.stalled_s += now - self._last_clock - self.dt
        self._last_clock = now
        return now

    def _receive(self) -> None:
        while True:
            try:
                data, _addr = self._sock.recvfrom(65535)
            except (BlockingIOError, OSError):
                return
            if not self._writer.up:
                self.counters["rx_dropped_link_down"] = self.counters.get(
                    "rx_dropped_link_down", 0) + 1
                continue
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - a malformed datagram is dropped and counted
                self.counters["rx_bad"] = self.counters.get("rx_bad", 0) + 1
                continue
            for msg in msgs:
                self.counters["rx_messages"] += 1
                with self._lock:
                    try:
                        self._handle(msg)
                    except Exception as e:  # noqa: BLE001 - never let one message kill PX4
                        self.counters["rx_errors"] = self.counters.get("rx_errors", 0) + 1
                        self._log(f"error handling {msg.get_type()}: {e!r}")

    # ---- commander ---------------------------------------------------------------------------
    def _set_mode(self, mode: str, reason: str = "") -> None:
        if mode == self.mode:
            return
        m = self.model
        self.mode = mode
        if mode in ("AUTO.LOITER", "POSCTL"):
            # hold where it is, braking to a stop
            self._hold_target = m.position + m.velocity * 0.3
            if self._landed():
                self._hold_target = m.position.copy()
        elif mode == "AUTO.LAND":
            self._land_xy = m.position[:2].copy()
        elif mode == "AUTO.TAKEOFF":
            self._hold_target = m.position.copy()
            self._takeoff_ramp = math.nan
        self._log(f"mode {mode}{' (' + reason + ')' if reason else ''}")
        self._send_heartbeat()

    def _arm(self, now: float) -> None:
        self.armed = True
        self.model.armed = True
        self._armed_at = now
        self._took_off = False
        self.home_local = self.model.position.copy()
        self.model.reset_controller()
        self._send_heartbeat()
        self._send_home()

    def _disarm(self, reason: str) -> None:
        self.armed = False
        self.model.armed = False
        self.model.idle()
        self.failsafe = ""
        self._statustext(6, f"Disarmed by {reason}")
        self._send_heartbeat()

    def _stream_alive(self, now: float) -> bool:
        """PX4's proof of life for offboard: setpoints arriving at >= 2 Hz, the last one younger
        than COM_OF_LOSS_T."""
        if len(self._sp_times) < 2:
            return False
        last, prev = self._sp_times[-1], self._sp_times[-2]
        return now - last < float(self.params["COM_OF_LOSS_T"]) and last - prev <= 0.5

    def _tick(self, now: float) -> None:
        m = self.model
        dt = self.dt
        pos_ok = self._position_valid(now)
        # offboard-loss failsafe: hold for COM_FAIL_ACT_T, then COM_OBL_RC_ACT
        if self.mode == "OFFBOARD" and self.armed and not self._stream_alive(now):
            self.counters["failsafes"] += 1
            self.failsafe = "offboard_loss"
            self._failsafe_since = now
            self._statustext(2, "Failsafe activated: offboard signal lost, holding")
            self._set_mode("AUTO.LOITER", "offboard loss")
        if self.failsafe == "offboard_loss" and self.mode == "AUTO.LOITER":
            if self._stream_alive(now):
                self.failsafe = ""
                self._statustext(6, "Offboard signal regained")
                self._set_mode("OFFBOARD", "offboard regained")
            elif now - self._failsafe_since >= float(self.params["COM_FAIL_ACT_T"]):
                act = int(self.params["COM_OBL_RC_ACT"])
                self.failsafe = "offboard_loss_action"
                if act in (6, 7):
                    self._disarm("failsafe")
                elif act in (3, 4):
                    self._statustext(2, "Failsafe: landing")
                    self._set_mode("AUTO.LAND", "offboard loss action")
                # 0, 1, 2, 5: stay in hold
        # losing the position estimate in the air: descend (PX4's land/descend failsafe)
        if self.armed and not self._landed() and not pos_ok and self.mode != "AUTO.LAND":
            self.failsafe = "no_position"
            self.counters["failsafes"] += 1
            self._statustext(2, "Failsafe: no local position, landing")
            self._set_mode("AUTO.LAND", "position lost")

        # setpoint for the controller by mode
        if self.armed:
            self._apply_gains()
            tgt = self._target(now)
            if tgt is None:
                m.idle()
            else:
                m.control(tgt, dt)
        else:
            m.idle()
        if self._force_hook is not None:
            try:
                out = self._force_hook(now, m.position.copy(), m.velocity.copy())
                if isinstance(out, Load):
                    f, ma = np.asarray(out.force, float), np.asarray(out.added_mass, float)
                else:
                    f, ma = np.asarray(out, dtype=float), np.zeros((3, 3))
                if f.shape == (3,) and ma.shape == (3, 3) and np.all(np.isfinite(f)) and \
                        np.all(np.isfinite(ma)):
                    m.set_load(Load(f, ma))
                else:
                    self.counters["bad_forces"] = self.counters.get("bad_forces", 0) + 1
            except Exception as e:  # noqa: BLE001 - a broken world must not stop the vehicle
                self.counters["bad_forces"] = self.counters.get("bad_forces", 0) + 1
                self._log(f"force hook failed: {e!r}")
        m.step(dt)
        self._t_state = now
        self._truth_hist.append((now, m.position.copy(), m.yaw))
        self._truth_t.append(now)

        # landing detection and auto-disarm
        on_ground = m.on_ground and abs(m.velocity[2]) < 0.05
        if on_ground:
            if self._landed_since is None:
                self._landed_since = now
                self._send_heartbeat()
        else:
            if self._landed_since is not None and m.position[2] > m.ground_z + 0.05:
                self._landed_since = None
                self._took_off = True
        if self.armed and self._landed_since is not None:
            ground_t = now - self._landed_since
            if self._took_off and self.mode == "AUTO.LAND" and ground_t > float(
                    self.params["COM_DISARM_LAND"]):
                self._disarm("auto disarm on land")
                self._set_mode("AUTO.LOITER", "landed")
            elif not self._took_off and now - self._armed_at > float(
                    self.params["COM_DISARM_PRFLT"]) and self.mode not in (
                    "AUTO.TAKEOFF", "OFFBOARD"):
                self._disarm("auto disarm preflight")

    def _apply_gains(self) -> None:
        apply_gains(self.model.gains, self.params)

    def _target(self, now: float) -> PositionTarget | None:
        m = self.model
        mode = self.mode
        if mode == "OFFBOARD" and self.setpoint is not None:
            sp = self.setpoint
            return PositionTarget(sp.position.copy(), sp.velocity.copy(),
                                  sp.acceleration.copy(), sp.yaw)
        if mode == "AUTO.TAKEOFF":
            # PX4's smooth takeoff: the altitude setpoint ramps up at MPC_TKO_SPEED
            alt = self._takeoff_alt
            ht = self._hold_target
            climb = float(self.params["MPC_TKO_SPEED"])
            if math.isnan(self._takeoff_ramp):
                self._takeoff_ramp = float(m.position[2])
            # the ramp slows down before the top (1 m/s^2), as PX4's takeoff trajectory does
            v_ramp = min(climb, math.sqrt(2.0 * max(alt - self._takeoff_ramp, 0.0)))
            self._takeoff_ramp = min(alt, self._takeoff_ramp + v_ramp * self.dt)
            ramping = self._takeoff_ramp < alt - 1e-3
            climb = v_ramp
            if not ramping and abs(m.position[2] - alt) < 0.1 and abs(m.velocity[2]) < 0.3:
                self._set_mode("AUTO.LOITER", "takeoff done")
                self._hold_target = np.array([ht[0], ht[1], alt])
                return PositionTarget(self._hold_target.copy())
            return PositionTarget(np.array([ht[0], ht[1], self._takeoff_ramp]),
                                  np.array([0.0, 0.0, climb if ramping else 0.0]))
        if mode == "AUTO.LAND":
            v = -float(self.params["MPC_LAND_SPEED"])
            if self._landed():
                return None
            return PositionTarget(np.array([self._land_xy[0], self._land_xy[1], np.nan]),
                                  np.array([0.0, 0.0, v]))
        if self._landed() and not (mode == "OFFBOARD"):
            return None  # armed on the ground in hold: motors at idle
        return PositionTarget(self._hold_target.copy())

    # ---- message handling ----------------------------------------------------------------------
    def _for_me(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, 1)

    def _handle(self, msg: Any) -> None:
        t = msg.get_type()
        now = time.monotonic()
        if t == "COMMAND_LONG":
            if self._for_me(msg):
                self._command(msg, [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                                    msg.param6, msg.param7], now)
        elif t == "COMMAND_INT":
            if self._for_me(msg):
                self._command(msg, [msg.param1, msg.param2, msg.param3, msg.param4,
                                    msg.x * 1e-7, msg.y * 1e-7, msg.z], now)
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_me(msg):
                self._setpoint(msg, now)
        elif t == "VISION_POSITION_ESTIMATE":
            pos = ned_to_world([msg.x, msg.y, msg.z])
            self._vision(now, pos, yaw_ned_to_world(msg.yaw), msg.usec * 1e-6)
        elif t == "ODOMETRY":
            if msg.frame_id in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_FRD):
                q = quat_ned_to_world(list(msg.q))
                yaw = quat_to_euler(q)[2]
                self._vision(now, ned_to_world([msg.x, msg.y, msg.z]), yaw, msg.time_usec * 1e-6)
        elif t == "PARAM_REQUEST_LIST":
            if self._for_me(msg):
                for i in range(len(self.params)):
                    self._send_param(i)
        elif t == "PARAM_REQUEST_READ":
            if self._for_me(msg):
                name = _param_name(msg.param_id)
                if msg.param_index >= 0 and msg.param_index < len(self.params):
                    self._send_param(msg.param_index)
                elif name in self.params:
                    self._send_param(self.params.index(name))
        elif t == "PARAM_SET":
            if self._for_me(msg):
                self._param_set(msg)
        elif t == "TIMESYNC":
            if msg.tc1 == 0:
                self.mav.timesync_send(time.monotonic_ns(), msg.ts1)
        elif t in ("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_GLOBAL_INT"):
            self.counters["setpoints_rejected"] += 1

    def _vision(self, now: float, pos_world: np.ndarray, yaw_world: float,
                t_sample: float = math.nan) -> None:
        """A vision pose. When its timestamp is on this machine's monotonic clock (SITL), it is
        compared with the true pose at that time, so the error shows frame or sign mistakes,
        not transport latency; otherwise with the current truth."""
        if not (np.all(np.isfinite(pos_world)) and math.isfinite(yaw_world)):
            self.counters["vision_rejected"] = self.counters.get("vision_rejected", 0) + 1
            return
        self.counters["vision"] += 1
        self._vision_times.append(now)
        self._vision_last = (now, pos_world, yaw_world)
        self._stalled_at_vision = self.stalled_s
        ref_p, ref_yaw = self.model.position, self.model.yaw
        h = self._truth_hist
        if h and h[0][0] <= t_sample <= now + 1e-3:
            k = min(bisect.bisect_left(self._truth_t, t_sample), len(h) - 1)
            _, ref_p, ref_yaw = h[k]
            self.vision_latency_max_s = max(self.vision_latency_max_s, now - t_sample)
        err = float(np.linalg.norm(pos_world - ref_p))
        self.vision_error_max_m = max(self.vision_error_max_m, err)
        dyaw = abs(math.atan2(math.sin(yaw_world - ref_yaw), math.cos(yaw_world - ref_yaw)))
        self.vision_yaw_error_max = max(self.vision_yaw_error_max, dyaw)

    def _setpoint(self, msg: Any, now: float) -> None:
        if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            self.counters["setpoints_rejected"] += 1
            return
        mask = msg.type_mask
        pos = np.array([msg.x, msg.y, msg.z], dtype=float)
        vel = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        acc = np.array([msg.afx, msg.afy, msg.afz], dtype=float)
        if mask & 0x7:
            pos[:] = np.nan
        if mask & 0x38:
            vel[:] = np.nan
        if mask & 0x1C0 or mask & 0x200:
            acc[:] = np.nan
        yaw = math.nan if mask & 0x400 else float(msg.yaw)
        given = [v for v, ign in ((pos, mask & 0x7), (vel, mask & 0x38), (acc, mask & 0x1C0))
                 if not ign]
        if not given or any(not np.all(np.isfinite(v)) for v in given) or (
                not mask & 0x400 and not math.isfinite(yaw)):
            self.counters["setpoints_rejected"] += 1
            return
        self.counters["setpoints"] += 1
        self._sp_times.append(now)
        self.setpoint = Setpoint(
            t=now,
            position=ned_to_world(pos),
            velocity=ned_to_world(vel) if not mask & 0x38 else np.zeros(3),
            acceleration=ned_to_world(acc) if not mask & 0x1C0 else np.zeros(3),
            yaw=yaw_ned_to_world(yaw) if math.isfinite(yaw) else math.nan,
        )

    def _ack(self, msg: Any, command: int, result: int) -> None:
        self.acks.append((command, result))
        del self.acks[:-200]
        self.mav.command_ack_send(command, result, 0, 0, msg.get_srcSystem(),
                                  msg.get_srcComponent())

    def _command(self, msg: Any, p: list[float], now: float) -> None:
        self.counters["commands"] += 1
        c = msg.command
        R = mavlink
        if c == R.MAV_CMD_COMPONENT_ARM_DISARM:
            action = round(p[0]) if math.isfinite(p[0]) else -1
            forced = math.isfinite(p[1]) and round(p[1]) == FORCE_MAGIC
            if action == 1:
                if self.armed:
                    return self._ack(msg, c, R.MAV_RESULT_ACCEPTED)
                reason = self.prearm_reason()
                if self.mode == "OFFBOARD" and not self._stream_alive(now):
                    reason = reason or "Offboard signal lost"
                if reason and not forced:
                    self._statustext(2, f"Arming denied: {reason}")
                    return self._ack(msg, c, R.MAV_RESULT_TEMPORARILY_REJECTED)
                self._arm(now)
                return self._ack(msg, c, R.MAV_RESULT_ACCEPTED)
            if action == 0:
                if not self.armed:
                    return self._ack(msg, c, R.MAV_RESULT_ACCEPTED)
                if not self._landed() and not forced:
                    self._statustext(2, "Disarming denied: not landed")
                    return self._ack(msg, c, R.MAV_RESULT_TEMPORARILY_REJECTED)
                self._disarm("command")
                return self._ack(msg, c, R.MAV_RESULT_ACCEPTED)
            return self._ack(msg, c, R.MAV_RESULT_DENIED)
        if c == R.MAV_CMD_NAV_TAKEOFF:
            if not self._position_valid(now):
                self._statustext(2, "Takeoff denied: no valid position estimate")
                return self._ack(msg, c, R.MAV_RESULT_TEMPORARILY_REJECTED)
            alt_rel = float(self.params["MIS_TAKEOFF_ALT"])
            if math.isfinite(p[6]):
                alt_rel = max(0.5, p[6] - self.home_geo[2])
            self._takeoff_alt = self.home_local[2] + alt_rel if self._landed() else max(
                self.model.position[2], self.home_local[2] + alt_rel)
            self._set_mode("AUTO.TAKEOFF", "takeoff command")
            return self._ack(msg, c, R.MAV_RESULT_ACCEPTED)
        if c == R.MAV_CMD_NAV_LAND:
            self._set_mode("AUTO.LAND", "land command")
            return self._ack(msg, c, R.MAV_RESULT_ACCEPTED)
        if c == R.MAV_CMD_DO_SET_MODE:
            return self._do_set_mode(msg, p, now)
        if c == R.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval = int(p[0]), p[1]
            if interval < 0:
                self._rates[msg_id] = 0.0
            elif interval == 0:
                self._rates[msg_id] = DEFAULT_RATES.get(msg_id, 0.0)
            else:
                self._rates[msg_id] = 1e6 / interval
            self._next_send.pop(msg_id, None)
            return self._ack(msg, c, R.MAV_RESULT_ACCEPTED)
        if c in (R.MAV_CMD_REQUEST_MESSAGE, R.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            msg_id = int(p[0]) if c == R.MAV_CMD_REQUEST_MESSAGE else \
                R.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            sender = self._sender_map.get(msg_id)
            if sender is None:
                return self._ack(msg, c, R.MAV_RESULT_UNSUPPORTED)
            self._ack(msg, c, R.MAV_RESULT_ACCEPTED)
            sender(now)
            return None
        if c == R.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._statustext(4, "RTL not available indoors: landing")
            self._set_mode("AUTO.LAND", "rtl")
            return self._ack(msg, c, R.MAV_RESULT_ACCEPTED)
        self.counters["unsupported_commands"] += 1
        return self._ack(msg, c, R.MAV_RESULT_UNSUPPORTED)

    def _do_set_mode(self, msg: Any, p: list[float], now: float) -> None:
        c = msg.command
        R = mavlink
        base = int(p[0]) if math.isfinite(p[0]) else 0
        if not base & R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self._ack(msg, c, R.MAV_RESULT_UNSUPPORTED)
        main = int(p[1]) if math.isfinite(p[1]) else 0
        sub = int(p[2]) if math.isfinite(p[2]) else 0
        if main == 4 and sub == 0:
            sub = 3  # AUTO without sub mode: loiter
        mode = MODE_BY_NUMBERS.get((main, sub if main == 4 else 0))
        if mode is None:
            return self._ack(msg, c, R.MAV_RESULT_UNSUPPORTED)
        reason = None
        if mode in ("MANUAL", "ALTCTL", "POSCTL"):
            reason = "No manual control input"
        elif mode == "OFFBOARD" and not self._stream_alive(now):
            reason = "Switching to Offboard is currently not available: no setpoint stream"
        elif mode in ("AUTO.MISSION",):
            reason = "No valid mission"
        elif mode != "AUTO.LAND" and not self._position_valid(now):
            reason = "No valid local position estimate"
        if reason:
            self._statustext(2, reason)
            return self._ack(msg, c, R.MAV_RESULT_TEMPORARILY_REJECTED)
        if mode == "AUTO.TAKEOFF":
            self._takeoff_alt = self.home_local[2] + float(self.params["MIS_TAKEOFF_ALT"])
        if mode == "AUTO.RTL":
            mode = "AUTO.LAND"
        self.failsafe = ""
        self._set_mode(mode, "commanded")
        return self._ack(msg, c, R.MAV_RESULT_ACCEPTED)

    def _param_set(self, msg: Any) -> None:
        name = _param_name(msg.param_id)
        if name not in self.params:
            self._statustext(4, f"unknown parameter {name}")
            return
        p = self.params.get(name)
        if msg.param_type == INT32 and p.type == INT32:
            value: float | int = wire_to_int(msg.param_value)
        elif p.type == INT32:
            self._send_param(self.params.index(name))  # wrong type: answer with the current value
            return
        else:
            value = float(msg.param_value)
        if not math.isfinite(float(value)):
            self._send_param(self.params.index(name))
            return
        self.params.set(name, value)
        self.counters["params_set"] += 1
        self._send_param(self.params.index(name))

    # ---- sending -----------------------------------------------------------------------------
    def _boot_ms(self, now: float | None = None) -> int:
        return int(((now if now is not None else time.monotonic()) - self.t0) * 1000) & 0xFFFFFFFF

    def _statustext(self, severity: int, text: str) -> None:
        self.statustexts.append(text)
        del self.statustexts[:-100]
        self._log(text)
        self.mav.statustext_send(severity, text[:50].encode())

    def _send_param(self, index: int) -> None:
        p = self.params.at(index)
        self.mav.param_value_send(p.name.encode(), self.params.wire_value(p), p.type,
                                  len(self.params), index)

    def _custom_mode(self) -> int:
        main, sub = MODES[self.mode]
        return (main << 16) | (sub << 24)

    def _send_heartbeat(self, now: float | None = None) -> None:
        R = mavlink
        base = R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= R.MAV_MODE_FLAG_SAFETY_ARMED
        if self.mode in ("AUTO.LOITER", "AUTO.TAKEOFF", "AUTO.LAND", "OFFBOARD", "POSCTL"):
            base |= R.MAV_MODE_FLAG_STABILIZE_ENABLED | R.MAV_MODE_FLAG_GUIDED_ENABLED
        state = R.MAV_STATE_ACTIVE if self.armed else R.MAV_STATE_STANDBY
        if self.failsafe:
            state = R.MAV_STATE_CRITICAL
        self.mav.heartbeat_send(R.MAV_TYPE_QUADROTOR, R.MAV_AUTOPILOT_PX4, base,
                                self._custom_mode(), state)

    def _send_sys_status(self, now: float) -> None:
        present = S_GYRO | S_ACCEL | S_MAG | S_BARO | S_MOTORS | S_AHRS | S_BATTERY | S_PREARM
        if self.gps:
            present |= S_GPS
        if self._vision_last is not None or int(self.params["EKF2_EV_CTRL"]):
            present |= S_VISION
        enabled = present
        health = S_GYRO | S_ACCEL | S_MAG | S_BARO | S_MOTORS | S_AHRS
        if self.gps:
            health |= S_GPS
        if self._vision_fresh(now):
            health |= S_VISION
        if self.model.battery_remaining > float(self.params["BAT_LOW_THR"]):
            health |= S_BATTERY
        if self.prearm_reason() is None:
            health |= S_PREARM
        volt, cur, rem = self._battery()
        self.mav.sys_status_send(present, enabled, health, 200, int(volt * 1000),
                                 int(cur * 100), int(rem * 100), 0, 0, 0, 0, 0, 0)

    def _battery(self) -> tuple[float, float, float]:
        rem = self.model.battery_remaining
        cells = int(self.params["BAT1_N_CELLS"])
        volt = cells * (3.5 + 0.7 * rem)
        power = self.model.p.hover_power_w * (self.model.thrust / 0.2) ** 1.5
        return volt, power / volt, rem

    def _send_battery(self, now: float) -> None:
        volt, cur, rem = self._battery()
        cells = int(self.params["BAT1_N_CELLS"])
        mv = [int(volt / cells * 1000)] * cells + [65535] * (10 - cells)
        used_wh = self.model.p.battery_capacity_wh - self.model.battery_wh
        self.mav.battery_status_send(0, mavlink.MAV_BATTERY_FUNCTION_ALL,
                                     mavlink.MAV_BATTERY_TYPE_LIPO, 2500, mv, int(cur * 100),
                                     int(used_wh / volt * 1000), int(used_wh * 36), int(rem * 100))

    def _geo(self, pos_world: np.ndarray) -> tuple[int, int, float]:
        lat0, lon0, alt0 = self.home_geo
        n, e, d = world_to_ned(pos_world)
        lat = lat0 + math.degrees(n / EARTH_R)
        lon = lon0 + math.degrees(e / (EARTH_R * math.cos(math.radians(lat0))))
        return int(lat * 1e7), int(lon * 1e7), alt0 - d

    def _send_gps(self, now: float) -> None:
        if not self.gps:
            return
        lat, lon, alt = self._geo(self.model.position)
        v = self.model.velocity
        self.mav.gps_raw_int_send(int((now - self.t0) * 1e6), 3, lat, lon, int(alt * 1000), 80,
                                  120, int(np.hypot(v[0], v[1]) * 100), 65535, 14)

    def _attitude(self) -> tuple[np.ndarray, np.ndarray]:
        q_ned = quat_world_to_ned(self.model.quaternion())
        w_flu = self.model.body_rates()
        return q_ned, np.array([w_flu[0], -w_flu[1], -w_flu[2]])  # FRD rates

    def _send_attitude(self, now: float) -> None:
        q, w = self._attitude()
        r, p, y = quat_to_euler(q)
        self.mav.attitude_send(self._boot_ms(now), r, p, y, w[0], w[1], w[2])

    def _send_attitude_q(self, now: float) -> None:
        q, w = self._attitude()
        self.mav.attitude_quaternion_send(self._boot_ms(now), q[0], q[1], q[2], q[3], w[0], w[1],
                                          w[2], [0, 0, 0, 0])

    def _send_local(self, now: float) -> None:
        if not self._position_valid(now):
            return  # like PX4: no local position message without a valid estimate
        p = world_to_ned(self.model.position)
        v = world_to_ned(self.model.velocity)
        self.mav.local_position_ned_send(self._boot_ms(now), p[0], p[1], p[2], v[0], v[1], v[2])

    def _send_global(self, now: float) -> None:
        if not (self.gps and self._position_valid(now)):
            return  # no global position indoors
        lat, lon, alt = self._geo(self.model.position)
        rel = self.model.position[2] - self.home_local[2]
        v = world_to_ned(self.model.velocity) * 100
        hdg = int(math.degrees(yaw_world_to_ned(self.model.yaw)) % 360 * 100)
        self.mav.global_position_int_send(self._boot_ms(now), lat, lon, int(alt * 1000),
                                          int(rel * 1000), int(v[0]), int(v[1]), int(v[2]), hdg)

    def _send_home(self, now: float | None = None) -> None:
        lat, lon, alt = self._geo(self.home_local)
        h = world_to_ned(self.home_local)
        self.mav.home_position_send(lat, lon, int(alt * 1000), h[0], h[1], h[2], [1, 0, 0, 0],
                                    0, 0, 0)

    def _send_ext_state(self, now: float) -> None:
        R = mavlink
        if self._landed() or not self.armed:
            ls = R.MAV_LANDED_STATE_ON_GROUND
        elif self.mode == "AUTO.TAKEOFF":
            ls = R.MAV_LANDED_STATE_TAKEOFF
        elif self.mode == "AUTO.LAND":
            ls = R.MAV_LANDED_STATE_LANDING
        else:
            ls = R.MAV_LANDED_STATE_IN_AIR
        self.mav.extended_sys_state_send(R.MAV_VTOL_STATE_MC, ls)

    def _send_actuators(self, now: float) -> None:
        u = [self.model.thrust if self.armed else 0.0] * 4 + [0.0] * 28
        self.mav.actuator_output_status_send(int((now - self.t0) * 1e6), 0xF, u)

    def _send_att_target(self, now: float) -> None:
        q, _ = self._attitude()
        self.mav.attitude_target_send(self._boot_ms(now), 0x07, list(q), 0, 0, 0,
                                      self.model.thrust_sp if self.armed else 0.0)

    def _send_system_time(self, now: float) -> None:
        self.mav.system_time_send(int(time.time() * 1e6), self._boot_ms(now))

    def _send_autopilot_version(self, now: float) -> None:
        R = mavlink
        caps = (R.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | R.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | R.MAV_PROTOCOL_CAPABILITY_MISSION_INT | R.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | R.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | R.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | R.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | R.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 release
        self.mav.autopilot_version_send(caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                        0x26AC, 0x11, 0x1234_0000 + self.sysid)

    def _senders(self) -> dict[int, Callable[[float], None]]:
        R = mavlink
        return {
            R.MAVLINK_MSG_ID_HEARTBEAT: self._send_heartbeat,
            R.MAVLINK_MSG_ID_SYS_STATUS: self._send_sys_status,
            R.MAVLINK_MSG_ID_GPS_RAW_INT: self._send_gps,
            R.MAVLINK_MSG_ID_ATTITUDE: self._send_attitude,
            R.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._send_attitude_q,
            R.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._send_local,
            R.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._send_global,
            R.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._send_ext_state,
            R.MAVLINK_MSG_ID_BATTERY_STATUS: self._send_battery,
            R.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: self._send_actuators,
            R.MAVLINK_MSG_ID_ATTITUDE_TARGET: self._send_att_target,
            R.MAVLINK_MSG_ID_HOME_POSITION: self._send_home,
            R.MAVLINK_MSG_ID_SYSTEM_TIME: self._send_system_time,
            R.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._send_autopilot_version,
        }

    def _send_streams(self, now: float) -> None:
        senders = self._sender_map
        for msg_id, rate in self._rates.items():
            if rate <= 0 or msg_id not in senders:
                continue
            due = self._next_send.get(msg_id, 0.0)
            if now >= due:
                senders[msg_id](now)
                period = 1.0 / rate
                self._next_send[msg_id] = max(due + period, now - period) if due else now + period


def _param_name(pid: Any) -> str:
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return str(pid).split("\x00", 1)[0].strip()
