"""Benchmark: real-time factor of the closed-loop simulation (planner + 3D DAE at 1 kHz, state
rate 100 Hz) for large-steel walking. Prints {"realtime_factor", ...} with --json."""

from __future__ import annotations

import argparse
import json
import sys

from dynamics.object import PRESETS
from planner.gait import GaitConfig
from sim.closedloop import ClosedLoopSim, SimConfig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--object", default="large-steel")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    obj = PRESETS[a.object]
    # warm-up: compile (cached) kernels and calibrate outside the timing
    ClosedLoopSim(obj, GaitConfig(), SimConfig()).run(2)
    sim = ClosedLoopSim(obj, GaitConfig(), SimConfig())
    res = sim.run(a.steps)
    out = {"realtime_factor": res.summary["realtime_factor"], "sim_time_s": sim.t,
           "wall_s": sim.wall, "steps": res.summary["steps"], "object": a.object,
           "target": 50.0}
    if a.json:
        sys.stdout.write(json.dumps(out) + "\n")
    else:
        for k, v in out.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
