"""The router's access control really denies: a real zenoh router with the project's ACL and
user/password authentication on loopback."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import pytest
import zenoh

from services.acl import FIELD_USERS, access_control, write_field_configs

pytestmark = pytest.mark.xdist_group("zenoh-acl")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cfg(port: int, user: str | None = None, pw: str | None = None, *, router_dict=None,
         acl=None) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("scouting/multicast/enabled", "false")
    if router_dict is not None:
        c.insert_json5("mode", '"router"')
        c.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        c.insert_json5("access_control", json.dumps(acl))
        c.insert_json5("transport/auth/usrpwd", json.dumps({"dictionary_file": str(router_dict)}))
    else:
        c.insert_json5("mode", '"client"')
        c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        if user is not None:
            c.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": pw}))
    return c


@pytest.fixture
def bus(tmp_path: Path):
    users = {"planner": "pw-planner", "quad1": "pw-quad1", "mocap": "pw-mocap",
             "operator": "pw-operator"}
    d = tmp_path / "users.txt"
    d.write_text("".join(f"{u}:{p}\n" for u, p in users.items()))
    acl = access_control({"planner": ["planner"], "robot": ["quad1"], "sensor": ["mocap"],
                          "operator": ["operator"]}, cert_common_names=False)
    port = _free_port()
    router = zenoh.open(_cfg(port, router_dict=d, acl=acl))
    sessions = {u: zenoh.open(_cfg(port, u, p)) for u, p in users.items()}
    yield port, sessions
    for s in sessions.values():
        s.close()
    router.close()


def _wait(cond, timeout=3.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not cond():
        time.sleep(0.02)


@pytest.mark.parametrize("listener,pattern,key,senders,allowed", [
    # only the planner's setpoints reach a robot
    ("quad1", "rw/1/robot/*/setpoint", "rw/1/robot/quad1/setpoint",
     ("operator", "mocap", "planner"), "planner"),
    # only robots publish robot state
    ("operator", "rw/1/robot/*/state", "rw/1/robot/quad1/state",
     ("planner", "mocap", "quad1"), "quad1"),
    # health is open to every authenticated service
    ("planner", "rw/1/health/*", "rw/1/health/mocap", ("mocap",), "mocap"),
], ids=["setpoint", "robot-state", "health"])
def test_who_may_publish(bus, listener: str, pattern: str, key: str, senders: tuple[str, ...],
                         allowed: str):
    _, s = bus
    got: list[bytes] = []
    sub = s[listener].declare_subscriber(pattern,
                                         lambda smp: got.append(smp.payload.to_bytes()))
    time.sleep(0.3)
    for who in senders:
        s[who].put(key, who.encode())
    _wait(lambda: allowed.encode() in got)
    time.sleep(0.3)
    assert got == [allowed.encode()]
    sub.undeclare()


def _ask(session: zenoh.Session, key: str) -> bytes | None:
    for rep in session.get(key, payload=b"{}", timeout=1.0):
        if rep.ok is not None:
            return rep.ok.payload.to_bytes()
    return None


def test_only_the_operator_commands_anyone_asks_status(bus):
    """The planner's commands are queries: the router lets them in from the operator alone
    (a robot or the mocap bridge cannot abort a walk), and `status` from anyone."""
    _, s = bus
    heard: list[str] = []

    def serve(q: zenoh.Query) -> None:
        cmd = str(q.key_expr).rsplit("/", 1)[-1]
        heard.append(cmd)
        q.reply(q.key_expr, cmd.encode())

    qbl = s["planner"].declare_queryable("rw/1/ctl/planner/*", serve)
    time.sleep(0.3)
    assert _ask(s["operator"], "rw/1/ctl/planner/abort") == b"abort"
    for who in ("quad1", "mocap"):
        assert _ask(s[who], "rw/1/ctl/planner/abort") is None, f"{who}'s abort got through"
        assert _ask(s[who], "rw/1/ctl/planner/status") == b"status"
    assert heard == ["abort", "status", "status"]
    qbl.undeclare()


def test_unauthenticated_and_wrong_password_are_refused(bus):
    port, _ = bus
    with pytest.raises(zenoh.ZError):
        zenoh.open(_cfg(port))
    with pytest.raises(zenoh.ZError):
        zenoh.open(_cfg(port, "planner", "wrong"))


def test_field_router_configs_are_current(tmp_path: Path):
    repo = Path(__file__).resolve().parents[2] / "docker" / "zenoh"
    for p in write_field_configs(tmp_path):
        assert p.read_text() == (repo / p.name).read_text(), f"regenerate {p.name}"
    acl = json.loads((repo / "zenohd.json5").read_text().split("\n", 1)[1])["access_control"]
    assert acl["default_permission"] == "deny"
    setpoint_rules = [r["id"] for r in acl["rules"] if "rw/1/robot/*/setpoint" in r["key_exprs"]]
    allowed = {p["id"] for p in acl["policies"] if set(setpoint_rules) & set(p["rules"])}
    assert allowed == {"planner"}
    assert set(FIELD_USERS["robot"]) <= {n for s in acl["subjects"] for n in s.get("usernames", [])}


def test_mutual_tls_identities_from_make_certs(tmp_path: Path):
    import shutil
    import subprocess

    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed: cannot make the TLS certificates")
    script = Path(__file__).resolve().parents[2] / "docker" / "zenoh" / "make-certs.sh"
    d = tmp_path / "certs"
    subprocess.run([str(script), str(d), "localhost", "planner", "quad1", "operator"], check=True,
                   capture_output=True)
    acl = access_control({"planner": ["planner"], "robot": ["quad1"], "operator": ["operator"]})
    port = _free_port()
    r = zenoh.Config()
    r.insert_json5("mode", '"router"')
    r.insert_json5("scouting/multicast/enabled", "false")
    r.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    r.insert_json5("access_control", json.dumps(acl))
    r.insert_json5("transport/link/tls", json.dumps({
        "root_ca_certificate": f"{d}/ca.pem", "listen_private_key": f"{d}/router-key.pem",
        "listen_certificate": f"{d}/router.pem", "enable_mtls": True}))
    router = zenoh.open(r)

    def client(name: str) -> zenoh.Session:
        c = zenoh.Config()
        c.insert_json5("mode", '"client"')
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("connect/endpoints", json.dumps([f"tls/localhost:{port}"]))
        c.insert_json5("transport/link/tls", json.dumps({
            "root_ca_certificate": f"{d}/ca.pem", "connect_private_key": f"{d}/{name}-key.pem",
            "connect_certificate": f"{d}/{name}.pem", "enable_mtls": True}))
        return zenoh.open(c)

    quad, planner, operator = client("quad1"), client("planner"), client("operator")
    got: list[bytes] = []
    sub = quad.declare_subscriber("rw/1/robot/*/setpoint",
                                  lambda s: got.append(s.payload.to_bytes()))
    time.sleep(0.4)
    operator.put("rw/1/robot/quad1/setpoint", b"operator")
    planner.put("rw/1/robot/quad1/setpoint", b"planner")
    _wait(lambda: b"planner" in got)
    time.sleep(0.3)
    assert got == [b"planner"]
    sub.undeclare()
    for s in (quad, planner, operator, router):
        s.close()
