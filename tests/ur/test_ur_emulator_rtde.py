"""The real ur_rtde 1.6.5 client against the UR controller emulator (127.0.0.1, standard ports)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np
import pytest

from firmware_bridge import ur_kinematics as K
from firmware_bridge.robots.ur import Dashboard
from sim.ur_emulator.arm import trapezoid_duration

rtde_receive = pytest.importorskip("rtde_receive")
rtde_control = pytest.importorskip("rtde_control")

HOST = "127.0.0.1"
UR10 = K.get_model("ur10")


def wait_until(pred: Callable[[], bool], timeout: float, dt: float = 0.01) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(dt)
    return pred()


def test_receive_reads_the_emulator_state(emulator) -> None:
    r = rtde_receive.RTDEReceiveInterface(HOST)
    snap = emulator.snapshot()
    q = np.array(r.getActualQ())
    np.testing.assert_allclose(q, snap.q, atol=1e-12)
    np.testing.assert_allclose(r.getActualTCPPose(), K.fk_pose(UR10, q), atol=1e-9)
    assert r.getSafetyMode() == 1 and r.getRobotMode() == 7
    assert not r.isProtectiveStopped() and not r.isEmergencyStopped()
    # controller time runs with the wall clock, in 2 ms steps (500 Hz)
    t0, w0 = r.getTimestamp(), time.monotonic()
    stamps = []
    while time.monotonic() - w0 < 1.0:
        stamps.append(r.getTimestamp())
        time.sleep(0.0005)
    rate = (r.getTimestamp() - t0) / (time.monotonic() - w0)
    assert 0.9 < rate < 1.1
    steps = np.diff(np.unique(stamps))
    assert np.median(steps) == pytest.approx(0.002, abs=1e-9)
    # the world's force on the TCP is what RTDE reports
    emulator.call("set_tcp_wrench", np.array([1.0, -2.0, 30.0, 0.1, 0.2, 0.3]))
    assert wait_until(lambda: abs(r.getActualTCPForce()[2] - 30.0) < 1e-9, 1.0)
    np.testing.assert_allclose(r.getActualTCPForce(), [1.0, -2.0, 30.0, 0.1, 0.2, 0.3])
    r.disconnect()


def test_control_uploads_the_script_and_completes_the_mailbox_handshake(emulator) -> None:
    r = rtde_receive.RTDEReceiveInterface(HOST)
    c = rtde_control.RTDEControlInterface(HOST)
    scripts = emulator.get("scripts")
    assert len(scripts) == 1 and len(scripts[0]) > 30_000 and "rtde_cmd()" in scripts[0]
    assert c.isProgramRunning() and emulator.get("program_running")
    assert emulator.get("out_int")[0] == 1  # the script's signal_ready()
    assert Dashboard(HOST).command("programState", "running") == [
        "PLAYING rtde_control", "Program running: true"]
    assert c.setTcp([0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    expected = K.fk_pose(UR10, np.array(r.getActualQ()), np.array([0.0, 0.0, 0.2, 0, 0, 0]))
    # the receive connection may be a tick behind the control connection's 'done'
    assert wait_until(lambda: np.allclose(r.getActualTCPPose(), expected, atol=1e-9), 0.5)
    c.stopScript()
    assert wait_until(lambda: not emulator.get("program_running"), 1.0)
    assert Dashboard(HOST).command("running") == ["Program running: false"]
    names = [n for _, _, n in emulator.get("command_log")]
    assert names == ["setTcp", "stopScript"]
    c.disconnect()
    r.disconnect()


def _sample(r, fn: str, stop: threading.Event, out: list) -> None:
    while not stop.is_set():
        out.append((time.monotonic(), np.array(getattr(r, fn)())))
        time.sleep(0.004)


def test_movej_moves_and_says_done_only_when_the_motion_is(emulator) -> None:
    r = rtde_receive.RTDEReceiveInterface(HOST)
    c = rtde_control.RTDEControlInterface(HOST)
    q0 = np.array(r.getActualQ())
    target = q0 + np.array([0.5, -0.2, 0.3, 0.0, 0.0, 0.4])
    stop, samples = threading.Event(), []
    th = threading.Thread(target=_sample, args=(r, "getActualQ", stop, samples))
    th.start()
    t0 = time.monotonic()
    assert c.moveJ(list(target), 1.0, 1.4), emulator.get("events")
    elapsed = time.monotonic() - t0
    stop.set()
    th.join()
    expected = trapezoid_duration(0.5, 1.0, 1.4)  # the leading joint: 0.5 rad
    assert expected - 0.02 < elapsed < expected + 0.4
    assert wait_until(lambda: np.allclose(r.getActualQ(), target, atol=1e-9), 0.5)
    # it really moved in between, monotonically along the straight joint-space line
    progress = [float((q - q0)[0] / 0.5) for t, q in samples if t < t0 + elapsed - 0.05]
    assert min(progress) < 0.05 and 0.3 < np.median(progress) < 0.9
    assert np.all(np.diff(progress) > -1e-9)
    assert emulator.get("unknown_commands") == {}
    c.stopScript()
    c.disconnect()


def test_movel_is_a_straight_line_and_done_at_the_end(emulator) -> None:
    r = rtde_receive.RTDEReceiveInterface(HOST)
    c = rtde_control.RTDEControlInterface(HOST)
    p0 = np.array(r.getActualTCPPose())
    p1 = p0.copy()
    p1[:3] += [0.10, -0.05, -0.15]
    stop, samples = threading.Event(), []
    th = threading.Thread(target=_sample, args=(r, "getActualTCPPose", stop, samples))
    th.start()
    t0 = time.monotonic()
    assert c.moveL(list(p1), 0.2, 1.0)
    elapsed = time.monotonic() - t0
    stop.set()
    th.join()
    length = float(np.linalg.norm(p1[:3] - p0[:3]))
    assert elapsed > trapezoid_duration(length, 0.2, 1.0) - 0.02
    assert wait_until(lambda: np.allclose(r.getActualTCPPose()[:3], p1[:3], atol=1e-6), 0.5)
    u = (p1[:3] - p0[:3]) / length
    dev = [np.linalg.norm((p[:3] - p0[:3]) - np.dot(p[:3] - p0[:3], u) * u) for _, p in samples]
    assert max(dev) < 1e-4
    c.stopScript()
    c.disconnect()


def test_servoj_and_servol_follow_a_500hz_stream(emulator) -> None:
    r = rtde_receive.RTDEReceiveInterface(HOST)
    c = rtde_control.RTDEControlInterface(HOST)
    q0 = np.array(r.getActualQ())
    lags = []
    for k in range(500):  # joint 0 ramps 0.2 rad in 1 s
        t = c.initPeriod()
        q = q0.copy()
        q[0] += 0.2 * k / 499
        assert c.servoJ(list(q), 0.5, 0.5, 0.002, 0.05, 500), emulator.get("events")
        if k > 100:
            lags.append(q[0] - r.getActualQ()[0])
        c.waitPeriod(t)
    # velocity feed-forward: little lag on a ramp (median 25 ms of motion; the worst case
    # includes this loaded machine's scheduling)
    assert np.median(np.abs(lags)) < 0.005 and max(np.abs(lags)) < 0.03
    assert wait_until(lambda: abs(r.getActualQ()[0] - (q0[0] + 0.2)) < 1e-3, 1.5)
    assert c.servoStop()
    p0 = np.array(r.getActualTCPPose())
    for k in range(400):  # TCP 4 cm along +y
        t = c.initPeriod()
        p = p0.copy()
        p[1] += 0.04 * k / 399
        assert c.servoL(list(p), 0.5, 0.5, 0.002, 0.05, 500), emulator.get("events")
        c.waitPeriod(t)
    assert wait_until(lambda: np.linalg.norm(r.getActualTCPPose()[:3] - p[:3]) < 1e-3, 1.5)
    assert c.servoStop()
    names = [n for _, _, n in emulator.get("command_log")]
    assert names == ["servoJ", "servoStop", "servoL", "servoStop"]
    c.stopScript()
    c.disconnect()


def test_speedl_and_speedj_reach_the_commanded_speed_and_stop(emulator) -> None:
    r = rtde_receive.RTDEReceiveInterface(HOST)
    c = rtde_control.RTDEControlInterface(HOST)
    assert c.speedL([0.0, 0.0, 0.05, 0.0, 0.0, 0.0], 0.5, 0.0)
    assert wait_until(lambda: abs(r.getActualTCPSpeed()[2] - 0.05) < 1e-4, 2.0), (
        r.getActualTCPSpeed(), emulator.get("events"), emulator.get("command_log"))
    np.testing.assert_allclose(r.getActualTCPSpeed()[:3], [0.0, 0.0, 0.05], atol=1e-3)
    z0, t0 = r.getActualTCPPose()[2], r.getTimestamp()
    time.sleep(0.3)
    assert (r.getActualTCPPose()[2] - z0) / (r.getTimestamp() - t0) == pytest.approx(0.05, rel=0.05)
    assert c.speedStop()  # done when the arm stands (the receive connection may lag a tick)
    assert wait_until(lambda: np.linalg.norm(r.getActualTCPSpeed()) < 1e-9, 0.5)
    assert c.speedJ([0.3, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0, 0.0)
    assert wait_until(lambda: abs(r.getActualQd()[0] - 0.3) < 1e-6, 2.0)
    assert r.getActualQd()[0] == pytest.approx(0.3, abs=1e-6)
    assert c.speedStop()
    assert wait_until(lambda: abs(r.getActualQd()[0]) < 1e-9, 0.5)
    names = [n for _, _, n in emulator.get("command_log")]
    assert names == ["speedL", "speedStop", "speedJ", "speedStop"]
    c.stopScript()
    c.disconnect()


def test_joint_limit_breach_is_a_protective_stop_recovered_through_the_dashboard(
    emulator,
) -> None:
    r = rtde_receive.RTDEReceiveInterface(HOST)
    c = rtde_control.RTDEControlInterface(HOST)
    q = np.array(r.getActualQ())
    bad = q.copy()
    bad[2] = 3.4  # elbow beyond +180 deg
    assert not c.moveJ(list(bad), 1.0, 1.4)
    assert wait_until(r.isProtectiveStopped, 0.5) and r.getSafetyMode() == 3
    np.testing.assert_allclose(r.getActualQ(), q, atol=1e-9)  # it never went there
    assert not c.isProgramRunning()
    dash = Dashboard(HOST)
    assert dash.command("safetystatus") == ["Safetystatus: PROTECTIVE_STOP"]
    assert dash.command("unlock protective stop")[0].startswith("Cannot unlock")
    time.sleep(0.6)
    assert dash.command("close safety popup", "unlock protective stop") == [
        "closing safety popup", "Protective stop releasing"]
    assert wait_until(lambda: not r.isProtectiveStopped(), 1.0)
    assert c.reuploadScript()
    assert wait_until(c.isProgramRunning, 2.0)
    good = q.copy()
    good[0] += 0.1
    assert c.moveJ(list(good), 1.0, 1.4)
    assert wait_until(lambda: np.allclose(r.getActualQ(), good, atol=1e-9), 0.5)
    # a servo jump: the drives saturate, the joint speed limit breaks: protective stop again
    jump = good.copy()
    jump[5] += 1.0
    c.servoJ(list(jump), 0.5, 0.5, 0.002, 0.05, 500)
    assert wait_until(r.isProtectiveStopped, 1.0)
    events = " ".join(m for _, m in emulator.get("events"))
    assert "joint position limit" in events and "joint speed limit" in events
    assert emulator.get("protective_stops") == 2
    c.disconnect()


def test_an_unknown_command_id_is_logged_and_acknowledged(emulator) -> None:
    c = rtde_control.RTDEControlInterface(HOST)
    assert c.endFreedriveMode()
    unknown = emulator.get("unknown_commands")
    assert list(unknown.values()) == [1]
    assert any("unknown ur_rtde command id" in m for _, m in emulator.get("events"))
    assert math.isfinite(c.getStepTime())
    c.stopScript()
    c.disconnect()
