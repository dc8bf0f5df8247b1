"""Foxglove visual topics: the object, the robots, the cables and the path of G, as
`foxglove.SceneUpdate` and `foxglove.FrameTransform` (JSON schemas, json message encoding), so a
log opens in Foxglove's 3D panel. The logger derives them from the state messages it records.
"""

from __future__ import annotations

import json
import math
from collections import deque

import numpy as np

from dynamics.kinematics import body_rotation
from dynamics.object import ObjectModel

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
SCENE_UPDATE_SCHEMA = json.dumps({
    "title": "foxglove.SceneUpdate", "type": "object",
    "properties": {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
            "lifetime": _TIME, "frame_locked": {"type": "boolean"},
            "metadata": {"type": "array"}, "arrows": {"type": "array"}, "cubes": _ARR,
            "spheres": _ARR, "cylinders": _ARR, "lines": {"type": "array", "items": _LINE},
            "triangles": {"type": "array"}, "texts": {"type": "array"},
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


class Scene:
    """Accumulates the latest object and robot states and the G path; renders scene messages."""

    def __init__(self, obj: ObjectModel, path_len: int = 2000) -> None:
        self.obj = obj
        self.q: np.ndarray | None = None
        self.pts: dict[str, np.ndarray] = {}
        self.robots: dict[str, np.ndarray] = {}
        self.g_path: deque[dict] = deque(maxlen=path_len)

    def object_state(self, q, G, D, C) -> None:
        self.q = np.asarray(q, float)
        self.pts = {"G": np.asarray(G, float), "D": np.asarray(D, float),
                    "C": np.asarray(C, float)}
        if not self.g_path or np.hypot(self.g_path[-1]["x"] - G[0],
                                       self.g_path[-1]["y"] - G[1]) > 0.005:
            self.g_path.append(_v(G))

    def robot_state(self, robot_id: str, position) -> None:
        self.robots[robot_id] = np.asarray(position, float)

    def render(self, t_ns: int) -> tuple[bytes, bytes] | None:
        """(SceneUpdate, FrameTransform) JSON, or None before the first object state."""
        if self.q is None:
            return None
        R = body_rotation(self.q)
        D, C, G = self.pts["D"], self.pts["C"], self.pts["G"]
        L, rad = self.obj.apex_height, self.obj.radius
        axis = R[:, 2]
        stamp = _stamp(t_ns)
        zero = {"sec": 0, "nsec": 0}
        ident = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
        cone = {"pose": {"position": _v(D + axis * L / 2), "orientation": _quat(R)},
                "size": {"x": 2 * rad, "y": 2 * rad, "z": L}, "bottom_scale": 1.0,
                "top_scale": 0.0, "color": _color(0.6, 0.55, 0.5, 0.7)}
        spheres = [{"pose": {"position": _v(C), "orientation": ident},
                    "size": {"x": 0.05, "y": 0.05, "z": 0.05}, "color": _color(1, 0.8, 0)},
                   {"pose": {"position": _v(G), "orientation": ident},
                    "size": {"x": 0.04, "y": 0.04, "z": 0.04}, "color": _color(1, 0, 0)}]
        lines = [{"type": 0, "pose": {"position": _v((0, 0, 0)), "orientation": ident},
                  "thickness": 0.01, "scale_invariant": False, "points": list(self.g_path),
                  "color": _color(1, 0.2, 0.2), "colors": [], "indices": []}]
        for p in self.robots.values():
            spheres.append({"pose": {"position": _v(p), "orientation": ident},
                            "size": {"x": 0.08, "y": 0.08, "z": 0.08},
                            "color": _color(0.2, 0.5, 1.0)})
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
            entity("paths", lines=lines),
        ]}
        tf = {"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": "object",
              "translation": _v(D), "rotation": _quat(R)}
        return json.dumps(scene).encode(), json.dumps(tf).encode()
