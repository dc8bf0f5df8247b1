"""Fixtures: UR controller emulators on the standard ports (ur_rtde cannot choose them).

Only one test run may hold them: a file lock serialises every user of these fixtures on this
machine, and a port taken by someone else skips the test with the reason."""

from __future__ import annotations

import contextlib
import fcntl
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from sim.ur_emulator.ports import UR_LOCK, take_ur_lock, ur_ports_busy
from sim.ur_emulator.process import EmulatorProcess


@pytest.fixture
def ur_lock() -> Iterator[None]:
    """Hold the machine-wide lock of the UR standard ports (waits up to 5 min)."""
    with open(UR_LOCK, "w") as f:
        if not take_ur_lock(f, 300.0):
            pytest.skip(f"the UR emulator lock {UR_LOCK} is held by another run")
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


@pytest.fixture
def ur_ports_free(ur_lock: None) -> Callable[[str], None]:
    """check(host): skip the test unless the UR standard ports of host are free."""

    def check(host: str) -> None:
        why = ur_ports_busy(host)
        if why:
            pytest.skip(why)

    return check


@pytest.fixture
def start_emulator(ur_lock: None) -> Iterator[Callable[..., EmulatorProcess]]:
    """start_emulator(host=..., **kwargs) -> a running EmulatorProcess, stopped after the test."""
    started: list[EmulatorProcess] = []

    def start(host: str = "127.0.0.1", **kwargs: Any) -> EmulatorProcess:
        why = ur_ports_busy(host)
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
