"""The `ur` robot backend through the real ur_rtde against the controller emulator."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from firmware_bridge import ur_kinematics as K
from firmware_bridge.robot import RobotError, Setpoint, SetpointRejected, create_robot
from firmware_bridge.robots.ur import BasePose, URRobot, base_to_world, world_to_base

pytest.importorskip("rtde_control")

HOST = "127.0.0.1"
TCP = [0.0, 0.0, 0.10, 0.0, 0.0, 0.0]  # caging end-effector point 10 cm past the flange
# tool pointing down, as in the emulator's home pose (so prepare() need not turn the wrist)
DOWN = [-math.pi / math.sqrt(2), -math.pi / math.sqrt(2), 0.0]


def config(**extra: Any) -> dict[str, Any]:
    cfg: dict[str, Any] = {
        "host": HOST, "model": "ur10", "base_position": [1.0, -0.5, 0.2], "base_yaw_deg": 90.0,
        # generous staleness limits: the test machine is shared and this loop may stall
        "tcp": TCP, "tcp_orientation": DOWN, "setpoint_timeout_s": 0.5, "watchdog_hz": 2.0,
    }
    cfg.update(extra)
    return cfg


async def wait_for(pred: Callable[[], bool], timeout: float) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        await asyncio.sleep(0.01)
    return pred()


def test_world_base_conversions_are_inverse_and_calibrated() -> None:
    base = BasePose.from_config({"base_position": [1.0, -0.5, 0.2], "base_yaw_deg": 90.0})
    p = np.array([0.3, 0.7, -0.1])
    np.testing.assert_allclose(base_to_world(base, world_to_base(base, p)), p, atol=1e-12)
    # yaw 90 deg: the base x axis is the world y axis
    np.testing.assert_allclose(base_to_world(base, [1.0, 0.0, 0.0]), [1.0, 0.5, 0.2], atol=1e-12)
    with pytest.raises(RobotError, match="base_position"):
        BasePose.from_config({"base_position": [1.0, float("nan"), 0.0]})
    with pytest.raises(RobotError, match="lookahead_s"):
        URRobot("arm", {"lookahead_s": 0.5})


OPEN: list[URRobot] = []


@pytest.fixture(autouse=True)
def _close_robots(start_emulator: Any) -> Any:
    """Close every robot a test opened, even when it failed (their threads use ur_rtde), and
    before the emulators stop (this fixture depends on theirs, so it is torn down first)."""
    yield
    while OPEN:
        rb = OPEN.pop()
        asyncio.run(rb.close())


def make(robot_id: str, cfg: dict[str, Any]) -> URRobot:
    rb = create_robot("ur", robot_id, cfg)
    assert isinstance(rb, URRobot)
    OPEN.append(rb)
    return rb


async def _start(emulator: Any, **extra: Any) -> tuple[URRobot, np.ndarray]:
    rb = make("arm1", config(**extra))
    await rb.connect()
    st = await rb.state()
    start = st.position + np.array([0.0, 0.05, -0.15])
    try:
        await rb.prepare(Setpoint(position=start))
    except RobotError as e:
        raise AssertionError((str(e), rb.events, emulator.get("events"))) from e
    return rb, start


def lag_fit(times: np.ndarray, measured: np.ndarray, ref: Callable[[float], np.ndarray]
            ) -> tuple[float, float]:
    """(lag s, residual RMS m) of the measured path against ref delayed by the best lag in
    0..0.25 s: the machine is shared, so the loop lag varies, but the shape must match.
    Typical here: 15-25 ms and 1.5 mm on a 40 mm / 0.7 Hz sinusoid; the bound (10 mm) is what
    a loaded machine still meets, a stopped or lagging arm gives ~28 mm."""
    best = (0.0, math.inf)
    for lag in np.arange(0.0, 0.25, 0.005):
        r = np.array([ref(t - lag) for t in times])
        rms = float(np.sqrt(np.mean(np.sum((measured - r) ** 2, axis=1))))
        if rms < best[1]:
            best = (float(lag), rms)
    return best


async def _stream(rb: URRobot, start: np.ndarray, seconds: float, amp: float = 0.04,
                  hz: float = 0.7) -> tuple[float, float]:
    """A tilt-like sideways sinusoid of C; returns (lag, residual RMS) of the tracking."""
    t0 = time.monotonic()
    w = 2 * math.pi * hz

    def ref(t: float) -> np.ndarray:
        return start + np.array([amp * math.sin(w * max(t, 0.0)), 0.0, 0.0])

    times, meas = [], []
    while (t := time.monotonic() - t0) < seconds:
        v = np.array([amp * w * math.cos(w * t), 0.0, 0.0])
        await rb.send(Setpoint(position=ref(t), velocity=v, deadline=time.monotonic() + 0.5))
        st = await rb.state()
        times.append(st.t - t0)
        meas.append(st.position)
        await asyncio.sleep(0.01)
    n = len(times) // 5  # the first fifth is the start transient
    return lag_fit(np.array(times[n:]), np.array(meas[n:]), ref)


def test_backend_tracks_c_and_reports_world_state(emulator) -> None:
    async def run() -> None:
        rb, start = await _start(emulator)
        st = await rb.state()
        np.testing.assert_allclose(st.position, start, atol=1e-5)  # prepare(): moveL, done
        lag, rms = await _stream(rb, start, 2.0)
        assert rms < 0.01 and lag < 0.2, (lag, rms)
        assert (await rb.state()).mode == "servo"
        assert emulator.get("command_log")[-1][2] == "servoJ"
        await rb.hold()
        await asyncio.sleep(0.3)
        st = await rb.state()
        snap = emulator.snapshot()
        # the published world position is the emulator's TCP through the base calibration
        np.testing.assert_allclose(st.position, base_to_world(rb.base, snap.tcp_pose[:3]),
                                   atol=1e-5)
        ex = st.extras
        assert set(ex) >= {"q", "qd", "tcp_pose_base", "tcp_speed_base", "tcp_wrench_base",
                           "speed", "safety"}
        np.testing.assert_allclose(K.fk_pose(rb.model, np.array(ex["q"]), rb.tcp),
                                   ex["tcp_pose_base"], atol=1e-9)
        assert ex["speed"] < 1e-3
        assert ex["safety"] == "normal" and st.ok and st.mode == "hold"
        assert emulator.get("command_log")[-1][2] == "servoStop"
        await rb.finish()
        await rb.close()

    asyncio.run(run())


def test_servol_mode_streams_poses_the_controller_solves(emulator) -> None:
    async def run() -> None:
        rb, start = await _start(emulator, servo="servol")
        lag, rms = await _stream(rb, start, 1.5)
        # looser than servoJ: the emulated controller solves IK in Python for every packet,
        # which this shared machine does not always keep up with at 500 Hz
        assert rms < 0.012 and lag < 0.2, (lag, rms)
        assert emulator.get("command_log")[-1][2] == "servoL"
        await rb.finish()
        await rb.close()

    asyncio.run(run())


def test_an_arm_servoed_at_125_hz_asks_its_rtde_output_at_125_hz(emulator) -> None:
    """`rtde_hz`: both interfaces ask the controller for that output rate (the emulator's
    controller time then steps 8 ms between packets, not 2), and the arm still tracks."""
    with pytest.raises(RobotError, match="rtde_hz"):
        URRobot("arm", config(rtde_hz=900.0))

    async def run() -> None:
        rb, start = await _start(emulator, rate_hz=125.0, rtde_hz=125.0)
        stamps = []
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            stamps.append(rb._rcall("getTimestamp"))  # noqa: SLF001 - the receive interface
            await asyncio.sleep(0.001)
        steps = np.diff(np.unique(stamps))
        assert np.median(steps) == pytest.approx(0.008, abs=1e-9)
        lag, rms = await _stream(rb, start, 1.5)
        assert rms < 0.01 and lag < 0.2, (lag, rms)
        await rb.finish()
        await rb.close()

    asyncio.run(run())


def test_unreachable_and_bad_setpoints_are_refused_before_they_are_sent(emulator) -> None:
    async def run() -> None:
        rb, start = await _start(emulator)
        before = emulator.get("stream_packets")
        q_before = emulator.snapshot().q
        far = base_to_world(rb.base, [1.6, 0.0, 0.3])  # beyond the UR10's reach
        with pytest.raises(SetpointRejected, match="unreachable"):
            await rb.send(Setpoint(position=far))
        inside = base_to_world(rb.base, [0.05, 0.02, 0.8])  # inside the base cylinder
        with pytest.raises(SetpointRejected, match="cylinder"):
            await rb.send(Setpoint(position=inside))
        with pytest.raises(SetpointRejected, match="finite"):
            await rb.send(Setpoint(position=np.array([np.nan, 0.0, 0.0])))
        with pytest.raises(SetpointRejected, match="expired"):
            await rb.send(Setpoint(position=start, deadline=time.monotonic() - 0.01))
        with pytest.raises(SetpointRejected, match="away from the TCP"):
            await rb.send(Setpoint(position=start + np.array([0.0, 0.0, 0.3])))
        with pytest.raises(SetpointRejected, match="too fast"):
            await rb.send(Setpoint(position=start, velocity=np.array([0.0, 0.0, 8.0])))
        with pytest.raises(SetpointRejected, match="unreachable"):
            await rb.prepare(Setpoint(position=far))
        await asyncio.sleep(0.2)
        assert emulator.get("stream_packets") == before  # nothing reached the controller
        np.testing.assert_allclose(emulator.snapshot().q, q_before, atol=1e-12)
        assert rb.counters["rejected"] == 7 and rb.counters["servo_cmds"] == 0
        await rb.finish()
        await rb.close()

    asyncio.run(run())


def test_stale_setpoints_servo_stop(emulator) -> None:
    async def run() -> None:
        rb, start = await _start(emulator, setpoint_timeout_s=0.15)
        await _stream(rb, start, 0.5)
        t_last = time.monotonic()
        assert await wait_for(lambda: rb.mode == "hold", 1.0)
        # servoStop itself takes the deceleration and two round trips: 0.5 s of slack here
        assert time.monotonic() - t_last < rb.setpoint_timeout_s + 0.5
        assert rb.counters["stale_holds"] == 1
        assert emulator.get("command_log")[-1][2] == "servoStop"
        await asyncio.sleep(0.3)
        assert np.linalg.norm(emulator.snapshot().qd) < 1e-9  # the arm stands still
        await rb.finish()
        await rb.close()

    asyncio.run(run())


def test_protective_stop_is_detected_and_recovered_through_the_dashboard(emulator) -> None:
    async def run() -> None:
        # the backend's own checks and its servo smoothing off on purpose, so that a jump
        # reaches the arm and breaks its joint speed limit, as a misconfigured backend would
        rb, start = await _start(emulator, max_jump_m=10.0, servo_smoothing=False)
        await _stream(rb, start, 0.3)
        await rb.send(Setpoint(position=start + np.array([0.0, 0.0, 0.25]),
                               deadline=time.monotonic() + 0.2))
        assert await wait_for(lambda: rb.counters["protective_stops"] == 1, 2.0)
        assert emulator.get("protective_stops") == 1
        st = await rb.state()
        assert not st.ok and st.mode in ("protective-stop", "recovering")
        with pytest.raises(SetpointRejected, match="not available"):
            await rb.send(Setpoint(position=start))
        assert await wait_for(lambda: rb.mode == "hold", 10.0), (rb.events, emulator.get("events"))
        assert rb.counters["recoveries"] == 1
        dash = emulator.get("dashboard_log")
        assert "unlock protective stop" in dash and "close safety popup" in dash
        assert len(emulator.get("scripts")) == 2  # the control script restarted
        assert emulator.get("program_running")
        # and it works again, from where the arm stopped
        here = (await rb.state()).position
        try:
            lag, rms = await _stream(rb, here, 1.0, amp=0.02)
        except SetpointRejected as e:
            raise AssertionError((str(e), rb.events[-12:], emulator.get("events")[-14:])) from e
        assert rms < 0.01 and lag < 0.2, (lag, rms)
        await rb.finish()
        await rb.close()

    asyncio.run(run())


def test_emergency_stop_is_detected_and_left_to_a_person(emulator) -> None:
    async def run() -> None:
        rb, start = await _start(emulator)
        await _stream(rb, start, 0.4)
        emulator.call("emergency_stop")
        assert await wait_for(lambda: rb.mode == "emergency-stop", 2.0)
        st = await rb.state()
        assert not st.ok and st.extras["safety"] == "emergency stop"
        with pytest.raises(SetpointRejected, match="emergency-stop"):
            await rb.send(Setpoint(position=start))
        await asyncio.sleep(0.5)
        assert rb.counters["recoveries"] == 0  # never cleared by the backend
        assert "unlock protective stop" not in emulator.get("dashboard_log")
        emulator.call("release_emergency_stop")
        assert await wait_for(lambda: rb.mode != "emergency-stop", 2.0)
        await rb.finish()
        await rb.close()

    asyncio.run(run())


# Slow: the emulator's drop_link closes the sockets, and a servoJ that meets the closed socket
# (in the ~ms before ur_rtde itself notices) starts ur_rtde 1.6.5's own in-call reconnect, which
# races its receive thread and now and then segfaults in that native thread (1 in 10 runs after
# the backend's reconnect was made safe: the servo stream is parked and every control call is
# preceded by a connection check, so our own reconnect never touches a live interface; before,
# 2 in 5). Run it with `-m slow`; a crash takes the whole pytest worker down.
@pytest.mark.slow
def test_lost_link_stops_the_servo_and_reconnects(emulator) -> None:
    async def run() -> None:
        rb, start = await _start(emulator, reconnect_period_s=0.5)
        await _stream(rb, start, 0.5)
        emulator.call("drop_link", 1.5)
        assert await wait_for(lambda: rb.mode == "link-lost", 1.0)
        with pytest.raises(SetpointRejected, match="link-lost"):
            await rb.send(Setpoint(position=start))
        await asyncio.sleep(0.5)
        # the controller's RTDE watchdog stopped the program and the arm
        assert not emulator.get("program_running")
        assert np.linalg.norm(emulator.snapshot().qd) < 1e-9
        assert any("watchdog" in m for _, m in emulator.get("events"))
        assert await wait_for(lambda: rb.mode == "hold", 8.0), rb.events
        assert rb.counters["link_losses"] == 1 and rb.counters["reconnects"] >= 1
        assert emulator.get("program_running")
        await asyncio.sleep(0.3)
        assert rb.mode == "hold", (rb.events, emulator.get("events")[-8:])
        here = (await rb.state()).position
        try:
            lag, rms = await _stream(rb, here, 1.0, amp=0.02)
        except SetpointRejected as e:
            raise AssertionError((str(e), rb.events[-12:], emulator.get("events")[-14:])) from e
        assert rms < 0.01 and lag < 0.2, (lag, rms)
        await rb.finish()
        await rb.close()

    asyncio.run(run())


def test_two_arms_move_together(start_emulator) -> None:
    emu1 = start_emulator("127.0.0.1")
    emu2 = start_emulator("127.0.0.2")

    async def run() -> None:
        a = make("left", config(host="127.0.0.1", base_position=[0.0, 0.0, 0.0],
                                base_yaw_deg=0.0))
        b = make("right", config(host="127.0.0.2", base_position=[2.0, 0.0, 0.0],
                                 base_yaw_deg=180.0))
        await asyncio.gather(a.connect(), b.connect())
        sa, sb = await asyncio.gather(a.state(), b.state())
        pa, pb = sa.position + [0.0, 0.0, -0.1], sb.position + [0.0, 0.0, -0.1]
        await asyncio.gather(a.prepare(Setpoint(position=pa)), b.prepare(Setpoint(position=pb)))
        # the same world-frame displacement for both (the V of the cables keeps its shape)
        t0 = time.monotonic()
        w, amp = 2 * math.pi * 0.8, 0.04

        def disp(t: float) -> np.ndarray:
            return np.array([0.0, amp * math.sin(w * max(t, 0.0)), 0.0])

        ta, tb, da, db = [], [], [], []
        while (t := time.monotonic() - t0) < 2.5:
            v = np.array([0.0, amp * w * math.cos(w * t), 0.0])
            dl = time.monotonic() + 0.5
            await asyncio.gather(a.send(Setpoint(position=pa + disp(t), velocity=v, deadline=dl)),
                                 b.send(Setpoint(position=pb + disp(t), velocity=v, deadline=dl)))
            s1, s2 = await asyncio.gather(a.state(), b.state())
            ta.append(s1.t - t0)
            tb.append(s2.t - t0)
            da.append(s1.position - pa)
            db.append(s2.position - pb)
            await asyncio.sleep(0.01)
        n = len(ta) // 5
        lag_a, rms_a = lag_fit(np.array(ta[n:]), np.array(da[n:]), disp)
        lag_b, rms_b = lag_fit(np.array(tb[n:]), np.array(db[n:]), disp)
        assert np.max(np.abs(np.array(da)[:, 1])) > 0.03 < np.max(np.abs(np.array(db)[:, 1]))
        assert rms_a < 0.01 and rms_b < 0.01, (rms_a, rms_b, a.events, b.events,
                                                 emu1.get("events"), emu2.get("events"))
        assert abs(lag_a - lag_b) <= 0.03, (lag_a, lag_b)  # in step, not one after the other
        await asyncio.gather(a.finish(), b.finish())
        await asyncio.gather(a.close(), b.close())

    asyncio.run(run())
    assert emu1.get("command_log")[-1][2] == emu2.get("command_log")[-1][2] == "stopScript"
