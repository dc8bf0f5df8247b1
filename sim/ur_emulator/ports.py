"""The UR standard ports on a host and the machine-wide lock that lets one UR controller
emulator at a time own them (a SITL run's sim service, `rockwalk sitl`'s check, tests/ur)."""

from __future__ import annotations

import fcntl
import socket
import time
from typing import IO

UR_LOCK = "/tmp/rockwalk-ur-emulator.lock"
UR_PORTS = (30004, 29999, 30003)  # RTDE, dashboard, script


def ur_ports_busy(host: str) -> str | None:
    """Why the UR standard ports of host cannot be served here, or None if they are free."""
    for port in UR_PORTS:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as e:
            return (f"{host}:{port} is busy ({e.strerror}): another UR emulator, controller or "
                    "test run (tests/ur) uses it; stop it and retry")
        finally:
            s.close()
    return None


def take_ur_lock(f: IO[str], timeout_s: float, poll_s: float = 0.2) -> bool:
    """Take the lock on the open file f of UR_LOCK, waiting up to timeout_s for another run to
    release it; False if it was held all that time."""
    t_end = time.monotonic() + timeout_s
    while True:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            if time.monotonic() > t_end:
                return False
            time.sleep(poll_s)
