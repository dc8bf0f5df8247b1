"""Bad input is rejected or gated, counted, and never crashes or poisons the filter."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from estimator import _kernels as K
from estimator.filter import ObjectEstimator
from estimator.types import ImuSample, MocapPose
from sim.estimated import EstimatedObserver


def _stream(obj, truth, t_end: float, mode: str = "fused") -> tuple[list, EstimatedObserver]:
    """The samples the sensors deliver up to t_end, in delivery order."""
    obs = EstimatedObserver(obj, seed=3, mode=mode)
    out: list = []
    for t, y in zip(truth.t, truth.y, strict=True):
        if t > t_end:
            break
        out += obs.sample(float(t), y)
    return out, obs


def _fresh(obs: EstimatedObserver) -> EstimatedObserver:
    """A second observer with an identical, fresh estimator."""
    other = EstimatedObserver.__new__(EstimatedObserver)
    other.__dict__.update(obs.__dict__)
    other.estimator = ObjectEstimator(obs.estimator.obj, obs.estimator.cfg)
    return other


def _final(obs: EstimatedObserver, samples: list, t: float):
    obs.feed(samples)
    return obs.estimator.state(t)


@pytest.fixture(scope="module")
def clean(obj, truth):
    samples, obs = _stream(obj, truth, 3.0)
    ref = _fresh(obs)
    st = _final(ref, samples, 3.0)
    return samples, obs, st


def _insert_after(samples: list, frac: float, bad: list) -> list:
    i = int(len(samples) * frac)
    return samples[:i] + bad + samples[i:]


def _same(a, b, atol: float = 0.0) -> None:
    assert np.allclose(a.q, b.q, atol=atol, rtol=0) and np.allclose(a.qd, b.qd, atol=atol, rtol=0)


def _last(samples: list, cls: type, before: int):
    return next(s for s in reversed(samples[:before]) if isinstance(s, cls))


@pytest.mark.parametrize("field,value,key", [
    ("gyro", np.array([np.nan, 0.0, 0.0]), "nonfinite_imu"),
    ("accel", np.array([0.0, np.inf, 9.8]), "nonfinite_imu"),
    ("quat", np.array([np.nan, 0.0, 0.0, 1.0]), "nonfinite_imu"),
    ("quat", np.array([1.2, 0.0, 0.0, 0.0]), "quat_not_unit_imu"),
    ("quat", np.zeros(4), "quat_not_unit_imu"),
    ("gyro", np.zeros(2), "malformed_imu"),
    ("t", float("nan"), "nonfinite_imu"),
    ("t", "soon", "malformed_imu"),
])
def test_bad_imu_sample_is_rejected_and_counted(clean, field, value, key):
    samples, obs, st_ref = clean
    i = int(len(samples) * 0.5)
    good = _last(samples, ImuSample, i)
    bad = replace(good, t=good.t + 1e-4)
    setattr(bad, field, value)
    o = _fresh(obs)
    st = _final(o, _insert_after(samples, 0.5, [bad]), 3.0)
    assert o.estimator.counters.get(key) == 1
    _same(st, st_ref)
    assert st.valid


@pytest.mark.parametrize("field,value,key", [
    ("position", np.array([np.nan, 0.0, 0.0]), "nonfinite_mocap"),
    ("quat", np.array([0.0, np.inf, 0.0, 0.0]), "nonfinite_mocap"),
    ("quat", np.array([0.5, 0.5, 0.0, 0.0]), "quat_not_unit_mocap"),
    ("body", "ghost", "unknown_body"),
    ("position", [1.0, 2.0], "malformed_mocap"),
])
def test_bad_mocap_pose_is_rejected_and_counted(clean, field, value, key):
    samples, obs, st_ref = clean
    i = int(len(samples) * 0.5)
    good = _last(samples, MocapPose, i)
    bad = replace(good, t=good.t + 1e-4)
    setattr(bad, field, value)
    o = _fresh(obs)
    st = _final(o, _insert_after(samples, 0.5, [bad]), 3.0)
    assert o.estimator.counters.get(key) == 1
    _same(st, st_ref)


def test_bad_control_point_is_rejected(clean):
    samples, obs, st_ref = clean
    o = _fresh(obs)
    est = o.estimator
    i = int(len(samples) * 0.5)
    o.feed(samples[:i])
    t = est._t_latest  # noqa: SLF001 - the newest time seen
    est.push_control_point(t + 1e-4, np.array([np.nan, 0.0, 1.0]))
    est.push_control_point(t + 2e-4, np.array([0.0, 1.0]))
    est.push_control_point(float("inf"), np.zeros(3))
    o.feed(samples[i:])
    st = est.state(3.0)
    assert est.counters["nonfinite_control_point"] == 2
    assert est.counters["malformed_control_point"] == 1
    _same(st, st_ref)


def test_slightly_off_unit_quaternion_is_normalised_not_rejected(clean):
    samples, obs, st_ref = clean
    scaled = [replace(s, quat=np.asarray(s.quat) * 1.005) if isinstance(s, ImuSample) else s
              for s in samples]
    o = _fresh(obs)
    st = _final(o, scaled, 3.0)
    assert not any(k.startswith("quat_not_unit") for k in o.estimator.counters)
    _same(st, st_ref, atol=1e-9)


def test_time_going_backwards_is_rejected(clean):
    samples, obs, st_ref = clean
    i = int(len(samples) * 0.5)
    good_imu = _last(samples, ImuSample, i)
    good_mo = _last(samples, MocapPose, i)
    bad = [replace(good_imu, t=good_imu.t - 0.2), replace(good_mo, t=good_mo.t - 0.01),
           replace(good_imu, t=good_imu.t)]  # a repeated time stamp is no new sample either
    o = _fresh(obs)
    st = _final(o, _insert_after(samples, 0.5, bad), 3.0)
    c = o.estimator.counters
    assert c["time_backwards_imu"] == 2 and c["time_backwards_mocap"] == 1
    _same(st, st_ref)


def test_time_jump_into_the_future_is_rejected(clean):
    samples, obs, st_ref = clean
    i = int(len(samples) * 0.5)
    good = _last(samples, ImuSample, i)
    o = _fresh(obs)
    st = _final(o, _insert_after(samples, 0.5, [replace(good, t=good.t + 100.0)]), 3.0)
    assert o.estimator.counters["time_jump_imu"] == 1
    _same(st, st_ref)


def test_marker_jump_is_gated_by_mahalanobis(clean, truth, obj):
    samples, obs, st_ref = clean
    i = int(len(samples) * 0.5)
    j = max(k for k in range(i) if isinstance(samples[k], MocapPose))
    jumped = replace(samples[j], position=np.asarray(samples[j].position) + [0.03, 0.0, 0.0])
    twisted = replace(samples[j], quat=K.matrix_to_quat(
        K.quat_to_matrix(np.asarray(samples[j].quat)) @ K.exp_rot(np.array([0, 0, 0.1]))))
    omitted = samples[:j] + samples[j + 1:]
    for bad in (jumped, twisted):
        o = _fresh(obs)
        st = _final(o, samples[:j] + [bad] + samples[j + 1:], 3.0)
        assert o.estimator.counters["gated_mocap"] == 1
        ref = _final(_fresh(obs), omitted, 3.0)
        _same(st, ref, atol=1e-7)
        k = int(round(3.0 / 0.001))
        assert abs(st.q[4] - truth.y[k, 4]) < math.radians(0.3)


def test_object_moved_for_good_reinitialises_from_mocap(clean, obj):
    """A pose that stays away (the object was moved) is gated for a while, then taken."""
    samples, obs, _ = clean
    o = _fresh(obs)
    shift = np.array([0.2, -0.1, 0.0])
    i = int(len(samples) * 0.5)
    moved = [replace(s, position=np.asarray(s.position) + shift) if isinstance(s, MocapPose)
             else s for s in samples[i:]]
    o.feed(samples[:i])
    d_before = o.estimator.state(1.5).D.copy()
    o.feed(moved)
    st = o.estimator.state(3.0)
    c = o.estimator.counters
    assert c["reinit"] >= 1 and c["gated_mocap"] >= o.estimator.cfg.reinit_after
    assert np.all(np.isfinite(st.q)) and st.valid
    assert np.linalg.norm((st.D - d_before)[:2] - shift[:2]) < 0.1


def test_state_query_with_bad_time_does_not_crash(clean):
    samples, obs, _ = clean
    o = _fresh(obs)
    o.feed(samples[:200])
    assert o.estimator.state(float("nan")).valid is False
    st = o.estimator.state(-5.0)  # before the filter started: the oldest checkpoint
    assert np.all(np.isfinite(st.q))


def test_robot_mocap_body_gives_the_control_point(obj, truth):
    """A robot's mocap body (caging: C = body + offset) feeds C like the robot state."""
    from estimator.filter import EstimatorConfig

    offset = (0.0, 0.0, 0.05)
    cfg = EstimatorConfig(robot_offsets={"arm": offset})
    imu_only = EstimatedObserver(obj, seed=3, mode="imu_only")
    est = ObjectEstimator(obj, replace(imu_only.estimator.cfg, robot_offsets=cfg.robot_offsets))
    for k in range(0, 3000):
        t = float(truth.t[k])
        for s in imu_only.imu.sample(t, truth.y[k]):
            est.push_imu(s)
        if k % 8 == 0:
            c = truth.c[k]
            est.push_mocap(MocapPose(t=t, body="arm", position=c - np.array(offset),
                                     quat=np.array([1.0, 0.0, 0.0, 0.0])))
    st = est.state(3.0)
    assert est.counters["control_point"] > 300
    assert np.linalg.norm(st.C - truth.c[3000]) < 0.005


