"""A multirotor and its PX4-style cascaded controller, in the world frame {s} (z up).

The plant: a rigid body of mass m driven by a collective thrust T along its body z axis
(motor lag tau_motor, 0 <= T <= T_max), gravity, linear drag and the object's load: an external
force (a cable's tension) or, for a body that holds a point of the object rigidly (caging), a
force that depends on the vehicle's own acceleration, f_ext - m_ext a (`Load`): the object's
effective mass m_ext at that point joins the vehicle's, so the coupled step solves
(m + m_ext) a = forces instead of iterating an explicit added-mass loop. The attitude loop is
not simulated motor by motor: the body z axis follows the commanded thrust direction as a
damped second-order system of natural frequency omega_att, which is the closed-loop bandwidth
of PX4's attitude/rate loops.
The position controller is PX4's: P on position, PID on velocity (acceleration output), velocity
and acceleration feed-forward, tilt and thrust limits, anti-windup; the hover thrust is known
(PX4 estimates it). Pure code: time comes in as the step size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from firmware_bridge.frames import quat_to_matrix

G = 9.80665
EZ = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Load:
    """The object's load on a vehicle as an affine function of the vehicle's acceleration a
    (world, SI): f = force - added_mass @ a. `added_mass` (3x3, kg) is the object's effective
    mass where the vehicle holds it (zero for a cable, whose tension does not depend on a)."""

    force: np.ndarray
    added_mass: np.ndarray

    def at(self, acceleration: np.ndarray) -> np.ndarray:
        """The force (N) on a vehicle accelerating at `acceleration`."""
        return self.force - self.added_mass @ np.asarray(acceleration, float)


@dataclass
class MultirotorParams:
    """Physical parameters. Defaults: a 1.5 kg quadrotor with a thrust-to-weight ratio of 5,
    so it hovers at 20 % of its maximum thrust (the paper's figure without payload)."""

    mass: float = 1.5
    max_thrust_n: float = 5.0 * 1.5 * G
    drag_n_per_mps: float = 0.15
    omega_att: float = 18.0  # rad/s, attitude closed-loop natural frequency
    zeta_att: float = 0.8
    tau_motor: float = 0.03  # s
    tau_yaw: float = 0.25  # s
    battery_capacity_wh: float = 80.0
    hover_power_w: float = 180.0  # electrical power at 20 % thrust

    def __post_init__(self) -> None:
        if not (self.mass > 0 and self.max_thrust_n > self.mass * G):
            raise ValueError(
                f"multirotor needs mass > 0 and max_thrust_n > m*g = {self.mass * G:.1f} N "
                f"(got mass={self.mass}, max_thrust_n={self.max_thrust_n})"
            )

    @property
    def hover_thrust(self) -> float:
        """Normalized thrust that balances gravity alone."""
        return self.mass * G / self.max_thrust_n


@dataclass
class ControlGains:
    """PX4 multicopter position-control parameters (MPC_*), PX4's defaults."""

    xy_p: float = 0.95
    z_p: float = 1.0
    xy_vel_p: float = 1.8
    xy_vel_i: float = 0.4
    xy_vel_d: float = 0.2
    z_vel_p: float = 4.0
    z_vel_i: float = 2.0
    xy_vel_max: float = 12.0
    z_vel_max_up: float = 3.0
    z_vel_max_dn: float = 1.5
    tilt_max_deg: float = 45.0
    thr_min: float = 0.12
    thr_max: float = 1.0


@dataclass
class PositionTarget:
    """A controller target in the world frame; NaN position components mean velocity control on
    that axis (as PX4's trajectory setpoints)."""

    position: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = math.nan  # world yaw (counter-clockwise from x); NaN keeps the current yaw


class Multirotor:
    """State and dynamics of one vehicle plus its position controller."""

    def __init__(self, params: MultirotorParams | None = None,
                 position: np.ndarray | None = None, yaw: float = 0.0) -> None:
        self.p = params or MultirotorParams()
        self.gains = ControlGains()
        self.position = np.zeros(3) if position is None else np.asarray(position, float).copy()
        self.velocity = np.zeros(3)
        self.acceleration = np.zeros(3)
        self.z_axis = EZ.copy()  # body z axis (thrust direction) in the world
        self.z_axis_rate = np.zeros(3)
        self.yaw = float(yaw)
        self.yaw_target = float(yaw)
        self.yaw_rate = 0.0
        self.thrust = 0.0  # actual collective thrust, normalized to max_thrust_n
        self.thrust_sp = 0.0
        self.thrust_dir_sp = EZ.copy()
        self.f_ext = np.zeros(3)
        self.m_ext = np.zeros((3, 3))  # the load's added mass (Load.added_mass)
        self.f_load = np.zeros(3)  # the load felt in the last step: f_ext - m_ext a
        self.ground_z = float(self.position[2])
        self.on_ground = True
        self.vel_int = np.zeros(3)
        self.battery_wh = self.p.battery_capacity_wh
        self.armed = False
        self._q_cache: np.ndarray | None = None

    # ---- controller -------------------------------------------------------------------------
    def reset_controller(self) -> None:
        self.vel_int[:] = 0.0

    def control(self, target: PositionTarget, dt: float) -> None:
        """One PX4 position-control step: sets the thrust vector setpoint."""
        g = self.gains
        vel_sp = np.array(target.velocity, dtype=float)
        vel_sp = np.where(np.isfinite(vel_sp), vel_sp, 0.0)
        pos = np.asarray(target.position, dtype=float)
        kp = np.array([g.xy_p, g.xy_p, g.z_p])
        has_pos = np.isfinite(pos)
        vel_sp = vel_sp + np.where(has_pos, kp * (np.where(has_pos, pos, 0.0) - self.position), 0)
        # velocity limits (PX4 limits the horizontal norm and the vertical separately)
        h = float(np.hypot(vel_sp[0], vel_sp[1]))
        if h > g.xy_vel_max:
            vel_sp[:2] *= g.xy_vel_max / h
        vel_sp[2] = min(max(vel_sp[2], -g.z_vel_max_dn), g.z_vel_max_up)
        err = vel_sp - self.velocity
        kv = np.array([g.xy_vel_p, g.xy_vel_p, g.z_vel_p])
        ki = np.array([g.xy_vel_i, g.xy_vel_i, g.z_vel_i])
        acc_ff = np.where(np.isfinite(target.acceleration), target.acceleration, 0.0)
        acc_sp = acc_ff + kv * err + self.vel_int - g.xy_vel_d * np.array(
            [self.acceleration[0], self.acceleration[1], 0.0])
        # normalized thrust vector (PX4: thr = (acc + g) * hover / g)
        hover = self.p.hover_thrust
        thr = (acc_sp + G * EZ) * (hover / G)
        if thr[2] < g.thr_min:
            thr[2] = g.thr_min
        # tilt limit
        tilt_max = math.radians(g.tilt_max_deg)
        h = float(np.hypot(thr[0], thr[1]))
        if h > thr[2] * math.tan(tilt_max):
            thr[:2] *= thr[2] * math.tan(tilt_max) / h
        mag = float(np.linalg.norm(thr))
        saturated = mag > g.thr_max
        if saturated:
            # keep the vertical part first (PX4 prioritizes altitude)
            if thr[2] >= g.thr_max:
                thr = np.array([0.0, 0.0, g.thr_max])
            else:
                hmax = math.sqrt(g.thr_max**2 - thr[2] ** 2)
                h = float(np.hypot(thr[0], thr[1]))
                if h > hmax:
                    thr[:2] *= hmax / h
            mag = float(np.linalg.norm(thr))
        # anti-windup: integrate only when not saturated
        if not saturated and not self.on_ground:
            self.vel_int += ki * err * dt
            np.clip(self.vel_int, -5.0, 5.0, out=self.vel_int)
        self.thrust_sp = mag
        self.thrust_dir_sp = thr / mag
        if math.isfinite(target.yaw):
            self.yaw_target = target.yaw

    def set_load(self, load: Load | np.ndarray) -> None:
        """The object's load for the next steps: a `Load`, or a plain force (N, world)."""
        if isinstance(load, Load):
            self.f_ext = np.asarray(load.force, float).copy()
            self.m_ext = np.asarray(load.added_mass, float).copy()
        else:
            self.f_ext = np.asarray(load, float).copy()
            self.m_ext = np.zeros((3, 3))

    def idle(self) -> None:
        """Disarmed or landed-and-idle: no thrust, level."""
        self.thrust_sp = 0.0
        self.thrust_dir_sp = EZ.copy()
        self.reset_controller()

    # ---- plant --------------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        """Advance the plant by dt (semi-implicit Euler, dt <= 5 ms)."""
        p = self.p
        self._q_cache = None
        # attitude: body z axis follows the commanded direction (2nd order)
        wn, z = p.omega_att, p.zeta_att
        acc_axis = wn * wn * (self.thrust_dir_sp - self.z_axis) - 2 * z * wn * self.z_axis_rate
        self.z_axis_rate += acc_axis * dt
        self.z_axis += self.z_axis_rate * dt
        self.z_axis /= np.linalg.norm(self.z_axis)
        self.z_axis_rate -= np.dot(self.z_axis_rate, self.z_axis) * self.z_axis
        # yaw: first order
        yt = self.yaw_target
        dyaw = math.atan2(math.sin(yt - self.yaw), math.cos(yt - self.yaw))
        self.yaw_rate = dyaw / p.tau_yaw
        self.yaw = math.atan2(math.sin(self.yaw + self.yaw_rate * dt),
                              math.cos(self.yaw + self.yaw_rate * dt))
        # motors
        self.thrust += (self.thrust_sp - self.thrust) * min(1.0, dt / p.tau_motor)
        f = (self.thrust * p.max_thrust_n) * self.z_axis + self.f_ext
        f = f - p.mass * G * EZ - p.drag_n_per_mps * self.velocity
        if self.m_ext.any():  # (m + m_ext) a = f: the held object's effective mass, implicit
            acc = np.linalg.solve(p.mass * np.eye(3) + self.m_ext, f)
        else:
            acc = f / p.mass
        # ground contact: the ground pushes back, and holds the vehicle while it is pressed down
        if self.position[2] <= self.ground_z + 1e-6 and acc[2] <= 0.0:
            self.on_ground = True
            self.position[2] = self.ground_z
            self.velocity[:] = 0.0
            acc = np.zeros(3)
            if self.thrust < 0.05:
                self.z_axis = EZ.copy()
                self.z_axis_rate[:] = 0.0
        else:
            self.on_ground = False
            self.velocity += acc * dt
            self.position += self.velocity * dt
            if self.position[2] < self.ground_z:  # touchdown: the ground stops the fall
                self.position[2] = self.ground_z
                self.velocity[:] = 0.0
                self.on_ground = True
        self.acceleration = acc
        self.f_load = self.f_ext - self.m_ext @ acc
        # battery: electrical power ~ thrust^1.5 (momentum theory), scaled to hover power at 20 %
        if self.thrust > 0:
            power = p.hover_power_w * (self.thrust / 0.2) ** 1.5
            self.battery_wh = max(0.0, self.battery_wh - power * dt / 3600.0)

    # ---- outputs ------------------------------------------------------------------------------
    def quaternion(self) -> np.ndarray:
        """Attitude of the FLU body in the world, (w, x, y, z): z axis = thrust axis, x axis =
        heading projected onto the plane normal to it."""
        if self._q_cache is not None:
            return self._q_cache.copy()
        zb = self.z_axis
        h = np.array([math.cos(self.yaw), math.sin(self.yaw), 0.0])
        yb = _cross(zb, h)
        yb /= np.linalg.norm(yb)
        xb = _cross(yb, zb)
        r = np.column_stack([xb, yb, zb])
        self._q_cache = _matrix_to_quat(r)
        return self._q_cache.copy()

    def body_rates(self) -> np.ndarray:
        """Approximate body angular velocity (FLU) from the motion of the thrust axis and yaw."""
        w_world = _cross(self.z_axis, self.z_axis_rate) + self.yaw_rate * EZ
        r = quat_to_matrix(self.quaternion())
        return r.T @ w_world

    @property
    def thrust_pct(self) -> float:
        return 100.0 * self.thrust

    @property
    def battery_remaining(self) -> float:
        return self.battery_wh / self.p.battery_capacity_wh


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3-vector cross product (np.cross costs ~10 us of overhead per call)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _matrix_to_quat(r: np.ndarray) -> np.ndarray:
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    qa = np.array(q)
    if qa[0] < 0:
        qa = -qa
    return qa / np.linalg.norm(qa)
