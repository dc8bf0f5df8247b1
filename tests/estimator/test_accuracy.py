"""IMU-only, mocap-only and fused estimates against the DAE truth of a scripted walk."""

from __future__ import annotations

import math

import numpy as np

from dynamics import kinematics
from estimator import _kernels as K

DEG = math.degrees
SETTLE = 2.0
DROPOUT = (5.0, 5.5)   # as in conftest


def rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(v))))


def test_fused_meets_the_targets(runs, truth, obj, helpers):
    assert helpers["DROPOUT"] == DROPOUT and helpers["SETTLE"] == SETTLE
    r = runs["fused"]
    e = r.errors(truth, obj)
    assert DEG(rms(e["phi"])) <= 0.3
    assert DEG(rms(e["theta"])) <= 0.3
    assert DEG(rms(e["phidot"])) <= 2.0
    assert rms(e["E"]) / float(np.mean(e["E_true"])) <= 0.03
    assert rms(e["G"]) <= 0.01
    d = r.errors(truth, obj, DROPOUT[0], DROPOUT[1] + 0.01)
    assert len(d["G"]) >= 45  # the dropout is inside the run
    assert float(d["G"].max()) <= 0.03
    assert all(s.valid for s in r.states[int(SETTLE * 100):])


def test_each_sensor_alone_works(runs, truth, obj):
    imu = runs["imu_only"].errors(truth, obj)
    assert DEG(rms(imu["phi"])) <= 1.0
    assert DEG(rms(imu["theta"])) <= 0.5
    assert DEG(rms(imu["phidot"])) <= 1.5
    assert rms(imu["G"]) <= 0.02
    mo = runs["mocap_only"].errors(truth, obj)
    assert DEG(rms(mo["phi"])) <= 0.5
    assert DEG(rms(mo["phidot"])) <= 4.0
    assert rms(mo["G"]) <= 0.005
    assert rms(mo["E"]) / float(np.mean(mo["E_true"])) <= 0.08
    # through the 0.5 s dropout with no IMU, G moves by rolling on the model alone
    d = runs["mocap_only"].errors(truth, obj, DROPOUT[0], DROPOUT[1] + 0.01)
    assert float(d["G"].max()) <= 0.03
    assert DEG(float(np.abs(d["phi"]).max())) <= 3.0
    # no mocap in the IMU-only run and no IMU in the mocap-only run
    assert "mocap" not in runs["imu_only"].obs.estimator.counters
    assert "imu" not in runs["mocap_only"].obs.estimator.counters


def test_fused_does_better_than_either(runs, truth, obj):
    f, i, m = (runs[k].errors(truth, obj) for k in ("fused", "imu_only", "mocap_only"))
    for key in ("phi", "phidot", "G", "E"):
        assert rms(f[key]) < rms(i[key]), key
        assert rms(f[key]) < rms(m[key]), key


def test_euler_rates_come_through_the_euler_map(runs, truth, obj):
    """q_dot holds Euler rates: E(q) q_dot[2:5] is the body angular velocity, and the truth's
    body rates differ from its Euler rates by far more than the estimate's error."""
    r = runs["fused"]
    err_euler, err_body = [], []
    for k, st in zip(r.k, r.states, strict=True):
        if truth.t[k] < SETTLE:
            continue
        y = truth.y[k]
        w_true = kinematics.euler_rates_to_body(y[:5], y[7:10])
        w_est = K.euler_map(st.q[3], st.q[4]) @ st.qd[2:5]
        err_euler.append(np.linalg.norm(w_est - w_true))
        err_body.append(np.linalg.norm(y[7:10] - w_true))
    assert DEG(rms(np.array(err_euler))) < 1.0
    assert DEG(rms(np.array(err_body))) > 10.0 * DEG(rms(np.array(err_euler)))


def test_rolling_velocity_and_points_are_consistent(runs, obj):
    """D moves by rolling without slipping: A(q) q_dot has zero G rows in every output."""
    for st in [s for s in runs["fused"].states if s.valid][::50]:
        A, _ = kinematics.constraint_matrix(obj, st.q)
        assert np.allclose((A @ st.qd)[:2], 0.0, atol=1e-12)
        P = kinematics.points(obj, st.q)
        assert np.allclose(P["G"], st.G) and np.allclose(P["C"], st.C)
        assert abs(st.G[2]) < 1e-12


def test_energy_uncertainty_covers_the_error(runs, truth, obj):
    for mode, run in runs.items():
        e = run.errors(truth, obj)
        z = e["E_abs"] / e["E_std"]
        assert np.all(e["E_std"] > 0), mode
        assert np.mean(np.abs(z) < 3.0) > 0.98, mode
        # and it is not vacuous (it is conservative: the process noise covers hard tilts)
        assert float(np.mean(e["E_std"])) < 15.0 * rms(e["E_abs"]), mode


def test_step_events_match_the_truth(runs, truth):
    for mode, run in runs.items():
        est = run.obs.estimator.events
        for ev in truth.events:
            if ev["t"] < SETTLE:
                continue
            d = min(abs(e["t"] - ev["t"]) for e in est if e["kind"] == ev["kind"])
            assert d < 0.015, (mode, ev)
        n_true = sum(1 for e in truth.events if e["t"] >= SETTLE)
        n_est = sum(1 for e in est if e["t"] >= SETTLE)
        assert n_est == n_true, mode
