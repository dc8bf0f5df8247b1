"""The object estimator: an extended Kalman filter (filterpy) on the rolling object.

Why an EKF and not a UKF: the process model is the paper's constrained dynamics (3) integrated
by a compiled RK4, and every measurement is a smooth function with a cheap Jacobian (the Euler
map for rotations, the generated Jacobian of C), so linearisation errors are far below the
sensor noise at 100-240 Hz; a UKF would need 25 sigma-point integrations of the DAE per step
where the EKF needs one plus a finite-difference Jacobian, which is what keeps the filter well
above 2000 updates/s on one core.

State x (12): q = (x_D, y_D, psi, theta, phi), the Euler rates (psi_dot, theta_dot, phi_dot),
the gyro bias (IMU frame) and the yaw delta of the IMU's reference frame in {s}. The velocity of
D is not a state: it is the rolling-without-slipping velocity implied by the Euler rates, so
between frames and through a dropout G moves by rolling, never by integrating accelerations.
The rates move by the DAE (dynamics.dae.accelerations) with the acceleration of C from the robot
state when known (zero otherwise), plus process noise.

Measurements, applied in timestamp order: the IMU gyro (z = R_bi^T E(q) rates + b, E the Euler
map of dynamics.kinematics: q_dot is never the body rate itself), the IMU's fused orientation
(its gravity reference is already in it: the accelerometer is validated but not fused), the
mocap pose of the object, and the position of C from the robot state (ties x_D, y_D and the
nutation to the angles when mocap is absent). A late sample is put back in its place: the
filter rewinds to the checkpoint before it and re-runs the later samples (`history` seconds
are kept). Every innovation is gated by its Mahalanobis distance; bad input is counted in
`counters` and never reaches the filter. A run of `reinit_after` gated samples of one stream
means the state, not the stream, is wrong: the mocap re-initialises it; without mocap, C (the
only position) gated for `c_reinit_after_s` restarts the filter from the next IMU sample.

filterpy's ExtendedKalmanFilter holds x and P and predicts the covariance; the update is the
same Joseph-form equations compiled (`_kernels.gated_update`, 3-4x faster than filterpy's
`update`, which `config.filterpy_update` selects; a test checks that both agree).
"""

from __future__ import annotations

import bisect
import heapq
import math
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from dynamics import energy as energy_mod
from dynamics import kinematics
from dynamics.object import ObjectModel
from dynamics.state import ObjectState
from estimator import _kernels as K
from estimator.events import StepDetector
from estimator.types import ControlPointSample, ImuSample, MocapPose

NX = K.NX


@dataclass
class EstimatorConfig:
    """Calibration, noise figures and the filter's tuning. Angles in rad, lengths in m."""

    # calibration: the IMU's mounting (IMU frame -> object body frame) and its reference yaw
    imu_mount: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    imu_yaw_offset: float = 0.0
    imu_yaw_offset_std: float = 0.05
    # the mocap rigid body of the object: rotation body -> marker frame and marker origin
    mocap_body: str = "object"
    mocap_rotation: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    mocap_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # mocap bodies of robots holding C directly: C = position + offset ({s})
    robot_offsets: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    # sensor noise (per sample)
    gyro_noise: float = math.radians(0.15)
    gyro_bias_std: float = math.radians(1.0)
    gyro_bias_walk: float = math.radians(0.02)
    imu_quat_noise: float = math.radians(0.8)
    mocap_pos_noise: float = 0.0005
    mocap_rot_noise: float = math.radians(0.2)
    c_noise: float = 0.0005
    c_use_height: bool = True        # the robot holds C's height too (taut cables; not a
                                     # caging end-effector the rod slides through)
    # process model
    c_spin: float = 0.01
    rate_noise: float = 0.25         # rad/s^2/sqrt(Hz) on the Euler rates
    slip_noise: float = 0.002        # m/sqrt(s) on x_D, y_D
    yaw_offset_walk: float = 0.002   # rad/sqrt(s)
    c_jerk: float = 300.0           # spectral density of the jerk of C (tracker), m^2/s^5
    use_c_accel: bool = True
    # C's acceleration fed to the model is clipped to this (m/s^2): no robot moves C faster,
    # and a jumpy C stream (light vehicles on cables) must not drive the model wild
    c_accel_limit: float = 20.0
    # rates beyond this (rad/s) are no rocking object but a diverged filter: it restarts
    max_rate: float = 30.0
    max_substep: float = 0.005
    accel_coupling: float = 1.0      # rate noise grows by (|a_C| / accel_coupling)^2 (m/s^2)
    gyro_max_innovation: float = 3.0  # rad/s: a larger gyro innovation is an outlier
    filterpy_update: bool = False    # filterpy's EKF.update instead of the compiled one
    # robustness
    gate_prob: float = 0.9999
    history: float = 0.5
    reorder_delay: float = 0.0       # hold samples this long before applying them (s)
    quat_norm_tol: float = 0.02
    max_future: float = 1.0
    reinit_after: int = 25
    # without mocap: every C gated for this long (s) means the state diverged: restart
    c_reinit_after_s: float = 3.0
    stale_after: float = 0.3
    # a state is valid only once the position of D is known this well: an IMU-only start puts
    # D at `initial_xy` with 1 m of uncertainty, and a gait made from that state would command
    # the robot to a C tens of centimetres from where it holds the object
    valid_position_std: float = 0.10
    initial_xy: tuple[float, float] = (0.0, 0.0)


