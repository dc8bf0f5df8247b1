"""Deployment files: the shipped SITL configs load and agree with their teams; a bad file gets
an error that names the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.config import ConfigError, load_deployment, with_robot_type
from services.layout import initial_robot_positions, team

CONFIGS = Path(__file__).resolve().parents[2] / "services" / "configs"


@pytest.mark.parametrize("setting", ["single-arm-caging", "single-quad-caging",
                                     "dual-arm-cable", "dual-quad-cable"])
def test_shipped_sitl_configs_load_and_match_their_team(setting):
    dep = load_deployment(CONFIGS / f"{setting}.toml")
    assert dep.deployment.setting == setting
    kinds = {s.kind for s in dep.services.values()}
    assert kinds == {"router", "sim", "estimator", "planner", "robot", "logger"}
    ids = sorted(r.id for r in team(dep).robots)
    assert ids == sorted(s.robot_id for s in dep.robots())
    start = initial_robot_positions(dep)
    assert sorted(start) == ids
    for s in dep.robots():
        assert s.robot_type == "sim"


@pytest.mark.parametrize("body, field", [
    ('[services.r]\nkind = "robot"\nrobot_type = "sim"\n', "services.r.robot_id"),
    ('[services.r]\nkind = "robot"\nrobot_type = "nope"\nrobot_id = "a"\n',
     "services.r.robot_type"),
    ('[services.s]\nkind = "sim"\nparams = { rate_hz = "fast" }\n', "services.s.params.rate_hz"),
    ('[services.s]\nkind = "sim"\nparams = { speed = 1 }\n', "speed"),
    ('[services.e]\nkind = "estimator"\nbackend = "magic"\n', "services.e.backend"),
    ('[services.x]\nkind = "teleporter"\n', "services.x.kind"),
    ('[bus]\nrouter = "udp/1.2.3.4:1"\n[services.r]\nkind = "router"\n', "bus.router"),
])
def test_bad_fields_are_named(tmp_path, body, field):
    p = tmp_path / "d.toml"
    p.write_text(body)
    with pytest.raises(ConfigError) as e:
        load_deployment(p)
    assert field in str(e.value)


def test_robot_type_override_rewrites_every_robot():
    text = (CONFIGS / "dual-arm-cable.toml").read_text()
    out = with_robot_type(text, "ur")
    assert out.count('robot_type = "ur"') == 2 and 'robot_type = "sim"' not in out


def test_sitl_runs_each_setting_on_its_own_robots_unless_told(tmp_path):
    """`rockwalk sitl --robot-type auto` (the default): the arm settings through the UR
    emulator, the quadrotor settings through the PX4 emulator; `sim` the emulator-free robot;
    a deployment file as it is written."""
    from cli.commands.sitl import CONFIGS, deployment_for

    assert deployment_for("single-arm-caging", "auto") == (
        CONFIGS / "single-arm-caging-ur.toml", "ur")
    assert deployment_for("dual-quad-cable", "auto") == (
        CONFIGS / "dual-quad-cable-px4.toml", "px4")
    assert deployment_for("dual-arm-cable", "sim") == (CONFIGS / "dual-arm-cable.toml", "sim")
    own = tmp_path / "my-lab.toml"
    own.write_text((CONFIGS / "single-arm-caging.toml").read_text())
    assert deployment_for(str(own), "auto") == (own, None)
