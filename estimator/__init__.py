"""The object estimator: IMU, mocap and the robot's C fused into the object state."""

from estimator.events import StepDetector, StepEvent
from estimator.filter import EstimatorConfig, ObjectEstimator
from estimator.types import ControlPointSample, ImuSample, MocapPose

__all__ = ["ControlPointSample", "EstimatorConfig", "ImuSample", "MocapPose", "ObjectEstimator",
           "StepDetector", "StepEvent"]
