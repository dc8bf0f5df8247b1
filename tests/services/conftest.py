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
