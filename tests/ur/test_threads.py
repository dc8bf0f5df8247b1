"""firmware_bridge/threads.py: a driver's waiting calls out of the realtime class, its data
pumps in it."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

CHILD = """
    import os, threading
    from firmware_bridge.threads import current_class, keep_class_of_new_threads, time_sharing
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(3))
    except OSError as e:
        print("refused", e)
        raise SystemExit(0)
    seen = {}
    stop = threading.Event()
    def pump():
        seen["pump_at_start"] = os.sched_getscheduler(0)
        stop.wait(5)
    policy, param = current_class()
    with time_sharing(), keep_class_of_new_threads(policy, param):
        seen["inside"] = os.sched_getscheduler(0)
        th = threading.Thread(target=pump); th.start()
        while "pump_at_start" not in seen:
            pass
    seen["after"] = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    seen["pump_after"] = (os.sched_getscheduler(th.native_id),
                          os.sched_getparam(th.native_id).sched_priority)
    stop.set(); th.join()
    O, F = os.SCHED_OTHER, os.SCHED_FIFO
    print(seen["inside"] == O, seen["pump_at_start"] == O, seen["after"] == (F, 3),
          seen["pump_after"] == (F, 3))
"""


def test_a_waiting_call_runs_time_shared_and_the_pumps_it_starts_get_the_class_back() -> None:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(CHILD)], cwd=ROOT,
                         capture_output=True, text=True, timeout=60, check=True).stdout.strip()
    if out.startswith("refused"):
        pytest.skip(f"realtime refused here: {out}")
    assert out == "True True True True"
