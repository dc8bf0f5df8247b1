"""The `ur` robot type: one Universal Robots arm (UR10 / UR10e) driven through ur_rtde.

State comes from RTDEReceiveInterface; motion goes out through RTDEControlInterface as a servo
stream at the controller's rate (500 Hz e-Series, 125 Hz CB3) from a dedicated thread, so the
arm follows the control point C between the planner's setpoints.

Servo choice: servoJ with our own UR10 inverse kinematics (firmware_bridge.ur_kinematics) by
default. The joint target we check against the joint limits and the joint speed limits is then
exactly the one that is sent, and the solution branch never flips (nearest to the last command).
`servo = "servol"` streams the Cartesian pose instead and lets the controller solve it.

Lookahead 0.05 s and gain 500 (ur_rtde ranges 0.03-0.2 s, 100-2000): the C trajectory of
rock-and-walk is smooth (tilts at about 0.5-1 Hz, centimetres to decimetres), so little smoothing
is needed, while every 0.1 s of lookahead is 0.1 s of lag that shifts the phase of the tilt that
pumps the rocking energy. The gain is raised above the default 300 for tighter tracking; above
~1000 the arm starts to amplify the 500 Hz setpoint jitter. The remaining transport delay is
covered by extrapolating each setpoint with its velocity (and acceleration) feed-forward.

Frames: the arm's base pose in the world is calibrated in the config (`base_position` [m],
`base_rotation` axis-angle [rad] or `base_yaw_deg`); `world_to_base` / `base_to_world` are the
one conversion each way. The TCP (`tcp`, flange -> TCP pose) is the caging end-effector point or
the cable attachment; its orientation in the base frame is fixed (`tcp_orientation`).

Safety, before anything reaches the controller: Limits.check (NaN, geofence, speed), the
setpoint deadline, the workspace shell, inverse kinematics inside the joint limits, the joint
speeds the setpoint's velocity needs, the jump from the current TCP: any failure raises
SetpointRejected and nothing is sent. A supervisor thread watches the safety status bits
(protective stop -> recovered through the dashboard: close popup, unlock protective stop, then
restart the control script; emergency stop -> reported, never cleared by us), the link (stale
RTDE data or a lost connection -> reconnect periodically) and the setpoint stream (no fresh
setpoint within `setpoint_timeout_s` -> servoStop) and the program (a control script that ended
under us, e.g. by the controller's watchdog, is restarted once the arm is powered). The
controller's own RTDE watchdog is set too, so a dead client also stops the arm. The streamed
joint target never moves faster than `servo_speed_frac` of a joint's speed limit nor changes
rate by more than `servo_accel`: after a stall of the stream it ramps instead of jumping.

ur_rtde calls block (their constructors even hold the GIL while connecting): one-shot calls
run in a thread executor, the servo stream and the supervisor in their own threads. Every call
that waits for the controller's acknowledgement (moveL, servoStop, stopScript, a script
re-upload, the constructors) runs out of the realtime class (firmware_bridge/threads.py):
ur_rtde polls for the answer in a busy loop, and at SCHED_FIFO two arms stopping at once held
both cores of a 2-core host against their own emulated controllers. Only servoJ/servoL (which
do not wait) and ur_rtde's receive pumps keep the service's class.

Reconnection never calls into an interface that is being torn down (ur_rtde 1.6.5 crashed in
its native thread when a servo command met its own reconnect): the supervisor parks the servo
stream, takes both interfaces away under their locks (every call on the receive interface
holds `_r_lock`, every call on the control interface `_io_lock` and re-checks that its
interface is still the current one), disconnects them, and builds fresh ones; the stream
resumes only after the new control script is configured and the planner's next setpoint.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from firmware_bridge import ur_kinematics as K
from firmware_bridge.robot import (
    Robot,
    RobotError,
    RobotState,
    Setpoint,
    SetpointRejected,
    register,
)
from firmware_bridge.robots.acceleration import VelocityDifferentiator
from firmware_bridge.threads import current_class, keep_class_of_new_threads, time_sharing

log = logging.getLogger("rockwalk.robot.ur")

# safety_status_bits (RTDE)
BIT_PROTECTIVE = 1 << 2
BIT_SYSTEM_ESTOP = 1 << 5
BIT_ROBOT_ESTOP = 1 << 6
BIT_ESTOP = 1 << 7
# robot_status_bits
BIT_PROGRAM_RUNNING = 1 << 1


_KEEP_ALIVE: list[tuple[Any, Any]] = []


@dataclass
class BasePose:
    """The arm base in the world frame: p_world = R p_base + t."""

    position: np.ndarray
    rotation: np.ndarray  # 3x3

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> BasePose:
        pos = np.asarray(config.get("base_position", [0.0, 0.0, 0.0]), dtype=float)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise RobotError(f"base_position must be 3 finite numbers [x, y, z] m, got {pos!r}")
        if "base_rotation" in config:
            rv = np.asarray(config["base_rotation"], dtype=float)
            if rv.shape != (3,) or not np.all(np.isfinite(rv)):
                raise RobotError(
                    f"base_rotation must be an axis-angle [rx, ry, rz] rad, got {rv!r}"
                )
        else:
            rv = np.array([0.0, 0.0, math.radians(float(config.get("base_yaw_deg", 0.0)))])
        return cls(position=pos, rotation=K.rotvec_to_matrix(rv))


def world_to_base(base: BasePose, p_world: np.ndarray) -> np.ndarray:
    """A world-frame point in the arm's base frame."""
    return base.rotation.T @ (np.asarray(p_world, dtype=float) - base.position)


