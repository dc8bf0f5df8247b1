"""Late samples are put back in their place; a filter restarted mid-walk re-converges within
one step."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics import kinematics
from estimator.filter import ObjectEstimator
from estimator.types import ControlPointSample, ImuSample, MocapPose
from sim.estimated import EstimatedObserver


def _measured(obj, truth, t_end: float, seed: int = 5,
              mode: str = "fused") -> tuple[list, EstimatedObserver]:
    obs = EstimatedObserver(obj, seed=seed, mode=mode)
    out: list = []
    for t, y in zip(truth.t, truth.y, strict=True):
        if t > t_end:
            break
        out += obs.sample(float(t), y)
    return out, obs


def _feed(est: ObjectEstimator, samples: list) -> None:
    for s in samples:
        if isinstance(s, ImuSample):
            est.push_imu(s)
        elif isinstance(s, MocapPose):
            est.push_mocap(s)
        elif isinstance(s, ControlPointSample):
            est.push_control_point(s.t, s.position)


def test_late_samples_give_the_same_state_as_in_order(obj, truth):
    """Arrival order (latency) does not change the estimate: the filter rewinds and re-runs."""
    samples, obs = _measured(obj, truth, 2.5)
    in_order = sorted(samples, key=lambda s: s.t)
    a = ObjectEstimator(obj, obs.estimator.cfg)
    b = ObjectEstimator(obj, obs.estimator.cfg)
    head = [s for s in in_order if s.t < 0.3]  # the same initialisation for both
    tail = in_order[len(head):]
    _feed(a, in_order)
    # delivery order, and on top the IMU stream held back by 40 ms more (a slow CAN node)
    rng = np.random.default_rng(0)
    late = sorted(tail, key=lambda s: s.t + (0.04 if isinstance(s, ImuSample) else 0.0)
                  + 0.001 * rng.random())
    _feed(b, head + late)
    assert b.counters["late_rerun"] > 100
    assert a.counters.get("late_rerun", 0) == 0
    sa, sb = a.state(2.5), b.state(2.5)
    assert np.allclose(sa.q, sb.q, atol=1e-9) and np.allclose(sa.qd, sb.qd, atol=1e-8)
    assert not any(k.startswith("too_late") for k in b.counters)


def test_a_sample_older_than_the_history_is_rejected(obj, truth):
    samples, obs = _measured(obj, truth, 2.0)
    est = ObjectEstimator(obj, obs.estimator.cfg)
    _feed(est, samples)
    before = est.state(2.0)
    c = next(s for s in samples if isinstance(s, ControlPointSample))
    # a second robot's stream whose first sample is older than the history
    est.push_control_point(2.0 - est.cfg.history - 0.3, c.position, source="robot-2")
    assert est.counters["too_late_control_point"] == 1
    # within the history it is put in its place
    est.push_control_point(1.9, truth.c[1900], source="robot-3")
    assert est.counters["late_rerun"] >= 1
    after = est.state(2.0)
    assert np.allclose(before.q, after.q, atol=1e-3)


def test_state_in_the_past_comes_from_the_checkpoints(obj, truth):
    samples, obs = _measured(obj, truth, 3.0)
    est = ObjectEstimator(obj, obs.estimator.cfg)
    _feed(est, samples)
    k = 2800  # 0.2 s in the past, inside the history
    st = est.state(float(truth.t[k]))
    assert abs(st.q[4] - truth.y[k, 4]) < math.radians(0.3)
    assert abs(st.qd[4] - truth.y[k, 9]) < math.radians(3.0)


def _restart_errors(obj, truth, helpers, mode: str, t_restart: float, fresh: bool):
    def hook(obs, t):
        if abs(t - t_restart) < 5e-4:
            if fresh:
                obs.estimator = ObjectEstimator(obj, obs.estimator.cfg)
            else:
                obs.estimator.reset()
    run = helpers["run"](obj, truth, mode, seed=2, dropout=None, every=5, hook=hook)
    return run


def test_restart_mid_walk_reconverges_within_one_step(obj, truth, helpers):
    """After a restart at 6 s (mid-walk, rocking at full speed) the estimate is back within
    the accuracy targets before the next end of step."""
    t_r = 6.0
    next_end = min(e["t"] for e in truth.events if e["kind"] == "end" and e["t"] > t_r)
    step = np.diff([e["t"] for e in truth.events if e["kind"] == "end"]).mean()
    assert next_end - t_r < step
    for mode, fresh in (("fused", False), ("fused", True), ("mocap_only", False),
                        ("imu_only", False)):
        run = _restart_errors(obj, truth, helpers, mode, t_r, fresh)
        for k, st in zip(run.k, run.states, strict=True):
            t = float(truth.t[k])
            if t < t_r + 0.2 or t > t_r + step:
                continue
            y = truth.y[k]
            assert st.valid, (mode, t)
            tol_phi = 0.5 if mode != "imu_only" else 1.0
            assert abs(st.q[4] - y[4]) < math.radians(tol_phi), (mode, t)
            assert abs(st.qd[4] - y[9]) < math.radians(5.0), (mode, t)
            g = kinematics.points(obj, y[:5])["G"]
            assert np.hypot(*(st.G[:2] - g[:2])) < 0.02, (mode, t)
        assert run.obs.estimator.counters["init"] == 1 + (0 if fresh else 1)
        # it kept finding the step events after the restart
        evs = [e for e in run.obs.estimator.events if e["t"] > t_r + step]
        assert len(evs) >= 4


def test_compiled_update_equals_filterpys(obj, truth):
    """The compiled Joseph-form update is filterpy's ExtendedKalmanFilter.update, faster."""
    from dataclasses import replace

    samples, obs = _measured(obj, truth, 1.5)
    a = ObjectEstimator(obj, obs.estimator.cfg)
    b = ObjectEstimator(obj, replace(obs.estimator.cfg, filterpy_update=True))
    _feed(a, samples)
    _feed(b, samples)
    sa, sb = a.state(1.5), b.state(1.5)
    assert np.allclose(sa.q, sb.q, atol=1e-9) and np.allclose(sa.qd, sb.qd, atol=1e-8)
    assert np.allclose(a.ekf.P, b.ekf.P, rtol=1e-6, atol=1e-12)
    assert a.counters == b.counters