class _Diverged(Exception):
    """The prediction left every physical bound: the filter must restart."""


class _Ekf(ExtendedKalmanFilter):
    """filterpy's EKF with the state prediction done by the compiled rolling model."""

    def predict_x(self, u: np.ndarray | None = None) -> None:
        if u is not None:
            self.x = u


class _CTracker:
    """Constant-acceleration Kalman filter of C's horizontal motion (both axes share P)."""

    def __init__(self, jerk: float, noise: float) -> None:
        self.q = jerk
        self.r = noise * noise
        self.t: float | None = None
        self.x = np.zeros((3, 2))
        self.P = np.eye(3)

    def update(self, t: float, c: np.ndarray) -> None:
        if self.t is None or t - self.t > 0.5:
            self.t = t
            self.x[:] = 0.0
            self.x[0] = c[:2]
            self.P = np.diag([self.r, 0.05, 5.0])
            return
        dt = t - self.t
        if dt <= 0:
            return
        F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        Q = self.q * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6],
                               [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                               [dt**3 / 6, dt**2 / 2, dt]])
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + Q
        s = self.P[0, 0] + self.r
        k = self.P[:, 0] / s
        self.x += np.outer(k, c[:2] - self.x[0])
        self.P -= np.outer(k, self.P[0, :])
        self.t = t

    def accel(self) -> np.ndarray:
        return self.x[2].copy()


@dataclass
class _Item:
    t: float
    seq: int
    kind: str                 # "imu" | "mocap" | "c" (control point)
    data: tuple


@dataclass
class _Ckpt:
    t: float
    x: np.ndarray
    P: np.ndarray
    a_c: np.ndarray
    t_meas: float             # time of the last accepted measurement


