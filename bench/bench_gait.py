"""Benchmark: real-time factor of the closed-loop simulation (planner + 3D DAE at 1 kHz, state
rate 100 Hz) for large-steel walking. Prints {"realtime_factor", ...} with --json."""

from __future__ import annotations

import argparse
import json
import sys
import time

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
    c0 = time.process_time()
    res = sim.run(a.steps)
    cpu = time.process_time() - c0
    # wall-clock figure, and the CPU-time one (what it would be on an otherwise idle core;
    # the machine is shared)
    out = {"realtime_factor": res.summary["realtime_factor"], "realtime_factor_cpu": sim.t / cpu,
           "sim_time_s": sim.t, "wall_s": sim.wall, "cpu_s": cpu,
           "steps": res.summary["steps"], "object": a.object, "target": 50.0}
    if a.json:
        sys.stdout.write(json.dumps(out) + "\n")
    else:
        for k, v in out.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
