"""`rockwalk emulate ur` runs standalone and serves a real ur_rtde client."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable

import pytest

rtde_receive = pytest.importorskip("rtde_receive")
rtde_control = pytest.importorskip("rtde_control")


def test_emulate_ur_serves_ur_rtde_and_reports_on_exit(
    ur_ports_free: Callable[[str], None],
) -> None:
    ur_ports_free("127.0.0.1")
    exe = os.path.join(os.path.dirname(sys.executable), "rockwalk")
    proc = subprocess.Popen(
        [exe, "emulate", "ur", "--host", "127.0.0.1", "--model", "ur10e", "--duration", "8",
         "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        started = json.loads(proc.stdout.readline())
        assert started["event"] == "started" and started["model"] == "ur10e"
        assert started["ports"] == {"rtde": 30004, "dashboard": 29999, "script": 30003}
        r = rtde_receive.RTDEReceiveInterface("127.0.0.1")
        c = rtde_control.RTDEControlInterface("127.0.0.1")
        q = r.getActualQ()
        q[0] += 0.2
        assert c.moveJ(q, 1.0, 1.4), c.isProgramRunning()
        t_end = time.monotonic() + 0.5  # the receive connection may be a tick behind
        while abs(r.getActualQ()[0] - q[0]) > 1e-9 and time.monotonic() < t_end:
            time.sleep(0.01)
        assert abs(r.getActualQ()[0] - q[0]) < 1e-9
        c.stopScript()
        c.disconnect()
        r.disconnect()
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    stopped = json.loads(out.strip().splitlines()[-1])
    assert proc.returncode == 0
    assert stopped["event"] == "stopped" and stopped["scripts"] == 1
    assert stopped["commands"] == ["moveJ", "stopScript"] and stopped["unknown_commands"] == {}


def test_emulate_ur_refuses_a_bad_version_with_a_clear_error() -> None:
    exe = os.path.join(os.path.dirname(sys.executable), "rockwalk")
    res = subprocess.run([exe, "emulate", "ur", "--controller-version", "five"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert "--controller-version expects four numbers" in res.stderr

