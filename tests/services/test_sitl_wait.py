"""`rockwalk sitl`'s wait for the gait to come back to IDLE after its stop (cli.commands.sitl
.wait_stopped): a status request that times out once is asked again, not taken for the end."""

from __future__ import annotations

import pytest

import services.bus
from cli.commands.sitl import STOP_WAIT_S, wait_stopped


def test_a_status_request_that_times_out_does_not_end_the_wait(monkeypatch) -> None:
    answers: list[dict | Exception] = [
        {"phase": "STOP", "energy": 0.2},
        TimeoutError("no answer on rw/1/ctl/planner/status within 1.0 s"),
        TimeoutError("no answer on rw/1/ctl/planner/status within 1.0 s"),
        {"phase": "RAISE", "energy": 0.01},
        {"phase": "IDLE", "energy": 0.0},
    ]
    asked: list[str] = []

    def fake_call(session, key, payload, timeout=3.0):  # noqa: ANN001 - the bus's signature
        asked.append(str(key))
        a = answers.pop(0)
        if isinstance(a, Exception):
            raise a
        return a

    monkeypatch.setattr(services.bus, "call", fake_call)
    monkeypatch.setattr("cli.commands.sitl.time.sleep", lambda s: None)
    st = wait_stopped(None, lambda line: None)
    assert st["phase"] == "IDLE"
    assert len(asked) == 5 and not answers


def test_the_wait_still_ends_at_its_deadline_when_the_planner_never_answers(
        monkeypatch) -> None:
    clock = [0.0]

    def fake_call(session, key, payload, timeout=3.0):  # noqa: ANN001
        clock[0] += timeout
        raise TimeoutError("no answer")

    monkeypatch.setattr(services.bus, "call", fake_call)
    monkeypatch.setattr("cli.commands.sitl.time.monotonic", lambda: clock[0])

    def fake_sleep(s: float) -> None:
        clock[0] += s

    monkeypatch.setattr("cli.commands.sitl.time.sleep", fake_sleep)
    assert wait_stopped(None, lambda line: None) == {}
    assert clock[0] == pytest.approx(STOP_WAIT_S, abs=2.0)
