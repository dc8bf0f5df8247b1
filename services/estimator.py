"""The estimator service: the object state on `rw/1/object/state`.

backend `truth` (SITL only): the sim's ground truth passed through with its measurement time, so
the rest of the system can be developed and timed before the filter; backend `filter`:
estimator.ObjectEstimator fed by `rw/1/sensor/imu/*`, `rw/1/sensor/mocap/*` and the robots'
states (C), its state published at each IMU sample (at each of the object's mocap poses when
no IMU is running: the aerial settings).
"""

from __future__ import annotations

import math
import time

import numpy as np

from estimator.types import ImuSample, MocapPose
from services.base import ServiceBase
from services.messages import ImuMsg, Keys, MocapMsg, ObjectStateMsg, RobotStateMsg, SimTruthMsg


def _l(v) -> list[float]:
    return [float(x) for x in v]


class EstimatorService(ServiceBase):
    kind = "estimator"
    tick_hz = 50.0

    def __init__(self, dep, svc) -> None:
        super().__init__(dep, svc)
        self.p = svc.params
        self.backend = svc.backend
        self.est = None
        self.team = None
        self.robot_pos: dict[str, np.ndarray] = {}
        self.robot_t: dict[str, float] = {}
        self.robot_vel: dict[str, np.ndarray] = {}
        self.t_c = -float("inf")  # the time of the last C pushed
        self.c_est: np.ndarray | None = None  # the last estimated C (the cables' hint)
        self.g_est: np.ndarray | None = None  # and contact point G
        self.t_object_mocap = -math.inf  # when the object's mocap pose last came in
        self.t_last_in = time.monotonic()
        self.t_imu = -float("inf")  # arrival of the last IMU sample

    def _estimator(self):
        """estimator.ObjectEstimator as this deployment configures it."""
        from estimator.filter import EstimatorConfig, ObjectEstimator

        try:
            cfg = EstimatorConfig(**self.p.config)
        except TypeError as e:
            from services.config import ConfigError

            raise ConfigError(f"services.{self.name}.params.config: {e}") from None
        return ObjectEstimator(self.dep.load_object(), cfg)

    def warm_up(self) -> dict | None:
        """The filter on synthetic IMU, mocap and C samples (estimator.warmup), a throwaway
        copy of this deployment's; the truth pass-through compiles nothing."""
        if self.backend == "truth":
            return None
        from estimator.warmup import warm_up

        return warm_up(self._estimator())

    def setup(self) -> None:
        if self.backend == "truth":
            # the pass-through is a few microseconds of work: done on the zenoh thread, it
            # saves the hand-off to the main thread (one scheduling delay less per state)
            self.bus.subscribe(Keys.SIM_TRUTH, self.handle)
            return
        from services.layout import team

        self.est = self._estimator()
        self.team = team(self.dep)
        self.bus.subscribe("rw/1/sensor/imu/*", self.enqueue)
        self.bus.subscribe("rw/1/sensor/mocap/*", self.enqueue)
        for r in self.team.robots:
            self.bus.subscribe(f"rw/1/robot/{r.id}/state", self.enqueue)

    def handle(self, key: str, msg) -> None:
        self.t_last_in = time.monotonic()
        if isinstance(msg, SimTruthMsg):
            self.bus.put(Keys.OBJECT_STATE, ObjectStateMsg(
                t_meas=msg.t_meas, q=msg.q, qd=msg.qd, G=msg.G, D=msg.D, C=msg.C,
                energy=msg.energy, energy_osc=msg.energy_osc, energy_std=0.0,
                valid=not msg.fell, source="truth", t_pub=time.monotonic(), input="sim/truth",
                t_in_pub=msg.t_pub))
        elif isinstance(msg, ImuMsg):
            self.est.push_imu(ImuSample(t=msg.t_meas, quat=np.array(msg.quat),
                                        gyro=np.array(msg.gyro), accel=np.array(msg.accel)))
            self.t_imu = self.t_last_in
            self._publish(msg.t_meas, key.removeprefix("rw/1/"), msg.t_pub)
        elif isinstance(msg, MocapMsg):
            self.est.push_mocap(MocapPose(t=msg.t_meas, body=msg.body,
                                          position=np.array(msg.position),
                                          quat=np.array(msg.quat)))
            if msg.body == self.est.cfg.mocap_body:
                self.t_object_mocap = self.t_last_in
            # without an IMU (the aerial settings: mocap only) the object's pose paces it
            if msg.body == self.est.cfg.mocap_body and self.t_last_in - self.t_imu > 0.1:
                self._publish(msg.t_meas, key.removeprefix("rw/1/"), msg.t_pub)
        elif isinstance(msg, RobotStateMsg):
            self.robot_pos[msg.robot_id] = np.array(msg.position)
            self.robot_vel[msg.robot_id] = np.array(msg.velocity)
            self.robot_t[msg.robot_id] = msg.t_meas
            ids = [r.id for r in self.team.robots]
            if all(i in self.robot_pos for i in ids):  # C from where the robots are
                from planner.allocation import c_from_robots

                # C is known as of the oldest of the robots' latest states; two robots'
                # interleaved stamps would otherwise run the C stream backwards
                t_c = min(self.robot_t[i] for i in ids)
                if t_c <= self.t_c:
                    return
                self.t_c = t_c
                # cables as taut rods (what the gait relies on), C where they meet the sphere
                # about the estimated contact point through the estimated C
                from planner.allocation import taut_about
                from planner.cables import CableError

                # each robot back to t_c along its velocity: two arms' states are up to a
                # period apart, 6 mm at a tilt's 0.6 m/s against C's 0.5 mm noise, and the
                # filter gated nearly every C of a dual-arm walk
                pos = [self.robot_pos[i] - self.robot_vel[i] * (self.robot_t[i] - t_c)
                       for i in ids]
                if (self.c_est is not None and self.t_last_in - self.t_object_mocap < 0.5
                        and not all(taut_about(self.team, pos, self.c_est))):
                    # the slack formation before pre-tension, a cable paid out or let go: taut
                    # rods would put C up to the slack away from the vehicles. Judged while the
                    # object's mocap holds the estimate: without it (the IMU settings) C from
                    # the robots is the estimate's only position and must not be cut off by it
                    self.count("c_not_taut")
                    return
                try:
                    c, _ = c_from_robots(self.team, pos, c_hint=self.c_est, taut=True,
                                         contact=self.g_est)
                except CableError as e:  # robots farther apart than their cables: no C
                    self.count("c_unlocated")
                    if self.extra_counters["c_unlocated"] in (1, 100, 10000):
                        self.log.warning("no C from the robots: %s", e)
                    return
                self.est.push_control_point(t_c, np.asarray(c, float))

    def _publish(self, t: float, source_key: str, t_in_pub: float) -> None:
        """The state at t, the measurement time of the input `source_key` (published at
        t_in_pub: the report tells the sensor's delay from the chain's by it)."""
        s = self.est.state(t)
        fields = (s.q, s.qd, s.G, s.D, s.C, [s.energy, s.energy_osc, s.energy_std])
        if not all(v is not None and np.all(np.isfinite(v)) for v in fields):
            self.count("nonfinite_states")  # never on the bus; the filter restarts itself
            return
        if s.valid and s.C is not None and np.all(np.isfinite(s.C)):
            self.c_est = np.asarray(s.C, float)
            self.g_est = np.asarray(s.G, float) if s.G is not None else None
        self.bus.put(Keys.OBJECT_STATE, ObjectStateMsg(
            t_meas=t, q=_l(s.q), qd=_l(s.qd), G=_l(s.G), D=_l(s.D), C=_l(s.C),
            energy=float(s.energy), energy_osc=float(s.energy_osc),
            energy_std=float(s.energy_std), valid=bool(s.valid), source="filter",
            t_pub=time.monotonic(), input=source_key, t_in_pub=t_in_pub))

    def tick(self, now: float) -> None:
        if now - self.t_last_in > self.p.stale_s:
            self.count("stale_ticks")
        if self.est is not None:
            self.extra_counters.update({f"est_{k}": int(v) for k, v in self.est.counters.items()})
