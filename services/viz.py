"""Foxglove visual topics and the live server.

The scene: the object, its contact point G and control point C, C's target, the robots, the
cables and the path of G, as `foxglove.SceneUpdate` and `foxglove.FrameTransform` (JSON schemas,
json message encoding), derived from the state messages of the bus by `Scene`. The logger
writes it into the MCAP log; the live server (`VizService`, kind `viz`) serves the same scene
and the same state topics, with the same schemas, over Foxglove's WebSocket protocol
(`foxglove-sdk`), so one Foxglove layout works live and on a log. The operator's commands are
Foxglove services on the same server, each a query on the planner's queryables
(`rw/1/ctl/planner/<cmd>`) under the bus's access control.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from dynamics.kinematics import body_rotation
from dynamics.object import ObjectModel
from services.base import ServiceBase
from services.bus import call
from services.messages import (
    DecodeError,
    GaitStatusMsg,
    Keys,
    ObjectStateMsg,
    RobotStateMsg,
    decode,
    json_schema,
    schema_name,
    type_for_key,
)

_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer"},
                                          "nsec": {"type": "integer"}}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_PRIM = {"type": "object", "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR,
                                          "bottom_scale": {"type": "number"},
                                          "top_scale": {"type": "number"}}}
_LINE = {"type": "object", "properties": {
    "type": {"type": "integer"}, "pose": _POSE, "thickness": {"type": "number"},
    "scale_invariant": {"type": "boolean"}, "points": {"type": "array", "items": _VEC3},
    "color": _COLOR, "colors": {"type": "array", "items": _COLOR},
    "indices": {"type": "array", "items": {"type": "integer"}}}}
_ARR = {"type": "array", "items": _PRIM}
_TEXT = {"type": "object", "properties": {
    "pose": _POSE, "billboard": {"type": "boolean"}, "font_size": {"type": "number"},
    "scale_invariant": {"type": "boolean"}, "color": _COLOR, "text": {"type": "string"}}}
SCENE_UPDATE_SCHEMA = json.dumps({
    "title": "foxglove.SceneUpdate", "type": "object",
    "properties": {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
            "lifetime": _TIME, "frame_locked": {"type": "boolean"},
            "metadata": {"type": "array"}, "arrows": {"type": "array"}, "cubes": _ARR,
            "spheres": _ARR, "cylinders": _ARR, "lines": {"type": "array", "items": _LINE},
            "triangles": {"type": "array"}, "texts": {"type": "array", "items": _TEXT},
            "models": {"type": "array"}}}},
    },
}).encode()
FRAME_TRANSFORM_SCHEMA = json.dumps({
    "title": "foxglove.FrameTransform", "type": "object",
    "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"},
                   "child_frame_id": {"type": "string"}, "translation": _VEC3,
                   "rotation": _QUAT},
}).encode()

SCENE_TOPIC = "/viz/scene"
TF_TOPIC = "/viz/tf"


def _v(p) -> dict:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _quat(R: np.ndarray) -> dict:
    """Rotation matrix -> quaternion {x, y, z, w}."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, \
            (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, \
            (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, \
            (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, \
            (R[1, 2] + R[2, 1]) / s, 0.25 * s
    return {"x": x, "y": y, "z": z, "w": w}


def _stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}



def _text(p, text: str, size: float = 14.0) -> dict:
    return {"pose": {"position": _v(p), "orientation": _IDENT}, "billboard": True,
            "font_size": size, "scale_invariant": True, "color": _color(1, 1, 1), "text": text}


_IDENT = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