def test_silence_makes_the_state_stale_and_it_recovers(obj, truth):
    samples, obs = _measured(obj, truth, 4.0)
    est = ObjectEstimator(obj, obs.estimator.cfg)
    _feed(est, [s for s in samples if s.t < 2.0])
    assert est.state(2.0).valid
    stale = est.state(2.0 + est.cfg.stale_after + 0.1)
    assert not stale.valid and np.all(np.isfinite(stale.q))
    _feed(est, [s for s in samples if s.t >= 2.8])
    st = est.state(4.0)
    assert st.valid
    assert abs(st.q[4] - truth.y[4000, 4]) < math.radians(0.3)
    assert abs(st.qd[4] - truth.y[4000, 9]) < math.radians(3.0)


def test_an_imu_only_start_is_not_valid_until_the_position_is_known(obj, truth):
    """The IMU starts the filter with D unknown (1 m of uncertainty): those states must not be
    valid, or the planner makes its gait at a C far from where the robot holds the object
    (seen in SITL: a 0.42 m setpoint jump that flung the object). The first C from the robot
    makes the state valid, with C where the robot is."""
    samples, obs = _measured(obj, truth, 1.0)
    imu = [s for s in samples if isinstance(s, ImuSample)]
    cps = [s for s in samples if isinstance(s, ControlPointSample)]
    assert imu and cps
    est = ObjectEstimator(obj, obs.estimator.cfg)
    for s in imu[:20]:
        est.push_imu(s)
    t_imu = imu[19].t
    early = est.state(t_imu)
    assert est.initialized and not early.valid
    k = int(np.searchsorted(truth.t, t_imu))
    c_true = kinematics.points(obj, truth.y[k][:5])["C"]
    assert np.hypot(*(early.C[:2] - c_true[:2])) > 0.05  # D is still at initial_xy
    later = sorted([s for s in imu + cps if t_imu < s.t <= t_imu + 0.1], key=lambda s: s.t)
    assert any(isinstance(s, ControlPointSample) for s in later)
    _feed(est, later)
    st = est.state(later[-1].t)
    assert st.valid
    c = [s for s in later if isinstance(s, ControlPointSample)][-1]
    assert np.linalg.norm(st.C - np.asarray(c.position)) < 0.01


