"""The launcher's shutdown: ordered by kind, and no service left running."""

from __future__ import annotations

import subprocess
import sys
import time

from services.launcher import STOP_ORDER, Launcher, Proc, stop_groups


def _kinds(groups: list[list[Proc]]) -> list[str]:
    return [g[0].kind for g in groups]


def test_robots_stop_before_the_world_and_the_router_last() -> None:
    procs = [Proc(f"{k}{i}", k, True) for i, k in enumerate(
        ["router", "logger", "sim", "robot", "robot", "estimator", "planner"])]
    groups = stop_groups(procs)
    kinds = _kinds(groups)
    assert kinds == ["planner", "estimator", "robot", "sim", "logger", "router"]
    assert [p.name for p in groups[2]] == ["robot3", "robot4"]


def test_a_kind_not_in_the_order_still_stops_before_the_logger() -> None:
    procs = [Proc("r", "router", True), Proc("l", "logger", True), Proc("x", "camera", True),
             Proc("m", "mocap", True)]
    assert _kinds(stop_groups(procs)) == ["mocap", "camera", "logger", "router"]
    assert "mocap" in STOP_ORDER and "imu" in STOP_ORDER


def test_stop_terminates_every_process_in_order() -> None:
    """Real child processes that log when they get SIGTERM; the launcher must end them all,
    sensor bridges included (they were once left running), in STOP_ORDER."""
    script = ("import signal, sys, time\n"
              "def bye(*_):\n"
              "    print(time.monotonic(), flush=True); sys.exit(0)\n"
              "signal.signal(signal.SIGTERM, bye)\n"
              "print('up', flush=True)\n"
              "time.sleep(60)\n")
    launcher = Launcher.__new__(Launcher)
    launcher.procs = [Proc(n, k, False) for n, k in
                      [("router", "router"), ("imu", "imu"), ("sim", "sim"),
                       ("robot-a", "robot"), ("planner", "planner"), ("mocap", "mocap")]]
    launcher._stopping = False
    launcher._thread = None
    for p in launcher.procs:
        p.popen = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                                   text=True)
    for p in launcher.procs:
        assert p.popen.stdout.readline().strip() == "up"
    t0 = time.monotonic()
    launcher.stop(grace=5.0)
    assert time.monotonic() - t0 < 5.0
    ended = {}
    for p in launcher.procs:
        assert p.popen.poll() == 0, f"{p.name} did not exit cleanly on SIGTERM"
        ended[p.name] = float(p.popen.stdout.read().split()[-1])
    order = sorted(ended, key=ended.get)
    assert order == ["planner", "robot-a", "sim", "mocap", "imu", "router"]
