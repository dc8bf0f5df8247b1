"""The streamed joint target leaves the arm room to catch up after a stall (no sockets: the
backend's own stream shaping drives the emulator's arm model tick by tick).

A stalled stream (a late setpoint on a loaded machine) leaves the arm behind its target; the
backend then ramps the joint target at most at `servo_speed_frac` of each joint's speed limit,
and the arm, closing the gap, runs faster than its target. With 0.9 that tripped the shoulder's
speed limit (the protective stop in WALK); the default leaves a margin."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_bridge import ur_kinematics as K
from firmware_bridge.robots.ur import URRobot
from sim.ur_emulator.arm import ArmSim
from sim.ur_emulator.controller import HOME_Q

DT = 0.002  # the controller and stream period


def rock_with_a_stall(frac: float | None, stall_s: float, need: float = 0.6) -> tuple[float,
                                                                                     str | None]:
    """Rock the shoulder at `need` of its speed limit (the walk's largest, measured 0.6),
    freeze the target for stall_s at t = 2 s, resume; (peak |qd|/limit, protective-stop reason
    or None)."""
    cfg = {} if frac is None else {"servo_speed_frac": frac}
    robot = URRobot("arm0", cfg)
    model = K.get_model("ur10")
    arm = ArmSim(model, HOME_Q.copy())
    vmax = np.asarray(model.qd_max)
    w = 2.0 * math.pi / 1.2  # a rocking period of 1.2 s
    amp = need * vmax[1] / w
    robot._q_cmd, robot._qd_cmd = arm.q.copy(), np.zeros(6)
    peak, frozen = 0.0, HOME_Q.copy()
    for k in range(int(4.0 / DT)):
        t = k * DT
        des = HOME_Q.copy()
        des[1] += amp * (1.0 - math.cos(w * t))  # from rest
        ref = np.zeros(6)
        ref[1] = amp * w * math.sin(w * t)
        if 2.0 <= t < 2.0 + stall_s:
            des, ref = frozen, np.zeros(6)  # the target stops where the stream stalled
        else:
            frozen = des
        q = robot._smooth(des, DT, ref)
        robot._qd_cmd = (q - robot._q_cmd) / DT
        robot._q_cmd = q
        arm.servoj(t, q, DT, robot.lookahead_s, robot.gain, clock=t)
        why = arm.step(t, DT)
        peak = max(peak, float(np.max(np.abs(arm.qd) / vmax)))
        if why:
            return peak, why
    return peak, None


@pytest.mark.parametrize("stall_s", [0.05, 0.2])
def test_catching_up_after_a_stall_stays_below_the_joint_speed_limit(stall_s: float) -> None:
    peak, why = rock_with_a_stall(None, stall_s)
    assert why is None
    assert peak < 0.95, peak  # >= 5 % of the limit to spare


def test_the_former_speed_fraction_tripped_the_shoulder_after_a_stall() -> None:
    peak, why = rock_with_a_stall(0.9, 0.1)
    assert why is not None and why.startswith("joint speed limit: joint 1"), why
    assert peak > 1.0


def test_without_a_stall_the_shaping_does_not_limit_the_rocking() -> None:
    """At the walk's need the default fraction leaves the target untouched: no lag added."""
    peak, why = rock_with_a_stall(None, 0.0)
    assert why is None and 0.55 < peak < 0.7


def test_a_joint_left_behind_is_brought_back_without_overshoot() -> None:
    """The elbow 14 deg behind a still target (as after a stall near the workspace edge): the
    command closes the gap along a braking curve and stops there (the former bang-bang rule
    overshot by ~9 deg and kept the elbow swinging until its speed limit stopped the arm)."""
    robot = URRobot("arm0", {})
    model = K.get_model("ur10")
    arm = ArmSim(model, HOME_Q.copy())
    target = HOME_Q.copy()
    target[2] += math.radians(14.0)
    robot._q_cmd, robot._qd_cmd = arm.q.copy(), np.zeros(6)
    cmd = []
    for k in range(int(2.0 / DT)):
        q = robot._smooth(target, DT)
        robot._qd_cmd = (q - robot._q_cmd) / DT
        robot._q_cmd = q
        cmd.append(q[2])
        arm.servoj(k * DT, q, DT, robot.lookahead_s, robot.gain, clock=k * DT)
        assert arm.step(k * DT, DT) is None
    cmd_a = np.array(cmd)
    assert np.max(cmd_a) - target[2] < math.radians(0.2)  # no overshoot of the command
    assert abs(cmd_a[-1] - target[2]) < 1e-6 and abs(arm.q[2] - target[2]) < 1e-3
    assert np.max(np.abs(np.diff(cmd_a))) / DT <= 0.7 * model.qd_max[2] + 1e-9
