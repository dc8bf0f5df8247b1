"""The emulator's world side: the tick hook (the TCP drives C) and the object's force input."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from firmware_bridge.robots.ur import BasePose, base_to_world
from sim.ur_emulator import Snapshot, URControllerEmulator


def test_tick_hook_sees_the_tcp_in_the_world_at_500hz_and_the_force_limit_stops(
    ur_ports_free: Callable[[str], None],
) -> None:
    ur_ports_free("127.0.0.1")
    emu = URControllerEmulator("127.0.0.1", base_position=(1.0, 2.0, 0.5),
                               base_rotation=(0.0, 0.0, math.pi / 2))
    seen: list[Snapshot] = []
    emu.add_tick_hook(lambda t, s: seen.append(s))
    with emu:
        time.sleep(1.0)
        t_ctrl = emu.t
        emu.set_tcp_wrench_world(np.array([0.0, 10.0, -20.0]))
        time.sleep(0.1)
        wrench = emu._values(["actual_TCP_force"])["actual_TCP_force"]
        emu.set_tcp_wrench_world(np.array([0.0, 0.0, -200.0]))  # the object pulls too hard
        time.sleep(0.1)
        stopped = emu.safety_mode
    # one call per controller tick (2 ms), in controller time
    ts = np.array([s.t for s in seen])
    assert np.allclose(np.diff(ts), 0.002) and len(ts) >= 0.9 * t_ctrl / 0.002
    base = BasePose.from_config({"base_position": [1.0, 2.0, 0.5], "base_yaw_deg": 90.0})
    s = seen[-1]
    assert s.tcp_world is not None
    np.testing.assert_allclose(s.tcp_world, base_to_world(base, s.tcp_pose[:3]), atol=1e-12)
    # world +y is the base's +x after a 90 deg yaw: the force arrives in the base frame
    np.testing.assert_allclose(wrench[:3], [10.0, 0.0, -20.0], atol=1e-12)
    assert stopped == 3 and emu.protective_stops == 1
    assert "TCP force" in emu.events[-1][1]


def test_a_servo_target_too_fast_for_a_joint_is_a_protective_stop_that_names_joint_and_pose(
) -> None:
    """The stop's reason says which joint, which limit, and where the arm and its target were
    (no sockets: the controller tick driven by hand)."""
    base = (-0.7, 0.5, 0.9)
    emu = URControllerEmulator("127.0.0.1", base_position=base)
    q0 = emu.arm.q.copy()
    # a wrist-3 target 1 rad away within one servo period: the servo saturates at the
    # acceleration limit and runs into wrist 3's 3.14 rad/s
    target = q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    for _ in range(500):
        emu.arm.servoj(emu.t, target, 0.002, 0.03, 2000.0)
        emu._tick(0.002)
        if emu.protective_stops:
            break
    assert emu.protective_stops == 1 and len(emu.fault_reports) == 1
    rep = emu.fault_reports[0]
    assert rep["reason"].startswith("joint speed limit: joint 5")
    assert rep["qd_over_limit"][5] > 1.0 and max(rep["qd_over_limit"][:5]) < 1e-6
    np.testing.assert_allclose(rep["target_q"], target, atol=1e-12)
    # the world frame of the report is the base calibration's
    tcp_base = emu.arm.tcp_pose()[:3]
    np.testing.assert_allclose(rep["tcp_world"], tcp_base + np.asarray(base), atol=1e-9)
    stops = [m for _, m in emu.events_since(0) if m.startswith("PROTECTIVE STOP")]
    assert len(stops) == 1
    assert stops[0].startswith("PROTECTIVE STOP: joint speed limit: joint 5")
    assert "servo target" in stops[0] and str(np.round(rep["tcp_world"], 3).tolist()) in stops[0]
