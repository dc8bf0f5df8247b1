"""Deployment files: the shipped field deployments load and agree with their teams; a bad file
gets an error that names the field."""

from __future__ import annotations

import pytest

from services.config import ConfigError, load_deployment
from services.layout import initial_robot_positions, team
from services.sitl import SETTINGS, field_file


@pytest.mark.parametrize("setting", SETTINGS)
def test_field_deployments_load_and_match_their_team(setting):
    dep = load_deployment(field_file(setting))
    assert dep.deployment.setting == setting
    kinds = {s.kind for s in dep.services.values()}
    assert {"estimator", "planner", "robot", "logger"} <= kinds
    assert kinds & {"imu", "mocap"}, "no sensor service: the estimator would have no input"
    ids = sorted(r.id for r in team(dep).robots)
    assert ids == sorted(s.robot_id for s in dep.robots())
    start = initial_robot_positions(dep)
    assert sorted(start) == ids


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
