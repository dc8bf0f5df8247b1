"""The embedded launcher's router applies the same access control: a robot service started by
`rockwalk service` accepts setpoints from the planner's identity and never from another one."""

from __future__ import annotations

import time
from pathlib import Path

import msgspec
import pytest
import zenoh

from services.messages import Keys, RobotStateMsg, SetpointMsg, encode

pytestmark = pytest.mark.xdist_group("zenoh-acl")

USERS = {"planner": "pw-planner", "arm0": "pw-arm0", "operator": "pw-operator"}


def _deployment(tmp: Path, port: int) -> Path:
    (tmp / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    p = tmp / "acl.toml"
    p.write_text(f"""
[deployment]
setting = "single-arm-caging"
object = "large-steel"

[bus]
router = "tcp/127.0.0.1:{port}"
users_file = "users.txt"
acl_users = {{ planner = ["planner"], robot = ["arm0"], operator = ["operator"] }}

[services.router]
kind = "router"

[services.robot-arm0]
kind = "robot"
robot_type = "sim"
robot_id = "arm0"
params = {{ rate_hz = 50.0, hold_after_s = 5.0, finish_after_s = 30.0 }}
""")
    return p


def test_robot_service_accepts_setpoints_only_from_the_planner(tmp_path: Path, free_port,
                                                               zenoh_client,
                                                               running_services):
    port = free_port()
    cfg = _deployment(tmp_path, port)
    with running_services(cfg, ["router", "robot-arm0"], tmp_path,
                          {"robot-arm0": ("arm0", USERS["arm0"])}):
        operator = zenoh_client(port, "operator", USERS["operator"])
        planner = zenoh_client(port, "planner", USERS["planner"])
        states: list[RobotStateMsg] = []
        sub = operator.declare_subscriber(
            Keys.robot_state("arm0"),
            lambda s: states.append(msgspec.json.decode(s.payload.to_bytes(), type=RobotStateMsg)))
        end = time.monotonic() + 60
        while not states and time.monotonic() < end:
            time.sleep(0.1)
        assert states, "the robot service never published its state: " + (
            tmp_path / "robot-arm0.log").read_text()[-2000:]
        start = list(states[-1].position)
        target = [start[0] + 0.05, start[1], start[2]]

        def stream(session: zenoh.Session, seq0: int, n: int = 40) -> None:
            for k in range(n):
                now = time.monotonic()
                sp = SetpointMsg(t_meas=now, robot_id="arm0", position=target,
                                 velocity=[0.0] * 3, acceleration=[0.0] * 3, deadline=now + 0.5,
                                 t_pub=now, seq=seq0 + k)
                session.put(Keys.setpoint("arm0"), encode(sp))
                time.sleep(0.02)

        stream(operator, 1000)
        time.sleep(0.5)
        assert all(s.sp_seq < 1000 for s in states), "an operator's setpoint was accepted"
        assert abs(states[-1].position[0] - start[0]) < 1e-3
        stream(planner, 2000)
        time.sleep(0.5)
        assert states[-1].sp_seq >= 2000, "the planner's setpoints did not get through"
        assert abs(states[-1].position[0] - target[0]) < 0.01
        sub.undeclare()
        operator.close()
        planner.close()