class Scene:
    """Accumulates the latest object and robot states, C's target, the gait's phase and the G
    path from the bus's messages (`feed`); renders the scene messages (`render`)."""

    def __init__(self, obj: ObjectModel, path_len: int = 2000) -> None:
        self.obj = obj
        self.q: np.ndarray | None = None
        self.pts: dict[str, np.ndarray] = {}
        self.robots: dict[str, np.ndarray] = {}
        self.g_path: deque[dict] = deque(maxlen=path_len)
        self.target: np.ndarray | None = None
        self.phase = ""
        self.steps = 0

    def feed(self, key: str, data: bytes) -> bool:
        """One bus message (wire bytes): True if it changed the scene. DecodeError for a
        message of a scene key that does not decode."""
        if key == Keys.OBJECT_STATE:
            m = decode(ObjectStateMsg, data)
            self.object_state(m.q, m.G, m.D, m.C)
        elif key.startswith("rw/1/robot/") and key.endswith("/state"):
            m = decode(RobotStateMsg, data)
            self.robot_state(m.robot_id, m.position)
        elif key == Keys.GAIT_STATUS:
            m = decode(GaitStatusMsg, data)
            self.phase, self.steps = m.phase, m.steps
            c = m.data.get("c_target")
            if isinstance(c, list) and len(c) == 3 and all(isinstance(v, (int, float))
                                                           for v in c):
                self.target = np.asarray(c, float)
        else:
            return False
        return True

    def object_state(self, q, G, D, C) -> None:
        self.q = np.asarray(q, float)
        self.pts = {"G": np.asarray(G, float), "D": np.asarray(D, float),
                    "C": np.asarray(C, float)}
        if not self.g_path or np.hypot(self.g_path[-1]["x"] - G[0],
                                       self.g_path[-1]["y"] - G[1]) > 0.005:
            # to 0.1 mm: the path is most of a scene message
            self.g_path.append({k: round(float(v), 4) for k, v in zip("xyz", G, strict=True)})

    def robot_state(self, robot_id: str, position) -> None:
        self.robots[robot_id] = np.asarray(position, float)

    def render(self, t_ns: int, with_path: bool = True) -> tuple[bytes, bytes] | None:
        """(SceneUpdate, FrameTransform) JSON, or None before the first object state.
        with_path False leaves the G path's entity out of the update (Foxglove keeps the one
        it has: an update replaces only the entities it carries); the path is most of the
        message, so the live server sends it at a lower rate."""
        if self.q is None:
            return None
        R = body_rotation(self.q)
        D, C, G = self.pts["D"], self.pts["C"], self.pts["G"]
        L, rad = self.obj.apex_height, self.obj.radius
        axis = R[:, 2]
        stamp = _stamp(t_ns)
        zero = {"sec": 0, "nsec": 0}
        ident = _IDENT
        cone = {"pose": {"position": _v(D + axis * L / 2), "orientation": _quat(R)},
                "size": {"x": 2 * rad, "y": 2 * rad, "z": L}, "bottom_scale": 1.0,
                "top_scale": 0.0, "color": _color(0.6, 0.55, 0.5, 0.7)}
        spheres = [{"pose": {"position": _v(C), "orientation": ident},
                    "size": {"x": 0.05, "y": 0.05, "z": 0.05}, "color": _color(1, 0.8, 0)},
                   {"pose": {"position": _v(G), "orientation": ident},
                    "size": {"x": 0.04, "y": 0.04, "z": 0.04}, "color": _color(1, 0, 0)}]
        if self.target is not None:  # C's target: a larger translucent shell around C
            spheres.append({"pose": {"position": _v(self.target), "orientation": ident},
                            "size": {"x": 0.09, "y": 0.09, "z": 0.09},
                            "color": _color(1, 0.5, 0, 0.35)})
        path = [{"type": 0, "pose": {"position": _v((0, 0, 0)), "orientation": ident},
                 "thickness": 0.01, "scale_invariant": False, "points": list(self.g_path),
                 "color": _color(1, 0.2, 0.2), "colors": [], "indices": []}]
        lines = []
        texts = []
        if self.phase:
            texts.append(_text(D + axis * (L + 0.25), f"{self.phase}  step {self.steps}", 16.0))
        for rid, p in self.robots.items():
            spheres.append({"pose": {"position": _v(p), "orientation": ident},
                            "size": {"x": 0.08, "y": 0.08, "z": 0.08},
                            "color": _color(0.2, 0.5, 1.0)})
            texts.append(_text(p + np.array([0.0, 0.0, 0.12]), rid, 12.0))
            if np.linalg.norm(p - C) > 1e-3:  # cable (or caging offset) from robot to C
                lines.append({"type": 0, "pose": {"position": _v((0, 0, 0)),
                                                  "orientation": ident},
                              "thickness": 0.008, "scale_invariant": False,
                              "points": [_v(p), _v(C)], "color": _color(0.1, 0.9, 0.3),
                              "colors": [], "indices": []})

        def entity(eid: str, **prims) -> dict:
            e = {"timestamp": stamp, "frame_id": "world", "id": eid, "lifetime": zero,
                 "frame_locked": False, "metadata": [], "arrows": [], "cubes": [],
                 "spheres": [], "cylinders": [], "lines": [], "triangles": [], "texts": [],
                 "models": []}
            e.update(prims)
            return e

        scene = {"deletions": [], "entities": [
            entity("object", cylinders=[cone]),
            entity("points", spheres=spheres),
            entity("cables", lines=lines),
            entity("labels", texts=texts),
            *([entity("path", lines=path)] if with_path else []),
        ]}
        tf = {"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": "object",
              "translation": _v(D), "rotation": _quat(R)}
        return json.dumps(scene).encode(), json.dumps(tf).encode()


