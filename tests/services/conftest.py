"""Fixtures: a real zenoh router on 127.0.0.1 at a free port, client sessions on it."""

from __future__ import annotations

import time

import pytest

from services.bus import Bus, BusConfig, open_session
from services.launcher import free_port


@pytest.fixture
def router():
    """An embedded zenoh router (a Python session in router mode) on a free loopback port."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    s = open_session(BusConfig(mode="router", connect=[], listen=[ep]))
    yield ep
    s.close()


@pytest.fixture
def client(router):
    """Make client Bus objects on the router; all closed at the end."""
    made: list[Bus] = []

    def make(name: str = "test") -> Bus:
        b = Bus(open_session(BusConfig(mode="client", connect=[router])), name)
        made.append(b)
        return b

    yield make
    for b in made:
        b.close()


def _wait_for(pred, timeout: float = 5.0, step: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return pred()


@pytest.fixture
def wait_for():
    """wait_for(pred, timeout) -> whether pred() became true in time."""
    return _wait_for


def _write_deployment(tmp_path, router: str, services: str, gait: str = "") -> str:
    text = f"""
[deployment]
name = "test"
setting = "single-arm-caging"
object = "large-steel"
[bus]
router = "{router}"
[gait]
{gait}
{services}
"""
    p = tmp_path / "deployment.toml"
    p.write_text(text)
    return str(p)


@pytest.fixture
def deployment(tmp_path):
    """deployment(router, services_toml) -> path of a deployment file in tmp_path."""
    return lambda router, services, gait="": _write_deployment(tmp_path, router, services, gait)


@pytest.fixture
def service_proc(tmp_path):
    """Start `rockwalk service NAME --config CFG` as a real process; all killed at the end."""
    import os
    import subprocess
    import sys

    procs = []

    def start(name: str, config: str, env: dict | None = None):
        e = {**os.environ, "RW_RUN_DIR": str(tmp_path), **(env or {})}
        p = subprocess.Popen([sys.executable, "-m", "cli.main", "service", name, "--config",
                              config], env=e, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True)
        procs.append(p)
        return p

    yield start
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait()
