"""A UR e-Series / CB3 controller emulator that ur_rtde cannot tell from a real one, for what we
use.

Servers, on the standard ports of one host address (ur_rtde does not let the client choose them,
so two arms are two emulators on two loopback addresses, 127.0.0.1 and 127.0.0.2):

- 30004 RTDE: protocol 2, controller version, output/input recipes, start/pause, data packages
  at the requested rate (500 Hz max).
- 29999 dashboard: the text protocol (PolyscopeVersion, robotmode, safetystatus, unlock protective
  stop, power on, brake release, play/stop/pause, programState, is in remote control, ...).
- 30003 script: accepts a URScript program. The ur_rtde control script is recognised and its
  register mailbox is executed natively: the script says ready with output_int_register_0 = 1,
  the client writes the command id in input_int_register_0 with the arguments in the
  input_double_registers, the script writes 2 when the command is done (a move only when the
  simulated motion has ended); streaming commands (servoJ/L, speedJ/L) stay ready.

The world hooks: `add_tick_hook(fn)` is called every controller tick with (t, snapshot), so a
SITL world reads the TCP at 500 Hz (caging: the TCP drives C); `set_tcp_wrench(w)` feeds the
force of the object on the TCP into actual_TCP_force. Fault injection: `drop_link(seconds)`,
`protective_stop(reason)`, `emergency_stop()`.
"""

from __future__ import annotations

import contextlib
import logging
import re
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from firmware_bridge import ur_kinematics as K
from sim.ur_emulator import rtde_protocol as P
from sim.ur_emulator.arm import ArmSim

log = logging.getLogger("rockwalk.ur_emulator")

RTDE_PORT = 30004
DASHBOARD_PORT = 29999
SCRIPT_PORT = 30003
RATE_HZ = 500.0

# ur_rtde command ids (RTDE::RobotCommand::Type), seen on the wire from ur_rtde 1.6.5
CMD_NAMES: dict[int, str] = {
    0: "no_cmd", 1: "moveJ", 2: "moveJ_IK", 3: "moveL", 4: "moveL_FK", 6: "forceMode",
    7: "forceModeStop", 8: "zeroFtSensor", 9: "speedJ", 10: "speedL", 11: "servoJ",
    12: "servoC", 15: "speedStop", 16: "servoStop", 17: "setPayload", 18: "teachMode",
    19: "endTeachMode", 24: "servoL", 26: "getStepTime", 29: "setTcp",
    30: "getInverseKinematics", 31: "triggerProtectiveStop", 33: "stopL", 34: "stopJ",
    35: "setWatchdog", 36: "isPoseWithinSafetyLimits", 37: "isJointsWithinSafetyLimits",
    40: "getTCPOffset", 44: "getForwardKinematics", 46: "getInverseKinematics_default",
    47: "isSteady", 255: "stopScript",
}
# commands the control script processes every cycle without signalling 'done'
STREAMING = {24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}

RUNTIME_STOPPED, RUNTIME_PLAYING, RUNTIME_PAUSED = 1, 2, 4
ROBOT_MODE = {"POWER_OFF": 3, "POWER_ON": 4, "IDLE": 5, "RUNNING": 7}
SAFETY_NORMAL, SAFETY_PROTECTIVE, SAFETY_ROBOT_ESTOP = 1, 3, 7

HOME_Q = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])


@dataclass
class Snapshot:
    """What a world hook sees each tick (base frame, SI)."""

    t: float
    q: np.ndarray
    qd: np.ndarray
    tcp_pose: np.ndarray  # base frame [x, y, z, rx, ry, rz]
    tcp_speed: np.ndarray  # base frame twist
    safety_mode: int
    program_running: bool
    motion: str
    tcp_world: np.ndarray | None = None  # TCP position in the world (the base calibration)
    tcp_velocity_world: np.ndarray | None = None


@dataclass
class _RtdeClient:
    sock: socket.socket
    addr: Any
    outputs: P.Recipe | None = None
    output_every: int = 1
    inputs: dict[int, P.Recipe] = field(default_factory=dict)
    started: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock)
    alive: bool = True
    last_sent: int = 0


