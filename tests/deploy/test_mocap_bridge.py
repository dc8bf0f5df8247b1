"""The mocap bridge against libmotioncapture's own `mock` system, and its handling of lost
bodies, frame gaps and a restarted mocap server."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from firmware_bridge.mocap import MocapBridge, MocapConfig, MocapError, MocapPose

MOCK_BODIES = "object(0.1,0.2,0.3,1,0,0,0);quad1(1.0,-1.0,2.0,0.7071068,0,0,0.7071068)"


def _collect(bridge_cfg: MocapConfig, connector=None, seconds: float = 0.5):
    poses: list[MocapPose] = []
    events: list[tuple[str, dict]] = []
    kw = {} if connector is None else {"connector": connector}
    b = MocapBridge(bridge_cfg, poses.append, lambda k, i: events.append((k, i)), **kw)
    b.start()
    time.sleep(seconds)
    b.stop()
    return b, poses, events


def test_real_mock_system_poses():
    cfg = MocapConfig(system="mock", extra={"rate": "100", "rigid_bodies": MOCK_BODIES},
                      latency_s=0.004)
    t0 = time.monotonic()
    b, poses, _ = _collect(cfg)
    bodies = {p.body for p in poses}
    assert bodies == {"object", "quad1"}
    obj = [p for p in poses if p.body == "object"]
    assert len(obj) >= 20  # ~100 Hz for 0.5 s
    np.testing.assert_allclose(obj[-1].position, [0.1, 0.2, 0.3])
    q = [p for p in poses if p.body == "quad1"][-1].quat
    np.testing.assert_allclose(q, [0.7071068, 0, 0, 0.7071068], atol=1e-6)
    assert all(p.t >= t0 - 0.004 for p in poses)
    frames = [p.frame for p in obj]
    assert frames == sorted(frames)
    assert b.counters.lost == 0 and b.counters.errors == 0


class _Flaky:
    """The real mock system behind a wrapper that hides a body, stalls, and dies once."""

    def __init__(self, inner, script: dict[int, str], shared: dict):
        self.inner = inner
        self.script = script
        self.shared = shared

    @property
    def rigidBodies(self):
        bodies = dict(self.inner.rigidBodies)
        if self.shared.get("hide"):
            bodies.pop("object", None)
        return bodies

    def waitForNextFrame(self):
        n = self.shared["n"] = self.shared.get("n", 0) + 1
        action = self.script.get(n)
        self.shared["hide"] = action == "hide" or (self.shared.get("hide") and action != "show")
        if action == "stall":
            time.sleep(0.25)
        if action == "die":
            raise RuntimeError("connection reset by mocap server")
        self.inner.waitForNextFrame()


def test_lost_body_gap_and_restart():
    import motioncapture

    shared: dict = {}
    connects = []
    lock = threading.Lock()

    def connector(system, args):
        with lock:
            connects.append(system)
        inner = motioncapture.connect("mock", {"rate": "200", "rigid_bodies": MOCK_BODIES})
        return _Flaky(inner, {10: "hide", 20: "show", 30: "stall", 40: "die"}, shared)

    cfg = MocapConfig(system="mock", gap_s=0.1, reconnect_initial_s=0.05)
    b, poses, events = _collect(cfg, connector, seconds=1.0)
    kinds = [k for k, _ in events]
    assert "lost" in kinds and "found" in kinds
    assert kinds.index("lost") < kinds.index("found")
    assert b.counters.gaps >= 1
    assert b.counters.reconnects >= 1 and len(connects) >= 2
    # poses keep coming after the restart
    assert any(p.body == "object" for p in poses[-10:])


def test_nan_pose_counts_as_lost():
    class Rot:
        w, x, y, z = 1.0, 0.0, 0.0, 0.0

    class RB:
        def __init__(self, p):
            self.position = np.array(p)
            self.rotation = Rot()

    b = MocapBridge(MocapConfig(bodies=["object"]), lambda p: None)
    assert len(b.handle_frame({"object": RB([0, 0, 1])}, 1.0)) == 1
    assert b.handle_frame({"object": RB([np.nan, 0, 1])}, 1.01) == []
    assert b.counters.lost == 1
    assert len(b.handle_frame({"object": RB([0, 0, 1])}, 1.02)) == 1


def test_config_errors_name_the_field():
    with pytest.raises(MocapError, match="system 'kinect'"):
        MocapConfig.from_mapping({"system": "kinect"})
    with pytest.raises(MocapError, match="needs 'hostname'"):
        MocapConfig.from_mapping({"system": "vicon"})
    with pytest.raises(MocapError, match="unknown key"):
        MocapConfig.from_mapping({"system": "mock", "rate_hz": 100})
    with pytest.raises(MocapError, match="latency_s"):
        MocapConfig.from_mapping({"system": "mock", "latency_s": -1})
