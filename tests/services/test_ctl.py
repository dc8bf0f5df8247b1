"""`rockwalk ctl` as a user runs it: a real process talking to the planner's queryables over a
real router, printing the planner's answer; bad input is a one-line error."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from services.bus import query_args, reply_json


def _ctl(router: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cli.main", "ctl", *args, "--router", router,
                           "--json"], capture_output=True, text=True, timeout=60)


def test_ctl_commands_reach_the_planner_and_print_its_answer(router, client):
    planner = client("planner")
    seen: list = []

    def on_query(q):
        cmd = str(q.key_expr).rsplit("/", 1)[-1]
        args = query_args(q)
        seen.append((cmd, args))
        if cmd == "start":
            reply_json(q, {"ok": False, "error": "start needs IDLE, phase is WALK"})
        else:
            reply_json(q, {"ok": True, "cmd": cmd, **args})

    planner.queryable("rw/1/ctl/planner/*", on_query)
    planner.liveliness_token("planner")
    time.sleep(0.3)
    r = _ctl(router, "heading", "30")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == {"ok": True, "cmd": "heading", "deg": 30.0}
    r = _ctl(router, "waypoint", "2,-1.5")
    assert json.loads(r.stdout) == {"ok": True, "cmd": "waypoint", "x": 2.0, "y": -1.5}
    r = _ctl(router, "start")  # a refusal is printed and exits 1
    assert r.returncode == 1 and json.loads(r.stdout)["ok"] is False
    r = _ctl(router, "alive")
    assert "planner" in json.loads(r.stdout)["alive"]
    assert [c for c, _ in seen] == ["heading", "waypoint", "start"]


@pytest.mark.parametrize("args, msg", [
    (("heading", "north"), "heading must be a number"),
    (("waypoint", "1"), "expected X,Y"),
    (("heading",), "needs a value"),
    (("stop", "3"), "takes no value"),
])
def test_ctl_bad_input_is_one_line_error(router, args, msg):
    r = _ctl(router, *args)
    assert r.returncode == 2 and msg in r.stderr and "Traceback" not in r.stderr


def test_ctl_without_planner_says_so(router):
    r = subprocess.run([sys.executable, "-m", "cli.main", "ctl", "status", "--router", router,
                        "--timeout", "0.5"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "is the service running" in r.stderr


def _stopping_planner(client, energy_at, idle_after: float):
    """A planner's status queryable: in STOP with the step energy energy_at(t) until
    idle_after s, then IDLE."""
    planner = client("planner")
    t0 = time.monotonic()

    def on_query(q):
        t = time.monotonic() - t0
        phase = "IDLE" if t >= idle_after else "STOP"
        reply_json(q, {"ok": True, "phase": phase, "energy": energy_at(t)})

    planner.queryable("rw/1/ctl/planner/status", on_query)
    time.sleep(0.3)


@pytest.mark.parametrize("decays, stopped", [(True, True), (False, False)],
                         ids=["damping-waits", "stuck-gives-up"])
def test_sitl_waits_for_a_slow_stop_while_the_rocking_dies_down(client, monkeypatch, decays,
                                                                stopped):
    """A STOP damped by the rolling loss alone takes longer than the usual wait: while the
    step energy keeps falling the wait is extended; a STOP that does not damp is given up."""
    from cli.commands import sitl

    monkeypatch.setattr(sitl, "STOP_WAIT_S", 1.0)
    monkeypatch.setattr(sitl, "STOP_EXTEND_S", 1.0)
    monkeypatch.setattr(sitl, "STOP_WAIT_MAX_S", 6.0)
    _stopping_planner(client, (lambda t: 0.1 * 0.8 ** t) if decays else (lambda t: 0.1),
                      idle_after=3.0)
    lines: list[str] = []
    t0 = time.monotonic()
    st = sitl.wait_stopped(client("sitl").session, lines.append)
    took = time.monotonic() - t0
    if stopped:
        assert st["phase"] == "IDLE" and 2.9 < took < 4.5
    else:
        assert st["phase"] == "STOP" and 0.9 < took < 2.0


def test_sitl_does_not_give_up_on_a_stop_while_the_object_is_raised(client, monkeypatch):
    """A STOP that ends just before the wait would: the wait goes on through RAISE (a few
    seconds) to IDLE, instead of leaving the gait in RAISE and the run judged aborted."""
    from cli.commands import sitl

    monkeypatch.setattr(sitl, "STOP_WAIT_S", 1.0)
    monkeypatch.setattr(sitl, "STOP_EXTEND_S", 1.0)
    monkeypatch.setattr(sitl, "STOP_WAIT_MAX_S", 6.0)
    planner = client("planner")
    t0 = time.monotonic()

    def on_query(q):
        t = time.monotonic() - t0
        phase = "STOP" if t < 0.8 else ("RAISE" if t < 2.5 else "IDLE")
        reply_json(q, {"ok": True, "phase": phase, "energy": 0.1})  # no damping to see

    planner.queryable("rw/1/ctl/planner/status", on_query)
    time.sleep(0.3)
    st = sitl.wait_stopped(client("sitl").session, [].append)
    assert st["phase"] == "IDLE", st