class URControllerEmulator:
    """One emulated UR controller on `host` (standard ports unless told otherwise)."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        model: str = "ur10",
        q0: np.ndarray | None = None,
        rtde_port: int = RTDE_PORT,
        dashboard_port: int = DASHBOARD_PORT,
        script_port: int = SCRIPT_PORT,
        controller_version: tuple[int, int, int, int] = (5, 11, 1, 108318),
        serial_number: str = "20185500001",
        unlock_delay_s: float = 5.0,
        program_start_delay_s: float = 0.05,
        force_limit_n: float = 150.0,
        powered: bool = True,
        base_position: tuple[float, float, float] = (0.0, 0.0, 0.0),
        base_rotation: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.host = host
        self.model = K.get_model(model)
        self.ports = {"rtde": rtde_port, "dashboard": dashboard_port, "script": script_port}
        self.version = controller_version
        self.serial_number = serial_number
        self.unlock_delay_s = unlock_delay_s
        self.program_start_delay_s = program_start_delay_s
        self.force_limit_n = force_limit_n
        self.arm = ArmSim(self.model, HOME_Q if q0 is None else q0)
        # where this arm stands in the SITL world (p_world = R p_base + t), for the hooks
        self.base_t = np.asarray(base_position, dtype=float)
        self.base_r = K.rotvec_to_matrix(np.asarray(base_rotation, dtype=float))
        self.lock = threading.RLock()
        self.t = 0.0
        self.tick_count = 0
        # controller state
        self.robot_mode = ROBOT_MODE["RUNNING"] if powered else ROBOT_MODE["POWER_OFF"]
        self.safety_mode = SAFETY_NORMAL
        self.safety_reason = ""
        self.safety_t = 0.0
        self.runtime_state = RUNTIME_STOPPED
        self.program_kind = ""  # "rtde_control" or "other"
        self.program_start_at: float | None = None
        self.reg_offset = 0
        self.executing = False
        self.exec_cmd = 0
        self.watchdog_hz = 0.0
        self.watchdog_var = "input_int_register_0"
        self.watchdog_last = 0.0
        self.popup_open = False
        self.wrench = np.zeros(6)
        self.in_regs: dict[str, Any] = {}
        self.out_int = [0] * 48
        self.out_double = [0.0] * 48
        self.input_seen: dict[str, float] = {}
        self.input_packages: dict[int, int] = {}  # per input recipe id
        self.stream_packets = 0  # servoJ/servoL packets received
        self.stream_clock = 0.0  # the client's servo clock: sum of the packets' servo time t
        self.servo_trace: deque[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = deque(
            maxlen=50)  # the last servo commands as processed (t, x, q, qd): for diagnosis
        # logs
        self.command_log: list[tuple[float, int, str]] = []
        self.unknown_commands: dict[int, int] = {}
        self.scripts: list[str] = []
        self.dashboard_log: list[str] = []
        self.events: list[tuple[float, str]] = []
        self.protective_stops = 0
        # one record per protective stop that a limit tripped: which joint, which limit, the
        # arm's pose, the servo target and the last servo commands (fault_report())
        self.fault_reports: list[dict[str, Any]] = []
        self._hooks: list[Callable[[float, Snapshot], None]] = []
        self._clients: list[_RtdeClient] = []
        self._conns: list[socket.socket] = []
        self._listeners: list[socket.socket] = []
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._link_down_until = 0.0
        self.rate_hz = RATE_HZ
        self.late_ticks = 0
        # controller time at which this emulator itself last ran late (descheduled): inputs
        # the client sent meanwhile may sit unread in our sockets, so the RTDE watchdog
        # measures silence only from then on (a real controller is never descheduled)
        self.stalled_at = -1.0
        self._pose_cache = self.arm.tcp_pose()
        self._speed_cache = self.arm.tcp_speed()
        self._pose_tick = self._speed_tick = 0
        self._getters: dict[int, list[Callable[[], Any]]] = {}

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> URControllerEmulator:
        """Bind the three ports (OSError if one is taken) and start the 500 Hz tick."""
        try:
            for name in ("rtde", "dashboard", "script"):
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((self.host, self.ports[name]))
                s.listen(8)
                s.settimeout(0.2)
                self._listeners.append(s)
                th = threading.Thread(
                    target=self._accept_loop, args=(s, name), daemon=True,
                    name=f"ur-emu-{self.host}-{name}",
                )
                self._threads.append(th)
        except OSError:
            for s in self._listeners:
                s.close()
            self._listeners.clear()
            self._threads.clear()
            raise
        tick = threading.Thread(target=self._tick_loop, daemon=True, name=f"ur-emu-{self.host}")
        self._threads.append(tick)
        for th in self._threads:
            th.start()
        self._event(f"controller up on {self.host} ({self.model.name})")
        return self

    def stop(self) -> None:
        self._stop.set()
        for s in list(self._listeners):
            with contextlib.suppress(OSError):
                s.close()
        self._close_all_connections()
        for th in self._threads:
            th.join(timeout=2.0)

    def __enter__(self) -> URControllerEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ world hooks
    def add_tick_hook(self, fn: Callable[[float, Snapshot], None]) -> None:
        """fn(t, snapshot) is called after every controller tick (keep it short)."""
        self._hooks.append(fn)

    def set_tcp_wrench_world(self, force: np.ndarray, torque: np.ndarray | None = None) -> None:
        """The object's force (and torque) on the TCP in the world frame."""
        f = self.base_r.T @ np.asarray(force, dtype=float)
        tq = self.base_r.T @ (np.zeros(3) if torque is None else np.asarray(torque, dtype=float))
        self.set_tcp_wrench(np.concatenate([f, tq]))

    def set_tcp_wrench(self, wrench: np.ndarray) -> None:
        """The force/torque of the world on the TCP, base frame [Fx,Fy,Fz,Tx,Ty,Tz]."""
        w = np.asarray(wrench, dtype=float)
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            raise ValueError(f"a TCP wrench is 6 finite numbers, got {w!r}")
        with self.lock:
            self.wrench = w.copy()

    def snapshot(self) -> Snapshot:
        with self.lock:
            pose, speed = self._tcp_pose().copy(), self._tcp_speed().copy()
            return Snapshot(
                t=self.t, q=self.arm.q.copy(), qd=self.arm.qd.copy(),
                tcp_pose=pose, tcp_speed=speed,
                safety_mode=self.safety_mode, program_running=self.program_running,
                motion=self.arm.motion.kind,
                tcp_world=self.base_r @ pose[:3] + self.base_t,
                tcp_velocity_world=self.base_r @ speed[:3],
            )

    @property
    def program_running(self) -> bool:
        return self.runtime_state == RUNTIME_PLAYING

    # ------------------------------------------------------------------ faults
    def protective_stop(self, reason: str) -> None:
        """Stop the arm and the program, as the safety system does."""
        with self.lock:
            self.arm.halt()
            self.arm.fault = reason
            self.safety_mode = SAFETY_PROTECTIVE
            self.safety_reason = reason
            self.safety_t = self.t
            self.protective_stops += 1
            self._end_program("protective stop")
            self.popup_open = True
        self._event(f"PROTECTIVE STOP: {reason}")

    def _fault_report(self, why: str) -> str:
        """Record what tripped a limit (the arm as it was in that tick) in fault_reports and
        return the reason with the pose: a real controller logs the joint and the limit, the
        pose tells which part of the C target the arm could not follow."""
        arm = self.arm
        m = arm.motion
        tcp_w = self.base_r @ arm.tcp_pose()[:3] + self.base_t
        target_q = m.target_q if m.target_q is not None else arm.q
        target_w = self.base_r @ K.fk(self.model, target_q, arm.tcp)[:3, 3] + self.base_t
        v_w = self.base_r @ arm.tcp_speed()[:3]
        ratio = np.abs(arm.qd) / arm.qd_max
        rep: dict[str, Any] = {
            "t": self.t, "reason": why, "motion": m.kind,
            "q": arm.q.tolist(), "qd": arm.qd.tolist(), "qdd": arm.qdd.tolist(),
            "qd_over_limit": ratio.tolist(),
            "target_q": np.asarray(target_q).tolist(),
            "target_qd": (m.target_qd if m.target_qd is not None else np.zeros(6)).tolist(),
            "tcp_world": tcp_w.tolist(), "tcp_velocity_world": v_w.tolist(),
            "target_tcp_world": target_w.tolist(),
            "servo": {"lookahead": m.lookahead, "gain": m.gain, "servo_time": m.servo_time},
            "servo_trace": [{"t": t, "x": np.asarray(x).tolist(), "q": np.asarray(q).tolist(),
                             "qd": np.asarray(qd).tolist()} for t, x, q, qd in self.servo_trace],
        }
        self.fault_reports.append(rep)
        deg = np.degrees(arm.q).round(1).tolist()
        return (f"{why} ({m.kind}; q {deg} deg; |qd|/limit {ratio.round(2).tolist()}; TCP "
                f"{tcp_w.round(3).tolist()} m at {v_w.round(2).tolist()} m/s, servo target "
                f"{target_w.round(3).tolist()} m, world frame)")

    def events_since(self, n: int) -> list[tuple[float, str]]:
        """The events after the first n (a supervisor polls them into its log)."""
        with self.lock:
            return list(self.events[n:])

    def emergency_stop(self) -> None:
        with self.lock:
            self.arm.halt()
            self.safety_mode = SAFETY_ROBOT_ESTOP
            self.safety_reason = "emergency stop button"
            self.safety_t = self.t
            self.robot_mode = ROBOT_MODE["POWER_OFF"]
            self._end_program("emergency stop")
        self._event("EMERGENCY STOP")

    def release_emergency_stop(self) -> None:
        with self.lock:
            if self.safety_mode == SAFETY_ROBOT_ESTOP:
                self.safety_mode = SAFETY_NORMAL
                self.safety_reason = ""
        self._event("emergency stop released (power on + brake release to continue)")

    def drop_link(self, seconds: float) -> None:
        """Cut every connection and refuse new ones for `seconds` (a cable pulled)."""
        self._link_down_until = time.monotonic() + seconds
        self._close_all_connections()
        self._event(f"link dropped for {seconds:.2f} s")

    # ------------------------------------------------------------------ internals
    def _event(self, msg: str) -> None:
        self.events.append((self.t, msg))
        log.info("[%s] %s", self.host, msg)

    def _end_program(self, why: str) -> None:
        if self.runtime_state != RUNTIME_STOPPED:
            self._event(f"program stopped ({why})")
        self.runtime_state = RUNTIME_STOPPED
        self.program_start_at = None
        self.executing = False
        if self.arm.motion.kind not in ("idle", "stop"):
            self.arm.stop(self.t, 4.0)

    def _close_all_connections(self) -> None:
        for c in list(self._clients):
            c.alive = False
        for s in list(self._conns):
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            with contextlib.suppress(OSError):
                s.close()
        self._conns.clear()
        self._clients.clear()

    def _accept_loop(self, lsock: socket.socket, name: str) -> None:
        while not self._stop.is_set():
            try:
                conn, addr = lsock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            if time.monotonic() < self._link_down_until:
                conn.close()
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._conns.append(conn)
            target = {"rtde": self._rtde_conn, "dashboard": self._dashboard_conn,
                      "script": self._script_conn}[name]
            threading.Thread(target=target, args=(conn, addr), daemon=True).start()

    # ---- RTDE
    @staticmethod
    def _recv_exact(sock: socket.socket, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = sock.recv(n - len(buf))
            if not chunk:
                raise ConnectionError("peer closed")
            buf += chunk
        return buf

    def _rtde_conn(self, sock: socket.socket, addr: Any) -> None:
        client = _RtdeClient(sock=sock, addr=addr)
        self._clients.append(client)
        try:
            while not self._stop.is_set() and client.alive:
                size, ptype = P.HEADER.unpack(self._recv_exact(sock, 3))
                payload = self._recv_exact(sock, size - 3) if size > 3 else b""
                reply = self._rtde_handle(client, ptype, payload)
                if reply:
                    with client.lock:
                        sock.sendall(reply)
        except (ConnectionError, OSError, struct.error):
            pass
        finally:
            client.alive = False
            with contextlib.suppress(ValueError):
                self._clients.remove(client)
            with contextlib.suppress(OSError):
                sock.close()

    def _rtde_handle(self, client: _RtdeClient, ptype: int, payload: bytes) -> bytes:
        if ptype == P.REQUEST_PROTOCOL_VERSION:
            (ver,) = struct.unpack(">H", payload[:2])
            return P.packet(ptype, bytes([1 if ver in (1, 2) else 0]))
        if ptype == P.GET_URCONTROL_VERSION:
            return P.packet(ptype, struct.pack(">IIII", *self.version))
        if ptype == P.SETUP_OUTPUTS:
            (freq,) = struct.unpack(">d", payload[:8])
            names = [n for n in payload[8:].decode().split(",") if n]
            types = [P.variable_type(n, "output") for n in names]
            recipe = P.Recipe(1, names, types)
            client.outputs = recipe
            freq = min(max(freq, 1.0), self.rate_hz)
            client.output_every = max(1, round(self.rate_hz / freq))
            missing = [n for n, t in zip(names, types, strict=True) if t == "NOT_FOUND"]
            if missing:
                self._event(f"output recipe: NOT_FOUND {missing}")
            return P.packet(ptype, bytes([recipe.recipe_id]) + ",".join(types).encode())
        if ptype == P.SETUP_INPUTS:
            names = [n for n in payload.decode().split(",") if n]
            types = [P.variable_type(n, "input") for n in names]
            rid = len(client.inputs) + 1
            recipe = P.Recipe(rid, names, types)
            if recipe.valid:
                client.inputs[rid] = recipe
            else:
                rid = 0
            return P.packet(ptype, bytes([rid]) + ",".join(types).encode())
        if ptype == P.START:
            client.started = True
            return P.packet(ptype, bytes([1]))
        if ptype == P.PAUSE:
            client.started = False
            return P.packet(ptype, bytes([1]))
        if ptype == P.DATA_PACKAGE:
            if not payload:
                return b""
            recipe = client.inputs.get(payload[0])
            if recipe is None:
                self._event(f"data package for unknown input recipe {payload[0]} dropped")
                return b""
            try:
                values = recipe.unpack(payload)
            except struct.error:
                self._event(f"malformed data package for recipe {payload[0]} dropped")
                return b""
            now = self.t
            self.input_packages[payload[0]] = self.input_packages.get(payload[0], 0) + 1
            with self.lock:
                if values.get(f"input_int_register_{self.reg_offset}") in (11, 24):
                    self.stream_packets += 1
                    st = values.get(f"input_double_register_{8 + self.reg_offset}", 0.002)
                    self.stream_clock += min(max(float(st), 0.002), 0.1)
                self.in_regs.update(values)
                for n in values:
                    self.input_seen[n] = now
            return b""
        if ptype == P.TEXT_MESSAGE:
            return b""
        self._event(f"unknown RTDE packet type {ptype} dropped")
        return b""

    def _reg_in_int(self, i: int) -> int:
        return int(self.in_regs.get(f"input_int_register_{i + self.reg_offset}", 0))

    def _reg_in_double(self, i: int) -> float:
        return float(self.in_regs.get(f"input_double_register_{i + self.reg_offset}", 0.0))

    def _doubles(self, start: int, n: int) -> np.ndarray:
        return np.array([self._reg_in_double(start + k) for k in range(n)])

    def _set_out_int(self, i: int, v: int) -> None:
        self.out_int[i + self.reg_offset] = int(v)

    def _set_out_double(self, i: int, v: float) -> None:
        self.out_double[i + self.reg_offset] = float(v)

    # ---- values of output variables
    def _safety_status_bits(self) -> int:
        bits = 0
        if self.safety_mode == SAFETY_NORMAL:
            bits |= 1
        if self.safety_mode == SAFETY_PROTECTIVE:
            bits |= 1 << 2 | 1 << 10
        if self.safety_mode == SAFETY_ROBOT_ESTOP:
            bits |= 1 << 6 | 1 << 7 | 1 << 10
        return bits

    def _robot_status_bits(self) -> int:
        bits = 0
        if self.robot_mode >= ROBOT_MODE["POWER_ON"]:
            bits |= 1
        if self.program_running:
            bits |= 2
        return bits

    def _tcp_pose(self) -> np.ndarray:
        return self.arm.tcp_pose()

    def _tcp_speed(self) -> np.ndarray:
        if self._speed_tick != self.tick_count:
            self._speed_cache = self.arm.tcp_speed()
            self._speed_tick = self.tick_count
        return self._speed_cache

    def _getter(self, n: str) -> Callable[[], Any]:
        """A function giving the current value of output variable n (compiled once per name:
        500 Hz x ~60 variables x every client must stay cheap)."""
        arm = self.arm
        table: dict[str, Callable[[], Any]] = {
            "timestamp": lambda: self.t,
            "actual_q": lambda: arm.q, "target_q": lambda: arm.q_target,
            "actual_qd": lambda: arm.qd, "target_qd": lambda: arm.qd,
            "target_qdd": lambda: arm.qdd,
            "actual_TCP_pose": self._tcp_pose, "target_TCP_pose": self._tcp_pose,
            "actual_TCP_speed": self._tcp_speed, "target_TCP_speed": self._tcp_speed,
            "actual_tool_speed": self._tcp_speed,
            "actual_TCP_force": lambda: self.wrench, "ft_raw_wrench": lambda: self.wrench,
            "tcp_force_scalar": lambda: float(np.linalg.norm(self.wrench[:3])),
            "robot_mode": lambda: self.robot_mode,
            "safety_mode": lambda: self.safety_mode, "safety_status": lambda: self.safety_mode,
            "runtime_state": lambda: self.runtime_state,
            "robot_status_bits": self._robot_status_bits,
            "safety_status_bits": self._safety_status_bits,
            "joint_mode": lambda: (253,) * 6,  # JOINT_RUNNING_MODE
            "speed_scaling": lambda: 1.0, "target_speed_fraction": lambda: 1.0,
            "joint_temperatures": lambda: (30.0,) * 6,
            "actual_execution_time": lambda: 0.3,
            "actual_main_voltage": lambda: 48.0, "actual_robot_voltage": lambda: 48.0,
            "actual_joint_voltage": lambda: (48.0,) * 6,
            "actual_tool_accelerometer": lambda: (0.0, 0.0, -9.81),
            "elbow_position": arm.elbow,
        }
        if n in table:
            return table[n]
        if n.startswith("output_int_register_"):
            i = int(n.rsplit("_", 1)[1])
            return lambda: self.out_int[i]
        if n.startswith("output_double_register_"):
            i = int(n.rsplit("_", 1)[1])
            return lambda: self.out_double[i]
        if n.startswith("input_") and "_register_" in n:
            default: Any = False if "_bit_" in n else 0
            return lambda: self.in_regs.get(n, default)
        t = P.variable_type(n, "output")
        zero: Any = (0.0,) * 6 if t.startswith("VECTOR6") else (
            (0.0,) * 3 if t == "VECTOR3D" else (0.0 if t == "DOUBLE" else 0))
        return lambda: zero

    def _pack(self, recipe: P.Recipe) -> bytes:
        getters = self._getters.get(id(recipe))
        if getters is None:
            getters = [self._getter(n) for n in recipe.names]
            self._getters[id(recipe)] = getters
        return recipe.pack_values([g() for g in getters])

    def _values(self, names: list[str]) -> dict[str, Any]:
        return {n: self._getter(n)() for n in names}

    # ---- the tick
    def _tick_loop(self) -> None:
        """Controller time follows the wall clock: late ticks are caught up (physics at a fixed
        dt) and their data packages sent; more than 250 ms behind is dropped, counted."""
        dt = 1.0 / self.rate_hz
        t_next = time.monotonic()
        while not self._stop.is_set():
            t_next += dt
            steps = 0
            while True:
                if time.monotonic() - t_next > 0.01:  # catching up: we were descheduled
                    self.stalled_at = self.t
                with self.lock:
                    self._tick(dt)
                self._publish()  # every tick, as a controller does (a burst when catching up)
                self._run_hooks()  # and the world sees every tick
                steps += 1
                behind = time.monotonic() - t_next
                if behind < dt or steps >= 100:
                    break
                t_next += dt
            if time.monotonic() - t_next > 0.25:
                self.late_ticks += 1
                t_next = time.monotonic()
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def _run_hooks(self) -> None:
        if not self._hooks:
            return
        snap = self.snapshot()
        for fn in list(self._hooks):
            try:
                fn(snap.t, snap)
            except Exception:  # noqa: BLE001 - a world hook must not kill the controller
                log.exception("tick hook failed")

    def _tick(self, dt: float) -> None:
        self.t += dt
        self.tick_count += 1
        # program start after upload
        if self.program_start_at is not None and self.t >= self.program_start_at:
            self.program_start_at = None
            self.runtime_state = RUNTIME_PLAYING
            self.executing = False
            if self.program_kind == "rtde_control":
                self._set_out_int(0, 1)  # signal_ready()
            self._event(f"program running ({self.program_kind})")
        if self.program_running and self.program_kind == "rtde_control":
            self._mailbox()
        elif self.program_running and self.program_kind == "other":
            self.runtime_state = RUNTIME_STOPPED  # a one-shot script ends at once
        # watchdog (rtde_set_watchdog): inputs must keep arriving
        if self.program_running and self.watchdog_hz > 0:
            last = self.input_seen.get(self.watchdog_var, self.watchdog_last)
            if self.t - max(last, self.watchdog_last, self.stalled_at) > 1.0 / self.watchdog_hz:
                self._event(f"RTDE watchdog: {self.watchdog_var} silent, program paused")
                self._end_program("rtde watchdog")
                self.runtime_state = RUNTIME_PAUSED
                self.watchdog_hz = 0.0
        # the arm
        if self.safety_mode == SAFETY_NORMAL and self.robot_mode == ROBOT_MODE["RUNNING"]:
            why = self.arm.step(self.t - dt, dt)
            if why is None and np.linalg.norm(self.wrench[:3]) > self.force_limit_n:
                why = f"TCP force {np.linalg.norm(self.wrench[:3]):.0f} N > {self.force_limit_n} N"
            if why:
                self.protective_stop(self._fault_report(why))
        waits = (1, 2, 3, 4, 33, 34, 15, 16)
        if self.executing and self.exec_cmd in waits and self.arm.motion.done:
            self._set_out_int(0, 2)  # signal_done_with_cmd()

    def _publish(self) -> None:
        for c in list(self._clients):
            if not (c.started and c.alive and c.outputs is not None and c.outputs.valid):
                continue
            if self.tick_count - c.last_sent < c.output_every:
                continue
            c.last_sent = self.tick_count
            with self.lock:
                data = self._pack(c.outputs)
            try:
                with c.lock:
                    c.sock.sendall(data)
            except OSError:
                c.alive = False

    # ---- the ur_rtde control script, executed natively
    def _mailbox(self) -> None:
        cmd = self._reg_in_int(0)
        if cmd in STREAMING:
            self._process(cmd)
            if self.program_running:
                self._set_out_int(0, 1)
            self.executing = False
            return
        if cmd == 0:
            self.executing = False
            self._set_out_int(0, 1)
            return
        if not self.executing:
            self.executing = True
            self.exec_cmd = cmd
            immediate = self._process(cmd)
            if immediate and self.program_running:
                self._set_out_int(0, 2)

    def _log_cmd(self, cmd: int) -> None:
        name = CMD_NAMES.get(cmd, "")
        if not self.command_log or self.command_log[-1][1] != cmd:
            self.command_log.append((self.t, cmd, name or "UNKNOWN"))
        if not name:
            self.unknown_commands[cmd] = self.unknown_commands.get(cmd, 0) + 1
            if self.unknown_commands[cmd] == 1:
                self._event(f"unknown ur_rtde command id {cmd} (ignored, signalled done)")

    def _process(self, cmd: int) -> bool:
        """Run one mailbox command; True if it is done at once (False: done when motion is)."""
        self._log_cmd(cmd)
        arm, t = self.arm, self.t
        try:
            if cmd in (1, 2):  # moveJ, moveJ_IK
                v, a = self._reg_in_double(6), self._reg_in_double(7)
                target = self._doubles(0, 6)
                if cmd == 2:
                    target = K.ik_nearest(self.model, K.pose_to_matrix(target), arm.q, arm.tcp)
                why = K.joint_limit_violation(self.model, target)
                if why:
                    self.protective_stop(f"joint position limit: moveJ target {why}")
                    return False
                arm.movej(t, target, v, a)
                return False
            if cmd in (3, 4):  # moveL, moveL_FK
                v, a = self._reg_in_double(6), self._reg_in_double(7)
                target = self._doubles(0, 6)
                if cmd == 4:
                    target = K.fk_pose(self.model, target, arm.tcp)
                arm.movel(t, target, v, a)
                return False
            if cmd == 9:
                arm.speedj(t, self._doubles(0, 6), self._reg_in_double(6))
                return True
            if cmd == 10:
                arm.speedl(t, self._doubles(0, 6), self._reg_in_double(6))
                return True
            if cmd in (11, 24):
                x = self._doubles(0, 6)
                st, la, g = (self._reg_in_double(8), self._reg_in_double(9),
                             self._reg_in_double(10))
                clock = self.stream_clock
                if cmd == 11:
                    arm.servoj(t, x, st, la, g, clock)
                else:
                    arm.servol(t, x, st, la, g, clock)
                self.servo_trace.append((t, x, arm.q.copy(), arm.qd.copy()))
                return True
            if cmd in (15, 16, 33, 34):  # speedStop, servoStop, stopL, stopJ
                dec = self._reg_in_double(0)
                arm.stop(t, dec if dec > 0 else 10.0)
                return False
            if cmd == 29:  # setTcp
                arm.tcp = self._doubles(0, 6)
                return True
            if cmd == 35:  # setWatchdog
                self.watchdog_hz = self._reg_in_double(0)
                self.watchdog_var = f"input_int_register_{self.reg_offset}"
                self.watchdog_last = t
                return True
            if cmd in (30, 46):  # getInverseKinematics
                x = self._doubles(0, 6)
                near = self._doubles(6, 6) if cmd == 30 else arm.q
                q = K.ik_nearest(self.model, K.pose_to_matrix(x), near, arm.tcp)
                for i in range(6):
                    self._set_out_double(i, q[i])
                return True
            if cmd == 44:  # getForwardKinematics
                p = K.fk_pose(self.model, self._doubles(0, 6), self._doubles(6, 6))
                for i in range(6):
                    self._set_out_double(i, p[i])
                return True
            if cmd == 40:  # getTCPOffset
                for i in range(6):
                    self._set_out_double(i, arm.tcp[i])
                return True
            if cmd == 26:  # getStepTime
                self._set_out_double(0, 1.0 / self.rate_hz)
                return True
            if cmd == 31:  # triggerProtectiveStop
                self.protective_stop("triggered by the client")
                return False
            if cmd == 255:  # stopScript
                self._event("Received stop script!")
                self._end_program("stopScript")
                return False
        except K.KinematicsError as e:
            # a runtime error in the script: the program stops, like on the controller
            self._event(f"script runtime error in {CMD_NAMES.get(cmd, cmd)}: {e}")
            self._end_program("runtime error")
            return False
        return True

    # ---- script port
    def _script_conn(self, sock: socket.socket, addr: Any) -> None:
        buf = b""
        sock.settimeout(0.05)
        try:
            while not self._stop.is_set():
                try:
                    chunk = sock.recv(65536)
                except TimeoutError:
                    if buf.strip():
                        self._load_script(buf.decode(errors="replace"))
                        buf = b""
                    continue
                if not chunk:
                    break
                buf += chunk
                text = buf.decode(errors="replace")
                lines = [ln for ln in text.rstrip().splitlines() if ln.strip()]
                if lines and lines[-1] == "end" and text.lstrip().startswith(("def ", "sec ")):
                    self._load_script(text)
                    buf = b""
        except OSError:
            pass
        finally:
            if buf.strip():
                self._load_script(buf.decode(errors="replace"))
            with contextlib.suppress(OSError):
                sock.close()

    def _load_script(self, text: str) -> None:
        self.scripts.append(text)
        is_rtde = "rtde_cmd()" in text or "signal_ready()" in text
        with self.lock:
            if self.safety_mode != SAFETY_NORMAL or self.robot_mode != ROBOT_MODE["RUNNING"]:
                self._event(f"script of {len(text)} B refused: robot not ready "
                            f"(safety {self.safety_mode}, mode {self.robot_mode})")
                return
            if not is_rtde:
                if re.search(r"\bstop[jl]\s*\(", text):
                    self.arm.stop(self.t, 4.0)
                self._event(f"script of {len(text)} B run once")
                if self.program_running and self.program_kind == "rtde_control" and \
                        text.lstrip().startswith("def "):
                    self._end_program("replaced by a new program")
                return
            m = re.search(r"global reg_offset_int\s*=\s*(\d+)", text)
            self._end_program("new program")
            self.reg_offset = int(m.group(1)) if m else 0
            self.program_kind = "rtde_control"
            self.program_start_at = self.t + self.program_start_delay_s
            self.watchdog_hz = 0.0
            self._event(f"ur_rtde control script received ({len(text)} B, reg offset "
                        f"{self.reg_offset})")

    # ---- dashboard
    def _dashboard_conn(self, sock: socket.socket, addr: Any) -> None:
        f = sock.makefile("rwb", buffering=0)
        try:
            sock.sendall(b"Connected: Universal Robots Dashboard Server\n")
            while not self._stop.is_set():
                line = f.readline()
                if not line:
                    break
                cmd = line.decode(errors="replace").strip()
                if not cmd:
                    continue
                answer = self._dashboard(cmd)
                sock.sendall(answer.encode() + b"\n")
                if cmd == "quit":
                    break
        except OSError:
            pass
        finally:
            with contextlib.suppress(OSError):
                sock.close()

    def _dashboard(self, cmd: str) -> str:
        self.dashboard_log.append(cmd)
        c = cmd.strip()
        low = c.lower()
        mode_names = {v: k for k, v in ROBOT_MODE.items()}
        safety_names = {1: "NORMAL", 3: "PROTECTIVE_STOP", 7: "ROBOT_EMERGENCY_STOP"}
        with self.lock:
            if low == "polyscopeversion":
                major, minor, bugfix, build = self.version
                return f"URSoftware {major}.{minor}.{bugfix}.{build} (Dec 01 2021)"
            if low == "version":
                return ".".join(str(v) for v in self.version)
            if low == "get serial number":
                return self.serial_number
            if low == "get robot model":
                return "UR10"
            if low == "robotmode":
                return f"Robotmode: {mode_names.get(self.robot_mode, 'RUNNING')}"
            if low == "safetystatus":
                return f"Safetystatus: {safety_names.get(self.safety_mode, 'NORMAL')}"
            if low == "safetymode":
                return f"Safetymode: {safety_names.get(self.safety_mode, 'NORMAL')}"
            if low == "unlock protective stop":
                if self.safety_mode != SAFETY_PROTECTIVE:
                    return "Protective stop releasing"
                if self.t - self.safety_t < self.unlock_delay_s:
                    return ("Cannot unlock protective stop until 5s after occurrence. "
                            "Always inspect cause of protective stop before unlocking")
                self.safety_mode = SAFETY_NORMAL
                self.safety_reason = ""
                self.arm.fault = None
                self._event("protective stop unlocked")
                return "Protective stop releasing"
            if low == "close safety popup":
                self.popup_open = False
                return "closing safety popup"
            if low in ("close popup",):
                return "closing popup"
            if low.startswith("popup"):
                return "showing popup"
            if low == "power on":
                if self.safety_mode == SAFETY_ROBOT_ESTOP:
                    return "Failed to execute: power on"
                if self.robot_mode < ROBOT_MODE["IDLE"]:
                    self.robot_mode = ROBOT_MODE["IDLE"]
                return "Powering on"
            if low == "power off":
                self.robot_mode = ROBOT_MODE["POWER_OFF"]
                self._end_program("power off")
                return "Powering off"
            if low == "brake release":
                if self.robot_mode == ROBOT_MODE["IDLE"]:
                    self.robot_mode = ROBOT_MODE["RUNNING"]
                return "Brake releasing"
            if low == "play":
                return "Failed to execute: play"
            if low == "stop":
                if self.runtime_state != RUNTIME_STOPPED:
                    self._end_program("dashboard stop")
                    return "Stopped"
                return "Failed to execute: stop"
            if low == "pause":
                if self.program_running:
                    self.runtime_state = RUNTIME_PAUSED
                    return "Pausing program"
                return "Failed to execute: pause"
            if low == "programstate":
                state = {1: "STOPPED", 2: "PLAYING", 4: "PAUSED"}[self.runtime_state]
                return f"{state} {'rtde_control' if self.program_running else '<unnamed>'}"
            if low == "running":
                return f"Program running: {'true' if self.program_running else 'false'}"
            if low == "is in remote control":
                return "true"
            if low == "get loaded program":
                return "No program loaded"
            if low == "isprogramsaved":
                return "false <unnamed>"
            if low == "get operational mode":
                return "NONE"
            if low == "clear operational mode":
                return ("No longer controlling the operational mode. "
                        "Current operational mode: 'NONE'.")
            if low == "restart safety":
                self.safety_mode = SAFETY_NORMAL
                self.robot_mode = ROBOT_MODE["POWER_OFF"]
                return "Restarting safety"
            if low.startswith("addtolog"):
                return "Added log message"
            if low.startswith("load"):
                return f"File not found: {c[4:].strip()}"
            if low == "shutdown":
                return "Shutting down"
            if low == "quit":
                return "Disconnected"
            if low == "generate flight report" or low.startswith("generate support file"):
                return "Completed successfully"
        return f"could not understand: '{c}'"
