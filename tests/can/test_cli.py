"""`rockwalk emulate-imu` and `rockwalk imu-listen` as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from services.launcher import free_port

ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "cli.main"]


def test_emulate_imu_and_listen_over_socketcand() -> None:
    port = free_port()
    emu = subprocess.Popen([*CLI, "emulate-imu", "--transport", "socketcand", "--port", str(port),
                            "--duration", "2.5", "--loss", "0.05"], cwd=ROOT,
                           stdout=subprocess.PIPE, text=True)
    ready = json.loads(emu.stdout.readline())
    assert ready["bus"] == {"interface": "socketcand", "channel": "can0", "host": "127.0.0.1",
                            "port": port}
    r = subprocess.run([*CLI, "imu-listen", "--interface", "socketcand", "--port", str(port),
                        "--duration", "2", "--json"], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    emu.communicate(timeout=60)
    assert r.returncode == 0, r.stderr
    h = json.loads(r.stdout)
    assert h["samples"] > 150 and h["crc"] == 0 and h["gaps"] > 0
    assert 75 < h["samples_per_s"] < 200


def test_bad_options_give_one_line_errors() -> None:
    r = subprocess.run([*CLI, "emulate-imu", "--transport", "socketcand", "--fd"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--fd needs --transport slcan" in r.stderr
    assert "Traceback" not in r.stderr
    r = subprocess.run([*CLI, "emulate-imu", "--loss", "1.5", "--port", "0"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "loss must be in [0, 1]" in r.stderr