# --- the live server ---------------------------------------------------------------------------

# the state topics it serves: the log's channels of the same keys (schemas from messages.py);
# the sensors' and the setpoints' raw streams stay in the log only
LIVE_KEYS = (Keys.OBJECT_STATE, "rw/1/robot/*/state", Keys.GAIT_STATUS, Keys.GAIT_EVENT,
             Keys.SIM_TRUTH, "rw/1/health/*")
# every message of these is served (events are few and each one matters); of the others only
# the latest per frame
EVERY_MESSAGE = (Keys.GAIT_EVENT,)
# the G path's rate in the live scene (the rest of the scene: every frame)
PATH_HZ = 1.0
# the WebSocket subprotocol foxglove-sdk serves (the successor of foxglove.websocket.v1)
SUBPROTOCOL = "foxglove.sdk.v1"

_NUM = {"type": "number"}
_EMPTY = {"type": "object", "properties": {}}
# the operator's commands: name -> (request JSON schema, what it does)
COMMANDS: dict[str, tuple[dict, str]] = {
    "start": (_EMPTY, "start the walk (flying robots: pre-tension the cables first)"),
    "stop": (_EMPTY, "stop walking and raise the object upright"),
    "abort": ({"type": "object", "properties": {"reason": {"type": "string"}}},
              "hold C where it is now"),
    "reset": (_EMPTY, "back to IDLE after an abort"),
    "heading": ({"type": "object", "properties": {"deg": _NUM}, "required": ["deg"]},
                "walk towards this heading (deg from world x)"),
    "waypoint": ({"type": "object", "properties": {"x": _NUM, "y": _NUM},
                  "required": ["x", "y"]}, "walk to this point (m, world frame)"),
    "status": (_EMPTY, "the gait's state"),
}
ANSWER_SCHEMA = {"title": "rw.PlannerAnswer", "type": "object",
                 "description": "the planner's answer: ok, and error or the command's fields",
                 "properties": {"ok": {"type": "boolean"}, "error": {"type": "string"},
                                "phase": {"type": "string"}}}


def command_args(cmd: str, payload: bytes) -> dict[str, Any]:
    """The planner's query arguments of one Foxglove service request (JSON); ValueError with
    a one-line reason for a request the planner must not see."""
    if cmd not in COMMANDS:
        raise ValueError(f"no command '{cmd}'; commands: {', '.join(COMMANDS)}")
    text = payload.decode("utf-8", errors="replace").strip() if payload else ""
    try:
        args = json.loads(text) if text else {}
    except json.JSONDecodeError as e:
        raise ValueError(f"{cmd}: the request is not JSON ({e.msg})") from None
    if not isinstance(args, dict):
        raise ValueError(f"{cmd}: the request must be a JSON object")
    schema = COMMANDS[cmd][0]
    allowed = schema.get("properties", {})
    extra = sorted(set(args) - set(allowed))
    if extra:
        keys = ", ".join(allowed) or "none"
        raise ValueError(f"{cmd}: unknown field(s) {', '.join(extra)} (fields: {keys})")
    for k in schema.get("required", []):
        if k not in args:
            raise ValueError(f"{cmd} needs {' and '.join(schema['required'])}, e.g. "
                             + json.dumps({f: 0.0 for f in schema["required"]}))
    for k, v in args.items():
        if allowed[k].get("type") == "number":
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{cmd}: {k} must be a finite number, got {json.dumps(v)}")
            args[k] = float(v)
        elif allowed[k].get("type") == "string" and not isinstance(v, str):
            raise ValueError(f"{cmd}: {k} must be a string")
    if cmd == "abort":
        args.setdefault("reason", "operator abort (Foxglove)")
    return args


