"""Calibration from a short rocking sequence (C held still by the robot, the object rocking
freely for a few steps), or given in the config.

- `imu_mount_from_rocking`: the IMU's mounting rotation R_bi (IMU frame -> object body frame)
  and the yaw of its reference frame, from its gyro and the object's mocap poses. The body
  angular velocity from the poses and the gyro are the same vectors in two frames (the gyro
  bias is a constant offset), so R_bi is the rotation of the centred point sets (Kabsch).
  Rocking turns the object about the axis CG, which sweeps the body frame as G rolls round
  the rim, so the vectors span enough directions.
- `mocap_frame_from_rocking`: the mocap rigid body's frame relative to the object model
  (rotation R_bm and marker origin r_bm in the body frame), from the poses alone and C: every
  pose must put the rim on the ground (z_D = R sin(theta)) and C where the robot holds it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from dynamics import kinematics
from dynamics.object import ObjectModel
from estimator import _kernels as K
from estimator.filter import EstimatorConfig
from estimator.types import ImuSample, MocapPose


class CalibrationError(ValueError):
    """The sequence cannot determine the calibration (too short, too little motion)."""


@dataclass
class ImuCalibration:
    mount: np.ndarray          # quaternion (w, x, y, z) of R_bi
    yaw_offset: float          # yaw of the IMU's reference frame in {s} (rad)
    gyro_bias: np.ndarray      # mean gyro bias over the sequence (IMU frame, rad/s)
    residual: float            # RMS misfit of the angular velocities (rad/s)
    samples: int


@dataclass
class MocapCalibration:
    rotation: np.ndarray       # quaternion (w, x, y, z) of R_bm
    offset: np.ndarray         # marker origin in the body frame (m)
    residual: float            # RMS misfit of the constraints (m)
    samples: int


def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """R minimising sum |a_k - R b_k|^2 (a, b: (n, 3), centred)."""
    H = b.T @ a
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    return Vt.T @ np.diag([1.0, 1.0, d]) @ U.T


def imu_mount_from_rocking(imu: Sequence[ImuSample], mocap: Sequence[MocapPose],
                           mocap_rotation: np.ndarray | None = None,
                           baseline: float = 0.05) -> ImuCalibration:
    """R_bi and the IMU's reference yaw from a rocking sequence with IMU and mocap."""
    R_bm = K.quat_to_matrix(np.asarray(mocap_rotation if mocap_rotation is not None
                                       else (1.0, 0.0, 0.0, 0.0), dtype=float))
    poses = sorted((p for p in mocap if np.all(np.isfinite(p.quat))), key=lambda p: p.t)
    ims = sorted((s for s in imu if np.all(np.isfinite(s.gyro))), key=lambda s: s.t)
    if len(poses) < 20 or len(ims) < 20:
        raise CalibrationError("need at least 20 mocap poses and 20 IMU samples")
    tp = np.array([p.t for p in poses])
    Rs = [K.quat_to_matrix(np.asarray(p.quat, float)) @ R_bm.T for p in poses]
    ti = np.array([s.t for s in ims])
    gyro = np.array([s.gyro for s in ims])
    a_list, b_list = [], []
    j = 0
    for i in range(len(poses)):
        while j < len(poses) and tp[j] < tp[i] + baseline:
            j += 1
        if j >= len(poses):
            break
        dt = tp[j] - tp[i]
        if dt > 2.0 * baseline:
            continue
        w_b = K.log_rot(Rs[i].T @ Rs[j]) / dt   # mean body rate over [t_i, t_j]
        if tp[i] < ti[0] or tp[j] > ti[-1] or ((ti >= tp[i]) & (ti <= tp[j])).sum() < 2:
            continue
        # the gyro's mean over exactly the same interval (linear interpolation)
        grid = np.linspace(tp[i], tp[j], 9)
        a_list.append(w_b)
        b_list.append([float(np.interp(grid, ti, gyro[:, m]).mean()) for m in range(3)])
    if len(a_list) < 10:
        raise CalibrationError("too few overlapping IMU and mocap intervals")
    a = np.array(a_list)
    b = np.array(b_list)
    if np.linalg.svd(a - a.mean(axis=0), compute_uv=False)[1] < 0.05 * math.sqrt(len(a)):
        raise CalibrationError("the motion spans too few directions: rock the object more")
    R_bi = _kabsch(a - a.mean(axis=0), b - b.mean(axis=0))
    bias = b.mean(axis=0) - R_bi.T @ a.mean(axis=0)
    res = float(np.sqrt(np.mean(np.sum((a - (b - bias) @ R_bi.T) ** 2, axis=1))))
    # yaw of the reference frame: Rz(-delta) = R_meas R_bi^T R_sb^T at matched times
    yaws = []
    for s in ims:
        k = int(np.searchsorted(tp, s.t))
        k = min(max(k, 0), len(tp) - 1)
        if abs(tp[k] - s.t) > 0.01:
            continue
        Rz = K.quat_to_matrix(np.asarray(s.quat, float)) @ R_bi.T @ Rs[k].T
        yaws.append(-math.atan2(Rz[1, 0], Rz[0, 0]))
    if not yaws:
        raise CalibrationError("no IMU sample within 10 ms of a mocap pose")
    yaw = math.atan2(np.mean(np.sin(yaws)), np.mean(np.cos(yaws)))
    return ImuCalibration(K.matrix_to_quat(np.ascontiguousarray(R_bi)), yaw, bias, res, len(a))


def mocap_frame_from_rocking(obj: ObjectModel, mocap: Sequence[MocapPose], c: np.ndarray
                             ) -> MocapCalibration:
    """R_bm and r_bm from poses of the object rocking with C held at `c` ({s})."""
    poses = [p for p in mocap if np.all(np.isfinite(p.quat)) and np.all(np.isfinite(p.position))]
    if len(poses) < 20:
        raise CalibrationError("need at least 20 mocap poses")
    c = np.asarray(c, dtype=float)
    Rm = [K.quat_to_matrix(np.asarray(p.quat, float)) for p in poses]
    pm = [np.asarray(p.position, float) for p in poses]

    def residuals(v: np.ndarray) -> np.ndarray:
        R_bm = K.exp_rot(v[:3])
        r_bm = v[3:]
        out = np.empty(4 * len(poses))
        for k, (R, p) in enumerate(zip(Rm, pm, strict=True)):
            Rsb = R @ R_bm.T
            psi, theta, phi = K.angles_from_rotation(Rsb)
            d = p - Rsb @ r_bm
            q = np.array([d[0], d[1], psi, theta, phi])
            C = kinematics.points(obj, q)["C"]
            out[4 * k] = d[2] - obj.radius * math.sin(theta)
            out[4 * k + 1: 4 * k + 4] = C - c
        return out

    sol = least_squares(residuals, np.zeros(6), method="lm", xtol=1e-12, ftol=1e-12)
    res = float(np.sqrt(np.mean(sol.fun**2)))
    return MocapCalibration(K.matrix_to_quat(K.exp_rot(sol.x[:3])), sol.x[3:].copy(), res,
                            len(poses))


def apply(config: EstimatorConfig, imu: ImuCalibration | None = None,
          mocap: MocapCalibration | None = None) -> EstimatorConfig:
    """The config with the calibration filled in."""
    out = config
    if imu is not None:
        out = replace(out, imu_mount=tuple(float(v) for v in imu.mount),
                      imu_yaw_offset=float(imu.yaw_offset))
    if mocap is not None:
        out = replace(out, mocap_rotation=tuple(float(v) for v in mocap.rotation),
                      mocap_offset=tuple(float(v) for v in mocap.offset))
    return out