def test_known_height_of_c_pins_the_nutation_without_robot_state(obj, truth):
    """IMU alone, no control-point samples: with the height of C given, the nutation is
    right; x_D, y_D then come from rolling alone (their drift is not checked here)."""
    from sim.sensors import scripted_walk

    truth = scripted_walk(obj, 4.0, u_ff=0.0, k_energy=0.0)  # C held: its height is known
    imu_only = EstimatedObserver(obj, seed=3, mode="imu_only")
    c_h = float(truth.c[0, 2])
    est = ObjectEstimator(obj, imu_only.estimator.cfg, c_height=c_h)
    errs = []
    for k in range(0, 4000):
        t = float(truth.t[k])
        for s in imu_only.imu.sample(t, truth.y[k]):
            est.push_imu(s)
        if k % 10 == 0 and t > 1.0:
            errs.append(est.state(t).q[3] - truth.y[k, 3])
    assert est.counters["imu"] > 300 and "control_point" not in est.counters
    assert math.degrees(float(np.sqrt(np.mean(np.square(errs))))) < 0.2


def test_marker_jumps_in_a_stream_are_gated_and_the_walk_stays_accurate(obj, truth, helpers):
    from sim.sensors import MocapSpec

    spec = MocapSpec(jump_prob=0.02)
    run = helpers["run"](obj, truth, "mocap_only", seed=8, dropout=None, mocap=spec)
    est = run.obs.estimator
    jumps = run.obs.mocap.jumps
    assert jumps > 20
    assert abs(est.counters["gated_mocap"] - jumps) <= 2
    e = run.errors(truth, obj)
    assert math.degrees(helpers["rms"](e["phi"])) < 0.5
    assert helpers["rms"](e["G"]) < 0.005
