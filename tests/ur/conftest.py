"""Fixtures: UR controller emulators on the standard ports (ur_rtde cannot choose them).

Only one test run may hold them: a file lock serialises every user of these fixtures on this
machine, and a port taken by someone else skips the test with the reason."""

from __future__ import annotations

import contextlib
import fcntl
import socket
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from sim.ur_emulator.process import EmulatorProcess

PORTS = (30004, 29999, 30003)
LOCK_PATH = "/tmp/rockwalk-ur-emulator.lock"


def _ports_free(host: str) -> str | None:
    for port in PORTS:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as e:
            return f"{host}:{port} is busy ({e.strerror}); a UR emulator or controller runs here"
        finally:
            s.close()
    return None


@pytest.fixture
def ur_lock() -> Iterator[None]:
    """Hold the machine-wide lock of the UR standard ports (waits up to 5 min)."""
    with open(LOCK_PATH, "w") as f:
        t_end = time.monotonic() + 300.0
        while True:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > t_end:
                    pytest.skip(f"the UR emulator lock {LOCK_PATH} is held by another run")
                time.sleep(0.2)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


@pytest.fixture
def ur_ports_free(ur_lock: None) -> Callable[[str], None]:
    """check(host): skip the test unless the UR standard ports of host are free."""

    def check(host: str) -> None:
        why = _ports_free(host)
        if why:
            pytest.skip(why)

    return check


@pytest.fixture
def start_emulator(ur_lock: None) -> Iterator[Callable[..., EmulatorProcess]]:
    """start_emulator(host=..., **kwargs) -> a running EmulatorProcess, stopped after the test."""
    started: list[EmulatorProcess] = []

    def start(host: str = "127.0.0.1", **kwargs: Any) -> EmulatorProcess:
        why = _ports_free(host)
        if why:
            pytest.skip(why)
        kwargs.setdefault("unlock_delay_s", 0.5)
        kwargs.setdefault("nice", -5)  # a controller is real-time; the test machine is shared
        emu = EmulatorProcess(host=host, **kwargs).start()
        started.append(emu)
        return emu

    yield start
    for emu in started:
        with contextlib.suppress(Exception):
            emu.stop()


@pytest.fixture
def emulator(start_emulator: Callable[..., EmulatorProcess]) -> EmulatorProcess:
    return start_emulator("127.0.0.1")
