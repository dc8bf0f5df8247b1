"""Fixtures for the PX4 tests: free loopback ports, emulators that always stop, a raw MAVLink
client (pymavlink over UDP on 127.0.0.1) and a mocap feed from an emulator's truth."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim.px4_emulator import Px4Emulator


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture
def make_emulator() -> Iterator[Callable[..., Px4Emulator]]:
    made: list[Px4Emulator] = []

    def make(**kw: Any) -> Px4Emulator:
        port = kw.pop("client_port", None) or free_udp_port()
        emu = Px4Emulator(port, **kw).start()
        made.append(emu)
        return emu

    yield make
    for e in made:
        e.stop()


class RawClient:
    """A ground station made of pymavlink and a UDP socket listening on the client port."""

    def __init__(self, port: int, sysid: int = 250, compid: int = 190) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.peer: tuple[str, int] | None = None
        self.target = 1  # the vehicle's system id
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.msgs: list[tuple[float, Any]] = []
        self.lock = threading.Lock()
        self._run = True
        self._th = threading.Thread(target=self._rx, daemon=True)
        self._th.start()

    def write(self, buf: bytes) -> None:
        assert self.peer is not None, "no packet from the vehicle yet"
        self.sock.sendto(buf, self.peer)

    def _rx(self) -> None:
        while self._run:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            self.peer = addr
            for m in self.mav.parse_buffer(data) or []:
                with self.lock:
                    self.msgs.append((time.monotonic(), m))

    def wait(self, mtype: str, cond: Callable[[Any], bool] = lambda m: True,
             timeout: float = 5.0, since: float = 0.0) -> Any:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            with self.lock:
                for t, m in self.msgs:
                    if t >= since and m.get_type() == mtype and cond(m):
                        return m
            time.sleep(0.01)
        raise AssertionError(f"no {mtype} matching within {timeout} s")

    def command(self, cmd: int, *params: float, timeout: float = 2.0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        t = time.monotonic()
        self.mav.command_long_send(self.target, 1, cmd, 0, *p)
        ack = self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout, since=t)
        return int(ack.result)

    def close(self) -> None:
        self._run = False
        self._th.join(timeout=1.0)
        self.sock.close()


@pytest.fixture
def raw_client() -> Iterator[Callable[[int], RawClient]]:
    made: list[RawClient] = []

    def make(port: int) -> RawClient:
        c = RawClient(port)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


async def mocap_feed(emu: Px4Emulator, push: Callable[[float, np.ndarray, np.ndarray], None],
                     rate_hz: float = 100.0) -> None:
    """What a mocap system does for a vehicle: its true pose at rate_hz, until cancelled."""
    while True:
        s = emu.snapshot()
        push(s["t"], s["position"], s["quaternion"])  # stamped when it was sampled
        await asyncio.sleep(1.0 / rate_hz)


@pytest.fixture
def mocap() -> Callable[..., Any]:
    return mocap_feed


def run_bounded(coro: Any, timeout: float) -> Any:
    """asyncio.run with a hard bound: the test fails after `timeout` s, and a MAVSDK call still
    blocked in an executor thread cannot hang the process (asyncio.run would wait for it)."""
    from concurrent.futures import ThreadPoolExecutor

    loop = asyncio.new_event_loop()
    executor = ThreadPoolExecutor(max_workers=16, thread_name_prefix="px4-test")
    loop.set_default_executor(executor)
    try:
        return loop.run_until_complete(asyncio.wait_for(coro, timeout))
    finally:
        try:
            pending = [t for t in asyncio.all_tasks(loop) if not t.done()]
            for t in pending:
                t.cancel()
            if pending:
                loop.run_until_complete(asyncio.wait(pending, timeout=5.0))
            loop.run_until_complete(loop.shutdown_asyncgens())
        finally:
            executor.shutdown(wait=False, cancel_futures=True)
            loop.close()


@pytest.fixture
def arun() -> Callable[[Any, float], Any]:
    return run_bounded
