"""The `px4` robot type (firmware_bridge/robots/px4.py) with the real MAVSDK against the PX4
emulator: the whole flight, the setpoint and vision streams, limits enforced before MAVSDK, the
staleness watchdog (hold, then land), two vehicles from one process, thrust under load."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge.robot import RobotError, Setpoint, SetpointRejected, create_robot, robot_types
from sim.px4_emulator import Px4Emulator

pytestmark = pytest.mark.timeout(120)

FENCE = {"fence_min": [-4.0, -4.0, 0.0], "fence_max": [4.0, 4.0, 3.0], "max_speed": 1.5}


def indoor(make_emulator, **kw: Any) -> Px4Emulator:
    """An indoor vehicle: no GPS, the position estimate comes from vision only."""
    return make_emulator(gps=False, **kw)


def robot_for(emu: Px4Emulator, rid: str = "q1", **cfg: Any) -> Any:
    conf = {"connection": f"udpin://127.0.0.1:{emu.client[1]}", "takeoff_altitude_m": 1.2,
            **FENCE, **cfg}
    return create_robot("px4", rid, conf)


async def sine_track(robot: Any, c0: np.ndarray, seconds: float, amp: float = 0.2,
                     w: float = 2.0) -> float:
    """Send a rocking-like sinusoid of the attachment point at 50 Hz; rms tracking error."""
    errs = []
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < seconds:
        p = c0 + np.array([amp * math.sin(w * t), 0.0, 0.0])
        v = np.array([amp * w * math.cos(w * t), 0.0, 0.0])
        a = np.array([-amp * w * w * math.sin(w * t), 0.0, 0.0])
        await robot.send(Setpoint(position=p, velocity=v, acceleration=a,
                                  deadline=time.monotonic() + 0.2))
        st = await robot.state()
        if t > 1.5:
            # compare with the target at the time the measurement was taken
            tm = st.t - t0
            errs.append(np.linalg.norm(st.position - (c0 + [amp * math.sin(w * tm), 0, 0])))
        await asyncio.sleep(0.02)
    return float(np.sqrt(np.mean(np.square(errs))))


def test_registered_and_config_errors() -> None:
    assert "px4" in robot_types()
    with pytest.raises(RobotError, match="connection"):
        create_robot("px4", "q", {})
    with pytest.raises(RobotError, match="setpoint_rate_hz"):
        create_robot("px4", "q", {"connection": "udpin://127.0.0.1:1", "setpoint_rate_hz": 10})
    with pytest.raises(RobotError, match="attachment_offset"):
        create_robot("px4", "q", {"connection": "udpin://127.0.0.1:1",
                                  "attachment_offset": [0, 0]})
    with pytest.raises(RobotError, match="await_planner_s"):
        create_robot("px4", "q", {"connection": "udpin://127.0.0.1:1", "await_planner_s": 1.0})


def test_no_vehicle_is_a_clear_error(arun) -> None:
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    robot = create_robot("px4", "q", {"connection": f"udpin://127.0.0.1:{port}",
                                      "connect_timeout_s": 1.0})

    async def main() -> None:
        try:
            with pytest.raises(RobotError, match="no PX4 autopilot"):
                await robot.connect()
        finally:
            await robot.close()

    arun(main(), 10)


def test_full_flight_with_the_px4_backend(make_emulator, mocap, arun) -> None:
    emu = indoor(make_emulator, position=(0.5, 0.5, 0.0))
    offset = np.array([0.0, 0.0, -0.3])  # caging: C 0.3 m below the vehicle
    robot = robot_for(emu, attachment_offset=offset.tolist())

    async def main() -> None:
        feed = asyncio.create_task(mocap(emu, robot.push_mocap))
        try:
            await robot.connect()
            # parameters set on the vehicle and read back through MAVSDK
            assert robot.params_read_back == {"EKF2_EV_CTRL": 11, "EKF2_HGT_REF": 3,
                                              "COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 4}
            for k, v in robot.params_read_back.items():
                assert emu.params[k] == pytest.approx(v)
            # it asked for 50 Hz local position and attitude (SET_MESSAGE_INTERVAL)
            assert emu.stream_rate(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == 50.0
            assert emu.stream_rate(mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION) == 50.0
            c0 = np.array([1.0, 0.5, 1.0])
            await robot.prepare(Setpoint(position=c0))
            snap = emu.snapshot()
            assert snap["mode"] == "OFFBOARD" and snap["armed"]
            assert np.linalg.norm(snap["position"] + offset - c0) < 0.1
            # vision forwarded at 30-50 Hz, in the right frame: against the truth at each
            # sample's own time the error is millimetres (a frame or sign slip would be metres)
            assert 30 <= emu.vision_rate() <= 50
            assert emu.vision_error_max_m < 0.03 and emu.vision_yaw_error_max < 0.02
            assert 0 < emu.vision_latency_max_s < 0.5
            n0, t0 = emu.counters["setpoints"], time.monotonic()
            rms = await sine_track(robot, c0, 5.0)
            rate = (emu.counters["setpoints"] - n0) / (time.monotonic() - t0)
            assert rate >= 30, f"setpoint stream {rate:.1f} Hz"
            assert rms < 0.06, f"tracking error {rms:.3f} m rms"
            st = await robot.state()
            x = st.extras
            assert st.ok and st.mode == "OFFBOARD" and x["armed"] and x["in_air"] and x["link"]
            assert x["thrust_pct"] == pytest.approx(20.0, abs=2.0)
            assert 90 < x["battery_pct"] <= 100 and x["battery_v"] > 14
            assert np.allclose(st.position - x["vehicle_position"], offset)
            # attitude in the world frame: nearly level, facing the initial heading (yaw 0)
            qw = np.array(x["attitude_q"])
            assert abs(qw[0]) > 0.98
            # bad setpoints raise before anything reaches MAVSDK; the vehicle keeps the last
            # good one
            good = emu.setpoint
            bad = [Setpoint(position=np.array([1.0, math.nan, 1.0])),
                   Setpoint(position=c0, velocity=np.array([0.0, 0.0, math.inf])),
                   Setpoint(position=np.array([9.0, 0.5, 1.0])),  # outside the fence
                   Setpoint(position=c0, velocity=np.array([3.0, 0.0, 0.0])),  # too fast
                   Setpoint(position=c0, deadline=time.monotonic() - 1.0)]  # expired
            sent0 = robot.counters["setpoints_sent"]
            for sp in bad:
                with pytest.raises(SetpointRejected):
                    await robot.send(sp)
            await asyncio.sleep(0.1)
            assert robot.counters["setpoints_rejected"] == 4
            assert robot.counters["setpoints_expired"] == 1
            assert robot.counters["setpoints_sent"] > sent0  # the stream went on
            last = emu.setpoint
            assert last is not None and np.all(np.isfinite(last.position))
            assert np.linalg.norm(last.position + offset - good.position - offset) < 0.3
            assert emu.counters["setpoints_rejected"] == 0  # nothing bad was ever on the wire
            t0 = time.monotonic()
            await robot.finish()  # returns once the land command is accepted
            assert time.monotonic() - t0 < 2.0
            assert emu.snapshot()["mode"] == "AUTO.LAND" and emu.snapshot()["armed"]
            await robot.wait_finished(30.0)
            snap = emu.snapshot()
            assert not snap["armed"] and snap["landed"] and robot.watchdog == "idle"
            assert snap["position"][2] == pytest.approx(0.0, abs=1e-6)
        finally:
            feed.cancel()
            await robot.close()

    arun(main(), 100)


def test_watchdog_holds_then_lands_a_vehicle_whose_planner_stopped(
        make_emulator, mocap, arun) -> None:
    emu = indoor(make_emulator)
    robot = robot_for(emu)

    async def main() -> None:
        feed = asyncio.create_task(mocap(emu, robot.push_mocap))
        try:
            await robot.connect()
            c0 = np.array([0.3, 0.0, 1.2])
            await robot.prepare(Setpoint(position=c0))
            # the planner streams a slow drift in +x ... and dies
            t0 = time.monotonic()
            while (t := time.monotonic() - t0) < 1.5:
                await robot.send(Setpoint(position=c0 + [0.4 * t, 0, 0],
                                          velocity=np.array([0.4, 0.0, 0.0])))
                await asyncio.sleep(0.02)
            t_dead = time.monotonic()
            x_dead = emu.snapshot()["position"][0]
            while robot.watchdog == "track":
                await asyncio.sleep(0.01)
            t_hold = time.monotonic() - t_dead
            assert robot.watchdog == "hold" and 0.25 < t_hold < 0.6
            xs = []
            while time.monotonic() - t_dead < 2.6:
                xs.append(emu.snapshot()["position"][0])
                await asyncio.sleep(0.05)
            snap = emu.snapshot()
            # held near where the silence began: it brakes instead of following the last
            # velocity (0.4 m/s for 2.6 s would be 1.04 m)
            assert snap["mode"] == "OFFBOARD" and np.linalg.norm(snap["velocity"]) < 0.15
            assert max(xs) - x_dead < 0.5 and abs(snap["position"][0] - x_dead) < 0.5
            assert max(xs) - xs[-1] > -0.01  # at rest or coming back, not moving away
            assert not (await robot.state()).extras["watchdog"] == "track"
            # MAVSDK kept re-sending: PX4's own offboard-loss failsafe never saw a gap
            assert emu.counters["failsafes"] == 0
            while robot.watchdog != "land":
                await asyncio.sleep(0.01)
            t_land = time.monotonic() - t_dead
            assert 2.9 < t_land < 3.6
            await asyncio.sleep(0.3)
            assert emu.snapshot()["mode"] == "AUTO.LAND"
            st = await robot.state()
            assert not st.ok and st.extras["watchdog"] == "land"
            with pytest.raises(RobotError, match="landing"):
                await robot.send(Setpoint(position=c0))
            # it lands and PX4 disarms it by itself
            t_end = time.monotonic() + 10
            while emu.snapshot()["armed"] and time.monotonic() < t_end:
                await asyncio.sleep(0.1)
            snap = emu.snapshot()
            assert not snap["armed"] and snap["position"][2] == pytest.approx(0.0, abs=1e-6)
            assert robot.counters["watchdog_holds"] == 1 and robot.counters["watchdog_lands"] == 1
            await robot.finish(wait=True)  # nothing left to do, and no error
        finally:
            feed.cancel()
            await robot.close()

    arun(main(), 100)


def test_two_vehicles_one_process_and_thrust_under_cable_load(make_emulator, mocap, arun) -> None:
    e1 = indoor(make_emulator, sysid=1, position=(-1.0, 0.0, 0.0))
    e2 = indoor(make_emulator, sysid=2, position=(1.0, 0.0, 0.0))
    r1, r2 = robot_for(e1, "q1"), robot_for(e2, "q2")

    async def main() -> None:
        feeds = [asyncio.create_task(mocap(e, r.push_mocap)) for e, r in ((e1, r1), (e2, r2))]
        try:
            await asyncio.gather(r1.connect(), r2.connect())
            await asyncio.gather(r1.prepare(Setpoint(position=np.array([-0.8, 0.0, 1.5]))),
                                 r2.prepare(Setpoint(position=np.array([0.8, 0.0, 1.5]))))
            # the object hangs on the second vehicle's cable: 4.4 N down and a little inward
            f = np.array([-0.5, 0.0, -4.4])
            e2.set_external_force(f)
            t0 = time.monotonic()
            thrusts: dict[str, list[float]] = {"q1": [], "q2": []}
            while time.monotonic() - t0 < 8.0:
                for r, c in ((r1, [-0.8, 0.0, 1.5]), (r2, [0.8, 0.0, 1.5])):
                    await r.send(Setpoint(position=np.array(c)))
                    st = await r.state()
                    if time.monotonic() - t0 > 5.0:
                        thrusts[r.robot_id].append(st.extras["thrust_pct"])
                await asyncio.sleep(0.02)
            t1, t2 = np.mean(thrusts["q1"]), np.mean(thrusts["q2"])
            assert t1 == pytest.approx(20.0, abs=1.0)
            expected = 100 * np.linalg.norm(np.array([0, 0, 1.5 * 9.80665]) - f) / (
                5 * 1.5 * 9.80665)
            assert t2 == pytest.approx(expected, abs=1.0) and 25 < t2 < 28
            # both still where they were told to be, despite the load
            p1, p2 = e1.snapshot()["position"], e2.snapshot()["position"]
            assert np.linalg.norm(p1 - [-0.8, 0, 1.5]) < 0.05
            assert np.linalg.norm(p2 - [0.8, 0, 1.5]) < 0.1
            e2.set_external_force([0.0, 0.0, 0.0])
            # prepare() again on a flying vehicle: no second takeoff, it flies to the new start
            await r1.hold()
            t0 = time.monotonic()
            await r1.prepare(Setpoint(position=np.array([-0.8, 0.4, 1.3])))
            assert time.monotonic() - t0 < 8.0
            assert np.linalg.norm(e1.snapshot()["position"] - [-0.8, 0.4, 1.3]) < 0.1
            assert e1.snapshot()["mode"] == "OFFBOARD"
            await asyncio.gather(r1.finish(wait=True), r2.finish(wait=True))
            assert not e1.snapshot()["armed"] and not e2.snapshot()["armed"]
        finally:
            for t in feeds:
                t.cancel()
            await asyncio.gather(r1.close(), r2.close())

    arun(main(), 110)


def test_link_lost_on_one_vehicle(make_emulator, mocap, arun) -> None:
    """Vehicle 1 loses its radio mid-flight: its backend reports the link down, PX4's own
    failsafe lands it; vehicle 2 is told to hold, then its watchdog lands it. Both end on the
    ground, disarmed."""
    e1 = indoor(make_emulator, sysid=1, position=(-1.0, 0.0, 0.0))
    e2 = indoor(make_emulator, sysid=2, position=(1.0, 0.0, 0.0))
    fast = {"px4_params": {"COM_FAIL_ACT_T": 1.0}}
    r1, r2 = robot_for(e1, "q1", **fast), robot_for(e2, "q2", **fast)

    async def main() -> None:
        feeds = [asyncio.create_task(mocap(e, r.push_mocap)) for e, r in ((e1, r1), (e2, r2))]
        try:
            await asyncio.gather(r1.connect(), r2.connect())
            c1, c2 = np.array([-0.8, 0.0, 1.2]), np.array([0.8, 0.0, 1.2])
            await asyncio.gather(r1.prepare(Setpoint(position=c1)),
                                 r2.prepare(Setpoint(position=c2)))
            e1.set_link(False)
            t_cut = time.monotonic()
            while (await r1.state()).extras["link"]:
                await r1.send(Setpoint(position=c1))
                await r2.send(Setpoint(position=c2))
                await asyncio.sleep(0.02)
                assert time.monotonic() - t_cut < 3.0, "link loss not detected"
            st1 = await r1.state()
            assert not st1.ok and time.monotonic() - t_cut < 2.0
            await r2.hold()  # what the robot service does when a teammate is lost
            assert r2.watchdog == "hold"
            await asyncio.sleep(1.0)
            assert np.linalg.norm(e2.snapshot()["position"] - c2) < 0.1  # vehicle 2 holds
            assert np.linalg.norm(e2.snapshot()["velocity"]) < 0.1
            # vehicle 1: no setpoints reach it any more -> PX4's failsafe: hold, then land
            t_end = time.monotonic() + 15
            while e1.snapshot()["armed"] and time.monotonic() < t_end:
                await asyncio.sleep(0.1)
            s1 = e1.snapshot()
            # the mocap went over the same link: whichever of PX4's failsafes fires first
            # (offboard loss -> hold -> land, or position loss -> land) brings it down
            assert e1.counters["failsafes"] >= 1 and not s1["armed"] and s1["landed"], (
                s1, e1.statustexts)
            assert any(t.startswith("Failsafe") for t in e1.statustexts)
            # no planner after the hold: vehicle 2's watchdog lands it 3 s later
            assert r2.watchdog == "land" and r2.counters["watchdog_lands"] == 1
            await r2.finish(wait=True)
            t0 = time.monotonic()
            with pytest.raises(RobotError, match="link lost"):
                await r1.finish()  # says so at once instead of blocking the service
            assert time.monotonic() - t0 < 1.0
            e1.set_link(True)
            await r1.finish(wait=True)  # link back: it sees the vehicle landed, disarmed
            assert not e2.snapshot()["armed"] and e2.snapshot()["landed"]
        finally:
            for t in feeds:
                t.cancel()
            await asyncio.gather(r1.close(), r2.close())

    arun(main(), 110)


def test_px4_landing_on_its_own_makes_the_state_not_ok(make_emulator, mocap, arun) -> None:
    """PX4's commander lands the vehicle on its own (a failsafe) while the backend streams
    offboard setpoints: the state says not ok at once, with the mode, and then landed and
    disarmed: what the planner aborts the gait on."""
    emu = indoor(make_emulator)
    robot = robot_for(emu)

    async def main() -> None:
        feed = asyncio.create_task(mocap(emu, robot.push_mocap))
        try:
            await robot.connect()
            c0 = np.array([0.3, 0.0, 1.2])
            await robot.prepare(Setpoint(position=c0))
            st = await robot.state()
            assert st.ok and st.mode == "OFFBOARD" and st.extras["in_air"]
            emu.force_land("low battery")
            t0 = time.monotonic()
            while (st := await robot.state()).ok:
                await robot.send(Setpoint(position=c0, deadline=time.monotonic() + 0.2))
                await asyncio.sleep(0.02)
                assert time.monotonic() - t0 < 2.0, "the takeover was not seen"
            assert st.mode == "LAND" and st.extras["watchdog"] == "track"
            assert any("low battery" in t for t in emu.statustexts)
            t_end = time.monotonic() + 15
            while (st.extras["armed"] or st.extras["in_air"]) and time.monotonic() < t_end:
                await asyncio.sleep(0.1)
                st = await robot.state()
            assert not st.extras["armed"] and not st.extras["in_air"] and not st.ok
        finally:
            feed.cancel()
            await robot.close()

    arun(main(), 100)


@contextlib.asynccontextmanager
async def connected(emu: Px4Emulator, robot: Any, mocap: Any):
    """The robot connected to its emulator with the mocap fed, closed after."""
    feed = asyncio.create_task(mocap(emu, robot.push_mocap))
    try:
        await robot.connect()
        yield
    finally:
        feed.cancel()
        await robot.close()


def test_a_prepared_vehicle_holds_at_its_start_until_the_planner_streams(
        make_emulator, mocap, arun) -> None:
    """A planner still loading on a busy machine is not a dead one: before its first setpoint
    the vehicle holds at the start for await_planner_s, not land_after_s; once the planner has
    streamed, land_after_s applies."""
    emu = indoor(make_emulator)
    robot = robot_for(emu, hold_after_s=0.2, land_after_s=1.0, await_planner_s=4.0)

    async def main() -> None:
        async with connected(emu, robot, mocap):
            c0 = np.array([0.3, 0.0, 1.2])
            await robot.prepare(Setpoint(position=c0))
            t0 = time.monotonic()
            await asyncio.sleep(2.5)          # well past land_after_s, no planner yet
            snap = emu.snapshot()
            assert robot.watchdog != "land" and snap["mode"] == "OFFBOARD"
            assert np.linalg.norm(snap["position"] - c0) < 0.15
            await robot.send(Setpoint(position=c0))   # the planner comes up and streams
            t_last = time.monotonic()
            while robot.watchdog != "land":
                await asyncio.sleep(0.01)
                assert time.monotonic() - t0 < 10.0
            # then a silence is a dead planner: land_after_s after its last setpoint
            assert 0.9 < time.monotonic() - t_last < 1.6
            assert robot.counters["watchdog_lands"] == 1

    arun(main(), 60)


def test_a_planner_that_never_comes_lands_the_vehicle_after_await_planner_s(
        make_emulator, mocap, arun) -> None:
    emu = indoor(make_emulator)
    robot = robot_for(emu, hold_after_s=0.2, land_after_s=1.0, await_planner_s=3.0)

    async def main() -> None:
        async with connected(emu, robot, mocap):
            await robot.prepare(Setpoint(position=np.array([0.3, 0.0, 1.2])))
            t0 = time.monotonic()
            while robot.watchdog != "land":
                await asyncio.sleep(0.01)
                assert time.monotonic() - t0 < 8.0
            assert 2.9 < time.monotonic() - t0 < 3.6

    arun(main(), 60)
