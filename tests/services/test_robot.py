"""The robot service (type sim) as a real process on a real router: it tracks setpoints with
its lag, rejects NaN / out-of-fence / late setpoints and counts them, holds after 0.3 s of
silence and finishes after 3 s; the sim backend's model on its own."""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

from firmware_bridge.robot import Setpoint, SetpointRejected, create_robot
from services import messages as m

ROBOT = """
[services.robot-arm0]
kind = "robot"
robot_type = "sim"
robot_id = "arm0"
[services.robot-arm0.params]
rate_hz = 200.0
hold_after_s = 0.3
finish_after_s = 3.0
max_speed = 2.0
fence_min = [-1.0, -1.0, 0.0]
fence_max = [1.0, 1.0, 2.0]
backend = { tau = 0.02, latency = 0.0, initial_position = [0.0, 0.0, 1.4] }
"""


def _sp(pos, vel=(0.0, 0.0, 0.0), seq=0, deadline=0.1, t_meas=None) -> m.SetpointMsg:
    now = time.monotonic()
    return m.SetpointMsg(t_meas=now if t_meas is None else t_meas, robot_id="arm0",
                         position=list(pos), velocity=list(vel), acceleration=[0.0] * 3,
                         deadline=now + deadline, t_pub=now, seq=seq)


def test_sim_backend_lag_converges_and_limits_reject():
    async def go():
        r = create_robot("sim", "a", {"tau": 0.02, "latency": 0.05,
                                      "initial_position": [0.0, 0.0, 1.0],
                                      "fence_min": [-1, -1, 0], "fence_max": [1, 1, 2]})
        await r.connect()
        await r.send(Setpoint(position=np.array([0.1, 0.0, 1.0])))
        s0 = await r.state()
        s1 = await r.state()
        if s1.t - s0.t < 0.04:  # within the latency: not moved yet
            assert np.allclose(s1.position, [0, 0, 1.0])
        await asyncio.sleep(0.3)
        s2 = await r.state()
        assert abs(s2.position[0] - 0.1) < 1e-3 and s0.t < s2.t  # 10 tau: converged
        for bad in (Setpoint(position=np.array([math.nan, 0, 1.0])),
                    Setpoint(position=np.array([5.0, 0, 1.0]))):
            with pytest.raises(SetpointRejected):
                await r.send(bad)
        # an acceleration feed-forward beyond the robot's max_accel is refused; 0: none
        fast = create_robot("sim", "b", {"initial_position": [0.0, 0.0, 1.0],
                                         "max_accel": 40.0})
        huge = Setpoint(position=np.array([0.0, 0.0, 1.0]),
                        acceleration=np.array([-274.5, 66.0, 9.0]))
        with pytest.raises(SetpointRejected, match=r"acceleration 282.5 m/s\^2 exceeds 40 "):
            fast.limits.check(huge)
        fast.limits.check(Setpoint(position=np.array([0.0, 0.0, 1.0]),
                                   acceleration=np.array([15.0, 10.0, 5.0])))
        create_robot("sim", "c", {"initial_position": [0.0, 0.0, 1.0],
                                  "max_accel": 0}).limits.check(huge)
        await r.hold()
        s3 = await r.state()
        await asyncio.sleep(0.05)
        assert np.allclose((await r.state()).position, s3.position)

    asyncio.run(go())


def _robot_service(router, client, deployment, service_proc, wait_for, services=ROBOT):
    """The robot service as a process, and the planner's view of it: (process, bus, states,
    health), once it publishes its state."""
    proc = service_proc("robot-arm0", deployment(router, services))
    bus = client("planner")
    states: list[m.RobotStateMsg] = []
    health: list[m.HealthMsg] = []
    bus.subscribe(m.Keys.robot_state("arm0"), lambda k, s: states.append(s))
    bus.subscribe(m.Keys.health("robot-arm0"), lambda k, h: health.append(h))
    assert wait_for(lambda: len(states) > 5, 30.0), proc.stdout.read() if proc.poll() else ""
    return proc, bus, states, health


