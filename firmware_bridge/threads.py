"""Scheduling of driver threads: calls that wait on their device out of the realtime class.

Some driver calls wait for the device's answer in a busy loop (ur_rtde's commands poll the
controller's state until it acknowledges). At SCHED_FIFO such a loop holds a core against every
time-sharing task, and when the device is emulated on the same host it starves the very
process it waits for: two arms stopping at once held both cores of a 2-core host for minutes.
`time_sharing()` runs such a call in the time-sharing class; the data pumps a driver starts
inside it can be given the caller's class back with `keep_class_of_new_threads()`.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

_REALTIME = (os.SCHED_FIFO, os.SCHED_RR)


def _tids() -> set[int]:
    return {int(t) for t in os.listdir("/proc/self/task")}


@contextlib.contextmanager
def time_sharing() -> Iterator[None]:
    """The block runs with the calling thread in the time-sharing class (nice unchanged); its
    realtime class, if it had one, is restored afterwards."""
    try:
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    except OSError:
        policy = os.SCHED_OTHER
    if policy not in _REALTIME:
        yield
        return
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        yield
        return
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, policy, param)


@contextlib.contextmanager
def keep_class_of_new_threads(policy: int, param: os.sched_param) -> Iterator[None]:
    """Threads started inside the block (a driver's receive pumps) get `policy`/`param`
    afterwards, whatever class the block itself ran in."""
    before = _tids()
    try:
        yield
    finally:
        if policy in _REALTIME:
            for tid in _tids() - before:
                with contextlib.suppress(OSError):
                    os.sched_setscheduler(tid, policy, param)


def current_class() -> tuple[int, os.sched_param]:
    """The calling thread's scheduling policy and parameter."""
    try:
        return os.sched_getscheduler(0), os.sched_getparam(0)
    except OSError:
        return os.SCHED_OTHER, os.sched_param(0)
