"""Live server benchmark: the flagship's latency with the live server on and a Foxglove client
connected, against off, in one invocation.

    python bench/bench_viz.py --json
    -> {"off": {"latency_ms_p50", "latency_ms_p99", ...}, "on": {..., "client": {...}},
        "p99_ratio_on_to_off", "p50_ratio_on_to_off"}

Two SITL walks of the dual-quad-cable field deployment (`make sitl`'s, two PX4 quadrotors
through MAVSDK) of the same length, one after the other: without a live server, then with
`rockwalk sitl --live`'s (services/viz.py, the background class) and a client on it that
subscribes to every topic the server advertises (scene, transforms, object state, robot
states, gait, health) and reads it all, as an operator's Foxglove would. The latency is the
run report's (sensor measurement to setpoint at the robot service, less the sensor's own
delay); the ratio on/off of its p99 says what the live server costs the chain (the target:
about 1, the spread of one run against another).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


class Watcher(threading.Thread):
    """A Foxglove WebSocket client that subscribes to everything the live server advertises
    (new channels as they appear) until stopped; counts what arrives."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.stop_event = threading.Event()
        self.result: dict = {}

    def run(self) -> None:
        from analysis.live_client import LiveClient

        try:
            with LiveClient(self.url, timeout=300.0) as c:
                subscribed: set[str] = set()
                t0 = time.monotonic()
                while not self.stop_event.is_set():
                    new = sorted(set(c.channels) - subscribed)
                    if new:
                        c.subscribe(new)
                        subscribed.update(new)
                    time.sleep(0.5)
                span = time.monotonic() - t0
                n = dict(c.counts)
                self.result = {"topics": len(subscribed), "messages": sum(n.values()),
                               "bytes": c.nbytes, "connected_s": span,
                               "scene_msgs_per_s": n.get("/viz/scene", 0) / span}
        except Exception as e:  # noqa: BLE001 - reported in the result
            self.result = {"error": f"{type(e).__name__}: {e}"}


def _figures(rep: dict) -> dict:
    return {"latency_ms_p50": rep["latency_ms_p50"], "latency_ms_p99": rep["latency_ms_p99"],
            "latency_samples": rep["latency_samples"], "steps": rep["steps"],
            "outcome": rep["outcome"],
            "viz_sched": rep.get("health", {}).get("viz", {}).get("sched")}


def bench(duration: float, out: Path) -> dict:
    from cli.commands.sitl import run_sitl
    from services.launcher import free_port

    off = run_sitl("dual-quad-cable", None, duration, out / "off")
    port = free_port()
    w = Watcher(f"ws://127.0.0.1:{port}")
    w.start()
    on = run_sitl("dual-quad-cable", None, duration, out / "on", live_port=port,
                  progress_cb=None)
    w.stop_event.set()
    w.join(30.0)
    res = {"duration_s": duration, "off": _figures(off),
           "on": {**_figures(on), "live": on.get("live"), "client": w.result}}
    for q in ("p50", "p99"):
        a, b = on[f"latency_ms_{q}"], off[f"latency_ms_{q}"]
        res[f"{q}_ratio_on_to_off"] = a / b if a and b else None
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--duration", type=float, default=60.0,
                    help="each SITL run (s after the start command; pre-tension, tip and "
                         "swing-up come before the walk)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="rw-bench-viz-") as tmp:
        res = bench(args.duration, Path(tmp))
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:22s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
