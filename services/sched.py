"""CPU scheduling of a service process: the latency chain (sensor bridge -> estimator ->
planner -> robot, the router between them) first, the SITL world next, the logger last.

A service's `priority` (deployment file, per service) is one of
- `realtime[:N]`: SCHED_FIFO at priority N (1-99, default 10). Needs CAP_SYS_NICE (root, or
  `cap_add: [SYS_NICE]` in compose); without it the service falls back to `normal` and says so.
  A FIFO task runs as soon as its message arrives instead of waiting for a busy neighbour's
  time slice: on a loaded 2-core host this is what keeps the setpoint latency's tail short.
- `high[:N]`: the time-sharing class at nice -N (default 10; needs CAP_SYS_NICE, else normal):
  a large share of the CPU against other programs without preempting the realtime chain (the
  SITL world's default; a world file may ask for `realtime:N` below the chain instead: it
  stands in for hardware, so nothing outside the chain may starve it, and it must not delay
  the chain either).
- `normal`: the default time-sharing class.
- `background[:N]`: nice N (default 10): runs when nothing else wants the CPU (the logger:
  its writer batches, so a late wake-up costs nothing; the live server: a late frame is a
  dropped frame).
The policy is applied before the zenoh session opens, so zenoh's threads inherit it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

DEFAULT_BY_KIND = {"logger": "background", "sim": "high", "viz": "background"}
# kinds that must never compete with the chain: only normal or background
OUT_OF_CHAIN = ("viz",)


class PriorityError(ValueError):
    """A `priority` value that is not realtime[:N], normal or background[:N]."""


@dataclass(frozen=True)
class Priority:
    policy: str  # realtime | normal | background
    level: int = 0

    def __str__(self) -> str:
        return self.policy if self.policy == "normal" else f"{self.policy}:{self.level}"


def parse_priority(text: str, kind: str = "") -> Priority:
    """`priority` as written in a deployment ('' -> the kind's default)."""
    text = (text or DEFAULT_BY_KIND.get(kind, "normal")).strip()
    name, _, arg = text.partition(":")
    if name not in ("realtime", "high", "normal", "background"):
        raise PriorityError(f"'{text}' is not realtime[:1-99], high[:1-20], normal or "
                            "background[:1-19]")
    if kind in OUT_OF_CHAIN and name in ("realtime", "high"):
        raise PriorityError(f"'{text}': a {kind} service runs out of the realtime chain "
                            "(normal or background[:1-19])")
    if name == "normal":
        if arg:
            raise PriorityError(f"'{text}': normal takes no level")
        return Priority("normal")
    default, lo, hi = {"realtime": (10, 1, 99), "high": (10, 1, 20)}.get(name, (10, 1, 19))
    try:
        level = int(arg) if arg else default
    except ValueError:
        raise PriorityError(f"'{text}': the level must be an integer") from None
    if not lo <= level <= hi:
        raise PriorityError(f"'{text}': the {name} level must be in {lo}..{hi}")
    return Priority(name, level)


def apply_priority(p: Priority) -> str:
    """Apply p to the calling thread (and so to every thread it starts afterwards); returns
    what is in effect, e.g. 'realtime:10', or 'normal (realtime refused: ...)'."""
    if p.policy == "realtime":
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(p.level))
            return str(p)
        except (PermissionError, OSError) as e:
            return (f"normal (realtime refused: {e.strerror or e}; run as root or add "
                    "CAP_SYS_NICE)")
    if p.policy == "background":
        os.nice(p.level)
        return str(p)
    if p.policy == "high":
        try:
            os.setpriority(os.PRIO_PROCESS, 0, -p.level)
            return str(p)
        except (PermissionError, OSError) as e:
            return (f"normal (high refused: {e.strerror or e}; run as root or add "
                    "CAP_SYS_NICE)")
    return "normal"
