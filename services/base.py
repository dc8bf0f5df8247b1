"""The service base: lifecycle, work queue, periodic tick, health at 1 Hz, clean stop.

Lifecycle: start (open the bus, `setup()` declares subscriptions) -> ready (liveliness token
`rw/1/alive/<name>`, health state "ready") -> run (messages from zenoh threads are queued and
handled here, one at a time, with `tick(now)` at `tick_hz`) -> stop on SIGTERM/SIGINT
(`teardown()`, health state "stopping", session closed). No service waits on another.
"""

from __future__ import annotations

import gc
import logging
import os
import queue
import signal
import sys
import threading
import time
from typing import Any

from services.bus import Bus, open_session
from services.config import Deployment, Service
from services.messages import HealthMsg, Keys
from services.sched import apply_priority, parse_priority

log = logging.getLogger("rockwalk.service")


def setup_logging(name: str) -> None:
    logging.basicConfig(
        level=os.environ.get("RW_LOG_LEVEL", "INFO"),
        format=f"%(asctime)s %(levelname)-7s {name}: %(message)s",
        datefmt="%H:%M:%S",
    )


class ServiceBase:
    """Subclasses set `kind` and `tick_hz` and override setup / handle / tick / teardown."""

    kind = ""
    tick_hz = 100.0
    bus_mode: str | None = None  # None: the deployment's [bus] mode

    def __init__(self, dep: Deployment, svc: Service) -> None:
        self.dep = dep
        self.svc = svc
        self.sched = "normal"
        self.name = svc.name
        self.log = logging.getLogger(f"rockwalk.{self.name}")
        self.queue: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self.stop_event = threading.Event()
        self.state = "starting"
        self.t_start = time.monotonic()
        self.bus: Bus | None = None
        self.deadline_misses = 0
        self.extra_counters: dict[str, int] = {}

    # --- hooks -------------------------------------------------------------------------------
    def setup(self) -> None:
        """Declare subscriptions, publishers, queryables."""

    def handle(self, key: str, msg: Any) -> None:
        """One queued message (main thread)."""

    def tick(self, now: float) -> None:
        """Periodic work at tick_hz (main thread)."""

    def teardown(self) -> None:
        """Clean stop (main thread)."""

    # --- helpers -----------------------------------------------------------------------------
    def enqueue(self, key: str, msg: Any) -> None:
        """The subscription handler: runs on a zenoh thread, so it only enqueues."""
        self.queue.put((key, msg))

    def count(self, name: str, n: int = 1) -> None:
        self.extra_counters[name] = self.extra_counters.get(name, 0) + n

    def health(self) -> HealthMsg:
        c = self.bus.counters if self.bus else {}
        return HealthMsg(
            t_meas=time.monotonic(), service=self.name, kind=self.kind, state=self.state,
            pid=os.getpid(), uptime_s=time.monotonic() - self.t_start,
            msgs_in=c.get("msgs_in", 0), msgs_out=c.get("msgs_out", 0),
            decode_errors=c.get("decode_errors", 0), deadline_misses=self.deadline_misses,
            counters={**{k: v for k, v in c.items()
                         if k not in ("msgs_in", "msgs_out", "decode_errors")},
                      **self.extra_counters},
            sched=self.sched,
        )

    def publish_health(self) -> None:
        if self.bus is not None:
            self.bus.put(Keys.health(self.name), self.health())

    def request_stop(self, *_: Any) -> None:
        self.stop_event.set()

    def open_bus(self) -> Bus:
        mode = self.bus_mode
        return Bus(open_session(self.dep.bus(mode)), self.name)

    # --- lifecycle ---------------------------------------------------------------------------
    def run(self) -> int:
        # zenoh's callback threads need the GIL to enqueue: a short switch interval keeps a
        # busy main thread from delaying them by the default 5 ms (the bus latency's p99)
        sys.setswitchinterval(0.0005)
        # before the session opens: zenoh's threads inherit the scheduling policy
        prio = getattr(self.svc, "priority", None)  # a hand-built Service may lack it
        self.sched = apply_priority(prio or parse_priority("", self.kind))
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, self.request_stop)
            signal.signal(signal.SIGINT, self.request_stop)
        self.bus = self.open_bus()
        try:
            self.setup()
            # everything built so far lives for the whole run: keep it out of the collector's
            # full passes (long gen-2 pauses are a latency tail)
            gc.collect()
            gc.freeze()
            self.bus.liveliness_token(self.name)
            self.state = "ready"
            self.log.info("ready (%s, pid %d, scheduling %s)", self.svc.backend or
                          self.svc.robot_type or self.kind, os.getpid(), self.sched)
            self.publish_health()
            self._loop()
        finally:
            self.state = "stopping"
            try:
                self.teardown()
                self.publish_health()
            finally:
                self.bus.close()
                self.log.info("stopped")
        return 0

    def _loop(self) -> None:
        period = 1.0 / self.tick_hz
        now = time.monotonic()
        next_tick = now
        next_health = now + 1.0
        q = self.queue
        while not self.stop_event.is_set():
            timeout = next_tick - time.monotonic()
            if timeout > 0:
                try:
                    key, msg = q.get(timeout=timeout)
                    self.handle(key, msg)
                    for _ in range(5000):  # bounded, so ticks are never starved
                        key, msg = q.get_nowait()
                        self.handle(key, msg)
                except queue.Empty:
                    pass
            now = time.monotonic()
            if now >= next_tick:
                self.tick(now)
                next_tick += period
                if now - next_tick > 5 * period:  # fell behind: do not burst to catch up
                    next_tick = now + period
            if now >= next_health:
                self.publish_health()
                next_health += 1.0
