"""The sensor models have the figures they claim; the step event detector finds the events."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics import dae, kinematics
from estimator import _kernels as K
from estimator.events import StepDetector
from sim.sensors import (
    ControlPointModel,
    ImuModel,
    ImuSpec,
    MocapModel,
    MocapSpec,
)


def _run(model, truth, t_end: float = 10.0) -> tuple[list, list[float]]:
    out, arrival = [], []
    for t, y in zip(truth.t, truth.y, strict=True):
        if t > t_end:
            break
        got = model.sample(float(t), y)
        out += got
        arrival += [float(t)] * len(got)
    return out, arrival


def test_mocap_noise_loss_latency_and_dropout(obj, truth):
    spec = MocapSpec(dropouts=[(4.0, 4.5)])
    poses, arrival = _run(MocapModel(obj, spec, seed=11), truth)
    ts = np.array([p.t for p in poses])
    expected = 10.0 * spec.rate
    inside = np.sum((ts >= 4.0) & (ts < 4.5))
    assert inside == 0
    kept = len(poses) / (expected - 0.5 * spec.rate)
    assert abs(kept - 0.9) < 0.03  # 10 % frame loss
    lat = np.array(arrival) - ts
    assert abs(lat.mean() - spec.latency) < 0.0015 and lat.min() >= 0.0
    assert np.all(np.diff(ts) > 0)  # one stream, in order
    k = np.rint(ts / 0.001).astype(int)
    dp, dr = [], []
    for p, i in zip(poses, k, strict=True):
        y = truth.y[i]
        Rsb = K.body_rotation(y[2], y[3], y[4])
        d = kinematics.points(obj, y[:5])["D"]
        dp.append(np.asarray(p.position) - d)
        dr.append(K.log_rot(Rsb.T @ K.quat_to_matrix(np.asarray(p.quat))))
    assert np.allclose(np.std(dp, axis=0), spec.pos_noise, rtol=0.1)
    assert np.allclose(np.std(dr, axis=0), spec.rot_noise, rtol=0.1)
    assert np.allclose(np.mean(dp, axis=0), 0.0, atol=1e-4)


def test_mocap_is_seeded(obj, truth):
    a, _ = _run(MocapModel(obj, seed=1), truth, 1.0)
    b, _ = _run(MocapModel(obj, seed=1), truth, 1.0)
    c, _ = _run(MocapModel(obj, seed=2), truth, 1.0)
    assert [p.t for p in a] == [p.t for p in b]
    assert np.array_equal(a[5].position, b[5].position)
    assert not np.array_equal(a[5].position, c[5].position)


def test_imu_gyro_bias_noise_and_gravity(obj, truth):
    spec = ImuSpec()
    model = ImuModel(obj, spec, seed=5)
    b0 = model.bias.copy()
    samples, arrival = _run(model, truth)
    ts = np.array([s.t for s in samples])
    assert abs(len(samples) - 10.0 * spec.rate) <= 2
    assert abs((np.array(arrival) - ts).mean() - spec.latency) < 0.0015
    err = []
    for s in samples:
        y = truth.y[int(round(s.t / 0.001))]
        w = kinematics.euler_rates_to_body(y[:5], y[7:10])
        err.append(np.asarray(s.gyro) - w)
    err = np.array(err)
    assert np.linalg.norm(b0) > 0
    # the error is the (slowly drifting) bias plus white noise
    assert np.allclose(err.mean(axis=0), 0.5 * (b0 + model.bias), atol=math.radians(0.05))
    assert np.allclose(np.std(np.diff(err, axis=0), axis=0) / math.sqrt(2), spec.gyro_noise,
                       rtol=0.15)
    # the accelerometer sees gravity plus the motion: its mean magnitude is about g
    f = np.linalg.norm([s.accel for s in samples], axis=1)
    assert abs(np.median(f) - obj.g) < 0.3
    # the orientation is within its error budget of the truth (yaw offset removed)
    ang = []
    for s in samples:
        y = truth.y[int(round(s.t / 0.001))]
        Rt = K.rot_z(-spec.yaw_offset) @ K.body_rotation(y[2], y[3], y[4])
        ang.append(np.linalg.norm(K.log_rot(Rt.T @ K.quat_to_matrix(np.asarray(s.quat)))))
    assert math.degrees(float(np.sqrt(np.mean(np.square(ang))))) < 3.0


def test_control_point_model(obj, truth):
    cps, _ = _run(ControlPointModel(obj, seed=1), truth, 2.0)
    d = [np.asarray(c.position) - dae.c_position(truth.y[int(round(c.t / 0.001)), :5],
                                                 obj.params) for c in cps]
    assert np.allclose(np.std(d, axis=0), 0.0002, rtol=0.2)


def _rocking(t, amp=0.6981317, period=1.6):  # 40 deg
    w = 2 * math.pi / period
    return amp * math.sin(w * t), amp * w * math.cos(w * t)


@pytest.mark.parametrize("sigma", [0.0, 1.0])
def test_step_events_at_extremes_and_zero_crossings_with_noise(sigma):
    rng = np.random.default_rng(3)
    det = StepDetector()
    ev = []
    for t in np.arange(0.0, 8.0, 0.01):
        phi, pd = _rocking(t)
        phi += sigma * rng.normal(0, math.radians(0.3))
        pd += sigma * rng.normal(0, math.radians(0.6))
        ev += det.update(float(t), phi, pd)
    ends = [e for e in ev if e.kind == "end"]
    mids = [e for e in ev if e.kind == "middle"]
    # extremes at 0.4 + 0.8 k, zero crossings at 0.8 k (k >= 1); 10 of each in 8 s
    assert len(ends) == 10 and len(mids) == 9
    for k, e in enumerate(ends):
        assert abs(e.t - (0.4 + 0.8 * k)) < 0.03
        assert e.side == (1 if k % 2 == 0 else -1)
        assert abs(abs(e.extreme) - math.radians(40)) < math.radians(1.5)
    for k, e in enumerate(mids):
        assert abs(e.t - 0.8 * (k + 1)) < 0.03
    kinds = [e.kind for e in ev]
    assert all(a != b for a, b in zip(kinds, kinds[1:], strict=False))  # alternate


def test_step_detector_ignores_noise_at_rest():
    rng = np.random.default_rng(1)
    det = StepDetector()
    ev = []
    for t in np.arange(0.0, 20.0, 0.01):
        ev += det.update(float(t), rng.normal(0, math.radians(0.1)),
                         rng.normal(0, math.radians(0.6)))
    assert ev == []


def test_step_detector_ignores_non_finite_samples():
    det = StepDetector()
    assert det.update(1.0, float("nan"), 0.0) == []
    assert det.update(1.01, 0.1, float("inf")) == []
