"""The live server (services/viz.py) as an operator's Foxglove sees it: a real `rockwalk
service viz` process on a real zenoh router on loopback, and a real WebSocket client speaking
Foxglove's protocol (analysis/live_client.py): the channels it advertises carry the MCAP log's
topics and schemas, a subscriber gets the latest state at the configured rate (older messages
dropped, not queued), and the operator's commands reach the planner's queryables."""

from __future__ import annotations

import contextlib
import json
import math
import threading
import time

import numpy as np
import pytest

from analysis.live_client import SUBPROTOCOL, LiveClient, LiveError
from dynamics.kinematics import body_rotation
from services.bus import query_args, reply_json
from services.launcher import free_port
from services.messages import (
    GaitStatusMsg,
    Keys,
    ObjectStateMsg,
    RobotStateMsg,
    json_schema,
    schema_name,
)
from services.viz import PATH_HZ, SCENE_TOPIC, TF_TOPIC, command_args

RATE_HZ = 10.0  # the server's frame rate; the bus below runs at 100 Hz


def _viz_toml(port: int, rate_hz: float = RATE_HZ, timeout_s: float = 2.0) -> str:
    return (f"[services.viz]\nkind = \"viz\"\nparams = {{ host = \"127.0.0.1\", port = {port}, "
            f"rate_hz = {rate_hz}, command_timeout_s = {timeout_s} }}\n")


def _state(k: int) -> ObjectStateMsg:
    """An object state of a lean that moves with k (every message differs)."""
    th = math.radians(20.0 + 0.01 * k)
    q = [0.001 * k, 0.0, 0.3, th, 0.1]
    return ObjectStateMsg(t_meas=time.monotonic(), q=q, qd=[0.0] * 5, G=[0.001 * k, 0.2, 0.0],
                          D=[0.001 * k, 0.0, 0.1], C=[0.001 * k, 0.1, 0.9], energy=float(k))


class Feeder:
    """Publishes object states, two robots' states and the gait status on the bus at 100 Hz
    (the estimator's, the robots' and the planner's keys), in a thread."""

    def __init__(self, bus) -> None:
        self.bus = bus
        self.sent = 0
        self.last: ObjectStateMsg | None = None
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        k = 0
        while not self._stop.is_set():
            m = _state(k)
            self.bus.put(Keys.OBJECT_STATE, m)
            self.last = m
            for i, rid in enumerate(("quad0", "quad1")):
                self.bus.put(Keys.robot_state(rid), RobotStateMsg(
                    t_meas=time.monotonic(), robot_id=rid, position=[i - 0.5, 0.1, 1.5],
                    velocity=[0.0] * 3))
            if k % 20 == 0:
                self.bus.put(Keys.GAIT_STATUS, GaitStatusMsg(
                    t_meas=time.monotonic(), phase="WALK", steps=k // 20,
                    data={"c_target": [0.0, 0.1, 0.95]}))
            self.sent += 1
            k += 1
            time.sleep(0.01)

    def stop(self) -> None:
        self._stop.set()
        self._t.join(2.0)


def _wait_listening(port: int, proc, timeout: float = 30.0) -> None:
    import socket

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stdout.read()
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
            return
        except OSError:
            time.sleep(0.2)
    raise AssertionError(f"the live server did not listen on {port} within {timeout:.0f} s")


@pytest.fixture
def viz(router, client, deployment, service_proc, tmp_path):
    """A live server process on the router; yields (its ws:// url, the bus client, the
    process)."""
    port = free_port()
    cfg = deployment(router, _viz_toml(port))
    proc = service_proc("viz", cfg)
    _wait_listening(port, proc)
    yield f"ws://127.0.0.1:{port}", client("test"), proc
    proc.terminate()
    proc.wait(10)


def test_advertises_the_logs_topics_with_the_logs_schemas(viz):
    url, bus, _ = viz
    feeder = Feeder(bus)
    try:
        with LiveClient(url) as c:
            assert c.subprotocol == SUBPROTOCOL
            topics = [SCENE_TOPIC, TF_TOPIC, Keys.OBJECT_STATE, Keys.robot_state("quad0"),
                      Keys.robot_state("quad1"), Keys.GAIT_STATUS]
            c.wait_for_topics(topics)
            for key, t in ((Keys.OBJECT_STATE, ObjectStateMsg),
                           (Keys.robot_state("quad1"), RobotStateMsg),
                           (Keys.GAIT_STATUS, GaitStatusMsg)):
                ch = c.channels[key]  # the MCAP channel's schema, byte for byte
                assert (ch["schemaName"], ch["schemaEncoding"], ch["encoding"]) == (
                    schema_name(t), "jsonschema", "json")
                assert ch["schema"] == json_schema(t).decode()
            assert c.channels[SCENE_TOPIC]["schemaName"] == "foxglove.SceneUpdate"
            assert c.channels[TF_TOPIC]["schemaName"] == "foxglove.FrameTransform"
            assert {"start", "stop", "abort", "heading", "waypoint"} <= set(c.services)
    finally:
        feeder.stop()