def test_an_uncalibrated_imu_yaw_is_learnt_from_the_mocap(obj, truth):
    """The IMU's reference yaw 0.3 rad from the configured one (its prior std is 0.05): every
    IMU orientation is gated at first, and the offset cannot be learnt from gated updates. The
    filter takes it from the mocap-held orientation, and the IMU is fused again."""
    obs = EstimatedObserver(obj, seed=2, mode="fused", yaw_error=0.3)
    est = obs.estimator
    true_offset = obs.imu_spec.yaw_offset
    assert abs(est.cfg.imu_yaw_offset - true_offset) == pytest.approx(0.3)
    gated_at = {}
    for t, y in zip(truth.t, truth.y, strict=True):
        if t > 4.0:
            break
        _feed(est, obs.sample(float(t), y))
        if abs(t - 2.0) < 1e-9:
            gated_at[2.0] = est.counters.get("gated_imu_quat", 0)
    assert est.counters.get("imu_yaw_realigned", 0) >= 1
    assert abs(math.remainder(est.ekf.x[11] - true_offset, math.tau)) < math.radians(1.0)
    # fused again: (almost) no IMU orientation gated in the last 2 s of 200 samples
    assert est.counters.get("gated_imu_quat", 0) - gated_at[2.0] <= 5
    st = est.state(4.0)
    k = int(np.searchsorted(truth.t, 4.0))
    R_err = kinematics.body_rotation(st.q).T @ kinematics.body_rotation(truth.y[k][:5])
    assert math.degrees(math.acos(min(1.0, (np.trace(R_err) - 1) / 2))) < 1.0


def test_a_diverged_imu_filter_that_gates_every_c_starts_again_and_reconverges(obj, truth):
    """Without mocap the robots' C is the filter's only position. A state confidently wrong (as
    after a divergence: D 30 cm off, nutation 20 deg off, the covariance tight) gates every C
    from then on; after `c_reinit_after_s` of that the filter starts again from the IMU and is
    back on the truth within a few seconds."""
    from estimator.filter import NX

    samples, obs = _measured(obj, truth, 7.0, mode="imu_only")
    est = ObjectEstimator(obj, obs.estimator.cfg)
    samples = sorted(samples, key=lambda s: s.t)
    assert not any(isinstance(s, MocapPose) for s in samples)
    _feed(est, [s for s in samples if s.t < 1.5])
    x = est.ekf.x.copy()
    x[0] += 0.3
    x[3] += math.radians(20.0)
    est.ekf.x, est.ekf.P = x, np.eye(NX) * 1e-8  # diverged, and sure of it
    _feed(est, [s for s in samples if s.t >= 1.5])
    assert est.counters.get("reinit_control_point", 0) >= 1
    st = est.state(7.0)
    k = int(np.searchsorted(truth.t, 7.0))
    q_true = truth.y[k][:5]
    assert abs(st.q[3] - q_true[3]) < math.radians(2.0)
    g_true = kinematics.points(obj, q_true)["G"]
    assert np.linalg.norm(np.asarray(st.G) - g_true) < 0.02
