"""Sensor models that sample the DAE truth, and a scripted rock-and-walk truth to sample.

`ImuModel` (a BNO055-class IMU node: fused orientation, gyro, accelerometer with noise, bias,
bias drift, rate and latency), `MocapModel` (rigid-body poses with 0.5 mm / 0.2 deg noise,
latency, frame loss, scripted dropouts and optional marker jumps) and `ControlPointModel` (C from
the robot state). Each is seeded and free of I/O: `sample(t, y_true)` is called with the truth
at increasing times (e.g. every DAE step) and returns the samples *delivered* by then, each
stamped with the time it was measured. The SITL sim service reuses them.

`scripted_walk` runs `dynamics.dae.rk4_run` at 1 kHz with C tilted at every end of a step (an
energy feedback like the paper's, eq. 8), so G walks; the estimator's tests and bench use it.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field, replace

import numpy as np

from dynamics import dae, kinematics
from dynamics.energy import amplitude_energy, oscillation_energy
from dynamics.object import ObjectModel
from estimator import _kernels as K
from estimator.events import StepDetector
from estimator.types import ControlPointSample, ImuSample, MocapPose

G_VEC = np.array([0.0, 0.0, -1.0])


def _quat(R: np.ndarray) -> np.ndarray:
    return K.matrix_to_quat(np.ascontiguousarray(R))


class _Scheduler:
    """Measurement instants at a nominal rate with jitter, and a delivery queue with latency."""

    def __init__(self, rate: float, latency: float, latency_jitter: float,
                 rng: np.random.Generator, t0: float = 0.0) -> None:
        self.period = 1.0 / rate
        self.latency = latency
        self.jitter = latency_jitter
        self.rng = rng
        self.next_t = t0
        self._queue: list[tuple[float, int, object]] = []
        self._seq = 0
        self._last_delivery = -math.inf

    def due(self, t: float) -> bool:
        """True (and advance) when a measurement falls due at or before t."""
        if t + 1e-12 >= self.next_t:
            self.next_t += self.period
            if self.next_t <= t:  # called too rarely: skip the missed instants
                self.next_t = t + self.period
            return True
        return False

    def push(self, t_meas: float, sample: object) -> None:
        """Queue a sample for delivery after its latency; a stream stays in order (FIFO)."""
        lat = max(0.0, self.latency + self.jitter * self.rng.standard_normal())
        t_del = max(t_meas + lat, self._last_delivery)
        self._last_delivery = t_del
        heapq.heappush(self._queue, (t_del, self._seq, sample))
        self._seq += 1

    def deliver(self, t: float) -> list:
        out = []
        while self._queue and self._queue[0][0] <= t + 1e-12:
            out.append(heapq.heappop(self._queue)[2])
        return out


@dataclass
class ImuSpec:
    """A BNO055-class IMU node (datasheet-level figures; fusion output at 100 Hz)."""

    rate: float = 100.0
    latency: float = 0.008
    latency_jitter: float = 0.001
    gyro_noise: float = math.radians(0.1)          # rad/s per sample (0.014 deg/s/sqrt(Hz))
    gyro_bias: float = math.radians(0.5)           # initial bias std per axis, rad/s
    gyro_bias_walk: float = math.radians(0.01)     # rad/s/sqrt(s)
    accel_noise: float = 0.015                     # m/s^2 per sample (150 ug/sqrt(Hz))
    accel_bias: float = 0.05                       # m/s^2 std per axis
    tilt_error: float = math.radians(0.5)          # fused orientation: Gauss-Markov tilt error
    yaw_error: float = math.radians(1.0)           # and heading error (std)
    error_tau: float = 2.0                         # correlation time of the orientation error, s
    quat_noise: float = math.radians(0.05)         # white part of the orientation error
    yaw_offset: float = 0.3                        # yaw of the IMU's reference frame in {s}, rad
    mount: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # R_bi (w, x, y, z)
    lever: tuple[float, float, float] = (0.0, 0.0, 0.25)  # IMU position in the body frame, m

    def noise_free(self) -> ImuSpec:
        """The same node without noise, bias, orientation error or latency (its rate, mount
        and reference yaw kept)."""
        return replace(self, latency=0.0, latency_jitter=0.0, gyro_noise=0.0, gyro_bias=0.0,
                       gyro_bias_walk=0.0, accel_noise=0.0, accel_bias=0.0, tilt_error=0.0,
                       yaw_error=0.0, quat_noise=0.0)


class ImuModel:
    """Samples the object's IMU from the truth y = (q, q_dot)."""

    def __init__(self, obj: ObjectModel, spec: ImuSpec | None = None, seed: int = 0,
                 t0: float = 0.0) -> None:
        self.obj = obj
        self.spec = spec or ImuSpec()
        s = self.spec
        self.rng = np.random.default_rng(seed)
        self.sched = _Scheduler(s.rate, s.latency, s.latency_jitter, self.rng, t0)
        self.R_bi = K.quat_to_matrix(np.asarray(s.mount, dtype=float))
        self.lever = np.asarray(s.lever, dtype=float)
        self.bias = s.gyro_bias * self.rng.standard_normal(3)
        self.accel_bias = s.accel_bias * self.rng.standard_normal(3)
        self.orient_err = np.zeros(3)
        self.orient_err[:2] = s.tilt_error * self.rng.standard_normal(2)
        self.orient_err[2] = s.yaw_error * self.rng.standard_normal()
        self._t_err = t0
        self._hist: list[tuple[float, np.ndarray]] = []  # recent IMU point positions

    def _position(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Rsb = K.body_rotation(y[2], y[3], y[4])
        p = Rsb @ self.lever
        p[0] += y[0]
        p[1] += y[1]
        p[2] += self.obj.radius * math.sin(y[3])
        return p, Rsb

    def sample(self, t: float, y_true: np.ndarray) -> list[ImuSample]:
        s = self.spec
        p, Rsb = self._position(y_true)
        self._hist.append((t, p))
        if len(self._hist) > 3:
            self._hist.pop(0)
        if self.sched.due(t):
            dt = t - self._t_err
            self._t_err = t
            if dt > 0:
                a = math.exp(-dt / s.error_tau)
                b = math.sqrt(max(0.0, 1.0 - a * a))
                sd = np.array([s.tilt_error, s.tilt_error, s.yaw_error])
                self.orient_err = a * self.orient_err + b * sd * self.rng.standard_normal(3)
                self.bias += s.gyro_bias_walk * math.sqrt(dt) * self.rng.standard_normal(3)
            omega_b = kinematics.euler_rates_to_body(y_true[:5], y_true[7:10])
            gyro = self.R_bi.T @ omega_b + self.bias + s.gyro_noise * self.rng.standard_normal(3)
            R_si = Rsb @ self.R_bi
            # the fusion's error is a tilt and a heading error in the reference frame
            err = self.orient_err + s.quat_noise * self.rng.standard_normal(3)
            R_meas = K.rot_z(-s.yaw_offset) @ K.exp_rot(err) @ R_si
            acc = np.zeros(3)
            if len(self._hist) == 3:
                (t0, p0), (t1, p1), (t2, p2) = self._hist
                h0, h1 = t1 - t0, t2 - t1
                if h0 > 0 and h1 > 0:
                    acc = 2.0 * ((p2 - p1) / h1 - (p1 - p0) / h0) / (h0 + h1)
            f = R_si.T @ (acc - self.obj.g * G_VEC) + self.accel_bias
            f += s.accel_noise * self.rng.standard_normal(3)
            self.sched.push(t, ImuSample(t=t, quat=_quat(R_meas), gyro=gyro, accel=f))
        return self.sched.deliver(t)


@dataclass
class MocapSpec:
    """A motion-capture system tracking the object as one rigid body."""

    rate: float = 240.0
    latency: float = 0.012
    latency_jitter: float = 0.002
    pos_noise: float = 0.0005                      # m per axis
    rot_noise: float = math.radians(0.2)           # rad per axis
    frame_loss: float = 0.10                       # probability a frame is lost
    dropouts: list[tuple[float, float]] = field(default_factory=list)  # (start, end) s
    jump_prob: float = 0.0                         # probability of a marker jump per frame
    jump_size: float = 0.05                        # m
    jump_rot: float = math.radians(5.0)            # rad, with the same jump
    body: str = "object"
    rotation: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # R_bm (w, x, y, z)
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # marker origin in the body frame

    def noise_free(self) -> MocapSpec:
        """The same system without noise, lost frames, dropouts, jumps or latency."""
        return replace(self, latency=0.0, latency_jitter=0.0, pos_noise=0.0, rot_noise=0.0,
                       frame_loss=0.0, dropouts=[], jump_prob=0.0)


class MocapModel:
    """Samples the object's rigid-body pose from the truth y = (q, q_dot)."""

    def __init__(self, obj: ObjectModel, spec: MocapSpec | None = None, seed: int = 0,
                 t0: float = 0.0) -> None:
        self.obj = obj
        self.spec = spec or MocapSpec()
        self.rng = np.random.default_rng(seed + 7919)
        s = self.spec
        self.sched = _Scheduler(s.rate, s.latency, s.latency_jitter, self.rng, t0)
        self.R_bm = K.quat_to_matrix(np.asarray(s.rotation, dtype=float))
        self.r_bm = np.asarray(s.offset, dtype=float)
        self.lost = 0
        self.jumps = 0

    def in_dropout(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.spec.dropouts)

    def sample(self, t: float, y_true: np.ndarray) -> list[MocapPose]:
        s = self.spec
        if self.sched.due(t):
            if self.in_dropout(t) or self.rng.random() < s.frame_loss:
                self.lost += 1
            else:
                Rsb = K.body_rotation(y_true[2], y_true[3], y_true[4])
                pos = Rsb @ self.r_bm
                pos[0] += y_true[0]
                pos[1] += y_true[1]
                pos[2] += self.obj.radius * math.sin(y_true[3])
                pos += s.pos_noise * self.rng.standard_normal(3)
                R = Rsb @ self.R_bm @ K.exp_rot(s.rot_noise * self.rng.standard_normal(3))
                if s.jump_prob > 0 and self.rng.random() < s.jump_prob:
                    self.jumps += 1
                    d = self.rng.standard_normal(3)
                    d /= np.linalg.norm(d)
                    pos = pos + s.jump_size * d
                    R = R @ K.exp_rot(s.jump_rot * d)
                self.sched.push(t, MocapPose(t=t, body=s.body, position=pos, quat=_quat(R)))
        return self.sched.deliver(t)


@dataclass
class ControlPointSpec:
    """C from the robot state (arm forward kinematics, vehicle position plus offset)."""

    rate: float = 125.0
    latency: float = 0.004
    latency_jitter: float = 0.0005
    noise: float = 0.0002                          # m per axis


class ControlPointModel:
    """Samples the control point C from the truth."""

    def __init__(self, obj: ObjectModel, spec: ControlPointSpec | None = None, seed: int = 0,
                 t0: float = 0.0) -> None:
        self.obj = obj
        self.spec = spec or ControlPointSpec()
        self.rng = np.random.default_rng(seed + 104729)
        s = self.spec
        self.sched = _Scheduler(s.rate, s.latency, s.latency_jitter, self.rng, t0)

    def sample(self, t: float, y_true: np.ndarray) -> list[ControlPointSample]:
        if self.sched.due(t):
            c = dae.c_position(y_true[:5], self.obj.params)
            c = c + self.spec.noise * self.rng.standard_normal(3)
            self.sched.push(t, ControlPointSample(t=t, position=c))
        return self.sched.deliver(t)


@dataclass
class Truth:
    """A truth run: times, states y = (q, q_dot), C references and the step events."""

    t: np.ndarray
    y: np.ndarray
    c: np.ndarray
    events: list[dict]
    c_spin: float


def _min_jerk(tau: float) -> tuple[float, float, float]:
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    sd = 30 * tau**2 - 60 * tau**3 + 30 * tau**4
    sdd = 60 * tau - 180 * tau**2 + 120 * tau**3
    return s, sd, sdd


def scripted_walk(obj: ObjectModel, duration: float, nutation: float = math.radians(20.0),
                  amplitude: float = math.radians(22.0), phi0: float = math.radians(25.0),
                  c_spin: float = 0.01, tilt_time: float = 0.4, u_ff: float = 0.02,
                  k_energy: float = 0.5, u_max: float = 0.08, dt: float = 0.001) -> Truth:
    """Rock and walk the object for `duration` s with an open-loop gait on the truth.

    Starts at rest at spin phi0 from `kinematics.configuration`/`consistent_velocity`; at every
    end of a step (phi_dot = 0) C is tilted along y_b (tangent to the base at G, away from the
    side of the spin) by u = u_ff (1 + 4 k_energy (E_des - E_osc) / E_des), clipped to
    [0, u_max], over `tilt_time` with a minimum-jerk profile, so energy is pumped against the
    spin damping `c_spin` (E_des from the spin `amplitude`) and G walks."""
    p = np.array(obj.params)
    q = kinematics.configuration(obj, np.zeros(3), nutation=nutation, phi=phi0)
    qd = kinematics.consistent_velocity(obj, q, 0.0)
    y = np.concatenate([q, qd])
    n = int(round(duration / dt))
    e_des = amplitude_energy(obj, nutation, amplitude)
    det = StepDetector()
    c_base = dae.c_position(q, obj.params)[:2].copy()
    tilt: tuple[float, np.ndarray, np.ndarray] | None = None  # (start, from, displacement)
    ts = np.empty(n + 1)
    ys = np.empty((n + 1, 10))
    cs = np.empty((n + 1, 3))
    ts[0] = 0.0
    ys[0] = y
    cs[0] = dae.c_position(y[:5], obj.params)
    refs = np.zeros((1, 3, 6))
    traj = np.empty((0, 10))
    lam = np.empty((0, 4))
    fext = np.zeros(3)
    events: list[dict] = []

    def c_ref(t: float) -> np.ndarray:
        r = np.zeros(6)
        if tilt is None:
            r[:2] = c_base
            return r
        t0, c_from, d = tilt
        s, sd, sdd = _min_jerk((t - t0) / tilt_time)
        r[:2] = c_from + s * d
        r[2:4] = sd / tilt_time * d
        r[4:6] = sdd / tilt_time**2 * d
        return r

    for k in range(n):
        t = k * dt
        for j, h in enumerate((0.0, 0.5 * dt, dt)):
            refs[0, j] = c_ref(t + h)
        dae.rk4_run(y, p, refs, fext, c_spin, dt, traj, lam, np.empty(0))
        t1 = (k + 1) * dt
        ts[k + 1] = t1
        ys[k + 1] = y
        cs[k + 1] = dae.c_position(y[:5], obj.params)
        if tilt is not None and t1 >= tilt[0] + tilt_time:
            c_base = tilt[1] + tilt[2]
            tilt = None
        for step_event in det.update(t1, float(y[4]), float(y[9])):
            ev = step_event.to_dict()
            events.append(ev)
            if ev["kind"] == "end" and tilt is None:
                e = oscillation_energy(obj, y[:5], y[5:])
                u = float(np.clip(u_ff * (1.0 + k_energy * (e_des - e) / e_des * 4.0),
                                  0.0, u_max))
                psi = float(y[2])
                yb = np.array([-math.cos(psi), -math.sin(psi)])
                d = -math.copysign(1.0, float(y[4])) * u * yb
                tilt = (t1, c_base.copy(), d)
    return Truth(t=ts, y=ys, c=cs, events=events, c_spin=c_spin)