def test_a_subscriber_gets_the_latest_state_at_the_configured_rate(viz):
    """The bus carries 100 object states a second; the client gets one per frame (RATE_HZ),
    each the newest at its frame (the others are dropped, never queued), and a scene whose
    object stands where the state puts it."""
    url, bus, _ = viz
    feeder = Feeder(bus)
    try:
        with LiveClient(url) as c:
            c.subscribe([Keys.OBJECT_STATE, SCENE_TOPIC, TF_TOPIC, Keys.robot_state("quad0")])
            time.sleep(4.0)
            window = 3.0
            rate = c.rate(Keys.OBJECT_STATE, window)
            scene_rate = c.rate(SCENE_TOPIC, window)
            states = c.messages(Keys.OBJECT_STATE)
            last = feeder.last
            got_tf = c.messages(TF_TOPIC)[-1]
            scenes = c.messages(SCENE_TOPIC)
            got_scene = scenes[-1]
    finally:
        feeder.stop()
    assert 0.6 * RATE_HZ <= rate <= 1.3 * RATE_HZ, rate
    assert 0.6 * RATE_HZ <= scene_rate <= 1.3 * RATE_HZ, scene_rate
    energies = [s["energy"] for s in states]
    assert energies == sorted(energies) and len(set(energies)) == len(energies)
    assert np.median(np.diff(energies)) >= 3, "states were queued, not the latest per frame"
    assert last.energy - energies[-1] <= 100 / RATE_HZ * 3  # the newest, not a backlog
    # the scene: the object's frame sits at D with the object's orientation; C and G as sent
    k = int(energies[-1])
    near = _state(k)
    assert got_tf["parent_frame_id"] == "world" and got_tf["child_frame_id"] == "object"
    d = [got_tf["translation"][a] for a in "xyz"]
    assert np.allclose(d, near.D, atol=0.05)
    rot = body_rotation(np.asarray(near.q))
    axis = rot[:, 2]
    ents = {e["id"]: e for e in got_scene["entities"]}
    cone = ents["object"]["cylinders"][0]
    centre = np.array([cone["pose"]["position"][a] for a in "xyz"])
    assert np.dot(centre - np.asarray(d), axis) > 0, "the cone stands off its base along z_b"
    spheres = [np.array([s["pose"]["position"][a] for a in "xyz"])
               for s in ents["points"]["spheres"]]
    assert any(np.allclose(p, [0.0, 0.1, 0.95]) for p in spheres), "C's target missing"
    assert any(np.allclose(p, [-0.5, 0.1, 1.5]) for p in spheres), "robot quad0 missing"
    # the G path (most of a scene message) at PATH_HZ, the rest every frame
    with_path = [s for s in scenes if any(e["id"] == "path" for e in s["entities"])]
    assert 1 <= len(with_path) <= len(scenes) / RATE_HZ * PATH_HZ + 2, len(with_path)
    g = with_path[-1]["entities"][-1]["lines"][0]["points"][-1]
    assert g["y"] == pytest.approx(0.2) and g["x"] <= last.G[0]


def test_commands_go_to_the_planners_queryables(viz):
    url, bus, _ = viz
    seen: list[tuple[str, dict]] = []

    def planner(q) -> None:
        cmd = str(q.key_expr).rsplit("/", 1)[-1]
        args = query_args(q)
        seen.append((cmd, args))
        reply_json(q, {"ok": True, "phase": "ABORT" if cmd == "abort" else "WALK", **args})

    bus.queryable("rw/1/ctl/planner/*", planner)
    with LiveClient(url) as c:
        assert c.call("abort", {})["phase"] == "ABORT"
        assert c.call("heading", {"deg": 30})["deg"] == 30.0
        assert c.call("waypoint", {"x": 1.5, "y": -2})["x"] == 1.5
        assert c.call("start")["ok"] and c.call("stop")["ok"]
        with pytest.raises(LiveError, match="heading needs deg"):
            c.call("heading", {})
        with pytest.raises(LiveError, match="finite number"):
            c.call("waypoint", {"x": "north", "y": 0})
        with pytest.raises(LiveError, match="unknown field"):
            c.call("abort", {"now": True})
    assert seen == [("abort", {"reason": "operator abort (Foxglove)"}), ("heading", {"deg": 30.0}),
                    ("waypoint", {"x": 1.5, "y": -2.0}), ("start", {}), ("stop", {})]
    bus.undeclare_all()  # the planner gone: a call fails within the timeout and says why
    with LiveClient(url) as c:
        t0 = time.monotonic()
        with pytest.raises(LiveError, match="no answer from the planner"):
            c.call("abort", {})
        assert time.monotonic() - t0 < 2.0 + 2.0