def base_to_world(base: BasePose, p_base: np.ndarray) -> np.ndarray:
    """A base-frame point in the world frame."""
    return base.rotation @ np.asarray(p_base, dtype=float) + base.position


def world_to_base_vector(base: BasePose, v_world: np.ndarray) -> np.ndarray:
    """A free vector (velocity, force) from the world frame into the base frame."""
    return base.rotation.T @ np.asarray(v_world, dtype=float)


def base_to_world_vector(base: BasePose, v_base: np.ndarray) -> np.ndarray:
    return base.rotation @ np.asarray(v_base, dtype=float)


class Dashboard:
    """A minimal client of the UR dashboard server (port 29999): one command, one answer line."""

    def __init__(self, host: str, port: int = 29999, timeout: float = 2.0) -> None:
        self.host, self.port, self.timeout = host, port, timeout

    def command(self, *cmds: str) -> list[str]:
        with socket.create_connection((self.host, self.port), timeout=self.timeout) as s:
            f = s.makefile("rwb", buffering=0)
            f.readline()  # "Connected: Universal Robots Dashboard Server"
            out = []
            for c in cmds:
                s.sendall(c.encode() + b"\n")
                out.append(f.readline().decode(errors="replace").strip())
            return out


def _vec(x: Any, n: int, name: str) -> np.ndarray:
    v = np.asarray(x, dtype=float)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise RobotError(f"{name} must be {n} finite numbers, got {x!r}")
    return v


