"""Run a controller emulator in its own process, with a small RPC pipe to inspect and fault it.

Why a process: ur_rtde's Python constructors (RTDEReceiveInterface, RTDEControlInterface) hold
the GIL while they wait for the controller, so an emulator thread in the client's interpreter
would never answer them. A real controller is another machine; here it is another process.
"""

from __future__ import annotations

import multiprocessing as mp
import threading
from typing import Any

import numpy as np


def _serve(conn: Any, kwargs: dict[str, Any]) -> None:

    from sim.ur_emulator.controller import URControllerEmulator

    nice = kwargs.pop("nice", None)
    if nice is not None:
        _time_sharing(int(nice))

    try:
        emu = URControllerEmulator(**kwargs).start()
    except OSError as e:
        conn.send(("error", f"{type(e).__name__}: {e}"))
        return
    conn.send(("ok", None))
    try:
        while True:
            try:
                method, args = conn.recv()
            except EOFError:
                break
            if method == "quit":
                conn.send(("ok", None))
                break
            try:
                if method == "get":
                    result: Any = _get(emu, args[0])
                else:
                    result = getattr(emu, method)(*args)
                conn.send(("ok", result))
            except Exception as e:  # noqa: BLE001 - returned to the caller
                conn.send(("error", f"{type(e).__name__}: {e}"))
    finally:
        emu.stop()


def _time_sharing(nice: int) -> None:
    """This process in the time-sharing class at `nice` (absolute), whatever it inherited.

    It stands in for a hard real-time controller on its own machine: ur_rtde reconnects (and
    restarts its script) after ~40 ms without data, so on a loaded machine it gets a large
    share. But not the realtime class of a world that runs there: tasks at one SCHED_FIFO level
    do not share a core, and two controllers ticking at 500 Hz kept the world itself off the
    CPU for seconds."""
    import os

    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError:  # no CAP_SYS_NICE: it keeps what it inherited
        pass


def _get(emu: Any, name: str) -> Any:
    with emu.lock:
        value = getattr(emu, name)
        if isinstance(value, np.ndarray):
            return value.copy()
        if isinstance(value, (list, dict, tuple)) or type(value).__name__ == "deque":
            return list(value) if not isinstance(value, dict) else dict(value)
        if False:
            return type(value)(value)
        return value


class EmulatorProcess:
    """A URControllerEmulator in a child process; `call(method, *args)`, `get(attribute)`."""

    def __init__(self, **kwargs: Any) -> None:
        self.kwargs = kwargs
        self._ctx = mp.get_context("spawn")
        self._conn, child = self._ctx.Pipe()
        self._proc = self._ctx.Process(target=_serve, args=(child, kwargs), daemon=True)
        self._lock = threading.Lock()

    def start(self, timeout: float = 20.0) -> EmulatorProcess:
        self._proc.start()
        if not self._conn.poll(timeout):
            self._proc.kill()
            raise RuntimeError("UR emulator process did not come up")
        status, msg = self._conn.recv()
        if status != "ok":
            self._proc.join(2.0)
            raise OSError(msg)
        return self

    def call(self, method: str, *args: Any) -> Any:
        with self._lock:
            self._conn.send((method, args))
            status, result = self._conn.recv()
        if status != "ok":
            raise RuntimeError(result)
        return result

    def get(self, name: str) -> Any:
        return self.call("get", name)

    def snapshot(self) -> Any:
        return self.call("snapshot")

    def stop(self) -> None:
        if self._proc.is_alive():
            try:
                self.call("quit")
            except (EOFError, OSError, BrokenPipeError, RuntimeError):
                pass
            self._proc.join(5.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(2.0)

    def __enter__(self) -> EmulatorProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