@contextlib.contextmanager
def _stalled_client(url: str, topics: list[str]):
    """A WebSocket client that subscribes to topics and then never reads again (its receive
    queue of one message full, its socket buffer filling)."""
    from websockets.sync.client import connect

    with connect(url, subprotocols=[SUBPROTOCOL], max_queue=1, max_size=None) as ws:
        yield _subscribe_and_stall(ws, topics)


def _subscribe_and_stall(ws, topics: list[str]):
    channels: dict[str, int] = {}
    deadline = time.monotonic() + 20.0
    while not all(t in channels for t in topics) and time.monotonic() < deadline:
        m = ws.recv(timeout=20.0)
        if isinstance(m, str) and json.loads(m).get("op") == "advertise":
            channels.update({c["topic"]: c["id"] for c in json.loads(m)["channels"]})
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": i + 1, "channelId": channels[t]} for i, t in enumerate(topics)]}))
    return ws


def test_a_stalled_client_does_not_hold_the_others(viz):
    """One client subscribes to everything and stops reading; another still gets its frames
    at the configured rate (the stalled one's backlog drops its oldest)."""
    url, bus, _ = viz
    feeder = Feeder(bus)
    try:
        with _stalled_client(url, [SCENE_TOPIC, TF_TOPIC, Keys.OBJECT_STATE]):
            time.sleep(2.0)  # its queue and socket buffers fill
            with LiveClient(url) as c:
                c.subscribe([Keys.OBJECT_STATE, SCENE_TOPIC])
                time.sleep(4.0)
                rate = c.rate(Keys.OBJECT_STATE, 3.0)
                scene_rate = c.rate(SCENE_TOPIC, 3.0)
    finally:
        feeder.stop()
    assert 0.6 * RATE_HZ <= rate <= 1.3 * RATE_HZ, rate
    assert 0.6 * RATE_HZ <= scene_rate <= 1.3 * RATE_HZ, scene_rate


@pytest.mark.parametrize("payload, msg", [
    (b"not json", "not JSON"),
    (b"[1, 2]", "JSON object"),
    (b'{"deg": NaN}', "finite number"),
    (b'{"deg": true}', "finite number"),
])
def test_command_args_refuses_what_the_planner_must_not_see(payload, msg):
    with pytest.raises(ValueError, match=msg):
        command_args("heading", payload)


def test_command_args_passes_the_planners_fields():
    assert command_args("heading", b'{"deg": 45}') == {"deg": 45.0}
    assert command_args("abort", b"") == {"reason": "operator abort (Foxglove)"}
    assert command_args("abort", json.dumps({"reason": "tree"}).encode()) == {"reason": "tree"}
    with pytest.raises(ValueError, match="no command"):
        command_args("land", b"")


@pytest.mark.parametrize("setting", ["single-arm-caging", "single-quad-caging", "dual-arm-cable",
                                     "dual-quad-cable"])
def test_the_field_files_live_server_uncommented_is_valid_on_loopback(setting, tmp_path):
    """Each field file carries the live server commented out (off in the field); uncommented
    it is a valid service on the ground station's loopback, out of the realtime class."""
    from services.config import load_deployment
    from services.sitl import field_file

    text = field_file(setting).read_text()
    block = text[text.index("# [services.viz]"):]
    assert "[services.viz]" not in text.replace("# [services.viz]", "")
    on = text.replace(block, "\n".join(line.removeprefix("# ") for line in block.splitlines()))
    p = tmp_path / "field.toml"
    p.write_text(on)
    viz = load_deployment(p).services["viz"]
    assert (viz.kind, viz.params.host, viz.params.port) == ("viz", "127.0.0.1", 8765)
    assert viz.priority.policy == "background"
    if setting == "dual-quad-cable":  # as the ground station checks it
        import subprocess
        import sys

        r = subprocess.run([sys.executable, "-m", "cli.main", "service", "viz", "--config",
                            str(p), "--check"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
