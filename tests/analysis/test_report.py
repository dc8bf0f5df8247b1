"""analysis/ on logs with known content: the report's figures from step records, robot
states and health messages; replay republishes the recorded bytes with scaled timing over a
real zenoh router."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from analysis.replay import replay
from analysis.report import KEYS, analyse, markdown, plots
from services import messages as m
from services.bus import Bus, BusConfig, open_session
from services.launcher import free_port
from services.mcaplog import McapLog


def _write_log(path, n_steps=10, step_len=0.01, lat=0.003, restart=True, fell=False):
    log = McapLog(path, flush_s=0.0)
    t_ns = 1_000_000_000
    heading = math.pi / 2  # walking along +y
    for k in range(n_steps):
        c = [0.0, k * step_len, 1.4]
        rec = {"t": float(k), "step": k, "phase": "WALK", "side": 1 if k % 2 else -1,
               "extreme": math.radians(40.0 + (1.0 if k % 2 else -1.0)), "energy": 0.3,
               "tilt": 0.02, "steer": 0.0, "heading": heading, "heading_error": 0.0, "c": c}
        log.write_bus("rw/1/gait/event", m.encode(m.GaitEventMsg(
            t_meas=float(k), kind="step", step=k, phase="WALK", data=rec)), t_ns + k)
    for k in range(200):  # robot states: each new setpoint arrived `lat` after its measurement
        t = 10.0 + 0.01 * k
        log.write_bus("rw/1/robot/arm0/state", m.encode(m.RobotStateMsg(
            t_meas=t, robot_id="arm0", position=[0.0, 0.001 * k, 1.4], velocity=[0.0] * 3,
            sp_seq=k // 2, sp_t_meas=t - lat, sp_t_recv=t)), t_ns + 100 + k)
    for k in range(50):
        q = [0.0, 0.01 * k, 0.0, math.radians(85.0 if fell and k == 49 else 20.0),
             math.radians(30.0) * math.sin(k)]
        log.write_bus("rw/1/sim/truth", m.encode(m.SimTruthMsg(
            t_meas=float(k), q=q, qd=[0.0] * 5, G=[0.3, 0.01 * k, 0.0], D=[0.0, 0.01 * k, 0.3],
            C=[0.0, 0.01 * k, 1.4], fell=fell and k == 49)), t_ns + 400 + k)
    pids = (1, 2) if restart else (1,)
    for i, pid in enumerate(pids):  # a restarted service: counters of both lives add up
        log.write_bus("rw/1/health/estimator", m.encode(m.HealthMsg(
            t_meas=float(i), service="estimator", kind="estimator", state="ready", pid=pid,
            uptime_s=1.0, msgs_in=100, decode_errors=2, counters={"stale_ticks": 3})),
            t_ns + 500 + i)
    log.close()


def test_report_figures_from_known_log(tmp_path):
    p = tmp_path / "run.mcap"
    _write_log(p)
    r = analyse(p)
    assert set(KEYS) <= set(r)
    assert r["steps"] == 10
    # G's centroid over the first swing pair (steps 0-2) to the last (7-9): 7 steps of 1 cm,
    # along the direction of travel (+y; no heading was commanded)
    assert r["net_forward_m"] == pytest.approx(0.07)
    assert r["forward_per_step_m"] == pytest.approx(0.01)
    assert r["travel_heading_deg"] == pytest.approx(90.0) and r["heading_error_deg"] is None
    assert r["outcome"] == "walked", r["outcome_reason"]
    assert r["amplitude_deg_mean"] == pytest.approx(40.0)
    assert r["amplitude_deg_std"] == pytest.approx(1.0)
    assert r["latency_ms_p50"] == pytest.approx(3.0, abs=1e-6)
    assert r["sensor_delay_ms"] is None  # the log's states do not say when their input was out
    assert r["latency_samples"] == 100  # one per setpoint, not per robot state
    assert r["decode_errors"] == 4 and r["health"]["estimator"]["restarts"] == 1
    assert r["health"]["estimator"]["counters"]["stale_ticks"] == 6
    assert not r["fell"] and r["motion_source"] == "truth"
    assert list(r["robots"]) == ["arm0"] and r["robots"]["arm0"]["travel_m"] == pytest.approx(
        0.199)
    md = markdown(r, plots(p, tmp_path))
    assert "| 10 | 0.070 |" in md and (tmp_path / "fig9a_path.png").stat().st_size > 1000


def test_latency_leaves_the_sensors_own_delay_out(tmp_path):
    """The object states say which input's measurement they carry and when that input was
    published: the chain (bus -> robot) is reported apart from the sensor's delay."""
    p = tmp_path / "run.mcap"
    log = McapLog(p, flush_s=0.0)
    rng = np.random.default_rng(1)
    for k in range(300):
        t = 10.0 + 0.01 * k
        delay = 0.008 + 0.001 * rng.standard_normal()  # an IMU model's latency
        chain = 0.002 + 0.0005 * abs(rng.standard_normal())
        log.write_bus("rw/1/object/state", m.encode(m.ObjectStateMsg(
            t_meas=t, q=[0.0] * 5, qd=[0.0] * 5, G=[0.0] * 3, D=[0.0] * 3, C=[0.0] * 3,
            t_pub=t + delay + 0.0005, input="sensor/imu/object", t_in_pub=t + delay)),
            1_000_000_000 + 3 * k)
        log.write_bus("rw/1/robot/arm0/setpoint", m.encode(m.SetpointMsg(
            t_meas=t, robot_id="arm0", position=[0.0] * 3, velocity=[0.0] * 3,
            acceleration=[0.0] * 3, deadline=t + 1.0, t_pub=t + delay + 0.001, seq=k)),
            1_000_000_002 + 3 * k)
        log.write_bus("rw/1/robot/arm0/state", m.encode(m.RobotStateMsg(
            t_meas=t + 0.02, robot_id="arm0", position=[0.0] * 3, velocity=[0.0] * 3,
            sp_seq=k, sp_t_meas=t, sp_t_recv=t + delay + chain + 0.001)),
            1_000_000_001 + 3 * k)
    log.close()
    r = analyse(p)
    assert r["sensor_delay_ms"] == pytest.approx(8.0, abs=0.3)
    assert 3.0 <= r["latency_ms_p50"] < 3.6 and r["latency_ms_p99"] < 4.6
    assert r["latency_total_ms_p50"] == pytest.approx(r["latency_ms_p50"] + 8.0, abs=0.5)
    assert r["latency_inputs"] == ["sensor/imu/object"] and r["latency_samples"] == 300
    hops = r["latency_hops_ms"]
    assert set(hops) == {"sensor", "estimator", "planner", "robot"}
    assert hops["sensor"]["p50"] == pytest.approx(r["sensor_delay_ms"])
    assert hops["estimator"]["p50"] == pytest.approx(0.5, abs=1e-6)
    assert f"the sensor's own delay p50 {r['sensor_delay_ms']:.2f} ms" in markdown(r)


