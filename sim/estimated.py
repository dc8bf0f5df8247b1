"""Closing the loop through the estimator: an observer that samples the emulated sensors from
the truth, feeds an ObjectEstimator and returns its state.

`make_estimated_observer(obj, seed)` gives a callable `(t, y_true) -> ObjectState` for
`sim.closedloop.ClosedLoopSim(observer=...)`: call it with increasing t; between calls the
sensors sample the truth interpolated at 1 kHz, so they keep their own rates. The calibration
the estimator gets is the sensors' true mounting ("given in config"), with the IMU's reference
yaw off by `yaw_error` (1 deg: the filter estimates the rest when mocap is there).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from dynamics.object import ObjectModel
from dynamics.state import ObjectState
from estimator import _kernels as K
from estimator.filter import EstimatorConfig, ObjectEstimator
from estimator.types import ControlPointSample, ImuSample, MocapPose
from sim.sensors import (
    ControlPointModel,
    ControlPointSpec,
    ImuModel,
    ImuSpec,
    MocapModel,
    MocapSpec,
)

MODES = ("fused", "imu_only", "mocap_only")


def config_for(imu: ImuSpec, mocap: MocapSpec, base: EstimatorConfig | None = None,
               yaw_error: float = 0.0) -> EstimatorConfig:
    """An estimator config carrying the sensors' calibration."""
    cfg = base or EstimatorConfig()
    return replace(cfg, imu_mount=tuple(imu.mount), imu_yaw_offset=imu.yaw_offset + yaw_error,
                   mocap_body=mocap.body, mocap_rotation=tuple(mocap.rotation),
                   mocap_offset=tuple(mocap.offset))


class EstimatedObserver:
    """Sensors sampled from the truth, fed to the estimator; `__call__` returns its state."""

    def __init__(self, obj: ObjectModel, seed: int = 0, mode: str = "fused",
                 imu: ImuSpec | None = None, mocap: MocapSpec | None = None,
                 control_point: ControlPointSpec | None = None,
                 config: EstimatorConfig | None = None, t0: float = 0.0,
                 yaw_error: float = math.radians(1.0), substep: float = 0.001) -> None:
        if mode not in MODES:
            raise ValueError(f"mode '{mode}' is not one of {', '.join(MODES)}")
        self.mode = mode
        self.substep = substep
        self._prev: tuple[float, np.ndarray] | None = None
        self.imu_spec = imu or ImuSpec()
        self.mocap_spec = mocap or MocapSpec()
        self.imu = ImuModel(obj, self.imu_spec, seed=seed, t0=t0) if mode != "mocap_only" \
            else None
        self.mocap = MocapModel(obj, self.mocap_spec, seed=seed, t0=t0) \
            if mode != "imu_only" else None
        self.cp = ControlPointModel(obj, control_point, seed=seed, t0=t0)
        self.estimator = ObjectEstimator(
            obj, config_for(self.imu_spec, self.mocap_spec, config, yaw_error))

    def sample(self, t: float, y_true: np.ndarray) -> list:
        """The sensor samples delivered by time t (in delivery order)."""
        out: list = []
        if self.imu is not None:
            out += self.imu.sample(t, y_true)
        if self.mocap is not None:
            out += self.mocap.sample(t, y_true)
        out += self.cp.sample(t, y_true)
        return out

    def feed(self, samples: list) -> None:
        est = self.estimator
        for s in samples:
            if isinstance(s, ImuSample):
                est.push_imu(s)
            elif isinstance(s, MocapPose):
                est.push_mocap(s)
            elif isinstance(s, ControlPointSample):
                est.push_control_point(s.t, s.position)

    def __call__(self, t: float, y_true: np.ndarray) -> ObjectState:
        """Sample the sensors up to t and return the estimate at t. Called less often than
        every `substep` (the closed loop calls once per 10 ms chunk), the sensors sample the
        truth interpolated linearly between the calls, so they keep their own rates (the
        interpolation error, ~0.03 deg over 10 ms of rocking, is far below the sensor noise)."""
        y = np.asarray(y_true, dtype=float)
        prev = self._prev
        if prev is not None and self.substep > 0 and t - prev[0] > 1.5 * self.substep:
            t0, y0 = prev
            n = int(math.floor((t - t0) / self.substep + 1e-9))
            for k in range(1, n):
                tk = t0 + k * self.substep
                a = (tk - t0) / (t - t0)
                self.feed(self.sample(tk, y0 + a * (y - y0)))
        self.feed(self.sample(t, y))
        self._prev = (t, y.copy())
        return self.estimator.state(t)


def make_estimated_observer(obj: ObjectModel, seed: int = 0, mode: str = "fused",
                            **kwargs: object) -> EstimatedObserver:
    """The observer hook of the closed-loop sim: `(t, y_true) -> ObjectState` through the
    emulated IMU, mocap and robot state and the estimator (`mode` picks the sensors)."""
    return EstimatedObserver(obj, seed=seed, mode=mode, **kwargs)  # type: ignore[arg-type]


def rotation_error_deg(q_est: np.ndarray, q_true: np.ndarray) -> float:
    """Angle (deg) between the body rotations of two configurations."""
    Ra = K.body_rotation(q_est[2], q_est[3], q_est[4])
    Rb = K.body_rotation(q_true[2], q_true[3], q_true[4])
    return math.degrees(float(np.linalg.norm(K.log_rot(Ra.T @ Rb))))
