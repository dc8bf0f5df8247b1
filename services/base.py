"""The service base: lifecycle, work queue, periodic tick, health at 1 Hz, clean stop.

Lifecycle: warm-up (`warm_up()`: every compiled kernel the service will use is compiled or
loaded from numba's cache, at normal priority and before the bus opens) -> start (open the bus,
`setup()` declares subscriptions) -> ready (liveliness token `rw/1/alive/<name>`, health state
"ready"; from here a kernel compiled or loaded is one the warm-up missed: a warning names it and
the health counts it, `late_kernels`) -> run (messages from zenoh threads are queued and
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
from services.sched import (
    RT_SHARE_MAX,
    apply_priority,
    guard_realtime,
    parse_priority,
    warm_up_priority,
)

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
        self.warmup: Any = None  # services.kernels.WarmUp of the last run
        self._kernels: Any = None  # the kernel signatures at ready (services.kernels)
        self._late_watch: Any = None

    # --- hooks -------------------------------------------------------------------------------
    def warm_up(self) -> dict | None:
        """Run the service's per-message computation on synthetic data of the real types (the
        pure packages' warm-ups, with this deployment's objects and configs), so every
        compiled kernel it will use is compiled or loaded before ready. Runs before the bus
        opens: no I/O here. Returns what it did, for the log (None: nothing to warm)."""
        return None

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
        self._check_kernels()
        if self.bus is not None:
            self.bus.put(Keys.health(self.name), self.health())

    def request_stop(self, *_: Any) -> None:
        self.stop_event.set()

    def open_bus(self) -> Bus:
        mode = self.bus_mode
        return Bus(open_session(self.dep.bus(mode)), self.name)

    def run_warm_up(self) -> Any:
        """warm_up() timed, with the kernels it brought in (services.kernels.WarmUp), logged."""
        from services import kernels

        self.warmup = kernels.timed_warm_up(self.warm_up)
        if self.warmup.signatures or self.warmup.detail:
            self.log.info("warm-up: %s", self.warmup.summary())
        return self.warmup

    def _watch_kernels(self) -> None:
        """From ready on: every kernel signature compiled or loaded is a late one."""
        from services import kernels

        self._kernel_table = kernels.dispatchers()
        self._kernel_modules = len(sys.modules)
        self._kernels = kernels.signatures()
        self._kernel_count = sum(len(s) for s in self._kernels.values())
        if self._late_watch is None:
            self._late_watch = kernels.CompileWatch(on_compile=self._late_compile).__enter__()

    def _late_compile(self, c: Any) -> None:
        """numba compiled a kernel after ready (in the compiling thread): say how long the
        service stood still for it."""
        self.count("late_compile_ms", int(c.seconds * 1e3))
        self.log.warning("compiled %s%s after ready: %.2f s", c.kernel, c.args, c.seconds)

    def _check_kernels(self) -> None:
        """At each health tick: name any kernel signature that appeared since ready (a cheap
        count first; the table of kernels is rebuilt only when modules were imported)."""
        if self._kernels is None:
            return
        from services import kernels

        if len(sys.modules) != self._kernel_modules:
            self._kernel_table = kernels.dispatchers()
            self._kernel_modules = len(sys.modules)
        n = sum(len(d.overloads) for d in self._kernel_table.values())
        if n == self._kernel_count:
            return
        now = kernels.signatures()
        late = kernels.new_signatures(self._kernels, now)
        self._kernels = now
        self._kernel_count = sum(len(s) for s in now.values())
        if late:
            self.count("late_kernels", len(late))
            self.log.warning("kernel(s) compiled or loaded after ready (the warm-up misses "
                             "them): %s", ", ".join(late))

    def _on_spin(self, why: str, demoted: int) -> None:
        """A spin guard fired (services/sched.py): this process held a core at realtime."""
        self.count("realtime_spins")
        if demoted:
            self.sched = f"normal (demoted from realtime: {why})"
            self.log.warning("realtime spin: %s; %d thread(s) moved to the time-sharing class "
                             "so the machine keeps running (a bug to report)", why, demoted)

    # --- lifecycle ---------------------------------------------------------------------------
    def run(self) -> int:
        # zenoh's callback threads need the GIL to enqueue: a short switch interval keeps a
        # busy main thread from delaying them by the default 5 ms (the bus latency's p99)
        sys.setswitchinterval(0.0005)
        # in the time-sharing class and before the session: compiling on a cold cache takes
        # tens of seconds of CPU, which must not starve the machine nor delay the bus; but
        # not at nice 0 either when the service will be realtime (warm_up_priority)
        prio = getattr(self.svc, "priority", None)  # a hand-built Service may lack it
        prio = prio or parse_priority("", self.kind)
        warm_up_priority(prio)
        self.run_warm_up()
        # before the session opens: zenoh's threads inherit the scheduling policy
        self.sched = apply_priority(prio)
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
            self._watch_kernels()
            self.bus.liveliness_token(self.name)
            self.state = "ready"
            self.log.info("ready (%s, pid %d, scheduling %s)", self.svc.backend or
                          self.svc.robot_type or self.kind, os.getpid(), self.sched)
            self.publish_health()
            # armed once ready: a setup that computes for a second at realtime is no spin
            if self.sched.startswith("realtime") and \
                    threading.current_thread() is threading.main_thread():
                guard_realtime(self._on_spin,
                               share_max=None if self.kind == "sim" else RT_SHARE_MAX)
            self._loop()
        finally:
            self.state = "stopping"
            try:
                self.teardown()
                self.publish_health()
            finally:
                if self._late_watch is not None:
                    self._late_watch.__exit__()
                    self._late_watch = None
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
            try:
                # behind its ticks (a tick longer than the period) the service still takes
                # its messages: a world a few ticks late would otherwise stop hearing the
                # robots and drive C from their states of half a second ago
                key, msg = q.get(timeout=timeout) if timeout > 0 else q.get_nowait()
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
