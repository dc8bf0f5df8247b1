"""services/sched.py: a service's CPU scheduling from its deployment `priority`."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from services.config import ConfigError, load_deployment
from services.sched import Priority, PriorityError, parse_priority
from services.sitl import SETTINGS

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(("text", "kind", "want"), [
    ("", "planner", Priority("normal")),
    ("", "logger", Priority("background", 10)),
    ("realtime", "robot", Priority("realtime", 10)),
    ("realtime:42", "robot", Priority("realtime", 42)),
    ("background:5", "logger", Priority("background", 5)),
    ("normal", "logger", Priority("normal")),
    ("", "sim", Priority("high", 10)),
    ("high:5", "sim", Priority("high", 5)),
])
def test_priority_values(text: str, kind: str, want: Priority) -> None:
    assert parse_priority(text, kind) == want


@pytest.mark.parametrize("text", ["fast", "realtime:0", "realtime:100", "realtime:x",
                                  "background:20", "normal:3", "high:0", "high:21"])
def test_bad_priorities_are_refused(text: str) -> None:
    with pytest.raises(PriorityError):
        parse_priority(text)


def test_high_lowers_the_niceness_when_allowed() -> None:
    out = _in_child("""
        import os
        from services.sched import Priority, apply_priority
        print(apply_priority(Priority("high", 7)))
        print(os.getpriority(os.PRIO_PROCESS, 0))
    """).splitlines()
    if out[0] == "high:7":
        assert int(out[1]) == -7
    else:
        assert out[0].startswith("normal (high refused:")


def test_a_bad_priority_in_a_deployment_names_the_field(tmp_path: Path) -> None:
    f = tmp_path / "d.toml"
    f.write_text('[services.planner]\nkind = "planner"\npriority = "urgent"\n')
    with pytest.raises(ConfigError, match=r"services\.planner\.priority: 'urgent'"):
        load_deployment(f)


def _in_child(code: str) -> str:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT,
                          capture_output=True, text=True, timeout=60, check=True).stdout.strip()


def test_background_lowers_the_process_and_its_later_threads() -> None:
    out = _in_child("""
        import os, threading
        from services.sched import apply_priority, parse_priority
        print(apply_priority(parse_priority("background:7")))
        box = []
        t = threading.Thread(target=lambda: box.append(os.getpriority(os.PRIO_PROCESS, 0)))
        t.start(); t.join()
        print(os.getpriority(os.PRIO_PROCESS, 0), box[0])
    """).splitlines()
    base = os.getpriority(os.PRIO_PROCESS, 0)
    assert out[0] == "background:7"
    assert out[1].split() == [str(min(base + 7, 19))] * 2


def test_realtime_is_fifo_when_allowed_and_says_why_when_not() -> None:
    out = _in_child("""
        import os, threading
        from services.sched import apply_priority, parse_priority
        print(apply_priority(parse_priority("realtime:12")))
        box = []
        t = threading.Thread(target=lambda: box.append(os.sched_getscheduler(0)))
        t.start(); t.join()
        print(os.sched_getscheduler(0) == os.SCHED_FIFO, box[0] == os.SCHED_FIFO,
              os.sched_getparam(0).sched_priority)
    """).splitlines()
    if out[0] == "realtime:12":
        assert out[1].split() == ["True", "True", "12"]  # threads started later inherit it
    else:
        assert out[0].startswith("normal (realtime refused:") and "CAP_SYS_NICE" in out[0]
        assert out[1].split()[:2] == ["False", "False"]


@pytest.mark.parametrize("setting", SETTINGS)
def test_the_deployments_put_the_latency_chain_first_and_the_world_outside_it(setting,
                                                                               tmp_path) -> None:
    """The field file asks for realtime on the whole chain (sensor bridge, estimator, planner,
    robots); its SITL keeps that, runs the embedded router in the same class and the world
    (the emulators) outside it: below it in the same class as its world file says, or at a
    high share of the time-sharing class."""
    from cli.commands.sitl import sitl_config

    p = tmp_path / "sitl.toml"
    p.write_text(sitl_config(setting)[0])
    dep = load_deployment(p)
    by_kind: dict[str, set[str]] = {}
    for s in dep.services.values():
        by_kind.setdefault(s.kind, set()).add(s.priority.policy)
    assert by_kind["logger"] == {"background"}
    world = next(s.priority for s in dep.services.values() if s.kind == "sim")
    chain = {s.priority.level for s in dep.services.values() if s.kind != "sim"
             and s.priority.policy == "realtime"}
    if "quad" in setting:  # the PX4 worlds: SCHED_FIFO, below the chain
        assert world.policy == "realtime" and world.level < min(chain), (world, chain)
    else:  # the UR worlds: a large time-sharing share (docs/services.md)
        assert world.policy == "high", world
    for kind in ("router", "estimator", "planner", "robot"):
        assert by_kind[kind] == {"realtime"}, kind
    assert by_kind.get("imu", {"realtime"}) == {"realtime"}
    assert by_kind.get("mocap", {"realtime"}) == {"realtime"}


SPIN_CHILD = """
    import os, threading, time
    import numba
    from services.sched import Priority, apply_priority, guard_realtime

    @numba.njit(nogil=True, cache=False)
    def native_spin(n):  # no GIL, no system call: what RLIMIT_RTTIME sees as spinning
        x = 88172645463325252
        for _ in range(n):
            x ^= (x << 13) & 0xFFFFFFFFFFFF
            x ^= x >> 7
        return x

    def python_spin(t_end):  # yields the GIL every switch interval: blocks now and then
        while time.monotonic() < t_end and not demoted:
            sum(range(200))

    native_spin(10)  # compiled before the realtime class
    if PIN:  # every thread on one core: the guard must preempt the spinner, not wait for it
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    got = apply_priority(Priority("realtime", 1))
    print(got)
    if got.startswith("realtime"):
        demoted = []
        print(guard_realtime(lambda why, n: demoted.append((why, n)), spin_s=0.3, kill_s=8.0,
                             share_max=SHARE, window_s=1.0))
        t0 = time.monotonic()
        policy = []
        def spin():
            policy.append(os.sched_getscheduler(0))
            native_spin(NATIVE) if NATIVE else python_spin(t0 + 4.0)
            policy.append(os.sched_getscheduler(0))
        th = threading.Thread(target=spin)
        th.start()
        while th.is_alive():
            th.join(0.05)  # the main thread blocks: only the spinner counts
        print(len(demoted) == 1 and demoted[0][1] >= 1, policy == [os.SCHED_FIFO, os.SCHED_OTHER])
        print(demoted[0][0] if demoted else "")
        print(round(time.monotonic() - t0, 2))
