"""The operator's console during a real SITL walk of the flagship (dual-quad-cable, two PX4
quadrotors through MAVSDK against the PX4 emulator): a Foxglove WebSocket client on
`rockwalk sitl --live`'s server subscribes, receives the scene and the object state at about
the configured rate, calls `abort` and sees the planner abort (the gait status says ABORT)."""

from __future__ import annotations

import json
import threading
import time

import pytest

from analysis.live_client import LiveClient
from cli.commands.sitl import run_sitl
from services.config import VizParams
from services.launcher import free_port
from services.messages import Keys
from services.viz import SCENE_TOPIC

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(600)]


def _phase(c: LiveClient) -> str:
    st = c.messages(Keys.GAIT_STATUS)
    return st[-1]["phase"] if st else ""


def _watch(url: str, out: dict) -> None:
    """The operator: connect while the run starts, wait for the walk, measure, abort."""
    try:
        with LiveClient(url, timeout=240.0) as c:
            c.subscribe([SCENE_TOPIC, Keys.OBJECT_STATE, Keys.GAIT_STATUS], timeout=240.0)
            deadline = time.monotonic() + 200.0
            while _phase(c) != "WALK" and time.monotonic() < deadline:
                time.sleep(0.2)
            out["phase_before"] = _phase(c)
            if out["phase_before"] != "WALK":
                return
            time.sleep(6.0)
            out["scene_hz"] = c.rate(SCENE_TOPIC, 5.0)
            out["state_hz"] = c.rate(Keys.OBJECT_STATE, 5.0)
            out["scene"] = c.messages(SCENE_TOPIC)[-1]
            out["abort"] = c.call("abort", {"reason": "test: operator abort"})
            t0 = time.monotonic()
            while _phase(c) != "ABORT" and time.monotonic() < t0 + 5.0:
                time.sleep(0.05)
            out["phase_after"] = _phase(c)
            out["abort_seen_s"] = time.monotonic() - t0
    except Exception as e:  # noqa: BLE001 - reported by the test
        out["error"] = f"{type(e).__name__}: {e}"


def test_live_a_foxglove_client_watches_the_flagship_walk_and_aborts_it(tmp_path):
    port = free_port()
    url = f"ws://127.0.0.1:{port}"
    seen: dict = {}
    t = threading.Thread(target=_watch, args=(url, seen), daemon=True)
    t.start()
    rep = run_sitl("dual-quad-cable", None, 40.0, tmp_path, live_port=port)
    t.join(30.0)
    assert "error" not in seen, seen.get("error")
    print(f"live: scene {seen.get('scene_hz')} Hz, object state {seen.get('state_hz')} Hz, "
          f"ABORT seen {seen.get('abort_seen_s')} s after the call")  # shown with -s
    assert rep["live"] == url
    assert seen.get("phase_before") == "WALK", (seen, rep["outcome_reason"])
    rate = VizParams().rate_hz  # the added server's configured rate
    assert 0.5 * rate <= seen["scene_hz"] <= 1.2 * rate, seen["scene_hz"]
    assert 0.5 * rate <= seen["state_hz"] <= 1.2 * rate, seen["state_hz"]
    ents = {e["id"] for e in seen["scene"]["entities"]}
    assert {"object", "points", "cables", "labels"} <= ents
    assert seen["abort"]["ok"] is True and seen["abort"]["phase"] == "ABORT"
    assert seen["phase_after"] == "ABORT"
    # the planner's own record: the abort in the log, with the operator's reason
    from services.mcaplog import iter_messages

    events = [json.loads(m.data) for m in iter_messages(tmp_path / "run.mcap")
              if m.topic == Keys.GAIT_EVENT]
    aborts = [e for e in events if e.get("kind") == "abort"]
    assert aborts, [e.get("kind") for e in events][-10:]
    assert "test: operator abort" in json.dumps(aborts)