def test_report_says_fell(tmp_path):
    p = tmp_path / "run.mcap"
    _write_log(p, fell=True, restart=False)
    assert analyse(p)["fell"]


def test_report_reads_a_torn_log(tmp_path):
    p = tmp_path / "run.mcap"
    _write_log(p)
    size = p.stat().st_size
    with open(p, "r+b") as f:
        f.truncate(size - 300)  # the summary and footer are gone
    r = analyse(p)
    assert not r["log_complete"] and r["steps"] == 10


def test_replay_republishes_recorded_bytes_time_scaled(tmp_path):
    p = tmp_path / "run.mcap"
    log = McapLog(p, flush_s=0.0)
    sent = []
    for k in range(40):  # 40 IMU samples over 0.39 s, plus a setpoint that is not an input
        d = m.encode(m.ImuMsg(t_meas=float(k) * 0.01, sensor_id="object", quat=[1, 0, 0, 0],
                              gyro=[0.0, 0.0, 0.1 * k], accel=[0, 0, 9.81]))
        log.write_bus("rw/1/sensor/imu/object", d, 1_000_000_000 + k * 10_000_000)
        sent.append(d)
    log.write_bus("rw/1/robot/arm0/setpoint", b"{}", 1_500_000_000)
    log.close()
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(BusConfig(mode="router", connect=[], listen=[ep]))
    pub = Bus(open_session(BusConfig(mode="client", connect=[ep])))
    sub = Bus(open_session(BusConfig(mode="client", connect=[ep])))
    got = []
    sub.subscribe_raw("rw/**", lambda k, d: got.append((k, d, time.monotonic())))
    time.sleep(0.3)
    try:
        res = replay(p, lambda k, d: pub.put_raw(k, d, block=True), speed=2.0)
        time.sleep(0.3)
    finally:
        pub.close()
        sub.close()
        router.close()
    assert res["messages"] == 40 and [d for _, d, _ in got] == sent
    assert {k for k, _, _ in got} == {"rw/1/sensor/imu/object"}
    span = got[-1][2] - got[0][2]
    assert 0.15 < span < 0.35  # 0.39 s recorded at twice the speed
    assert json.loads(got[5][1])["gyro"][2] == pytest.approx(0.5)
    assert np.isfinite(res["wall_s"])