def test_robot_service_tracks_rejects_holds_and_finishes(router, client, deployment,
                                                         service_proc, wait_for):
    proc, bus, states, health = _robot_service(router, client, deployment, service_proc,
                                               wait_for)
    assert np.allclose(states[-1].position, [0.0, 0.0, 1.4])
    # track a moving target for 0.5 s with feed-forward at 100 Hz
    t0 = time.monotonic()
    seq = 0
    while (t := time.monotonic() - t0) < 0.5:
        seq += 1
        bus.put(m.Keys.setpoint("arm0"), _sp([0.2 * t, 0.0, 1.4], [0.2, 0.0, 0.0], seq))
        t_last_accepted = time.monotonic()
        time.sleep(0.01)
    time.sleep(0.05)
    last = states[-1]
    assert last.sp_seq == seq and not last.holding
    assert abs(last.position[0] - 0.1) < 0.01  # lag of tau * v = 4 mm behind the ramp
    assert 0 <= last.sp_t_recv - last.sp_t_meas < 0.05  # measured -> arrived latency
    # out of the fence, NaN (null on the wire) and late: none reaches the robot
    n_dec = health[-1].decode_errors if health else 0
    bus.put(m.Keys.setpoint("arm0"), _sp([3.0, 0.0, 1.4], seq=seq + 1))
    bus.put_raw(m.Keys.setpoint("arm0"), m.encode(_sp([0.1, 0.0, 1.4])).replace(
        b'"position":[0.1', b'"position":[null'))
    bus.put(m.Keys.setpoint("arm0"), _sp([0.1, 0.0, 1.4], seq=seq + 2, deadline=-0.01))
    # silence: hold after 0.3 s, finish after 3 s
    assert wait_for(lambda: states[-1].holding, 2.0)
    t_hold = time.monotonic() - t_last_accepted  # the watchdog counts from the last accepted
    assert 0.25 < t_hold < 0.6
    p_hold = np.array(states[-1].position)
    assert wait_for(lambda: states[-1].mode == "finished", 5.0)
    assert 2.8 < time.monotonic() - t_last_accepted < 4.2
    assert np.allclose(states[-1].position, p_hold, atol=1e-3)  # held still
    assert states[-1].sp_seq == seq  # the bad and the late setpoints never executed
    assert states[-1].rejected == 1
    assert wait_for(lambda: health and health[-1].counters.get("finishes") == 1, 3.0)
    h = health[-1]
    assert h.counters["rejected"] == 1 and h.deadline_misses == 1
    assert h.decode_errors == n_dec + 1 and h.counters["holds"] == 1
    # after finishing, setpoints are ignored until the service restarts
    bus.put(m.Keys.setpoint("arm0"), _sp([0.0, 0.0, 1.4], seq=seq + 3))
    time.sleep(0.1)
    assert states[-1].sp_seq == seq and proc.poll() is None


def test_a_measured_position_outside_the_fence_is_judged_by_distance():
    lim = create_robot("sim", "a", {"initial_position": [0.0, 0.0, 1.0],
                                    "fence_min": [-1, -1, 0], "fence_max": [1, 1, 2]}).limits
    assert lim.outside(np.array([0.9, -0.99, 1.9])) == 0.0
    assert lim.outside(np.array([1.3, 0.0, 1.0])) == pytest.approx(0.3)
    assert lim.outside(np.array([1.3, 0.0, -0.4])) == pytest.approx(0.5)  # two faces: hypot
    assert lim.outside(np.array([math.nan, 0.0, 1.0])) == math.inf
    open_box = create_robot("sim", "b", {"initial_position": [0.0, 0.0, 1.0]}).limits
    assert open_box.outside(np.array([1e6, -1e6, 1e6])) == 0.0  # no fence: never outside


def test_a_robot_carried_out_of_its_fence_by_in_fence_setpoints_is_finished(
        router, client, deployment, service_proc, wait_for):
    """Every setpoint is inside the fence, but its velocity carries the robot on past the
    edge (the sim model extrapolates it, as a vehicle's feed-forward would): measured
    fence_breach_m outside, the service finishes the robot before any watchdog would, says
    where it was, and ignores the setpoints that follow."""
    proc, bus, states, health = _robot_service(
        router, client, deployment, service_proc, wait_for,
        ROBOT.replace("finish_after_s = 3.0", "finish_after_s = 3.0\nfence_breach_m = 0.2"))
    bus.put(m.Keys.setpoint("arm0"), _sp([0.95, 0.0, 1.4], [1.5, 0.0, 0.0], seq=1))
    assert wait_for(lambda: states[-1].mode == "finished", 2.0), states[-1].mode
    x_finished = states[-1].position[0]
    assert 1.2 <= x_finished < 1.3, x_finished  # caught 0.2 m out, a tick's travel beyond
    bus.put(m.Keys.setpoint("arm0"), _sp([0.0, 0.0, 1.4], seq=2))
    time.sleep(0.3)
    assert states[-1].sp_seq == 1 and abs(states[-1].position[0] - x_finished) < 1e-3
    assert wait_for(lambda: health and health[-1].counters.get("after_finish") == 1, 3.0)
    c = health[-1].counters
    assert c["fence_breaches"] == 1 and c.get("holds", 0) == 0, c
    proc.kill()
    out = proc.stdout.read()
    assert "outside its geofence" in out and "finish" in out, out[-2000:]


def test_a_fence_breach_margin_that_is_not_positive_is_refused(router, deployment,
                                                               service_proc):
    cfg = deployment(router, ROBOT.replace("finish_after_s = 3.0",
                                           "finish_after_s = 3.0\nfence_breach_m = 0.0"))
    proc = service_proc("robot-arm0", cfg)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode != 0 and "fence_breach_m must be > 0 m" in out, out[-2000:]
