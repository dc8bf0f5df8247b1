"""The estimator's input samples: what the IMU node, the motion capture and the robots report.

Every sample carries `t`, the monotonic time (s) at which its data was *measured* (not when it
arrived), so late samples can be put back in their place on the time line.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ImuSample:
    """The object's IMU: fused orientation quaternion (w, x, y, z) of the IMU frame in the IMU's
    own reference frame, angular velocity (rad/s, IMU frame) and specific force (m/s^2, IMU
    frame)."""

    t: float
    quat: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass
class MocapPose:
    """One motion-capture rigid-body pose in {s}: position (m) and quaternion (w, x, y, z)."""

    t: float
    body: str
    position: np.ndarray
    quat: np.ndarray


@dataclass
class ControlPointSample:
    """The control point C in {s} (m) as the robot state gives it (end-effector, vehicle plus
    offset, or the cable solution)."""

    t: float
    position: np.ndarray