def _vec(v: object, n: int) -> np.ndarray | None:
    try:
        a = np.asarray(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return None
    return a if a.shape == (n,) else None


class ObjectEstimator:
    """Fuses the object's IMU, mocap poses and the robot's C into the object state."""

    def __init__(self, obj: ObjectModel, config: EstimatorConfig | None = None,
                 c_height: float | None = None) -> None:
        """`c_height`: the height (m) at which the robot holds C, if known; it is used as a
        measurement while no control-point samples arrive (IMU alone without robot state)."""
        self.obj = obj
        self.cfg = config or EstimatorConfig()
        c = self.cfg
        self.p = np.array(obj.params)
        self.c_height = c_height
        self.R_bi = K.quat_to_matrix(np.asarray(c.imu_mount, dtype=float))
        self.R_bm = K.quat_to_matrix(np.asarray(c.mocap_rotation, dtype=float))
        self.r_bm = np.asarray(c.mocap_offset, dtype=float)
        self._robots = {k: np.asarray(v, dtype=float) for k, v in c.robot_offsets.items()}
        self._gate = {n: float(chi2.ppf(c.gate_prob, n)) for n in range(1, 7)}
        self._R_gyro = np.eye(3) * c.gyro_noise**2
        self._R_quat = np.eye(3) * c.imu_quat_noise**2
        self._R_imu = np.diag([c.gyro_noise**2] * 3 + [c.imu_quat_noise**2] * 3)
        self._R_mocap = np.diag([c.mocap_pos_noise**2] * 3 + [c.mocap_rot_noise**2] * 3)
        self._R_c = np.eye(3) * c.c_noise**2
        q = np.zeros(NX)
        q[0:2] = c.slip_noise**2
        q[2:5] = 1e-8
        q[5:8] = c.rate_noise**2
        q[8:11] = c.gyro_bias_walk**2
        q[11] = c.yaw_offset_walk**2
        self._Qc = np.diag(q)
        self.counters: dict[str, int] = {}
        self.events: list[dict] = []
        self._detector = StepDetector()
        self._tracker = _CTracker(c.c_jerk, c.c_noise)
        self._last_c: tuple[float, np.ndarray] | None = None
        self._stream_t: dict[str, float] = {}
        self._future_rejects = 0
        self._gated_mocap_run = 0
        self._gated_quat_run = 0
        self._c_gated_since: float | None = None  # the first C of the current gated run
        self._t_mocap_ok = -math.inf
        self._seq = 0
        self._t_state = -math.inf
        self.reset()

    # ----------------------------------------------------------------- public API
    def reset(self) -> None:
        """Forget the state (a restart): the next pose or IMU sample re-initialises it."""
        self.ekf = _Ekf(NX, 3)
        self.initialized = False
        self._t = -math.inf
        self._t_meas = -math.inf
        self._t_latest = -math.inf
        self._a_c = np.zeros(2)
        self._pending: list[tuple[float, int, _Item]] = []
        self._items: list[_Item] = []
        self._times: list[float] = []
        self._ckpts: list[_Ckpt] = []
        self._base: _Ckpt | None = None
        self._detector.reset()

    def push_imu(self, sample: ImuSample) -> None:
        """An IMU sample (orientation quaternion, gyro, accelerometer), stamped when measured."""
        t = self._time(sample, "imu")
        quat = _vec(getattr(sample, "quat", None), 4)
        gyro = _vec(getattr(sample, "gyro", None), 3)
        accel = _vec(getattr(sample, "accel", np.zeros(3)), 3)
        if t is None or quat is None or gyro is None or accel is None:
            return self._count("malformed_imu")
        if not (math.isfinite(t) and np.all(np.isfinite(quat)) and np.all(np.isfinite(gyro))
                and np.all(np.isfinite(accel))):
            return self._count("nonfinite_imu")
        quat = self._unit(quat, "imu")
        if quat is None:
            return
        if not self._stream_ok("imu", t):
            return
        self._add(_Item(t, self._next_seq(), "imu", (K.quat_to_matrix(quat), gyro)))

    def push_mocap(self, pose: MocapPose) -> None:
        """A mocap rigid-body pose: the object (config.mocap_body) or a robot holding C."""
        body = getattr(pose, "body", None)
        t = self._time(pose, "mocap")
        pos = _vec(getattr(pose, "position", None), 3)
        quat = _vec(getattr(pose, "quat", None), 4)
        if t is None or pos is None or quat is None or not isinstance(body, str):
            return self._count("malformed_mocap")
        if not (math.isfinite(t) and np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))):
            return self._count("nonfinite_mocap")
        if body in self._robots:
            return self.push_control_point(t, pos + self._robots[body], source=body)
        if body != self.cfg.mocap_body:
            return self._count("unknown_body")
        quat = self._unit(quat, "mocap")
        if quat is None:
            return
        if not self._stream_ok("mocap", t):
            return
        self._add(_Item(t, self._next_seq(), "mocap", (pos, K.quat_to_matrix(quat))))

    def push_control_point(self, t: float, c: np.ndarray, source: str = "robot") -> None:
        """The control point C ({s}) at time t from the robot state (or a robot's mocap body:
        `source` names the stream whose time stamps must increase)."""
        tt = (self._time(ControlPointSample(t, c), "control_point")
              if isinstance(t, (int, float)) else None)
        cv = _vec(c, 3)
        if tt is None or cv is None:
            return self._count("malformed_control_point")
        if not (math.isfinite(tt) and np.all(np.isfinite(cv))):
            return self._count("nonfinite_control_point")
        if not self._stream_ok("control_point", tt, source):
            return
        self._tracker.update(tt, cv)
        self._last_c = (tt, cv.copy())
        a_c = self._tracker.accel() if self.cfg.use_c_accel else np.zeros(2)
        na = float(np.linalg.norm(a_c))
        if na > self.cfg.c_accel_limit:
            self._count("c_accel_clipped")
            a_c = a_c * (self.cfg.c_accel_limit / na)
        self._add(_Item(tt, self._next_seq(), "c", (cv, a_c)))

    def state(self, t: float) -> ObjectState:
        """The state propagated to t (from the checkpoint before t when t is in the past)."""
        if not self.initialized or not math.isfinite(t):
            return ObjectState(t=float(t) if math.isfinite(t) else 0.0, q=np.zeros(5),
                               qd=np.zeros(5), valid=False)
        self._flush(t - self.cfg.reorder_delay)
        if t >= self._t:
            ck = _Ckpt(self._t, self.ekf.x, self.ekf.P, self._a_c, self._t_meas)
        else:
            i = bisect.bisect_right(self._times, t) - 1
            ck = self._ckpts[i] if i >= 0 else self._base
            if ck is None:
                ck = _Ckpt(self._t, self.ekf.x, self.ekf.P, self._a_c, self._t_meas)
        x, P = ck.x.copy(), ck.P.copy()
        if t > ck.t:
            # a state long after the last sample is stale anyway: predict at most 1 s
            dt = min(t - ck.t, 1.0)
            x, P = K.propagate_cov(x, P, self._Q(ck.a_c), self.p, ck.a_c, self.cfg.c_spin, dt,
                                   2.0 * self.cfg.max_substep)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
            self._count("diverged")
            self.reset()
            return ObjectState(t=float(t), q=np.zeros(5), qd=np.zeros(5), valid=False)
        st = self._object_state(t, x, P, valid=(t - ck.t_meas) <= self.cfg.stale_after)
        if t > self._t_state:
            self._t_state = t
            for ev in self._detector.update(t, st.phi, st.phi_dot):
                self.events.append(ev.to_dict())
            if len(self.events) > 400:
                del self.events[:200]
        return st

    # ----------------------------------------------------------------- input checks
    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _time(self, sample: object, kind: str) -> float | None:
        t = getattr(sample, "t", None)
        if isinstance(t, bool) or not isinstance(t, (int, float, np.floating)):
            return None
        return float(t)  # may be nan/inf: the caller counts it as non-finite

    def _unit(self, quat: np.ndarray, kind: str) -> np.ndarray | None:
        n = float(np.linalg.norm(quat))
        if abs(n - 1.0) > self.cfg.quat_norm_tol:
            self._count(f"quat_not_unit_{kind}")
            return None
        return quat / n

    def _stream_ok(self, stream: str, t: float, source: str = "") -> bool:
        key = f"{stream}:{source}"
        last = self._stream_t.get(key)
        if last is not None and t <= last:
            self._count(f"time_backwards_{stream}")
            return False
        if math.isfinite(self._t_latest) and t > self._t_latest + self.cfg.max_future:
            self._future_rejects += 1
            if self._future_rejects < 10:
                self._count(f"time_jump_{stream}")
                return False
            # every stream moved on: a restart of the clocks, not a bad sample
            self._count("restart_time_jump")
            self._stream_t.clear()
            self.reset()
        self._future_rejects = 0
        if self.initialized and t < self._t - self.cfg.history:
            self._count(f"too_late_{stream}")
            return False
        self._stream_t[key] = t
        return True

    # ----------------------------------------------------------------- time line
    def _add(self, item: _Item) -> None:
        self._t_latest = max(self._t_latest, item.t)
        if not self.initialized:
            if not self._initialize(item):
                return
        heapq.heappush(self._pending, (item.t, item.seq, item))
        self._flush(self._t_latest - self.cfg.reorder_delay)

    def _flush(self, t_lim: float) -> None:
        """Apply the held samples measured up to t_lim, in time order; a sample older than
        the filter's time (later than the reorder delay) is put in its place by a re-run."""
        pending = self._pending
        try:
            while pending and pending[0][0] <= t_lim:
                item = heapq.heappop(pending)[2]
                if item.t >= self._t:
                    self._process(item, first=True)
                    self._record(item)
                else:
                    self._rewind_insert(item)
        except _Diverged:
            self._count("diverged")  # the next pose or IMU sample re-initialises it
            self.reset()
            return
        self._trim()

    def _record(self, item: _Item) -> None:
        self._items.append(item)
        self._times.append(item.t)
        self._ckpts.append(_Ckpt(self._t, self.ekf.x.copy(), self.ekf.P.copy(),
                                 self._a_c.copy(), self._t_meas))

    def _rewind_insert(self, item: _Item) -> None:
        i = bisect.bisect_right(self._times, item.t)
        ck = self._ckpts[i - 1] if i > 0 else self._base
        if ck is None or item.t < ck.t:
            # older than anything kept (or than the initialisation)
            self._count("too_late_" + {"c": "control_point"}.get(item.kind, item.kind))
            return
        self._count("late_rerun")
        later = self._items[i:]
        del self._items[i:], self._times[i:], self._ckpts[i:]
        self._restore(ck)
        self._process(item, first=True)
        self._record(item)
        for it in later:
            self._process(it, first=False)
            self._record(it)

    def _restore(self, ck: _Ckpt) -> None:
        self._t = ck.t
        self.ekf.x = ck.x.copy()
        self.ekf.P = ck.P.copy()
        self._a_c = ck.a_c.copy()
        self._t_meas = ck.t_meas

    def _trim(self) -> None:
        cut = self._t - self.cfg.history
        n = bisect.bisect_left(self._times, cut)
        if n > 0:
            self._base = self._ckpts[n - 1]
            del self._items[:n], self._times[:n], self._ckpts[:n]

    # ----------------------------------------------------------------- filter
    def _Q(self, a_c: np.ndarray) -> np.ndarray:
        """Process noise density: the rates are less certain while C accelerates (the
        tracked acceleration of C lags a hard tilt)."""
        a2 = float(a_c @ a_c) / self.cfg.accel_coupling**2
        if a2 == 0.0:
            return self._Qc
        Q = self._Qc.copy()
        Q[5:8, 5:8] *= 1.0 + a2
        return Q

    def _predict(self, t: float) -> None:
        dt = t - self._t
        if dt <= 0.0:
            return
        n = max(1, int(math.ceil(dt / self.cfg.max_substep)))
        h = dt / n
        ekf = self.ekf
        ekf.Q = self._Q(self._a_c) * h
        for _ in range(n):
            x, F = K.propagate(ekf.x, self.p, self._a_c, self.cfg.c_spin, h)
            ekf.F = F
            ekf.predict(u=x)
        ekf.x[3] = min(max(ekf.x[3], 0.02), 1.55)
        self._t = t
        if not (np.all(np.isfinite(ekf.x)) and np.all(np.abs(ekf.x[5:8]) < self.cfg.max_rate)):
            raise _Diverged()

    def _update(self, y: np.ndarray, H: np.ndarray, R: np.ndarray, key: str, first: bool
                ) -> bool:
        """Gate the innovation y by its Mahalanobis distance, then apply it (the compiled
        Joseph-form update, or filterpy's `update` when config.filterpy_update)."""
        ekf = self.ekf
        gate = self._gate[len(y)]
        if self.cfg.filterpy_update:
            d2 = K.mahalanobis2(y, H, ekf.P, R)
            ok = math.isfinite(d2) and d2 <= gate
            if ok:
                x0, P0 = ekf.x.copy(), ekf.P.copy()
                ekf.update(y, HJacobian=lambda _x: H, Hx=lambda _x: np.zeros(len(y)), R=R)
                ekf.P = 0.5 * (ekf.P + ekf.P.T)
                xn, Pn = ekf.x, ekf.P
                ekf.x, ekf.P = x0, P0
        else:
            ok, d2, xn, Pn = K.gated_update(ekf.x, ekf.P, y, H, R, gate)
        if not ok:
            if first:
                self._count(f"gated_{key}")
            return False
        if not (np.all(np.isfinite(xn)) and np.all(np.isfinite(Pn))):
            if first:
                self._count("numeric_reject")
            return False
        ekf.x, ekf.P = xn, Pn
        return True

    def _process(self, item: _Item, first: bool) -> None:
        self._predict(item.t)
        ok = False
        if item.kind == "imu":
            R_meas, gyro = item.data
            yg, Hg = K.gyro_residual(self.ekf.x, gyro, self.R_bi)
            yq, Hq = K.imu_quat_residual(self.ekf.x, R_meas, self.R_bi)
            y, H = K.stack(yg, Hg, yq, Hq)
            ok = self._update(y, H, self._R_imu, "imu", False)
            quat_ok = ok
            if not ok:  # one of the two is bad: gate them one by one
                ok = self._update(yg, Hg, self._R_gyro, "gyro", False)
                if not ok and float(np.max(np.abs(yg))) < self.cfg.gyro_max_innovation:
                    # a plausible rate the model did not foresee (a hard tilt of C): the gyro
                    # is the direct measurement of the rates, so widen them and take it
                    self.ekf.P[5:8, 5:8] += np.eye(3) * float(yg @ yg)
                    ok = self._update(yg, Hg, self._R_gyro, "gyro", False)
                    if first:
                        self._count("widened_rates")
                if not ok and first:
                    self._count("gated_gyro")
                yq, Hq = K.imu_quat_residual(self.ekf.x, R_meas, self.R_bi)
                quat_ok = self._update(yq, Hq, self._R_quat, "imu_quat", first)
                ok = quat_ok or ok
            if first:
                self._gated_quat_run = 0 if quat_ok else self._gated_quat_run + 1
                if (self._gated_quat_run >= self.cfg.reinit_after
                        and item.t - self._t_mocap_ok < 0.2):
                    self._realign_imu_yaw(R_meas)
            if self.c_height is not None and (self._last_c is None
                                              or item.t - self._last_c[0] > 0.1):
                # no robot state: the known height of C still pins the nutation
                yc, Hc = K.c_residual(self.ekf.x, np.array([0.0, 0.0, self.c_height]),
                                      self.p, 3)
                self._update(yc[2:], np.ascontiguousarray(Hc[2:]), self._R_c[2:, 2:],
                             "c_height", first)
            if first:
                self._count("imu")
        elif item.kind == "mocap":
            pos, R_meas = item.data
            y, H = K.mocap_residual(self.ekf.x, pos, R_meas, self.R_bm, self.r_bm,
                                    self.obj.radius)
            ok = self._update(y, H, self._R_mocap, "mocap", first)
            if ok:
                self._t_mocap_ok = item.t
            if first:
                self._count("mocap")
                self._gated_mocap_run = 0 if ok else self._gated_mocap_run + 1
                if self._gated_mocap_run >= self.cfg.reinit_after:
                    # the pose has moved for good (the object was moved, a new body
                    # definition): start again from the mocap
                    self._count("reinit")
                    self._gated_mocap_run = 0
                    self._init_from_mocap(item, keep=True)
                    ok = True
        else:
            c, a_c = item.data
            self._a_c = np.asarray(a_c, dtype=float).copy()
            n = 3 if self.cfg.c_use_height else 2
            y, H = K.c_residual(self.ekf.x, c, self.p, n)
            ok = self._update(y, H, self._R_c[:n, :n], "control_point", first)
            if first:
                self._count("control_point")
                if ok:
                    self._c_gated_since = None
                elif self._c_gated_since is None:
                    self._c_gated_since = item.t
                elif (item.t - self._c_gated_since > self.cfg.c_reinit_after_s
                        and item.t - self._t_mocap_ok > 0.5):
                    # where the robots hold C has disagreed with the state for that long, and
                    # no mocap holds the pose: C is the only position, so the state has
                    # diverged (it would gate every C from now on); start again from the next
                    # IMU sample. (Shorter runs of gated C are a state the IMU is still pulling
                    # back: after a 0.8 s silence, over a second of it.)
                    self._count("reinit_control_point")
                    self._c_gated_since = None
                    raise _Diverged
        if ok:
            self._t_meas = item.t

    def _realign_imu_yaw(self, R_meas: np.ndarray) -> None:
        """Take the yaw of the IMU's reference frame from this sample against the mocap-held
        orientation. The yaw offset is learnt only through the IMU's own updates, so one far
        outside its prior (an uncalibrated IMU: any angle) has every IMU orientation gated and
        is never learnt; while the mocap is accepted the orientation is known without the IMU,
        and the offset is the rotation between the two."""
        x = self.ekf.x
        M = kinematics.body_rotation(x[:5]) @ self.R_bi @ np.asarray(R_meas, float).T
        x[11] = math.atan2(M[1, 0], M[0, 0])
        P = self.ekf.P
        P[11, :] = 0.0
        P[:, 11] = 0.0
        P[11, 11] = 4.0 * (self.cfg.imu_quat_noise**2 + self.cfg.mocap_rot_noise**2)
        self._gated_quat_run = 0
        self._count("imu_yaw_realigned")

    # ----------------------------------------------------------------- initialisation
    def _initialize(self, item: _Item) -> bool:
        if item.kind == "mocap":
            self._init_from_mocap(item, keep=False)
        elif item.kind == "imu":
            self._init_from_imu(item)
        else:
            return False
        self._count("init")
        return True

    def _set(self, t: float, x: np.ndarray, P: np.ndarray) -> None:
        self.ekf.x = x
        self.ekf.P = P
        self._t = t
        self._t_meas = t
        self.initialized = True
        self._items.clear()
        self._times.clear()
        self._ckpts.clear()
        self._base = _Ckpt(t, x.copy(), P.copy(), self._a_c.copy(), t)

    def _init_from_mocap(self, item: _Item, keep: bool) -> None:
        pos, R_meas = item.data
        Rsb = R_meas @ self.R_bm.T
        psi, theta, phi = K.angles_from_rotation(Rsb)
        d = pos - Rsb @ self.r_bm
        x = np.zeros(NX)
        x[:5] = (d[0], d[1], psi, theta, phi)
        c = self.cfg
        P = np.diag([c.mocap_pos_noise**2 * 4] * 2 + [c.mocap_rot_noise**2 * 4] * 3
                    + [1.0] * 3 + [c.gyro_bias_std**2] * 3 + [c.imu_yaw_offset_std**2])
        if keep and self.initialized:
            x[8:] = self.ekf.x[8:]
            P[8:, 8:] = self.ekf.P[8:, 8:]
        else:
            x[11] = c.imu_yaw_offset
        self._set(item.t, x, P)

    def _init_from_imu(self, item: _Item) -> None:
        R_meas, gyro = item.data
        c = self.cfg
        Rsb = K.rot_z(c.imu_yaw_offset) @ R_meas @ self.R_bi.T
        psi, theta, phi = K.angles_from_rotation(Rsb)
        x = np.zeros(NX)
        x[2:5] = (psi, theta, phi)
        x[11] = c.imu_yaw_offset
        q = x[:5]
        try:
            rates = kinematics.body_to_euler_rates(q, self.R_bi @ gyro)
        except Exception:
            rates = np.zeros(3)
        x[5:8] = rates
        xy_var = 1.0
        if self._last_c is not None and abs(self._last_c[0] - item.t) < 0.5:
            C = kinematics.points(self.obj, x[:5])["C"]
            x[0:2] = self._last_c[1][:2] - C[:2]
            xy_var = 0.01**2
        else:
            x[0:2] = c.initial_xy
        P = np.diag([xy_var] * 2 + [c.imu_quat_noise**2 + c.imu_yaw_offset_std**2]
                    + [c.imu_quat_noise**2] * 2 + [0.05] * 3 + [c.gyro_bias_std**2] * 3
                    + [c.imu_yaw_offset_std**2])
        P[2, 11] = P[11, 2] = c.imu_yaw_offset_std**2
        self._set(item.t, x, P)

    # ----------------------------------------------------------------- output
    def _object_state(self, t: float, x: np.ndarray, P: np.ndarray, valid: bool
                      ) -> ObjectState:
        q = x[:5].copy()
        D, C, G, qd, var = K.outputs(x, P, self.p)
        e = energy_mod.mechanical_energy(self.obj, q, qd)
        e_osc = e - energy_mod.equilibrium_potential(self.obj, float(C[2]))
        pos_std = math.sqrt(max(P[0, 0], P[1, 1], 0.0))
        ok = (valid and bool(np.all(np.isfinite(x))) and 0.02 < q[3] < 1.55
              and pos_std <= self.cfg.valid_position_std)
        return ObjectState(t=float(t), q=q, qd=qd, G=G, D=D, C=C,
                           energy=float(e), energy_osc=float(e_osc),
                           energy_std=math.sqrt(max(var, 0.0)), valid=ok)