"""


@pytest.mark.parametrize(("native", "share", "pin", "why"), [
    (3_000_000_000, "None", False, "a thread ran 0.3 s without blocking"),
    (0, "0.5", False, "of a core for 1 s"),
    (0, "0.5", True, "of a core for 1 s"),
])
def test_a_spinning_realtime_thread_is_demoted_and_the_process_keeps_running(
        native: int, share: str, pin: bool, why: str) -> None:
    """The spin guards: native code spinning at SCHED_FIFO without blocking (RLIMIT_RTTIME's
    SIGXCPU), and a Python loop holding a core (the CPU-share watch), each get the whole
    process moved to the time-sharing class, once, and nothing dies; the share watch also when
    the spinner holds the very core the watch runs on."""
    code = (textwrap.dedent(SPIN_CHILD).replace("NATIVE", str(native))
            .replace("SHARE", share).replace("PIN", str(pin)))
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=60, check=True).stdout.strip().splitlines()
    if not out[0].startswith("realtime"):
        pytest.skip(f"realtime refused here: {out[0]}")
    assert out[1].startswith("spin guard")
    assert out[2] == "True True", out
    assert why in out[3]
    if not native:
        assert float(out[4]) < 3.9  # the demotion, not its own 4 s, ended the Python loop


def test_the_warm_up_of_a_realtime_service_runs_time_shared_at_high_niceness() -> None:
    out = _in_child("""
        import os
        from services.sched import parse_priority, warm_up_priority
        print(warm_up_priority(parse_priority("background:5")), os.getpriority(os.PRIO_PROCESS, 0))
        got = warm_up_priority(parse_priority("realtime:20"))
        print(got, os.sched_getscheduler(0) == os.SCHED_OTHER, os.getpriority(os.PRIO_PROCESS, 0))
    """).splitlines()
    assert out[0] == "normal 0"  # below normal only once it runs
    if out[1].startswith("normal (high refused"):
        pytest.skip(out[1])
    assert out[1] == "high:10 True -10"
