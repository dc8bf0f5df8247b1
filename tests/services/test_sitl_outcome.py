"""`rockwalk sitl` runs made to fail: each exits 1 with one line on stderr saying why, and its
report.json's outcome says the same. The planner SIGKILLed mid-walk and a robot that never
gets ready run with sim robots (short); a vehicle that lands mid-walk flies PX4 (slow)."""

from __future__ import annotations

import json
import threading
import tomllib
from pathlib import Path

import pytest
import tomli_w

from cli.commands import sitl
from cli.commands.sitl import config_for, run_sitl
from cli.main import build_parser


def _run_cli(monkeypatch, capsys, setting: str, robot_type: str, duration: float, out: Path,
             **faults) -> tuple[int, str, dict]:
    """`rockwalk sitl` (its run(): exit status and stderr) with fault injection passed to the
    run; returns (status, the last stderr line, report.json)."""
    real = run_sitl

    def with_faults(*a, **kw):
        cb, outer = faults.get("progress_cb"), kw.get("progress_cb")
        if cb is not None:
            kw["progress_cb"] = lambda f: (cb(f), outer(f) if outer else None)
        return real(*a, **kw, **{k: v for k, v in faults.items() if k != "progress_cb"})

    monkeypatch.setattr(sitl, "run_sitl", with_faults)
    which = ["--config", setting] if setting.endswith(".toml") else ["--setting", setting]
    args = build_parser().parse_args(["sitl", *which, "--robot-type", robot_type,
                                      "--duration", str(duration), "--out", str(out),
                                      "--json"])  # the arguments as the CLI parses them
    rc = sitl.run(args)
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    return rc, err[-1] if err else "", json.loads((out / "report.json").read_text())


@pytest.mark.sitl
def test_planner_killed_mid_walk_exits_1_and_says_why(tmp_path, monkeypatch, capsys) -> None:
    # killed 8 WALK steps in; 10 s left for the restarted planner to come up (~4 s) and say
    # it restarted in its health
    rc, line, rep = _run_cli(monkeypatch, capsys, "single-arm-caging", "sim", 26.0, tmp_path,
                             kill=[(16.0, "planner")])
    assert rc == 1
    assert rep["outcome"] == "aborted", rep["outcome_reason"]
    assert rep["restarts"]["planner"] >= 1 and rep["steps"] >= 1
    assert rep["outcome_reason"].startswith("aborted: the planner restarted in ")
    assert line == f"rockwalk sitl: {rep['outcome_reason']}"
    assert "outcome: aborted" in (tmp_path / "report.md").read_text()


@pytest.mark.sitl
def test_a_robot_that_never_gets_ready_exits_1_and_says_why(tmp_path, monkeypatch,
                                                           capsys) -> None:
    raw = tomllib.loads(config_for("single-arm-caging").read_text())
    robot = raw["services"]["robot-arm0"]  # the field's arm, as a sim robot that never gets ready
    robot["robot_type"] = "sim"
    robot.setdefault("params", {})["backend"] = {"fault": "not_ready"}
    cfg = tmp_path / "never-ready.toml"
    cfg.write_text(tomli_w.dumps(raw))
    out = tmp_path / "run"
    rc, line, rep = _run_cli(monkeypatch, capsys, str(cfg), "as-configured", 30.0, out)
    assert rc == 1
    assert rep["outcome"] == "no_walk" and rep["steps"] == 0
    why = rep["outcome_reason"]
    assert why.startswith("no walk: robot(s) not ok within"), why
    assert "arm0" in why and "not_ready" in why
    assert line == f"rockwalk sitl: {why}"
    assert rep["phases"] and set(rep["phases"]) == {"IDLE"}  # the gait never started
    assert rep["wall_s"] < 90.0  # no 30 s of walking waited for


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(400)
def test_a_vehicle_that_lands_mid_walk_exits_1_and_says_why(tmp_path, monkeypatch,
                                                          capsys) -> None:
    """quad1's commander lands it on its own (a failsafe) during the gait: its state says not
    ok at once (PX4 left offboard), the gait aborts, both vehicles end on the ground."""
    pytest.importorskip("mavsdk")
    from services.sim import PX4_FAULTS

    landed = threading.Event()

    def progress(frac: float) -> None:
        if frac * 20.0 >= 5.5 and not landed.is_set():
            (tmp_path / PX4_FAULTS).write_text(json.dumps({"quad1": {"land": True}}))
            landed.set()

    rc, line, rep = _run_cli(monkeypatch, capsys, "dual-quad-cable", "as-configured", 20.0,
                             tmp_path, progress_cb=progress)
    assert landed.is_set() and rc == 1
    assert rep["outcome"] == "aborted", rep["outcome_reason"]
    assert any("robot quad1" in r for r in rep["abort_reasons"]), rep["abort_reasons"]
    assert rep["outcome_reason"].startswith("aborted: robot quad1 ")
    assert line == f"rockwalk sitl: {rep['outcome_reason']}"
    for rid in ("quad0", "quad1"):
        rb = rep["robots"][rid]
        assert rb["flew"] and not rb["final_in_air"] and not rb["final_armed"], (rid, rb)
