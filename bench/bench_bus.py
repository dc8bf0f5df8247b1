"""Bus benchmark: end-to-end latency in the SITL `make sitl` runs and the logger's rate.

    python bench/bench_bus.py --json
    -> {"latency_ms_p50", "latency_ms_p99", "logger_msgs_per_s", ...}

latency: the chain `make sitl` runs (the dual-quad-cable field deployment in SITL: the mocap
bridge, the filter, the planner, the px4 robot services), from the measurement time of a
sensor sample to its setpoint arriving at the robot service, less the sensor's modelled
transport delay (the run report's figure; target p99 <= 5 ms), as deployed (the chain at
realtime priority, services/sched.py) and, as the same-run baseline, with every service at
normal priority (`baseline_normal_priority`, `p99_ratio_to_baseline`); `latency_hops_ms`
splits it into hops. logger: a client publishes N messages reliably (congestion control
BLOCK) on 4 keys as fast as it can; the rate is N over the time until the logger's health
reports all of them written, and the MCAP must hold all N (no drops; target >= 20000 msg/s).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _variant(src: Path, dst: Path, priority: str) -> Path:
    """The deployment with every service at `priority` (the baseline)."""
    import tomllib

    import tomli_w

    raw = tomllib.loads(src.read_text())
    for svc in raw.get("services", {}).values():
        svc["priority"] = priority
    dst.write_text(tomli_w.dumps(raw))
    return dst


def _sched(rep: dict) -> dict:
    return {name: h.get("sched", "") for name, h in rep.get("health", {}).items()}


def bench_latency(duration: float, out: Path, baseline: bool) -> dict:
    """The SITL latency of the flagship deployment as deployed (the chain at realtime priority
    where the host allows it) and, as the same-run baseline, with every service at normal
    priority."""
    from cli.commands.sitl import config_for, run_sitl

    src = config_for("dual-quad-cable")
    rep = run_sitl(str(src), None, duration, out / "as-deployed")
    res = {"latency_ms_p50": rep["latency_ms_p50"], "latency_ms_p99": rep["latency_ms_p99"],
           "latency_samples": rep["latency_samples"], "sitl_steps": rep["steps"],
           "latency_hops_ms": rep.get("latency_hops_ms", {}), "sched": _sched(rep)}
    if baseline:
        cfg = _variant(src, out / "normal.toml", priority="normal")
        base = run_sitl(str(cfg), None, duration, out / "normal")
        res["baseline_normal_priority"] = {
            "latency_ms_p50": base["latency_ms_p50"], "latency_ms_p99": base["latency_ms_p99"],
            "latency_hops_ms": base.get("latency_hops_ms", {})}
        if base["latency_ms_p99"] and rep["latency_ms_p99"]:
            res["p99_ratio_to_baseline"] = rep["latency_ms_p99"] / base["latency_ms_p99"]
    return res


def bench_logger(n: int, out: Path) -> dict:
    from services import messages as m
    from services.bus import Bus, BusConfig, open_session
    from services.config import load_deployment
    from services.launcher import Launcher, free_port
    from services.mcaplog import iter_messages

    router = f"tcp/127.0.0.1:{free_port()}"
    cfg = out / "logger.toml"
    cfg.write_text(f'[bus]\nrouter = "{router}"\n[services.router]\nkind = "router"\n'
                   '[services.logger]\nkind = "logger"\n'
                   'params = { out = "bench.mcap", chunk_kb = 1024, viz_hz = 0.0 }\n')
    env = {"RW_ROUTER": router, "RW_RUN_DIR": str(out)}
    os.environ.update(env)
    dep = load_deployment(cfg)
    log = open(out / "launch.log", "w")  # noqa: SIM115
    launcher = Launcher(cfg, dep, out=log, env=env)
    launcher.start()
    bus = Bus(open_session(BusConfig(mode="client", connect=[router]), timeout=20.0), "bench")
    health: list = []
    bus.subscribe(m.Keys.health("logger"), lambda k, h: health.append(h))
    deadline = time.monotonic() + 60
    while not health and time.monotonic() < deadline:
        time.sleep(0.1)
    if not health:
        raise RuntimeError("the logger did not come up")
    keys = [m.Keys.robot_state(f"r{i}") for i in range(4)]
    payloads = [m.encode(m.RobotStateMsg(t_meas=time.monotonic(), robot_id=f"r{i}",
                                         position=[0.1, 0.2, 1.3], velocity=[0.0, 0.1, 0.0]))
                for i in range(4)]
    base = health[-1].counters.get("logged", 0)
    t0 = time.monotonic()
    for k in range(n):
        bus.put_raw(keys[k & 3], payloads[k & 3], block=True)
    t_sent = time.monotonic()
    t_done = None
    while time.monotonic() < t_sent + 120:
        h = health[-1]
        if h.counters.get("logged", 0) - base >= n:
            t_done = h.t_meas
            break
        time.sleep(0.05)
    bus.close()
    launcher.stop()
    log.close()
    got = sum(1 for x in iter_messages(out / "bench.mcap") if x.topic in keys)
    return {"logger_msgs_per_s": n / (t_done - t0) if t_done else 0.0,
            "logger_publish_msgs_per_s": n / (t_sent - t0), "logger_sent": n,
            "logger_logged": got, "logger_dropped": n - got}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--duration", type=float, default=25.0, help="SITL walk (s)")
    ap.add_argument("--messages", type=int, default=200_000, help="logger burst size")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the second SITL walk with every service at normal priority")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="rw-bench-bus-") as tmp:
        tmp = Path(tmp)
        (tmp / "sitl").mkdir()
        (tmp / "logger").mkdir()
        res = bench_logger(args.messages, tmp / "logger")
        res.update(bench_latency(args.duration, tmp / "sitl", not args.no_baseline))
    res["targets"] = {"latency_ms_p99": 5.0, "logger_msgs_per_s": 20000.0}
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:28s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
