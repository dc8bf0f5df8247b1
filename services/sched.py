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

A realtime service is also guarded against spinning (a driver's busy wait, a loop gone
wrong), which would hold a core against everything outside the chain: on a 2-core host the
world, the launcher and the logger. Two ways to see it, either of which drops every thread of
the process to the time-sharing class, said and counted:
- a thread that runs `RT_SPIN_S` of CPU without blocking gets SIGXCPU (RLIMIT_RTTIME; native
  code that never sleeps). If even the handler cannot run, the kernel kills the process at
  `RT_SPIN_KILL_S` and the launcher restarts it;
- the process using more than `RT_SHARE_MAX` of a core over `RT_SHARE_WINDOW_S` (a Python
  loop, which yields the GIL and so blocks now and then). A service of the chain uses a few
  tens of percent; the world is exempt (stepping the DAE is its job). The watch runs at the
  top SCHED_FIFO priority, so a spinner on its own core cannot hold it off.
Whichever guard fires first demotes; the other then stays quiet.
"""

from __future__ import annotations

import os
import resource
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

DEFAULT_BY_KIND = {"logger": "background", "sim": "high", "viz": "background"}
# kinds that must never compete with the chain: only normal or background
OUT_OF_CHAIN = ("viz",)
RT_SPIN_S = 1.0  # CPU without blocking after which a realtime thread counts as spinning
RT_SPIN_KILL_S = 10.0  # the kernel's SIGKILL when the demotion itself could not run
RT_SHARE_MAX = 0.7  # of one core, sustained over RT_SHARE_WINDOW_S
RT_SHARE_WINDOW_S = 5.0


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


WARM_UP_NICE = 10  # a realtime or high service's warm-up: time-sharing at nice -10


def warm_up_priority(p: Priority) -> str:
    """The class a service's warm-up (loading or compiling its kernels) runs in: time-sharing,
    so a cold cache's tens of seconds of compiling never preempt the chain, but for a service
    that will be realtime or high at nice -WARM_UP_NICE: at nice 0 the planner's warm-up got
    ~7 % of a core beside two emulated UR controllers (nice -15) and took a minute."""
    if p.policy not in ("realtime", "high"):
        return "normal"
    return apply_priority(Priority("high", WARM_UP_NICE))


def demote_all_threads() -> int:
    """Every thread of this process to the time-sharing class (nice unchanged); how many were
    realtime."""
    n = 0
    for tid in os.listdir("/proc/self/task"):
        try:
            if os.sched_getscheduler(int(tid)) in (os.SCHED_FIFO, os.SCHED_RR):
                os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))
                n += 1
        except (ProcessLookupError, PermissionError, OSError):
            pass  # a thread that ended meanwhile
    return n


def guard_realtime(on_spin: Callable[[str, int], None], spin_s: float = RT_SPIN_S,
                   kill_s: float = RT_SPIN_KILL_S, share_max: float | None = RT_SHARE_MAX,
                   window_s: float = RT_SHARE_WINDOW_S) -> str:
    """Arm the spin guards of a realtime process (see the module's docstring); call it from
    the main thread. `on_spin(why, n)` is called after n threads were demoted; `share_max`
    None leaves the CPU-share guard off. Returns what is in effect."""
    once = threading.Lock()  # taken by the first guard to fire, never released

    def demote(why: str) -> None:  # once: the other guard may fire on the same spin
        if once.acquire(blocking=False):
            on_spin(why, demote_all_threads())

    def handler(signum: int, frame: object) -> None:
        demote(f"a thread ran {spin_s:g} s without blocking")

    time.sleep(0.001)  # a blocking wait resets this thread's count of realtime CPU
    try:
        signal.signal(signal.SIGXCPU, handler)
        resource.setrlimit(resource.RLIMIT_RTTIME, (int(spin_s * 1e6), int(kill_s * 1e6)))
    except (ValueError, OSError) as e:  # not the main thread, or the hard limit is lower
        return f"no spin guard ({e})"
    if share_max is None:
        return f"spin guard {spin_s:g} s"
    threading.Thread(target=_watch_share, args=(demote, share_max, window_s), daemon=True,
                     name="rt-share-guard").start()
    return f"spin guards {spin_s:g} s, {share_max:.0%} of a core over {window_s:g} s"


def _watch_share(demote: Callable[[str], None], share_max: float, window_s: float) -> None:
    # Above the process's own realtime threads: at their level a spinner on this thread's
    # core would hold it off until the spin ended, and the guard would come too late.
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO,
                              os.sched_param(os.sched_get_priority_max(os.SCHED_FIFO)))
    except (PermissionError, OSError):
        pass  # the process's own class: still a guard on a host with a free core
    step = window_s / 5
    samples = [(time.monotonic(), time.process_time())]
    while True:
        time.sleep(step)
        samples.append((time.monotonic(), time.process_time()))
        samples = samples[-6:]
        (t0, c0), (t1, c1) = samples[0], samples[-1]
        if t1 - t0 >= window_s * 0.99 and (c1 - c0) / (t1 - t0) > share_max:
            demote(f"the process used {(c1 - c0) / (t1 - t0):.0%} of a core for "
                   f"{t1 - t0:.0f} s")
            return
