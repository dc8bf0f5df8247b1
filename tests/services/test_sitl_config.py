"""services/sitl.py: a SITL run is the field deployment with its hardware endpoints swapped
for the world's emulators on loopback, and nothing else."""

from __future__ import annotations

import tomllib

import pytest

from cli.commands.sitl import sitl_config
from services.config import load_deployment
from services.sitl import (
    SETTINGS,
    FreePorts,
    field_file,
    load_toml,
    prune_empty,
    sitl_deployment,
    undo,
    world_file,
)


@pytest.mark.parametrize("setting", SETTINGS)
def test_every_setting_has_a_field_file_and_a_world(setting):
    dep = load_deployment(field_file(setting))
    assert dep.deployment.setting == setting
    assert not any(s.kind == "sim" for s in dep.services.values())
    assert "world" in load_toml(world_file(setting), "world file")


@pytest.mark.parametrize("setting", SETTINGS)
def test_sitl_differs_from_the_field_file_only_in_the_substituted_endpoints(setting, tmp_path):
    """The effective config of `rockwalk sitl --config F`: undoing its substitutions gives F
    back exactly; every substitution is an endpoint (router, robot, mocap, CAN) or the world
    and router SITL adds, and every endpoint left points at loopback."""
    field = load_toml(field_file(setting), "field file")
    text, subs, src = sitl_config(setting)
    assert src == field_file(setting)
    sitl = tomllib.loads(text)
    assert prune_empty(undo(sitl, subs)) == prune_empty(field)
    allowed = ("bus.router", "services.router", "services.sim", ".params.backend.connection",
               ".params.backend.host", ".params.system", ".params.hostname",
               ".params.interface", ".params.options")
    for s in subs:
        assert s.key.startswith(allowed[:3]) or s.key.endswith(allowed[3:]), s.key
        assert s.why
    out = tmp_path / "sitl.toml"
    out.write_text(text)
    dep = load_deployment(out)   # a valid deployment the launcher can run
    assert dep.bus_section.router.startswith("tcp/127.0.0.1:")
    for svc in dep.services.values():
        be = dict(svc.params.backend) if svc.kind == "robot" else {}
        for key in ("connection", "host"):
            if key in be:
                assert "127.0.0." in str(be[key]), (svc.name, be[key])
        if svc.kind == "mocap":
            assert svc.params.system == "sitl" and svc.params.hostname.startswith("127.0.0.1:")
        if svc.kind == "imu":
            assert svc.params.interface == "socketcand"
            assert svc.params.options["host"] == "127.0.0.1"
    # the world and its router start first; the priorities are the field's
    assert list(dep.services)[:2] == ["router", "sim"]
    for name, s in field["services"].items():
        assert sitl["services"][name].get("priority") == s.get("priority")


def test_robot_type_sim_and_the_truth_estimator_are_named_substitutions():
    text, subs, _ = sitl_config("dual-arm-cable", robot_type="sim", estimator="truth")
    sitl = tomllib.loads(text)
    keys = {s.key for s in subs}
    for arm in ("robot-arm0", "robot-arm1"):
        assert sitl["services"][arm]["robot_type"] == "sim"
        assert f"services.{arm}.robot_type" in keys
    assert sitl["services"]["estimator"]["backend"] == "truth"
    assert "services.estimator.backend" in keys


def test_ports_are_free_and_never_given_twice():
    ports = FreePorts()
    got = [ports("tcp") for _ in range(20)] + [ports("udp") for _ in range(20)]
    assert len(set(got[:20])) == 20 and len(set(got[20:])) == 20


def test_a_field_file_that_runs_a_world_is_refused():
    field = load_toml(field_file("single-arm-caging"), "field file")
    field["services"]["sim"] = {"kind": "sim"}
    with pytest.raises(ValueError, match="already has a service 'sim'"):
        sitl_deployment(field, load_toml(world_file("single-arm-caging"), "w"), FreePorts())


def _cli(*args: str):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "cli.main", "sitl", *args], capture_output=True,
                          text=True, timeout=120)


def test_live_adds_the_live_server_on_loopback_and_only_when_asked():
    """`rockwalk sitl --live` serves the run on 127.0.0.1:8765 (a viz service, out of the
    realtime class), `--live-port` on another port (0: a free one, chosen before launch so the
    substitutions say where); without either, no live server (the field files run none)."""
    for args, port in ((["--live"], 8765), (["--live-port", "9876"], 9876),
                       (["--live", "--live-port", "0"], None)):
        r = _cli("--print-config", *args)
        assert r.returncode == 0, r.stderr
        sitl = tomllib.loads(r.stdout)
        viz = sitl["services"]["viz"]
        assert viz["kind"] == "viz" and viz["params"]["host"] == "127.0.0.1"
        if port is None:
            assert 1024 <= viz["params"]["port"] <= 65535
        else:
            assert viz["params"]["port"] == port
        assert "services.viz: (added)" in r.stdout
    r = _cli("--print-config")
    assert not any(s.get("kind") == "viz" for s in tomllib.loads(r.stdout)["services"].values())


def test_a_field_files_own_live_server_moves_to_loopback_and_undoes(tmp_path):
    field = load_toml(field_file("dual-quad-cable"), "field file")
    field["services"]["viz"] = {"kind": "viz", "params": {"host": "0.0.0.0", "port": 8765}}
    world = load_toml(world_file("dual-quad-cable"), "world file")
    for live_port, port in ((None, 8765), (4321, 4321)):
        sitl, subs = sitl_deployment(field, world, FreePorts(), live_port=live_port)
        assert sitl["services"]["viz"]["params"] == {"host": "127.0.0.1", "port": port}
        assert prune_empty(undo(sitl, subs)) == prune_empty(field)
        p = tmp_path / "sitl.toml"
        import tomli_w

        p.write_text(tomli_w.dumps(sitl))
        dep = load_deployment(p)
        assert str(dep.services["viz"].priority) == "background:10"


@pytest.mark.parametrize("prio, ok", [("realtime:5", True), ("realtime:10", False),
                                      ("realtime:50", False), ("high:5", True),
                                      ("fast", False)])
def test_the_world_runs_below_the_realtime_chain(prio, ok):
    """The world file names its scheduling; at or above the chain's FIFO level it would delay
    the chain, and SITL refuses it."""
    world = load_toml(world_file("dual-quad-cable"), "w")
    world["world"]["priority"] = prio
    field = load_toml(field_file("dual-quad-cable"), "field file")
    if not ok:
        with pytest.raises(ValueError, match="world.priority"):
            sitl_deployment(field, world, FreePorts())
        return
    out, _ = sitl_deployment(field, world, FreePorts())
    assert out["services"]["sim"]["priority"] == prio
    assert "priority" not in out["services"]["sim"]["params"]
