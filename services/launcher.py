"""The launcher: the services of a deployment as supervised processes.

Start order: the router first (and its port accepting), then the others in file order; a
service that exits unexpectedly is restarted with exponential backoff (0.5 s doubling to 10 s,
reset after 10 s of good running); shutdown is ordered (the live server first so that no
operator command arrives during it, the planner next so the robots hold, the robots next so
they finish on a live emulator, then the world and the sensor bridges, the logger and the
router last), SIGTERM then SIGKILL after a grace period. All output goes to one stream, each
line prefixed with its service's name.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from services.config import Deployment

STOP_ORDER = ("viz", "planner", "estimator", "robot", "sim", "mocap", "imu", "logger", "router")


def stop_groups(procs: list[Proc]) -> list[list[Proc]]:
    """The processes in shutdown order, one group per kind; a kind STOP_ORDER does not name
    stops just before the logger, so that no service is ever left running."""
    rank = {k: i for i, k in enumerate(STOP_ORDER)}
    late = rank["logger"] - 0.5
    kinds = sorted({p.kind for p in procs}, key=lambda k: rank.get(k, late))
    return [[p for p in procs if p.kind == k] for k in kinds]


def wait_port(endpoint: str, timeout: float = 10.0) -> bool:
    """Wait until tcp/HOST:PORT accepts connections."""
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, int(port)), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Proc:
    name: str
    kind: str
    restart: bool
    popen: subprocess.Popen | None = None
    restarts: int = 0
    backoff: float = 0.5
    t_started: float = 0.0
    next_start: float = 0.0
    exits: list[int] = field(default_factory=list)


class Launcher:
    """Supervise the services of a deployment (all, or `only` those named)."""

    def __init__(self, config: str | Path, dep: Deployment, out: IO[str] | None = None,
                 env: dict[str, str] | None = None, only: list[str] | None = None,
                 on_line: Callable[[str, str], None] | None = None) -> None:
        self.config = str(Path(config).resolve())  # the services run in the repository
        self.dep = dep
        self.out = out or sys.stdout
        self.env = {**os.environ, **(env or {})}
        self.procs = [Proc(s.name, s.kind, s.restart) for s in dep.services.values()
                      if only is None or s.name in only]
        self.procs.sort(key=lambda p: p.kind != "router")
        self._lock = threading.Lock()
        self._stopping = False
        self._thread: threading.Thread | None = None
        self.on_line = on_line

    def proc(self, name: str) -> Proc:
        return next(p for p in self.procs if p.name == name)

    def _spawn(self, p: Proc) -> None:
        cmd = [sys.executable, "-u", "-m", "cli.main", "service", p.name, "--config", self.config]
        p.popen = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                   text=True, bufsize=1, env=self.env,
                                   cwd=str(Path(__file__).resolve().parent.parent))
        p.t_started = time.monotonic()
        threading.Thread(target=self._pump, args=(p.name, p.popen.stdout), daemon=True).start()

    def _pump(self, name: str, stream: IO[str]) -> None:
        for line in stream:
            with self._lock:
                self.out.write(f"[{name:>10}] {line}")
                self.out.flush()
            if self.on_line:
                self.on_line(name, line)

    def emit(self, text: str) -> None:
        with self._lock:
            self.out.write(f"[{'launch':>10}] {text}\n")
            self.out.flush()

    def start(self) -> None:
        for p in self.procs:
            self._spawn(p)
            if p.kind == "router" and not wait_port(self.dep.router):
                raise RuntimeError(f"the router did not open {self.dep.router}")
        self._thread = threading.Thread(target=self._supervise, daemon=True)
        self._thread.start()

    def _supervise(self) -> None:
        while not self._stopping:
            now = time.monotonic()
            for p in self.procs:
                if self._stopping:
                    break
                if p.popen is None:
                    if now >= p.next_start:
                        self.emit(f"restarting {p.name} (restart {p.restarts})")
                        self._spawn(p)
                    continue
                rc = p.popen.poll()
                if rc is None:
                    if now - p.t_started > 10.0:
                        p.backoff = 0.5
                    continue
                p.exits.append(rc)
                p.popen = None
                if not p.restart:
                    self.emit(f"{p.name} exited ({rc}); not restarted")
                    p.next_start = float("inf")
                    continue
                p.restarts += 1
                p.next_start = now + p.backoff
                self.emit(f"{p.name} exited ({rc}); restart in {p.backoff:.1f} s")
                p.backoff = min(p.backoff * 2.0, 10.0)
            time.sleep(0.05)

    def running(self, name: str) -> bool:
        p = self.proc(name)
        return p.popen is not None and p.popen.poll() is None

    def stop(self, grace: float = 5.0) -> None:
        self._stopping = True
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for group in stop_groups(self.procs):
            group = [p for p in group if p.popen is not None]
            for p in group:
                if p.popen.poll() is None:
                    p.popen.send_signal(signal.SIGTERM)
            for p in group:
                try:
                    p.popen.wait(timeout=grace)
                except subprocess.TimeoutExpired:
                    self.emit(f"{p.name} did not stop in {grace} s: SIGKILL")
                    p.popen.kill()
                    p.popen.wait()

    def run_forever(self) -> int:
        stop = threading.Event()

        def on_signal(*_) -> None:
            stop.set()

        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
        self.start()
        self.emit(f"running {', '.join(p.name for p in self.procs)} (router {self.dep.router})")
        stop.wait()
        self.emit("stopping")
        self.stop()
        return 0
