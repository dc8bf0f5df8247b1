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
    ('[services.v]\nkind = "viz"\nparams = { port = 70000 }\n', "services.v.params.port"),
    ('[services.v]\nkind = "viz"\nparams = { rate_hz = 0.0 }\n', "services.v.params.rate_hz"),
    ('[services.v]\nkind = "viz"\nparams = { host = " " }\n', "services.v.params.host"),
    ('[services.v]\nkind = "viz"\npriority = "realtime"\n', "out of the realtime chain"),
    ('[services.v]\nkind = "viz"\npriority = "high:5"\n', "out of the realtime chain"),
])
def test_bad_fields_are_named(tmp_path, body, field):
    p = tmp_path / "d.toml"
    p.write_text(body)
    with pytest.raises(ConfigError) as e:
        load_deployment(p)
    assert field in str(e.value)


@pytest.mark.parametrize("body, section, key, near", [
    ('[gait]\namplitud = 30.0\n', "[gait]", "amplitud", "amplitude"),
    ('[gait]\nlookahead_time = 0.3\n', "[gait]", "lookahead_time", "lookahead"),
    ('[deployment]\nsettng = "dual-arm-cable"\n', "[deployment]", "settng", "setting"),
    ('[deployment]\nteam = { angel_deg = 90.0 }\n', "[deployment.team]", "angel_deg",
     "angle_deg"),
    ('[bus]\nrouterr = "tcp/127.0.0.1:7447"\n', "[bus]", "routerr", "router"),
    ('[services.p]\nkind = "planner"\nparams = { stale_ss = 1.0 }\n',
     "[services.p.params]", "stale_ss", "stale_s"),
    ('[services.p]\nkind = "planner"\nparams = { flight = { slack = 0.1 } }\n',
     "[services.p.params.flight]", "slack", "slack_m"),
    ('[services.e]\nkind = "estimator"\nbackend = "filter"\nparams = { config = '
     '{ gyro_nois = 0.1 } }\n', "[services.e.params.config]", "gyro_nois", "gyro_noise"),
    ('[services.s]\nkind = "sim"\nparams = { mocap = { rat = 100.0 } }\n',
     "[services.s.params.mocap]", "rat", "rate"),
    ('[services.l]\nkind = "logger"\nparms = { out = "x.mcap" }\n', "[services.l]", "parms",
     "params"),
    ('[services.r]\nkind = "robot"\nrobot_type = "ur"\nrobot_id = "arm0"\n'
     'params = { backend = { lookahead_time = 0.1 } }\n', "[services.r.params.backend]",
     "lookahead_time", "lookahead_s"),
    ('[services.r]\nkind = "robot"\nrobot_type = "px4"\nrobot_id = "quad0"\n'
     'params = { backend = { conection = "udpin://0.0.0.0:14540" } }\n',
     "[services.r.params.backend]", "conection", "connection"),
    ('[services.s]\nkind = "sim"\nparams = { emulators = { px4 = { mas = 0.25 } } }\n',
     "[services.s.params.emulators.px4]", "mas", "mass"),
])
def test_an_unknown_key_names_file_section_key_and_the_close_match(tmp_path, body, section,
                                                                     key, near):
    p = tmp_path / "d.toml"
    p.write_text(body + ('[services.r]\nkind = "router"\n' if "[services." not in body else ""))
    with pytest.raises(ConfigError) as e:
        load_deployment(p)
    assert str(e.value) == f"{p}: {section} has no key '{key}' (did you mean '{near}'?)"


def test_a_key_without_a_close_match_lists_the_section_keys(tmp_path):
    p = tmp_path / "d.toml"
    p.write_text('[bus]\nqqq = 1\n[services.r]\nkind = "router"\n')
    with pytest.raises(ConfigError, match=r"\[bus\] has no key 'qqq'; its keys: router, mode"):
        load_deployment(p)


@pytest.mark.parametrize("gait, msg", [
    ('amplitude = "big"', "gait.amplitude: expected `float`, got `str`"),
    ("amplitude = 90.0", "gait.amplitude must be in (0, 75) deg, got 90.0"),
    ('tilt_mode = "sideways"', "gait.tilt_mode must be 'model' or 'y_g'"),
    ("poles = [0.5, 0.5]", "gait.poles: expected `array` of length 3"),
])
def test_gait_values_are_checked_at_load(tmp_path, gait, msg):
    """[gait] as planner.gait.GaitConfig takes it: types and the gait's own limits, at load
    (so `service --check` and every service's start say it, not the planner's first step)."""
    p = tmp_path / "d.toml"
    p.write_text(f'[gait]\n{gait}\n[services.r]\nkind = "router"\n')
    with pytest.raises(ConfigError) as e:
        load_deployment(p)
    assert str(e.value).startswith(f"{p}: {msg}")


def test_the_team_schema_is_the_planners():
    import msgspec

    from planner.allocation import TEAM_OPTIONS
    from services.config import TeamSection

    assert tuple(f.name for f in msgspec.structs.fields(TeamSection)) == TEAM_OPTIONS
