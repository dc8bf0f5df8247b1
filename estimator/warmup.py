"""The estimator's warm-up: the filter's real path on synthetic sensor samples, so every compiled
kernel it uses is compiled (or loaded from numba's cache) before the estimator serves a real
sample.

numba compiles a kernel at its first call, once per argument type signature. The warm-up feeds
a throwaway ObjectEstimator (made by the caller exactly as the service makes its own) what the
field feeds it, with the types of samples decoded from the bus (float64 arrays, Python floats):
the object rocking on the 3D DAE with C moving a little (so C's tracked acceleration enters the
process model), noise-free IMU samples (orientation, gyro, specific force) at 100 Hz with the
state queried after each as the service publishes it, mocap poses of the object and of every
robot body the config names, each arriving late (re-run of the time line), and C from the robot
states. Pure: time is simulated.
"""

from __future__ import annotations

import math

import numpy as np

from dynamics import dae
from dynamics.kinematics import configuration, consistent_velocity, euler_rates_to_body
from estimator import _kernels as K
from estimator.filter import ObjectEstimator
from estimator.types import ImuSample, MocapPose

DT = 1e-3  # the DAE step of the synthetic motion
G_UP = np.array([0.0, 0.0, 1.0])


def motion(obj, seconds: float, nutation_deg: float = 20.0, amplitude_deg: float = 15.0,
           c_amplitude: float = 0.01, c_hz: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """(t (n,), y (n, 10)): the object released at the spin `amplitude_deg` with C swaying
    `c_amplitude` m sideways at `c_hz`, at the DAE's 1 kHz."""
    q = configuration(obj, np.zeros(3), nutation=math.radians(nutation_deg),
                      phi=-math.radians(amplitude_deg))
    y = np.concatenate([q, consistent_velocity(obj, q, 0.0)])
    c0 = dae.c_position(q, obj.params)
    n = int(round(seconds / DT))
    ts = DT * (np.arange(n)[:, None] + np.array([0.0, 0.5, 1.0])[None, :])
    w = 2.0 * math.pi * c_hz
    refs = np.zeros((n, 3, 6))
    refs[..., 0] = c0[0] + c_amplitude * np.sin(w * ts)
    refs[..., 1] = c0[1]
    refs[..., 2] = c_amplitude * w * np.cos(w * ts)
    refs[..., 4] = -c_amplitude * w * w * np.sin(w * ts)
    traj = np.empty((n, 10))
    dae.rk4_run(y, np.array(obj.params, float), refs, np.zeros(3), 0.0, DT, traj,
                np.empty((0, 4)), np.empty(0))
    return DT * np.arange(1, n + 1), traj


def warm_up(est: ObjectEstimator, seconds: float = 2.0, imu_hz: float = 100.0,
            mocap_hz: float = 50.0, c_hz: float = 50.0, mocap_delay: float = 0.025,
            robot_c: bool = True) -> dict:
    """Feed `est` (a fresh, throwaway estimator) `seconds` of synthetic samples and query its
    state after each IMU sample. robot_c: also C from the robot states (push_control_point).
    Returns what the filter counted."""
    obj = est.obj
    t, ys = motion(obj, seconds)
    R_bi, R_bm, r_bm = est.R_bi, est.R_bm, est.r_bm
    R_ref = K.rot_z(-float(est.cfg.imu_yaw_offset))  # the IMU's reference frame in {s}
    robots = dict(est.cfg.robot_offsets)
    every = {"imu": max(1, int(round(1.0 / (imu_hz * DT)))),
             "mocap": max(1, int(round(1.0 / (mocap_hz * DT)))),
             "c": max(1, int(round(1.0 / (c_hz * DT))))}
    late: list[tuple[float, MocapPose]] = []  # (time it arrives, pose)
    states = 0
    for k in range(len(t)):
        tk = float(t[k])
        y = ys[k]
        while late and late[0][0] <= tk:
            est.push_mocap(late.pop(0)[1])
        Rsb = K.body_rotation(float(y[2]), float(y[3]), float(y[4]))
        if k % every["mocap"] == 0:
            pos = Rsb @ r_bm
            pos[0] += y[0]
            pos[1] += y[1]
            pos[2] += obj.radius * math.sin(float(y[3]))
            quat = K.matrix_to_quat(np.ascontiguousarray(Rsb @ R_bm))
            late.append((tk + mocap_delay, MocapPose(t=tk, body=est.cfg.mocap_body,
                                                     position=np.array(pos, float),
                                                     quat=np.array(quat, float))))
            c = dae.c_position(y[:5], obj.params)
            for body, off in robots.items():  # a robot's own body: C = body + offset
                late.append((tk + mocap_delay, MocapPose(
                    t=tk, body=body, position=np.array(c - np.asarray(off, float), float),
                    quat=np.array([1.0, 0.0, 0.0, 0.0]))))
        if robot_c and k % every["c"] == 0:
            est.push_control_point(tk, np.array(dae.c_position(y[:5], obj.params), float))
        if k % every["imu"] == 0:
            R_si = Rsb @ R_bi
            gyro = R_bi.T @ euler_rates_to_body(y[:5], y[7:10])
            f = R_si.T @ (obj.g * G_UP)
            quat = K.matrix_to_quat(np.ascontiguousarray(R_ref @ R_si))
            est.push_imu(ImuSample(t=tk, quat=np.array(quat, float),
                                   gyro=np.array(gyro, float), accel=np.array(f, float)))
            est.state(tk)
            states += 1
    # a state asked for ahead of the last sample (after a gap in the stream): the prediction
    # kernel, which state() at a sample's own time never reaches
    est.state(float(t[-1]) + 0.05)
    states += 1
    return {"states": states, "initialized": bool(est.initialized),
            "counters": dict(est.counters)}
