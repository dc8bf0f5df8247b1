"""Replay a run's log on the bus: the recorded wire bytes, on their keys, with the recorded
timing scaled by `speed`, so a live estimator and planner can be re-run against recorded data.

By default only the inputs of the estimator and planner are replayed (sensors, robot states,
the sim's ground truth); `topics` picks key prefixes, `everything` replays all `rw/**`.
Time stamps inside the messages are the recorded ones; consumers that judge staleness from
them see the recorded ages unless `restamp` rewrites `t_meas` to the replay's clock.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from services.mcaplog import iter_messages, log_files

INPUTS = ("rw/1/sensor/", "rw/1/sim/truth", "rw/1/robot/")


def _selected(topic: str, prefixes: tuple[str, ...] | None) -> bool:
    if not topic.startswith("rw/"):
        return False
    if prefixes is None:
        return True
    if topic.startswith("rw/1/robot/") and prefixes == INPUTS:
        return topic.endswith("/state")  # robot states, not the recorded setpoints
    return topic.startswith(prefixes)


def replay(path: str | Path, put: Callable[[str, bytes], None], speed: float = 1.0,
           topics: tuple[str, ...] | None = INPUTS, restamp: bool = False,
           clock: Callable[[], float] = time.monotonic,
           sleep: Callable[[float], None] = time.sleep) -> dict:
    """Publish the selected messages of a log through `put(key, bytes)`; returns counts."""
    if not speed > 0:
        raise ValueError(f"speed must be > 0, got {speed}")
    t0_log = None
    t0 = clock()
    n = 0
    per: dict[str, int] = {}
    offset = 0.0
    for f in log_files(path):
        for m in iter_messages(f):
            if not _selected(m.topic, topics):
                continue
            if t0_log is None:
                t0_log = m.log_time_ns
            due = (m.log_time_ns - t0_log) * 1e-9 / speed
            wait = due - (clock() - t0)
            if wait > 0:
                sleep(wait)
            data = m.data
            if restamp:
                try:
                    d = json.loads(data)
                    if isinstance(d, dict) and "t_meas" in d:
                        if not offset:
                            offset = clock() - d["t_meas"]
                        d["t_meas"] = d["t_meas"] + offset
                        if d.get("t_pub"):  # the sensor's delay stays what it was
                            d["t_pub"] = d["t_pub"] + offset
                        data = json.dumps(d).encode()
                except ValueError:
                    pass
            put(m.topic, data)
            n += 1
            per[m.topic] = per.get(m.topic, 0) + 1
    return {"messages": n, "topics": per, "wall_s": clock() - t0, "speed": speed}
