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