def _schema(t: type) -> Any:
    """The foxglove Schema of a bus message type: the log's channel schema."""
    import foxglove

    return foxglove.Schema(name=schema_name(t), encoding="jsonschema", data=json_schema(t))


class VizService(ServiceBase):
    """The live server: Foxglove's WebSocket protocol, the log's topics as they happen and the
    operator's commands as services. The zenoh callbacks keep only the latest message of each
    key (and the last gait events), never wait; each frame (`rate_hz`) sends what is new to the
    clients that subscribed and renders the scene for them. The SDK queues at most `backlog`
    messages per client and drops the oldest, so a slow or stalled client loses frames and
    delays nothing. It runs in the background class (services/sched.py), out of the chain."""

    kind = "viz"

    def __init__(self, dep, svc) -> None:
        super().__init__(dep, svc)
        self.p = svc.params
        self.tick_hz = float(self.p.rate_hz)
        self._lock = threading.Lock()
        self._pending: dict[str, tuple[bytes, int]] = {}
        self._every: deque[tuple[str, bytes, int]] = deque(maxlen=256)
        self._replaced = 0  # messages replaced by a newer one of their key before a frame
        self._t_path = -1e9
        self.scene: Scene | None = None
        self.server: Any = None
        self.context: Any = None
        self.channels: dict[str, Any] = {}
        self.port = 0
        self.identity = os.environ.get("RW_ZENOH_USER", "")

    def setup(self) -> None:
        import foxglove
        from foxglove.websocket import Capability

        try:
            self.scene = Scene(self.dep.load_object())
        except Exception as e:  # noqa: BLE001 - no object: the state topics without a scene
            self.log.warning("no scene: %s", e)
        self.context = foxglove.Context()
        services = [self._service(cmd) for cmd in COMMANDS]
        try:
            self.server = foxglove.start_server(
                name=f"rockwalk {self.dep.deployment.name}", host=self.p.host, port=self.p.port,
                capabilities=[Capability.Services], supported_encodings=["json"],
                services=services, context=self.context,
                message_backlog_size=self.p.backlog)
        except Exception as e:  # noqa: BLE001 - the SDK raises RuntimeError (address in use)
            raise RuntimeError(f"cannot listen on {self.p.host}:{self.p.port}: {e}") from None
        self.port = int(self.server.port)
        for topic, name, data in ((SCENE_TOPIC, "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA),
                                  (TF_TOPIC, "foxglove.FrameTransform",
                                   FRAME_TRANSFORM_SCHEMA)):
            self.channels[topic] = foxglove.Channel(
                topic, schema=foxglove.Schema(name=name, encoding="jsonschema", data=data),
                message_encoding="json", context=self.context)
        for pattern in LIVE_KEYS:
            self.bus.subscribe_raw(pattern, self._on_raw)
        who = (f"as '{self.identity}'" if self.identity else
               "without a zenoh user (a router without access control)")
        self.log.info("live on ws://%s:%d (Foxglove WebSocket, %s) at %g Hz; commands %s: %s",
                      self.p.host, self.port, SUBPROTOCOL, self.p.rate_hz, who,
                      ", ".join(COMMANDS))

    # --- data --------------------------------------------------------------------------------
    def _on_raw(self, key: str, data: bytes) -> None:
        """zenoh thread: keep the message (the latest of its key), never wait."""
        t_ns = time.time_ns()
        if key in EVERY_MESSAGE:
            self._every.append((key, data, t_ns))  # bounded: the oldest go first
            return
        with self._lock:
            if key in self._pending:
                self._replaced += 1
            self._pending[key] = (data, t_ns)

    def _channel(self, key: str) -> Any:
        ch = self.channels.get(key)
        if ch is None:
            import foxglove

            t = type_for_key(key)
            if t is None:
                return None
            ch = self.channels[key] = foxglove.Channel(key, schema=_schema(t),
                                                       message_encoding="json",
                                                       context=self.context)
        return ch

    def tick(self, now: float) -> None:
        """One frame: the latest message of each key and the new events to the subscribed
        clients, then the scene."""
        with self._lock:
            pending, self._pending = self._pending, {}
            self.extra_counters["replaced"] = self._replaced
        batch = [(k, d, t) for k, (d, t) in pending.items()]
        while self._every:
            batch.append(self._every.popleft())
        sent = 0
        for key, data, t_ns in batch:
            if self.scene is not None:
                try:
                    self.scene.feed(key, data)
                except DecodeError:
                    self.count("decode_errors_seen")
            ch = self._channel(key)
            if ch is not None and ch.has_sinks():
                ch.log(data, log_time=t_ns)
                sent += 1
        scene_ch, tf_ch = self.channels[SCENE_TOPIC], self.channels[TF_TOPIC]
        if self.scene is not None and (scene_ch.has_sinks() or tf_ch.has_sinks()):
            t_ns = time.time_ns()
            with_path = now - self._t_path >= 1.0 / PATH_HZ
            if with_path:
                self._t_path = now
            r = self.scene.render(t_ns, with_path)
            if r is not None:
                scene_ch.log(r[0], log_time=t_ns)
                tf_ch.log(r[1], log_time=t_ns)
                sent += 2
        if sent:
            self.count("sent", sent)

    # --- commands ------------------------------------------------------------------------------
    def _service(self, cmd: str) -> Any:
        import foxglove

        req, _ = COMMANDS[cmd]
        schema = foxglove.ServiceSchema(
            f"rw.ctl.{cmd}",
            request=foxglove.MessageSchema(encoding="json", schema=foxglove.Schema(
                name=f"rw.ctl.{cmd}.Request", encoding="jsonschema",
                data=json.dumps(req).encode())),
            response=foxglove.MessageSchema(encoding="json", schema=foxglove.Schema(
                name="rw.PlannerAnswer", encoding="jsonschema",
                data=json.dumps(ANSWER_SCHEMA).encode())))
        return foxglove.Service(name=cmd, schema=schema,
                                handler=lambda request, c=cmd: self._command(c, request))

    def _command(self, cmd: str, request: Any) -> bytes:
        """A service call (on one of the SDK's threads): the query `rw/1/ctl/planner/<cmd>`
        under this server's zenoh identity, the planner's answer as the response. A bad
        request, or no answer (the planner down, or the router's access control refusing this
        identity: only the operator may command), fails the call with the reason."""
        try:
            args = command_args(cmd, bytes(request.payload or b""))
        except ValueError as e:
            self.count("commands_refused")
            self.log.warning("command %s refused: %s", cmd, e)
            raise
        try:
            answer = call(self.bus.session, Keys.ctl("planner", cmd), args,
                          self.p.command_timeout_s)
        except (TimeoutError, RuntimeError) as e:
            self.count("commands_failed")
            self.log.warning("command %s: %s", cmd, e)
            who = f"'{self.identity}'" if self.identity else "no zenoh user"
            raise RuntimeError(
                f"{cmd}: no answer from the planner within {self.p.command_timeout_s:g} s (is "
                f"it running? this server commands as {who}; only the operator identity may "
                "command)") from None
        self.count("commands")
        (self.log.debug if cmd == "status" else self.log.info)(
            "command %s %s from Foxglove client %s -> %s", cmd, args,
            getattr(request, "client_id", "?"), answer)
        return json.dumps(answer).encode()

    def teardown(self) -> None:
        self.bus.undeclare_all()
        if self.server is not None:
            self.server.stop()
