"""The live server commands under the router's access control, never around it: on a router
with the project's ACL, a live server running as the operator identity aborts the planner, one
running as another identity (the logger's) cannot, though it may still ask the status."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import zenoh

from analysis.live_client import LiveClient, LiveError

pytestmark = pytest.mark.xdist_group("zenoh-acl")

USERS = {"planner": "pw-planner", "operator": "pw-operator", "logger": "pw-logger"}


def _deployment(tmp: Path, port: int, op_port: int, other_port: int) -> Path:
    (tmp / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    p = tmp / "acl.toml"
    p.write_text(f"""
[deployment]
setting = "dual-quad-cable"
object = "large-steel"

[bus]
router = "tcp/127.0.0.1:{port}"
users_file = "users.txt"
acl_users = {{ planner = ["planner"], operator = ["operator"], logger = ["logger"] }}

[services.router]
kind = "router"

[services.viz-operator]
kind = "viz"
params = {{ port = {op_port}, command_timeout_s = 1.0 }}

[services.viz-other]
kind = "viz"
params = {{ port = {other_port}, command_timeout_s = 1.0 }}
""")
    return p


def test_only_the_operator_identity_commands_through_the_live_server(
        tmp_path: Path, free_port, zenoh_client, running_services):
    port, op_port, other_port = free_port(), free_port(), free_port()
    cfg = _deployment(tmp_path, port, op_port, other_port)
    ids = {"viz-operator": ("operator", USERS["operator"]),
           "viz-other": ("logger", USERS["logger"])}
    with running_services(cfg, ["router", "viz-operator", "viz-other"], tmp_path, ids):
        planner = zenoh_client(port, "planner", USERS["planner"])
        heard: list[str] = []

        def serve(q: zenoh.Query) -> None:
            cmd = str(q.key_expr).rsplit("/", 1)[-1]
            heard.append(cmd)
            q.reply(q.key_expr, b'{"ok": true, "phase": "%s"}' % (
                b"ABORT" if cmd == "abort" else b"WALK"))

        qbl = planner.declare_queryable("rw/1/ctl/planner/*", serve)
        time.sleep(0.3)
        try:
            with LiveClient(f"ws://127.0.0.1:{other_port}", timeout=60.0) as other:
                with pytest.raises(LiveError, match="only the operator identity may command"):
                    other.call("abort", {})
                assert other.call("status")["ok"] is True
            assert heard == ["status"], "a non-operator's abort reached the planner"
            with LiveClient(f"ws://127.0.0.1:{op_port}", timeout=60.0) as op:
                assert op.call("abort", {})["phase"] == "ABORT"
            assert heard == ["status", "abort"]
        finally:
            qbl.undeclare()
            planner.close()
