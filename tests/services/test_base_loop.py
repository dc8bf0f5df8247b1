"""services/base.py: the service loop takes its messages even while it runs behind its ticks."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

from services.base import ServiceBase


class _SlowTicks(ServiceBase):
    """Each tick takes 1.5 periods (a world starved of CPU): the loop is always behind."""

    kind = "test"
    tick_hz = 200.0

    def __init__(self) -> None:
        super().__init__(None, SimpleNamespace(name="slow"))  # type: ignore[arg-type]
        self.handled: list[float] = []
        self.ticks = 0

    def handle(self, key: str, msg: float) -> None:
        self.handled.append(msg)

    def tick(self, now: float) -> None:
        self.ticks += 1
        time.sleep(1.5 / self.tick_hz)


def test_a_service_behind_its_ticks_still_takes_every_message() -> None:
    svc = _SlowTicks()
    loop = threading.Thread(target=svc._loop, daemon=True)
    loop.start()
    sent = 0
    try:
        for k in range(100):   # robot states at 100 Hz for 1 s
            svc.enqueue("rw/1/robot/arm0/state", float(k))
            sent += 1
            time.sleep(0.01)
        time.sleep(0.1)
    finally:
        svc.request_stop()
        loop.join(timeout=5.0)
    assert svc.ticks > 20   # it ticked, always late
    # a loop that only reads its queue while ahead of its ticks took none of them
    assert len(svc.handled) == sent and svc.handled == sorted(svc.handled)
