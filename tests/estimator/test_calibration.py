"""Calibration from a short rocking sequence recovers known mountings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics import dae
from estimator import _kernels as K
from estimator import calibration as cal
from estimator.filter import EstimatorConfig
from sim.estimated import EstimatedObserver
from sim.sensors import ImuModel, ImuSpec, MocapModel, MocapSpec, scripted_walk

MOUNT = K.matrix_to_quat(K.exp_rot(np.array([0.3, -0.5, 1.2])))
MARKER = K.matrix_to_quat(K.exp_rot(np.array([-0.2, 0.4, 0.7])))
OFFSET = (0.05, -0.03, 0.4)


def _angle_deg(qa: np.ndarray, qb: np.ndarray) -> float:
    Ra, Rb = K.quat_to_matrix(np.asarray(qa)), K.quat_to_matrix(np.asarray(qb))
    return math.degrees(float(np.linalg.norm(K.log_rot(Ra.T @ Rb))))


@pytest.fixture(scope="module")
def rocking(obj):
    """4 s of free rocking (C held still), seen by a rotated IMU and an offset marker body."""
    tr = scripted_walk(obj, 4.0, u_ff=0.0, k_energy=0.0, phi0=math.radians(25.0))
    imu = ImuModel(obj, ImuSpec(mount=tuple(MOUNT), yaw_offset=-0.7), seed=3)
    mo = MocapModel(obj, MocapSpec(rotation=tuple(MARKER), offset=OFFSET), seed=3)
    ims, poses = [], []
    for t, y in zip(tr.t, tr.y, strict=True):
        ims += imu.sample(float(t), y)
        poses += mo.sample(float(t), y)
    return tr, imu, ims, poses


def test_imu_mounting_is_recovered(rocking):
    tr, imu, ims, poses = rocking
    c = cal.imu_mount_from_rocking(ims, poses, MARKER)
    assert _angle_deg(c.mount, MOUNT) < 1.0
    assert abs(math.remainder(c.yaw_offset + 0.7, 2 * math.pi)) < math.radians(1.5)
    assert np.linalg.norm(c.gyro_bias - imu.bias) < math.radians(0.2)


def test_mocap_body_frame_is_recovered(rocking, obj):
    tr, _, _, poses = rocking
    c0 = dae.c_position(tr.y[0, :5], obj.params)
    c = cal.mocap_frame_from_rocking(obj, poses, c0)
    assert _angle_deg(c.rotation, MARKER) < 0.5
    assert np.linalg.norm(c.offset - np.array(OFFSET)) < 0.004
    assert c.residual < 0.005


def test_no_motion_cannot_calibrate(obj, rocking):
    tr, _, ims, poses = rocking
    still = [type(s)(t=s.t, quat=s.quat, gyro=np.zeros(3), accel=s.accel) for s in ims]
    frozen = [type(p)(t=p.t, body=p.body, position=poses[0].position, quat=poses[0].quat)
              for p in poses]
    with pytest.raises(cal.CalibrationError, match="rock the object"):
        cal.imu_mount_from_rocking(still, frozen, MARKER)
    with pytest.raises(cal.CalibrationError):
        cal.imu_mount_from_rocking(ims[:5], poses[:5])


def test_calibrated_config_estimates_well(obj, truth, rocking, helpers):
    """The walk seen through the rotated IMU and offset marker, with the calibration from the
    rocking sequence in the config, is estimated as well as with the true mounting."""
    tr, _, ims, poses = rocking
    ci = cal.imu_mount_from_rocking(ims, poses, MARKER)
    cm = cal.mocap_frame_from_rocking(obj, poses, dae.c_position(tr.y[0, :5], obj.params))
    cfg = cal.apply(EstimatorConfig(), ci, cm)
    imu = ImuSpec(mount=tuple(MOUNT), yaw_offset=-0.7)
    mocap = MocapSpec(rotation=tuple(MARKER), offset=OFFSET)
    obs = EstimatedObserver(obj, seed=4, mode="fused", imu=imu, mocap=mocap)
    # the observer configures the true mounting: replace it by the calibrated one
    obs.estimator = type(obs.estimator)(obj, cfg)
    errs = []
    for k in range(0, 5000):
        t = float(truth.t[k])
        obs.feed(obs.sample(t, truth.y[k]))
        if k % 10 == 0 and t > 2.0:
            st = obs.estimator.state(t)
            errs.append((st.q[4] - truth.y[k, 4], st.qd[4] - truth.y[k, 9]))
    e = np.array(errs)
    # the residual calibration error (a few tenths of a degree) shows as a bias of phi
    assert math.degrees(helpers["rms"](e[:, 0])) < 0.8
    assert math.degrees(helpers["rms"](e[:, 1])) < 2.0
