"""The embedded launcher's router applies the same access control: a robot service started by
`rockwalk service` accepts setpoints from the planner's identity and never from another one."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import pytest
import zenoh

from services.messages import Keys, RobotStateMsg, SetpointMsg, encode

pytestmark = pytest.mark.xdist_group("zenoh-acl")

USERS = {"planner": "pw-planner", "arm0": "pw-arm0", "operator": "pw-operator"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _client(port: int, user: str) -> zenoh.Session:
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    c.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": USERS[user]}))
    end = time.monotonic() + 20
    while True:
        try:
            return zenoh.open(c)
        except zenoh.ZError:
            if time.monotonic() > end:
                raise
            time.sleep(0.2)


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


def _spawn(cfg: Path, name: str, user: str | None, tmp: Path) -> subprocess.Popen:
    env = dict(os.environ, RW_RUN_DIR=str(tmp))
    if user:
        env.update(RW_ZENOH_USER=user, RW_ZENOH_PASSWORD=USERS[user])
    return subprocess.Popen([sys.executable, "-m", "cli.main", "service", name, "--config",
                             str(cfg)], env=env, stdout=subprocess.DEVNULL,
                            stderr=open(tmp / f"{name}.log", "w"))


def test_robot_service_accepts_setpoints_only_from_the_planner(tmp_path: Path):
    port = _free_port()
    cfg = _deployment(tmp_path, port)
    procs = [_spawn(cfg, "router", None, tmp_path)]
    try:
        time.sleep(1.0)
        procs.append(_spawn(cfg, "robot-arm0", "arm0", tmp_path))
        operator = _client(port, "operator")
        planner = _client(port, "planner")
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
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
