"""The emulated arm: joint state integrated at the controller rate, one motion at a time.

Motions follow URScript's semantics closely enough for ur_rtde: movej/movel are planned with a
trapezoidal profile clamped to the joint speed limits (like the controller's planner), servoj /
servol track a streamed target with a critically damped second-order servo (lookahead = its time
constant, gain scales the stiffness), speedj/speedl ramp to a velocity at the given acceleration,
stop decelerates. Servo motion saturates at the joint acceleration limit (the drives' torque);
a streamed target that needs more than a joint's speed limit, or one past a joint position
limit, trips a protective stop, as on a real arm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from firmware_bridge import ur_kinematics as K


@dataclass
class Motion:
    """The active motion. kind: idle movej movel servoj speedj speedl stop."""

    kind: str = "idle"
    t0: float = 0.0
    duration: float = 0.0
    q_start: np.ndarray | None = None
    q_goal: np.ndarray | None = None
    pose_start: np.ndarray | None = None  # 4x4
    pose_goal: np.ndarray | None = None  # 4x4
    v: float = 0.0
    a: float = 0.0
    length: float = 0.0  # path length of the profile (rad or m)
    target_q: np.ndarray | None = None  # servo target
    target_qd: np.ndarray | None = None  # servo target velocity (from successive targets)
    target_t: float = 0.0  # time the servo target last changed
    servo_time: float = 0.002
    lookahead: float = 0.1
    gain: float = 300.0
    speed: np.ndarray | None = None  # speedj (6 joints) or speedl (twist, base frame)
    speed_now: np.ndarray | None = None
    done: bool = False
    history: list[tuple[float, np.ndarray]] = field(default_factory=list)


def trapezoid(length: float, v: float, a: float, t: float) -> float:
    """Distance travelled at time t along a rest-to-rest trapezoidal profile."""
    if length <= 0.0:
        return 0.0
    v = max(v, 1e-9)
    a = max(a, 1e-9)
    if length > v * v / a:  # cruise phase exists
        t1 = v / a
        total = length / v + t1
        if t < t1:
            return 0.5 * a * t * t
        if t < total - t1:
            return 0.5 * a * t1 * t1 + v * (t - t1)
        if t < total:
            td = total - t
            return length - 0.5 * a * td * td
        return length
    t1 = math.sqrt(length / a)
    if t < t1:
        return 0.5 * a * t * t
    if t < 2 * t1:
        td = 2 * t1 - t
        return length - 0.5 * a * td * td
    return length


def trapezoid_duration(length: float, v: float, a: float) -> float:
    if length <= 0.0:
        return 0.0
    v, a = max(v, 1e-9), max(a, 1e-9)
    if length > v * v / a:
        return length / v + v / a
    return 2.0 * math.sqrt(length / a)


class ArmSim:
    """Joint-space state of one UR arm and its motion generator (no sockets, no clocks)."""

    ROT_RADIUS = 0.5  # m per rad in movel's path length

    def __init__(self, model: K.URModel, q0: np.ndarray) -> None:
        self.model = model
        self.q = np.array(q0, dtype=float)
        self.qd = np.zeros(6)
        self.qdd = np.zeros(6)
        self.q_target = self.q.copy()
        self.tcp = np.zeros(6)  # flange -> TCP (set_tcp)
        self.motion = Motion()
        self.fault: str | None = None  # reason of the last protective stop
        self.qd_max = np.array(model.qd_max)
        self._fk_key = b""
        self._fk: tuple[list[np.ndarray], np.ndarray] = ([], np.eye(4))
        self._pose: np.ndarray | None = None
        self._jac: np.ndarray | None = None

    # ---- geometry (cached on the joint vector and the TCP: one FK per tick at most)
    def frames(self) -> tuple[list[np.ndarray], np.ndarray]:
        key = self.q.tobytes() + self.tcp.tobytes()
        if key != self._fk_key:
            frames = K.fk_frames(self.model, self.q)
            self._fk = (frames, frames[-1] @ K.pose_to_matrix(self.tcp))
            self._fk_key = key
            self._pose = None
            self._jac = None
        return self._fk

    def tcp_matrix(self) -> np.ndarray:
        return self.frames()[1]

    def tcp_pose(self) -> np.ndarray:
        t = self.tcp_matrix()
        if self._pose is None:
            self._pose = K.matrix_to_pose(t)
        return self._pose.copy()

    def jacobian(self) -> np.ndarray:
        frames, t = self.frames()
        if self._jac is None:
            self._jac = K.jacobian_from_frames(frames, t)
        return self._jac

    def elbow(self) -> np.ndarray:
        return self.frames()[0][2][:3, 3].copy()

    def tcp_speed(self) -> np.ndarray:
        return self.jacobian() @ self.qd

    # ---- commands (t is the controller time)
    def movej(self, t: float, q: np.ndarray, v: float, a: float) -> None:
        q = np.asarray(q, dtype=float)
        dq = q - self.q
        lead = int(np.argmax(np.abs(dq)))
        # the leading joint moves at v, a; clamp so that no joint exceeds its limit
        scale = np.max(np.abs(dq) / max(abs(dq[lead]), 1e-12) / self.qd_max)
        v = min(v, 1.0 / scale) if scale > 0 else v
        length = float(abs(dq[lead]))
        self.motion = Motion(
            kind="movej", t0=t, q_start=self.q.copy(), q_goal=q, v=v, a=a, length=length,
            duration=trapezoid_duration(length, v, a),
        )

    def movel(self, t: float, pose: np.ndarray, v: float, a: float) -> None:
        t_goal = K.pose_to_matrix(pose)
        t_start = self.tcp_matrix()
        K.ik_nearest(self.model, t_goal, self.q, self.tcp)  # raises if the goal is unreachable
        dist = float(np.linalg.norm(t_goal[:3, 3] - t_start[:3, 3]))
        rel = K.matrix_to_rotvec(t_start[:3, :3].T @ t_goal[:3, :3])
        ang = float(np.linalg.norm(rel))
        # one path parameter for translation and rotation: a rotation counts as ROT_RADIUS m
        # per rad (the tool's rotational speed is v / ROT_RADIUS)
        length = max(dist, ang * self.ROT_RADIUS)
        v = min(v, self.model.tcp_speed_max)
        # the planner keeps every joint under its speed limit: sample the path, clamp v
        q, worst = self.q.copy(), 0.0
        n = 24
        for k in range(1, n + 1):
            s = k / n
            tk = np.eye(4)
            tk[:3, 3] = t_start[:3, 3] + s * (t_goal[:3, 3] - t_start[:3, 3])
            tk[:3, :3] = t_start[:3, :3] @ K.rotvec_to_matrix(s * rel)
            qk = K.ik_nearest(self.model, tk, q, self.tcp)
            worst = max(worst, float(np.max(np.abs(qk - q) / self.qd_max)) / (length / n))
            q = qk
        if worst > 0:
            v = min(v, 0.95 / worst)
        self.motion = Motion(
            kind="movel", t0=t, pose_start=t_start, pose_goal=t_goal, v=v, a=a, length=length,
            duration=trapezoid_duration(length, v, a),
        )

    def servoj(
        self, t: float, q: np.ndarray, servo_time: float, lookahead: float, gain: float,
        clock: float | None = None,
    ) -> None:
        """Track q. `clock` is the client's servo clock (the sum of the `t` of its servo
        packets, URScript's "time the command controls the robot"): the target velocity is
        estimated on it, because packets reach us in bursts when the client or this process is
        descheduled, and arrival times would turn a burst into an acceleration spike."""
        q = np.asarray(q, dtype=float)
        servo_time = max(servo_time, 0.002)
        m = self.motion
        stamp = clock if clock is not None else t
        if m.kind != "servoj":
            m = Motion(kind="servoj", t0=t, target_q=q.copy(), target_qd=np.zeros(6), target_t=t)
            m.history = [(stamp, q.copy())]
        elif m.target_q is not None and not np.array_equal(q, m.target_q):
            m.history.append((stamp, q.copy()))
            window = max(m.lookahead, 0.02)
            while len(m.history) > 2 and stamp - m.history[1][0] >= window:
                m.history.pop(0)
            s_old, q_old = m.history[0]
            m.target_qd = (q - q_old) / max(stamp - s_old, servo_time)
            m.target_q = q.copy()
            m.target_t = t
        m.servo_time = servo_time
        m.lookahead = min(max(lookahead, 0.03), 0.2)
        m.gain = min(max(gain, 100.0), 2000.0)
        self.motion = m

    def servol(
        self, t: float, pose: np.ndarray, servo_time: float, lookahead: float, gain: float,
        clock: float | None = None,
    ) -> None:
        near = self.motion.target_q if self.motion.kind == "servoj" else self.q
        q = K.ik_nearest(self.model, K.pose_to_matrix(pose), near, self.tcp)
        self.servoj(t, q, servo_time, lookahead, gain, clock)

    def speedj(self, t: float, qd: np.ndarray, a: float) -> None:
        cur = self.qd.copy()
        self.motion = Motion(kind="speedj", t0=t, speed=np.asarray(qd, float), a=a, speed_now=cur)

    def speedl(self, t: float, xd: np.ndarray, a: float) -> None:
        cur = self.tcp_speed() if self.motion.kind != "speedl" else self.motion.speed_now
        self.motion = Motion(kind="speedl", t0=t, speed=np.asarray(xd, float), a=a, speed_now=cur)

    def stop(self, t: float, deceleration: float) -> None:
        self.motion = Motion(kind="stop", t0=t, a=max(deceleration, 0.1))

    def halt(self) -> None:
        """Immediate stop (protective stop / e-stop): the brakes hold the joints."""
        self.qd[:] = 0.0
        self.qdd[:] = 0.0
        self.motion = Motion()

    # ---- integration
    def step(self, t: float, dt: float) -> str | None:
        """Advance by dt; returns a protective-stop reason if a limit was broken."""
        m = self.motion
        q_prev, qd_prev = self.q.copy(), self.qd.copy()
        if m.kind == "idle":
            self.qd[:] = 0.0
        elif m.kind == "movej":
            assert m.q_start is not None and m.q_goal is not None
            te = t + dt - m.t0
            s = trapezoid(m.length, m.v, m.a, te) / m.length if m.length > 0 else 1.0
            self.q = m.q_start + s * (m.q_goal - m.q_start)
            if te >= m.duration:
                self.q = m.q_goal.copy()
                m.done = True
        elif m.kind == "movel":
            assert m.pose_start is not None and m.pose_goal is not None
            te = t + dt - m.t0
            s = trapezoid(m.length, m.v, m.a, te) / m.length if m.length > 0 else 1.0
            s = min(s, 1.0)
            target = np.eye(4)
            target[:3, 3] = m.pose_start[:3, 3] + s * (m.pose_goal[:3, 3] - m.pose_start[:3, 3])
            rel = K.matrix_to_rotvec(m.pose_start[:3, :3].T @ m.pose_goal[:3, :3])
            if m.length <= 0:
                s = 1.0
            target[:3, :3] = m.pose_start[:3, :3] @ K.rotvec_to_matrix(s * rel)
            try:
                self.q = K.ik_nearest(self.model, target, self.q, self.tcp)
            except K.KinematicsError as e:
                self.q = q_prev
                return f"movel left the workspace: {e}"
            if te >= m.duration:
                m.done = True
        elif m.kind == "servoj":
            assert m.target_q is not None and m.target_qd is not None
            if t - m.target_t > max(2.0 * m.servo_time + 0.004, 0.5 * m.lookahead):
                m.target_qd = np.zeros(6)  # the stream paused: hold the last target
                m.history = m.history[-1:]
            w = 1.0 / m.lookahead * math.sqrt(m.gain / 300.0)
            qdd = w * w * (m.target_q - self.q) + 2.0 * w * (m.target_qd - self.qd)
            # the joint drives saturate at the acceleration limit (torque); a target that
            # keeps pulling then runs into the joint speed limit: a protective stop
            qdd = np.clip(qdd, -self.model.qdd_max, self.model.qdd_max)
            self.qd = self.qd + qdd * dt
            self.q = self.q + self.qd * dt
        elif m.kind in ("speedj", "speedl"):
            assert m.speed is not None and m.speed_now is not None
            err = m.speed - m.speed_now
            n = float(np.linalg.norm(err))
            stepmax = m.a * dt
            m.speed_now = m.speed.copy() if n <= stepmax else m.speed_now + err * (stepmax / n)
            if m.kind == "speedj":
                self.qd = m.speed_now.copy()
            else:
                j = self.jacobian()
                self.qd = np.linalg.solve(j.T @ j + 1e-6 * np.eye(6), j.T @ m.speed_now)
            self.q = self.q + self.qd * dt
        elif m.kind == "stop":
            n = float(np.max(np.abs(self.qd)))
            stepmax = m.a * dt
            self.qd = np.zeros(6) if n <= stepmax else self.qd * (1.0 - stepmax / n)
            self.q = self.q + self.qd * dt
            if n <= stepmax:
                m.done = True
                self.motion = Motion(done=True)
        if m.kind in ("movej", "movel"):
            self.qd = (self.q - q_prev) / dt
        self.qdd = (self.qd - qd_prev) / dt
        if m.kind == "servoj" and m.target_q is not None:
            self.q_target = m.target_q.copy()
        elif m.kind == "movej" and m.q_goal is not None:
            self.q_target = self.q.copy()
        else:
            self.q_target = self.q.copy()
        return self._check_limits()

    def _check_limits(self) -> str | None:
        why = K.joint_limit_violation(self.model, self.q)
        if why:
            return f"joint position limit: {why}"
        over = np.abs(self.qd) > self.qd_max * 1.001 + 1e-9
        if np.any(over):
            i = int(np.argmax(np.abs(self.qd) / self.qd_max))
            return (
                f"joint speed limit: joint {i} at {abs(self.qd[i]):.2f} rad/s > "
                f"{self.qd_max[i]:.2f} rad/s"
            )
        if np.max(np.abs(self.qdd)) > 1.5 * self.model.qdd_max and self.motion.kind != "stop":
            # only a joint-space jump gets here (movej/movel/speed motions are planned within
            # the limit, servo motion saturates at it)
            i = int(np.argmax(np.abs(self.qdd)))
            return (
                f"joint acceleration limit: joint {i} at {abs(self.qdd[i]):.1f} rad/s^2 > "
                f"{self.model.qdd_max:.1f} rad/s^2"
            )
        return None