@register("ur")
class URRobot(Robot):
    """A UR arm holding C (caging) or a cable anchor, through ur_rtde."""

    config_keys = frozenset({
        "host", "model", "base_position", "base_rotation", "base_yaw_deg", "tcp",
        "tcp_orientation", "servo", "rate_hz", "lookahead_s", "gain", "setpoint_timeout_s",
        "extrapolate_max_s", "max_jump_m", "joint_speed_margin", "move_speed", "move_accel",
        "watchdog_hz", "servo_smoothing", "servo_speed_frac", "servo_accel", "link_timeout_s",
        "reconnect_period_s", "auto_recover", "max_recoveries", "unlock_timeout_s",
        "dashboard_port", "reach_margin", "z_min", "z_max",
        "edge_margin_m"})  # the planner's stop distance to the workspace edge
    fixed_base = True
    emulator = "ur"

    @classmethod
    def sitl_endpoint(cls, config: Mapping[str, Any], index: int, ports: Any
                      ) -> dict[str, Any]:
        """SITL: the UR controller emulator of arm `index` listens on 127.0.0.<index + 1>
        (ur_rtde takes a host, never a port: each arm needs its own loopback address)."""
        del config, ports
        return {"host": f"127.0.0.{index + 1}"}

    def __init__(self, robot_id: str, config: Mapping[str, Any]) -> None:
        super().__init__(robot_id, config)
        c = self.config
        self.host = str(c.get("host", "127.0.0.1"))
        self.model = K.get_model(str(c.get("model", "ur10")))
        self.base = BasePose.from_config(c)
        self.tcp = _vec(c.get("tcp", [0.0] * 6), 6, "tcp (flange->TCP pose)")
        self.tcp_rotvec = _vec(c.get("tcp_orientation", [math.pi, 0.0, 0.0]), 3, "tcp_orientation")
        self.servo_mode = str(c.get("servo", "servoj")).lower()
        if self.servo_mode not in ("servoj", "servol"):
            raise RobotError(f"servo must be 'servoj' or 'servol', got '{self.servo_mode}'")
        self.rate_hz = float(c.get("rate_hz", 0.0))  # 0: from the controller version
        self.lookahead_s = float(c.get("lookahead_s", 0.05))
        self.gain = float(c.get("gain", 500.0))
        if not 0.03 <= self.lookahead_s <= 0.2:
            raise RobotError(f"lookahead_s must be in [0.03, 0.2] s, got {self.lookahead_s}")
        if not 100.0 <= self.gain <= 2000.0:
            raise RobotError(f"gain must be in [100, 2000], got {self.gain}")
        self.setpoint_timeout_s = float(c.get("setpoint_timeout_s", 0.15))
        self.extrapolate_max_s = float(c.get("extrapolate_max_s", 0.05))
        self.max_jump_m = float(c.get("max_jump_m", 0.10))
        self.joint_speed_margin = float(c.get("joint_speed_margin", 0.7))
        self.move_speed = float(c.get("move_speed", 0.25))
        self.move_accel = float(c.get("move_accel", 0.5))
        self.watchdog_hz = float(c.get("watchdog_hz", 10.0))
        self.servo_smoothing = bool(c.get("servo_smoothing", True))
        self.servo_speed_frac = float(c.get("servo_speed_frac", 0.7))
        self.servo_accel = float(c.get("servo_accel", 15.0))
        self.link_timeout_s = float(c.get("link_timeout_s", 0.5))
        self.reconnect_period_s = float(c.get("reconnect_period_s", 1.0))
        self.auto_recover = bool(c.get("auto_recover", True))
        self.max_recoveries = int(c.get("max_recoveries", 3))
        self.unlock_timeout_s = float(c.get("unlock_timeout_s", 15.0))
        self.dashboard = Dashboard(self.host, int(c.get("dashboard_port", 29999)))
        self._pump_class = current_class()  # the service's class, for ur_rtde's data pumps
        self.workspace = K.Workspace(
            self.model,
            margin=float(c.get("reach_margin", 0.05)),
            z_min=float(c.get("z_min", -math.inf)),
            z_max=float(c.get("z_max", math.inf)),
        )
        self._r: Any = None  # RTDEReceiveInterface
        self._c: Any = None  # RTDEControlInterface
        self._lock = threading.RLock()
        self._io_lock = threading.Lock()  # one thread at a time on the control interface
        self._r_lock = threading.RLock()  # every call on the receive interface
        self._park = False  # set while the interfaces are replaced: the servo thread idles
        self._parked = threading.Event()  # the servo thread saw _park
        self._sp: Setpoint | None = None
        self._sp_t = 0.0
        self._q_sp: np.ndarray | None = None  # joints of the last accepted setpoint
        self._qd_sp = np.zeros(6)  # and the joint rates / accelerations its feed-forward needs
        self._qdd_sp = np.zeros(6)
        # the TCP acceleration the state reports (RTDE has none): from the TCP speeds, 30 ms
        self._accel = VelocityDifferentiator(tau_s=0.03)
        self._check_rates = (np.zeros(6), np.zeros(6))  # (qd, qdd) of the last checked one
        self._q_cmd: np.ndarray | None = None  # last joints streamed
        self._qd_cmd = np.zeros(6)  # and their rate
        self._streaming = False
        self._gen = 0  # bumped by every stop of the stream: a servo command of an older
        # generation is never sent after the servoStop that ended it
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.mode = "disconnected"
        self.counters: dict[str, int] = {
            "setpoints": 0, "rejected": 0, "stale_holds": 0, "servo_cmds": 0,
            "servo_failures": 0, "protective_stops": 0, "recoveries": 0, "reconnects": 0,
            "link_losses": 0, "servo_limited": 0, "script_restarts": 0,
        }
        self.last_rejection = ""
        self.events: list[tuple[float, str]] = []
        self._last_ts = -1.0
        self._last_ts_change = 0.0
        self._link_ok = False
        self._protective_seen = False
        self._recoveries = 0

    # ------------------------------------------------------------------ helpers
    def _event(self, msg: str) -> None:
        self.events.append((time.monotonic(), msg))
        log.info("[%s] %s", self.robot_id, msg)

    async def _blocking(self, fn: Any, *args: Any) -> Any:
        """fn(*args) on an executor thread, out of the realtime class (firmware_bridge.threads:
        ur_rtde waits for the controller's acknowledgement in a busy loop)."""
        def call() -> Any:
            with time_sharing():
                return fn(*args)

        return await asyncio.get_running_loop().run_in_executor(None, call)

    def _open(self) -> None:
        import rtde_control
        import rtde_receive

        # built out of the realtime class (the constructors wait for the script in a busy
        # loop); ur_rtde's receive pumps started meanwhile get the service's class back
        with time_sharing(), keep_class_of_new_threads(*self._pump_class):
            r = rtde_receive.RTDEReceiveInterface(self.host)
            try:
                c = rtde_control.RTDEControlInterface(self.host)
            except RuntimeError:
                self._drop(None, r)
                raise
        with self._r_lock, self._io_lock:
            self._r, self._c = r, c
        self._configure_program()

    def _take_interfaces(self) -> tuple[Any, Any]:
        """Detach both interfaces (no thread can call into them afterwards): (r, c)."""
        with self._r_lock, self._io_lock:
            r, c = self._r, self._c
            self._r = self._c = None
        return r, c

    def _drop(self, c: Any, r: Any) -> None:
        """Disconnect detached interfaces (control first: it stops its script and threads)."""
        for iface in (c, r):
            if iface is not None:
                try:
                    iface.disconnect()
                except RuntimeError as e:
                    log.debug("[%s] disconnect: %s", self.robot_id, e)

    def _rcall(self, name: str, *args: Any) -> Any:
        """One call on the receive interface; RobotError when there is none (link lost)."""
        with self._r_lock:
            r = self._r
            if r is None:
                raise RobotError(f"{self.robot_id}: no RTDE link")
            return getattr(r, name)(*args)

    def _configure_program(self) -> None:
        """What every fresh control script needs: our TCP, the controller-side watchdog."""
        with self._io_lock:
            if self._c is None:
                raise RobotError(f"{self.robot_id}: no RTDE link")
            if not self._c.setTcp(list(self.tcp)):
                raise RobotError(f"{self.robot_id}: setTcp refused by the controller")
            if self.watchdog_hz > 0:
                self._c.setWatchdog(self.watchdog_hz)
        self._q_cmd = None

    def target_pose_base(self, p_world: np.ndarray) -> np.ndarray:
        """The UR pose (base frame) for a TCP position in the world, fixed tool orientation."""
        return np.concatenate([world_to_base(self.base, p_world), self.tcp_rotvec])

    def solve(self, p_world: np.ndarray, q_near: np.ndarray | None = None) -> np.ndarray:
        """Joints that put the TCP at p_world, nearest q_near (default: the measured joints);
        KinematicsError if the point is outside the workspace or the joint limits."""
        if q_near is None:
            try:
                q_near = np.asarray(self._rcall("getActualQ"))
            except RobotError:
                q_near = np.zeros(6)
        return self.workspace.solve(self.target_pose_base(p_world), q_near, self.tcp)

    # ------------------------------------------------------------------ Robot API
    async def connect(self) -> None:
        try:
            await self._blocking(self._open)
        except RuntimeError as e:
            raise RobotError(f"{self.robot_id}: cannot reach the UR controller at {self.host}: "
                             f"{e}") from e
        if self.rate_hz <= 0:
            self.rate_hz = 500.0  # e-Series and the emulator; set rate_hz = 125 for a CB3
        self._link_ok = True
        self._last_ts_change = time.monotonic()
        self.mode = "ready"
        self._stop.clear()
        for target, name in ((self._servo_loop, "servo"), (self._supervise, "supervisor")):
            th = threading.Thread(target=target, daemon=True, name=f"ur-{self.robot_id}-{name}")
            th.start()
            self._threads.append(th)
        self._event(f"connected to {self.host} ({self.model.name})")

    async def prepare(self, start: Setpoint) -> None:
        """Move (moveL, blocking until the controller says done) to the start point."""
        self.limits.check(start)
        p = np.asarray(start.position, dtype=float)
        try:
            q_now = np.asarray(self._rcall("getActualQ"))
            self.workspace.solve(self.target_pose_base(p), q_now, self.tcp)
        except K.KinematicsError as e:
            self._reject(f"start point unreachable: {e}")
        with self._lock:
            self._streaming = False
            self._gen += 1
            self._sp = None
        pose = list(self.target_pose_base(p))

        def move() -> bool:
            # a blocking moveL sends no RTDE input for seconds: the controller watchdog would
            # pause the program, so it is off for the move and set again afterwards
            with self._io_lock:
                self._c.servoStop()
                if self.watchdog_hz > 0:
                    self._c.setWatchdog(0.0)
                ok = bool(self._c.moveL(pose, self.move_speed, self.move_accel))
                if self.watchdog_hz > 0 and self._c.isProgramRunning():
                    self._c.setWatchdog(self.watchdog_hz)
                return ok

        if not await self._blocking(move):
            raise RobotError(f"{self.robot_id}: moveL to the start {p.round(3).tolist()} failed "
                             f"({self._safety_text()})")
        self._q_cmd = None
        self.mode = "ready"

    def _reject(self, why: str) -> None:
        self.counters["rejected"] += 1
        self.last_rejection = why
        raise SetpointRejected(f"{self.robot_id}: {why}")

    def check_setpoint(self, sp: Setpoint, now: float | None = None) -> np.ndarray:
        """Every check a setpoint must pass before it may reach the arm; returns its joints."""
        try:
            self.limits.check(sp)
        except SetpointRejected as e:
            self._reject(str(e))
        now = time.monotonic() if now is None else now
        if now > sp.deadline:
            self._reject(f"setpoint expired {now - sp.deadline:.3f} s ago")
        p = np.asarray(sp.position, dtype=float)
        near = self._q_sp
        if near is None:
            with contextlib.suppress(RobotError):
                near = np.asarray(self._rcall("getActualQ"))
        try:
            q = self.solve(p, near)
        except K.KinematicsError as e:
            self._reject(f"unreachable: {e}")
        # joint speeds the setpoint velocity needs
        v_base = world_to_base_vector(self.base, sp.velocity)
        j = K.jacobian(self.model, q, self.tcp)
        qd = np.linalg.lstsq(j, np.concatenate([v_base, np.zeros(3)]), rcond=None)[0]
        a_base = world_to_base_vector(self.base, sp.acceleration)
        self._check_rates = (qd, np.linalg.lstsq(j, np.concatenate([a_base, np.zeros(3)]),
                                                 rcond=None)[0])
        ratio = np.abs(qd) / np.asarray(self.model.qd_max)
        if np.max(ratio) > self.joint_speed_margin:
            i = int(np.argmax(ratio))
            self._reject(f"too fast near a singularity: joint {i} would need {abs(qd[i]):.2f} "
                         f"rad/s (> {self.joint_speed_margin:.0%} of {self.model.qd_max[i]:.2f})")
        tcp = None
        if self._link_ok:
            with contextlib.suppress(RobotError):
                tcp = np.asarray(self._rcall("getActualTCPPose"))
        if tcp is not None:
            tcp_world = base_to_world(self.base, tcp[:3])
            jump = float(np.linalg.norm(p - tcp_world))
            if jump > self.max_jump_m:
                self._reject(f"setpoint {jump:.3f} m away from the TCP (> {self.max_jump_m} m); "
                             "prepare() to move there first")
        return q

    async def send(self, sp: Setpoint) -> None:
        if self.mode in ("protective-stop", "emergency-stop", "link-lost", "recovering",
                         "restarting"):
            self._reject(f"arm not available ({self.mode})")
        if self._c is None:
            raise RobotError(f"{self.robot_id}: not connected; call connect() first")
        q = self.check_setpoint(sp)
        with self._lock:
            self._sp = Setpoint(
                position=np.array(sp.position, dtype=float),
                velocity=np.array(sp.velocity, dtype=float),
                acceleration=np.array(sp.acceleration, dtype=float),
                t_meas=sp.t_meas, deadline=sp.deadline,
            )
            self._sp_t = time.monotonic()
            self._q_sp = q
            self._qd_sp, self._qdd_sp = self._check_rates
            self.counters["setpoints"] += 1
            if not self._streaming:
                self._streaming = True
                self.mode = "servo"

    async def hold(self) -> None:
        with self._lock:
            self._streaming = False
            self._sp = None
            self._gen += 1
        await self._blocking(self._servo_stop, "hold")

    async def finish(self) -> None:
        with self._lock:
            self._streaming = False
            self._gen += 1
            self._sp = None
            self.mode = "finishing"  # the script is ended on purpose: no restart
        if self._c is None:
            return

        def stop() -> None:
            with self._io_lock:
                with contextlib.suppress(RuntimeError):
                    self._c.servoStop()
                with contextlib.suppress(RuntimeError):
                    self._c.stopScript()

        await self._blocking(stop)
        self.mode = "finished"

    async def state(self) -> RobotState:
        return self.read_state()

    def read_state(self) -> RobotState:
        """The latest RTDE state: TCP position/velocity in the world, the rest as extras."""
        now = time.monotonic()
        with self._r_lock:
            r = self._r
            if r is None:
                return RobotState(t=now, position=np.full(3, np.nan),
                                  velocity=np.full(3, np.nan), mode=self.mode, ok=False)
            pose = np.asarray(r.getActualTCPPose())
            speed = np.asarray(r.getActualTCPSpeed())
            wrench = np.asarray(r.getActualTCPForce())
            q = np.asarray(r.getActualQ())
            qd = np.asarray(r.getActualQd())
            bits = int(r.getSafetyStatusBits())
            ts = float(r.getTimestamp())
            status = int(r.getRobotStatus())
            velocity = base_to_world_vector(self.base, speed[:3])
            # on the controller's clock: the same RTDE sample read twice adds nothing
            acceleration = self._accel.update(ts, velocity)
        ok = self.mode in ("ready", "servo", "hold") and self._link_ok
        return RobotState(
            t=now,
            position=base_to_world(self.base, pose[:3]),
            velocity=velocity,
            mode=self.mode,
            ok=ok,
            extras={
                "type": "ur",
                "model": self.model.name,
                "acceleration": acceleration.tolist(),
                "tcp_pose_base": pose.tolist(),
                "tcp_speed_base": speed.tolist(),
                "tcp_wrench_base": wrench.tolist(),
                "tcp_force_world": base_to_world_vector(self.base, wrench[:3]).tolist(),
                "q": q.tolist(),
                "qd": qd.tolist(),
                "speed": float(np.linalg.norm(speed[:3])),
                "controller_time": ts,
                "safety_status_bits": bits,
                "safety": self._safety_text(bits),
                "program_running": bool(status & BIT_PROGRAM_RUNNING),
                "counters": dict(self.counters),
                "last_rejection": self.last_rejection,
            },
        )

    async def recover(self) -> bool:
        """Protective stop recovery through the dashboard, then a fresh control script."""
        return bool(await self._blocking(self._recover))

    async def close(self) -> None:
        self._stop.set()
        for th in self._threads:
            await self._blocking(th.join, 10.0)
        alive = [th.name for th in self._threads if th.is_alive()]
        self._threads.clear()
        r, c = self._take_interfaces()
        if r is None and c is None:
            self.mode = "disconnected"
            return
        await self._blocking(self._drop, c, r)
        # ur_rtde objects must not be destroyed while a thread may still use them (their
        # destructors join C++ threads): keep them referenced if one of ours is still alive
        _KEEP_ALIVE.append((r, c)) if alive else None
        self.mode = "disconnected"
        if alive:
            self._event(f"threads still running at close: {alive}")

    # ------------------------------------------------------------------ threads
    def _safety_text(self, bits: int | None = None) -> str:
        if bits is None:
            try:
                bits = int(self._rcall("getSafetyStatusBits"))
            except RobotError:
                bits = 0
            except RuntimeError:
                return "unknown"
        if bits & (BIT_ESTOP | BIT_ROBOT_ESTOP | BIT_SYSTEM_ESTOP):
            return "emergency stop"
        if bits & BIT_PROTECTIVE:
            return "protective stop"
        return "normal" if bits & 1 else f"bits 0x{bits:x}"

    def _servo_stop(self, why: str) -> None:
        if self._c is None:
            return
        try:
            with self._io_lock, time_sharing():  # it waits for the controller's answer
                if self._c is None:
                    return
                self._c.servoStop()
        except RuntimeError as e:
            self._event(f"servoStop failed ({why}): {e}")
            return
        self._q_cmd = None
        if self.mode == "servo":
            self.mode = "hold"
        self._event(f"servo stop ({why})")

    def _servo_loop(self) -> None:
        """Stream servoJ/servoL at the controller rate; servo stop when the setpoints go stale."""
        period = 1.0 / self.rate_hz
        t_next = time.monotonic()
        t_sent = 0.0
        while not self._stop.is_set():
            t_next += period
            if self._park:  # the supervisor replaces the interfaces: touch nothing
                self._parked.set()
                t_sent = 0.0
                time.sleep(period)
                t_next = time.monotonic()
                continue
            with self._lock:
                sp, t_sp, streaming, gen = self._sp, self._sp_t, self._streaming, self._gen
            if not streaming:
                t_sent = 0.0
            c = self._c
            if streaming and sp is not None and c is not None and self._link_ok:
                now = time.monotonic()
                if now - t_sp > self.setpoint_timeout_s or now > sp.deadline:
                    with self._lock:
                        self._streaming = False
                        self._gen += 1
                        self._sp = None
                    self.counters["stale_holds"] += 1
                    self._servo_stop(f"no fresh setpoint for {now - t_sp:.3f} s")
                else:
                    # t of the servo command = the real time since the last one: the controller
                    # then sees a consistent target velocity even when this thread stalls
                    step = min(max(now - t_sent, period), 0.05) if t_sent > 0 else period
                    t_sent = now
                    self._stream_one(c, sp, min(now - t_sp, self.extrapolate_max_s), step, gen)
            elif c is not None and self._link_ok and self.watchdog_hz > 0 and \
                    self.mode in ("ready", "hold", "servo"):
                # not in a protective stop or a recovery: with no script to answer, ur_rtde's
                # kick waits for it in its busy loop (time-shared all the same)
                try:
                    alive = self._link_alive(c)  # before _io_lock (lock order: r, then io)
                    with self._io_lock, time_sharing():
                        if alive and c is self._c and not self._park:
                            c.kickWatchdog()
                except RuntimeError:
                    pass
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.05:
                t_next = time.monotonic()

    def _stream_one(
        self, c: Any, sp: Setpoint, dt: float, period: float, gen: int | None = None
    ) -> None:
        # extrapolated in joint space from the setpoint's checked IK solution and its joint
        # rates (J^-1 v, J^-1 a; dt <= extrapolate_max_s, the dropped Jdot qd term is < 1 mm):
        # an IK solve at 500 Hz took ~1-1.5 ms of GIL each, most of a core, and starved the
        # service's own thread on a loaded machine (late setpoints -> stalls -> catch-up)
        with self._lock:
            q_sp, qd_sp, qdd_sp = self._q_sp, self._qd_sp, self._qdd_sp
        try:
            if q_sp is None:
                raise K.KinematicsError("no checked setpoint")
            q = q_sp + qd_sp * dt + 0.5 * qdd_sp * dt * dt
            p = sp.position + sp.velocity * dt + 0.5 * sp.acceleration * dt * dt
            why = self.workspace.check_position(world_to_base(self.base, p)) or \
                K.joint_limit_violation(self.model, q)
            if why:
                raise K.KinematicsError(why)
        except K.KinematicsError as e:
            with self._lock:
                self._streaming = False
                self._gen += 1
                self._sp = None
            self.counters["servo_failures"] += 1
            self._servo_stop(f"extrapolated target left the workspace: {e}")
            return
        if self.servo_smoothing:
            q = self._smooth(q, period, qd_sp + qdd_sp * dt)
        if not self._link_alive(c):  # before _io_lock: the locks are taken r, then io
            return
        try:
            with self._io_lock:
                if gen is not None and gen != self._gen:
                    return  # the stream was stopped meanwhile
                if c is not self._c or self._park:
                    return  # the interface is being replaced (reconnect)
                if self.servo_mode == "servoj":
                    ok = c.servoJ(list(q), 0.5, 0.5, period, self.lookahead_s, self.gain)
                else:
                    # the pose of the (checked, smoothed) joint target: same safety as servoJ
                    pose = list(K.fk_pose(self.model, q, self.tcp))
                    ok = c.servoL(pose, 0.5, 0.5, period, self.lookahead_s, self.gain)
        except RuntimeError as e:
            ok = False
            self._event(f"servo command failed: {e}")
        if ok:
            self._qd_cmd = (q - self._q_cmd) / period if self._q_cmd is not None else np.zeros(6)
            self._q_cmd = q
            self.counters["servo_cmds"] += 1
        else:
            self.counters["servo_failures"] += 1

    def _link_alive(self, c: Any) -> bool:
        """Whether both RTDE connections are up, checked right before every control call: on a
        broken socket ur_rtde's own in-call reconnect races its receive thread (a segfault in
        1.6.5), so a dead link gets no call at all and is handed to the supervisor at once."""
        try:
            alive = bool(c.isConnected()) and bool(self._rcall("isConnected"))
        except (RuntimeError, RobotError):
            alive = False
        if not alive and self._link_ok:
            self._link_lost("RTDE connection closed")
        return alive

    def _link_lost(self, why: str) -> None:
        """Stop streaming and hand the link to the supervisor's reconnect."""
        self._link_ok = False
        self.counters["link_losses"] += 1
        with self._lock:
            self._streaming = False
            self._gen += 1
            self._sp = None
        self.mode = "link-lost"
        self._event(f"link lost ({why}): streaming stopped, reconnecting")

    def _smooth(self, q_des: np.ndarray, step: float,
                qd_ref: np.ndarray | None = None) -> np.ndarray:
        """Never stream what the arm cannot follow: the joint target moves at most at
        `servo_speed_frac` of each joint's speed limit and changes its rate by at most
        `servo_accel` rad/s^2. In normal tracking it passes q_des through (moving at the
        setpoint's own joint rate qd_ref); after a stall (a late setpoint, a loaded machine)
        it closes the gap along a braking curve, v = qd_ref + sign(e) min(|e|/step,
        sqrt(2 a_b |e|)) with a_b = servo_accel / 2, so the command arrives without
        overshoot. (The former rule, v = e/step clipped to the acceleration bound, is a
        bang-bang loop without braking: after a catch-up it overshot by v^2/2a, ~9 deg at the
        elbow, and kept oscillating; near the workspace edge that swung the TCP 10 cm up and
        down until the elbow hit its speed limit: a protective stop.)
        Why 0.7 of the speed limit and not 0.9: an arm catching up with a target that moves
        at v overshoots v (a critically damped servo with velocity feed-forward by e^-2,
        ~14 %; more where the drives saturate): with 0.9 every catch-up after a stall of
        >= 50 ms tripped the shoulder's speed limit in the emulator; 0.7 peaks at ~0.91 of the
        limit, and the walk needs <= 0.6."""
        if self._q_cmd is None:
            try:
                q_prev = np.asarray(self._rcall("getActualQ"))
            except (RobotError, RuntimeError):
                q_prev = q_des
            v_prev = np.zeros(6)
        else:
            q_prev, v_prev = self._q_cmd, self._qd_cmd
        ref = np.zeros(6) if qd_ref is None else np.asarray(qd_ref, dtype=float)
        vmax = self.servo_speed_frac * np.asarray(self.model.qd_max)
        e = q_des - (q_prev + ref * step)  # what is left if the command moves at qd_ref
        close = np.minimum(np.abs(e) / step, np.sqrt(self.servo_accel * np.abs(e)))
        v = np.clip(ref + np.sign(e) * close, -vmax, vmax)
        dv = self.servo_accel * step
        v = np.clip(v, v_prev - dv, v_prev + dv)
        if np.any(np.abs(q_prev + v * step - q_des) > 1e-6):
            self.counters["servo_limited"] += 1
        return q_prev + v * step

    def _supervise(self) -> None:
        """Watch safety, link and program; recover a protective stop, reconnect a lost link.
        In the time-sharing class: its recoveries and reconnects wait on the controller."""
        with time_sharing():
            self._supervise_loop()

    def _supervise_loop(self) -> None:
        last_try = 0.0
        last_loop = time.monotonic()
        while not self._stop.is_set():
            time.sleep(0.02)
            now = time.monotonic()
            if not self._link_ok and self._r is None and self._c is None:
                # the interfaces were taken down by a reconnect that failed: try again
                if now - last_try >= self.reconnect_period_s:
                    last_try = now
                    self._reconnect()
                continue
            if self._r is None:
                continue
            if now - last_loop > 0.5 * self.link_timeout_s:
                # this thread itself was not scheduled: no evidence about the link
                self._last_ts_change = now
            last_loop = now
            try:
                with self._r_lock:
                    r = self._r
                    if r is None:
                        continue
                    connected = bool(r.isConnected())
                    ts = float(r.getTimestamp())
                    bits = int(r.getSafetyStatusBits())
            except RuntimeError:
                connected, ts, bits = False, self._last_ts, 0
            if ts != self._last_ts:
                self._last_ts, self._last_ts_change = ts, now
            stale = now - self._last_ts_change > self.link_timeout_s
            if (not connected or stale) and self._link_ok:
                self._link_lost("RTDE data stale")
            if not self._link_ok:
                if now - last_try >= self.reconnect_period_s:
                    last_try = now
                    self._reconnect()
                continue
            if bits & (BIT_ESTOP | BIT_ROBOT_ESTOP | BIT_SYSTEM_ESTOP):
                if self.mode != "emergency-stop":
                    with self._lock:
                        self._streaming = False
                        self._gen += 1
                        self._sp = None
                    self.mode = "emergency-stop"
                    self._event("EMERGENCY STOP detected: needs a person to release it")
                continue
            if bits & BIT_PROTECTIVE:
                if self.mode not in ("protective-stop", "recovering"):
                    with self._lock:
                        self._streaming = False
                        self._gen += 1
                        self._sp = None
                    self.counters["protective_stops"] += 1
                    self.mode = "protective-stop"
                    self._event("PROTECTIVE STOP detected")
                if self.auto_recover and self.mode == "protective-stop" and \
                        self._recoveries < self.max_recoveries:
                    self._recover()
                continue
            if self.mode == "emergency-stop":
                self.mode = "hold"
                self._event("emergency stop released")
            try:
                running = bool(int(self._rcall("getRobotStatus")) & BIT_PROGRAM_RUNNING)
                powered = int(self._rcall("getRobotMode")) == 7  # RUNNING: powered, no brakes
            except (RuntimeError, RobotError):
                running, powered = True, False
            if not running and powered and self.mode in ("ready", "servo", "hold"):
                # our control script ended under us (the controller's RTDE watchdog, a
                # dashboard stop): hold, then a fresh script
                with self._lock:
                    self._streaming = False
                    self._gen += 1
                    self._sp = None
                self.counters["script_restarts"] += 1
                self.mode = "restarting"
                self._event("control script not running: restarting it")
                self._restart_script()

    def _recover(self) -> bool:
        """close safety popup, unlock protective stop (retried: a UR allows it only 5 s after
        the stop), then a fresh control script and our TCP/watchdog."""
        self.mode = "recovering"
        self._recoveries += 1
        t_end = time.monotonic() + self.unlock_timeout_s
        unlocked = False
        while time.monotonic() < t_end and not self._stop.is_set():
            try:
                answers = self.dashboard.command("close safety popup", "unlock protective stop")
            except OSError as e:
                answers = [str(e)]
            if any("releasing" in a.lower() for a in answers[1:]):
                time.sleep(0.1)
                with contextlib.suppress(RobotError, RuntimeError):
                    if not int(self._rcall("getSafetyStatusBits")) & BIT_PROTECTIVE:
                        unlocked = True
                if unlocked:
                    break
            time.sleep(0.5)
        if not unlocked:
            self.mode = "protective-stop"
            self._event("protective stop NOT recovered (unlock refused)")
            return False
        try:
            with self._io_lock:
                ok = bool(self._c.reuploadScript())
            self._wait_program(5.0)
            self._configure_program()
        except (RuntimeError, RobotError) as e:
            self.mode = "protective-stop"
            self._event(f"protective stop unlocked but the control script did not restart: {e}")
            return False
        self.counters["recoveries"] += 1
        self.mode = "hold"
        self._event(f"protective stop recovered (script re-uploaded: {ok})")
        return True

    def _restart_script(self) -> bool:
        try:
            with self._io_lock:
                self._c.reuploadScript()
            self._wait_program(5.0)
            self._configure_program()
        except (RuntimeError, RobotError) as e:
            self._event(f"control script restart failed: {e}")
            self.mode = "hold"  # retried by the next supervisor pass
            return False
        self.mode = "hold"
        self._event("control script restarted")
        return True

    def _wait_program(self, timeout: float) -> None:
        """Until the control script runs (or timeout), one locked query at a time."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not self._stop.is_set():
            with self._io_lock:
                if self._c is None or self._c.isProgramRunning():
                    return
            time.sleep(0.02)

    def _reconnect(self) -> None:
        """Fresh RTDE interfaces after a lost link: park the servo stream, detach and
        disconnect the old interfaces (no thread calls into them any more), build new ones
        (which upload a fresh control script), configure it, resume."""
        if self._stop.is_set():
            return
        self._parked.clear()
        self._park = True
        try:
            self._parked.wait(0.2)  # the servo thread idles (its calls also re-check)
            r, c = self._take_interfaces()
            self._drop(c, r)
            del r, c  # destroyed here, after their disconnect, by this thread only
            try:
                self._open()
            except (RuntimeError, RobotError) as e:
                r, c = self._take_interfaces()  # a half-open pair: drop it as well
                self._drop(c, r)
                self._event(f"reconnect failed: {e}")
                return
            self._last_ts_change = time.monotonic()
            self._link_ok = True
            self.counters["reconnects"] += 1
            self.mode = "hold"
            self._event("link restored (fresh RTDE interfaces, control script restarted)")
        finally:
            self._park = False
