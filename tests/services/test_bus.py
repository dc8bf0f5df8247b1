"""The bus over a real zenoh router: typed round trips with validation, malformed messages
dropped and counted, queryables, liveliness, and the key/schema table."""

from __future__ import annotations

import json
import math
import time

import msgspec
import pytest

from services import messages as m
from services.bus import call, query_args, reply_json


def _setpoint(**kw) -> m.SetpointMsg:
    base = dict(t_meas=time.monotonic(), robot_id="arm1", position=[0.1, 0.2, 1.3],
                velocity=[0.0, 0.5, 0.0], acceleration=[0.0, 0.0, 0.0],
                deadline=time.monotonic() + 0.05, t_pub=time.monotonic(), seq=7, phase="WALK")
    base.update(kw)
    return m.SetpointMsg(**base)


def test_round_trip_through_router_keeps_every_field(client, wait_for):
    a, b = client("a"), client("b")
    got: list = []
    b.subscribe("rw/1/robot/*/setpoint", lambda k, msg: got.append((k, msg)))
    time.sleep(0.3)
    sp = _setpoint()
    a.put(m.Keys.setpoint("arm1"), sp)
    assert wait_for(lambda: got)
    key, msg = got[0]
    assert key == "rw/1/robot/arm1/setpoint"
    assert isinstance(msg, m.SetpointMsg) and msg == sp
    assert a.counters["msgs_out"] == 1 and b.counters["msgs_in"] == 1
    assert b.counters["decode_errors"] == 0


@pytest.mark.parametrize("payload", [
    b"not json at all",
    b'{"t_meas": 1.0}',  # missing fields
    json.dumps({"t_meas": 1.0, "robot_id": "arm1", "position": [1, 2], "velocity": [0, 0, 0],
                "acceleration": [0, 0, 0], "deadline": 2.0, "t_pub": 1.0}).encode(),  # 2-vector
    json.dumps({"t_meas": 1.0, "robot_id": "arm1", "position": [None, 2, 3],
                "velocity": [0, 0, 0], "acceleration": [0, 0, 0], "deadline": 2.0,
                "t_pub": 1.0}).encode(),  # NaN arrives as null
    json.dumps({"t_meas": 1.0, "robot_id": "arm1", "position": [1, 2, 3], "velocity": [0, 0, 0],
                "acceleration": [0, 0, 0], "deadline": 2.0, "t_pub": 1.0,
                "extra": 1}).encode(),  # unknown field
])
def test_malformed_message_is_dropped_counted_and_the_subscriber_keeps_working(
        client, wait_for, payload):
    a, b = client("a"), client("b")
    got: list = []
    b.subscribe("rw/1/robot/*/setpoint", lambda k, msg: got.append(msg))
    time.sleep(0.3)
    a.put_raw("rw/1/robot/arm1/setpoint", payload)
    assert wait_for(lambda: b.counters["decode_errors"] == 1)
    assert got == []
    assert b.decode_errors_by_key == {"rw/1/robot/arm1/setpoint": 1}
    a.put(m.Keys.setpoint("arm1"), _setpoint())  # the next good one still arrives
    assert wait_for(lambda: len(got) == 1)


def test_encode_refuses_nan_so_it_never_reaches_the_wire():
    with pytest.raises(ValueError, match="position"):
        m.encode(_setpoint(position=[math.nan, 0.0, 1.0]))


def test_queryable_answers_with_json_and_liveliness_lists_services(client, wait_for):
    server, user = client("planner"), client("ctl")

    def on_query(q):
        reply_json(q, {"ok": True, "cmd": str(q.key_expr).rsplit("/", 1)[-1],
                       "args": query_args(q)})

    server.queryable("rw/1/ctl/planner/*", on_query)
    server.liveliness_token("planner")
    time.sleep(0.3)
    ans = call(user.session, "rw/1/ctl/planner/heading", {"deg": 30.0})
    assert ans == {"ok": True, "cmd": "heading", "args": {"deg": 30.0}}
    assert "planner" in user.alive()
    with pytest.raises(TimeoutError):
        call(user.session, "rw/1/ctl/nobody/start", timeout=0.5)


def test_every_key_has_one_type_and_a_json_schema():
    seen = set()
    for pattern, t in m.KEY_TYPES:
        key = pattern.replace("*", "x1")
        assert m.type_for_key(key) is t
        schema = json.loads(m.json_schema(t))
        assert schema["title"] == m.schema_name(t)
        seen.add(t)
    assert len(seen) == len(m.KEY_TYPES)  # one schema per type, declared once
    assert m.type_for_key("rw/1/robot/arm1/setpoint/extra") is None
    h = m.HealthMsg(t_meas=1.0, service="robot-arm1", kind="robot", state="ready", pid=1,
                    uptime_s=2.0, counters={"holds": 1})
    assert m.decode(m.HealthMsg, m.encode(h)) == h
    with pytest.raises(m.DecodeError):
        m.decode(m.HealthMsg, msgspec.json.encode({"t_meas": 1.0, "service": "bad id!",
                                                   "kind": "x", "state": "y", "pid": 1,
                                                   "uptime_s": 0.0}))
