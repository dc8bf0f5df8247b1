"""The PX4 SITL of dual-quad-cable (`rockwalk sitl --setting dual-quad-cable --robot-type px4`):
two paper-class quadrotors flown only through MAVSDK against the sim service's PX4 emulators,
coupled to the object by the cables. The flight sequence and its safety paths (slow, real time).
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest

from analysis.report import RunLog
from services.sim import PX4_FAULTS
from services.sitl import field_file

QUADS = ("quad0", "quad1")

pytestmark = [pytest.mark.slow, pytest.mark.sitl, pytest.mark.timeout(400)]


def _phases(log: RunLog, rid: str) -> list[str]:
    """The setpoint phases a robot was sent, in order, without repeats."""
    out: list[str] = []
    for sp in log.setpoint_rows[rid]:
        if not out or out[-1] != sp.get("phase"):
            out.append(sp.get("phase"))
    return out


def _ended_landed(log: RunLog, rid: str) -> bool:
    """The vehicle's last mocap pose (the emulator's truth) is on the ground."""
    poses = [d for d in _mocap(log, rid)]
    return bool(poses) and poses[-1]["position"][2] < 0.05


def _mocap(log: RunLog, rid: str) -> list[dict]:
    from services.mcaplog import iter_messages

    out = []
    for f in log.files:
        for m in iter_messages(f):
            if m.topic == f"rw/1/sensor/mocap/{rid}":
                out.append(json.loads(m.data))
    return out


def test_flight_sequence_takeoff_pretension_gait_slacken_land(tmp_path: Path) -> None:
    """Take-off, the slack formation, pre-tension, the gait with the cables carrying the object
    (thrust ~26 % as in the paper), stop during the tip-forward (RAISE), then slackening and
    landing: both vehicles end on the ground and disarmed; no setpoint ever jumps."""
    pytest.importorskip("mavsdk")
    from cli.commands.sitl import run_sitl

    rep = run_sitl("dual-quad-cable", None, 6.0, tmp_path)  # pre-tension 4 s, tip 2 s, stop
    on_disk = json.loads((tmp_path / "report.json").read_text())
    log = RunLog(tmp_path / "run.mcap")
    for rid in QUADS:
        rb = on_disk["robots"][rid]
        assert rb["type"] == "px4"
        assert rb["flew"] and not rb["final_armed"] and not rb["final_in_air"]
        assert _ended_landed(log, rid)
        # the cables carried the object: the paper's 25.9 / 26.9 %
        assert rb["thrust_samples"] > 100 and 24.0 < rb["thrust_pct_mean"] < 30.0
        assert rb["tracking_error_m_rms"] is not None
        ph = _phases(log, rid)
        assert ph[:2] == ["FORMATION", "PRETENSION"], ph
        assert "TIP_FORWARD" in ph and "RAISE" in ph, ph
        assert ph[-2:] == ["SLACKEN", "LAND"], ph
        # never a jump: consecutive setpoints at most max_speed (2 m/s) apart in time
        rows = log.setpoint_rows[rid]
        p = np.array([r["position"] for r in rows])
        t = np.array([r["deadline"] for r in rows])
        step = np.linalg.norm(np.diff(p, axis=0), axis=1)
        assert np.all(step <= 2.0 * np.diff(t) + 1e-3)
        # the tip-forward, with the cables taut, is tracked within a few cm
        from analysis.report import _tracking_error

        tip = [sp for sp in rows if sp.get("phase") == "TIP_FORWARD"]
        rms, n = _tracking_error(log.robot_states[rid], tip)
        assert n > 50 and rms < 0.05
    assert rep["phases"][-1] == "IDLE" and not rep["fell"]


def _deployment_without_planner_restart(tmp_path: Path) -> Path:
    text = field_file("dual-quad-cable").read_text()
    text = text.replace('[services.planner]\nkind = "planner"\n',
                        '[services.planner]\nkind = "planner"\nrestart = false\n')
    assert "restart = false" in text
    p = tmp_path / "deployment-src.toml"
    p.write_text(text)
    return p


def test_planner_killed_mid_walk_vehicles_hold_then_land(tmp_path: Path) -> None:
    """SIGKILL of the planner during the tip-forward (not restarted): each robot service's
    watchdog holds its vehicle within 0.3 s and lands it after 3 s; both end disarmed."""
    pytest.importorskip("mavsdk")
    from cli.commands.sitl import run_sitl

    run_sitl(str(_deployment_without_planner_restart(tmp_path)), None, 18.0, tmp_path,
             kill=[(5.5, "planner")])
    log = RunLog(tmp_path / "run.mcap")
    for rid in QUADS:
        states = log.robot_states[rid]
        t_last_sp = max(sp["t_pub"] for sp in log.setpoint_rows[rid])
        hold = [s for s in states if s.get("holding") and s["t_meas"] > t_last_sp]
        assert hold, "no hold after the planner died"
        assert 0.2 < hold[0]["t_meas"] - t_last_sp < 1.0
        landing = [s for s in states if s.get("watchdog") in ("land", "idle")
                   and s["t_meas"] > t_last_sp]
        assert landing and 2.5 < landing[0]["t_meas"] - t_last_sp < 5.0
        assert not states[-1]["armed"] and not states[-1]["in_air"]
        assert _ended_landed(log, rid)


def test_one_link_lost_mid_walk_the_other_holds_gait_aborts_both_land(tmp_path: Path) -> None:
    """quad1's radio is cut during the tip-forward: its state goes not ok, the gait aborts,
    quad0 holds (the abort's hold) and is landed by the flight plan, quad1 by PX4's own
    offboard-loss failsafe; both end on the ground."""
    pytest.importorskip("mavsdk")
    from cli.commands.sitl import run_sitl

    cut = threading.Event()

    def progress(frac: float) -> None:
        if frac * 20.0 >= 5.5 and not cut.is_set():
            (tmp_path / PX4_FAULTS).write_text(json.dumps({"quad1": {"link": False}}))
            cut.set()

    rep = run_sitl("dual-quad-cable", None, 20.0, tmp_path, progress_cb=progress)
    assert cut.is_set()
    assert "ABORT" in rep["phases"]
    assert any("quad1" in r for r in rep["abort_reasons"]), rep["abort_reasons"]
    log = RunLog(tmp_path / "run.mcap")
    assert _phases(log, "quad0")[-2:] == ["SLACKEN", "LAND"]
    assert not log.robot_states["quad0"][-1]["armed"]
    for rid in QUADS:
        assert _ended_landed(log, rid), rid


def test_sitl_walks_20_steps_with_two_quadrotors(tmp_path: Path) -> None:
    """The flagship walk: pre-tension, tip-forward, swing-up, >= 20 WALK steps, stop, raise,
    slacken, land, with the vehicles' feed-forward balancing the load of the current object
    state (planner.flight feedforward = "measured"); the object never falls, the vehicles carry
    it at ~27 % thrust, track their targets within 10 cm rms and end landed and disarmed."""
    pytest.importorskip("mavsdk")
    from cli.commands.sitl import run_sitl

    rep = run_sitl("dual-quad-cable", None, 60.0, tmp_path)  # 20 steps fit in 60 s
    assert rep["steps"] >= 20 and not rep["fell"], rep
    on_disk = json.loads((tmp_path / "report.json").read_text())
    ph = on_disk["phases"]  # STOP is skipped when the rocking is already below 2.5 deg
    assert "WALK" in ph and ph[-2:] == ["RAISE", "IDLE"], ph
    log = RunLog(tmp_path / "run.mcap")
    for rid in QUADS:
        rb = rep["robots"][rid]
        assert not rb["final_armed"] and not rb["final_in_air"]
        assert 24.0 < rb["thrust_pct_mean"] < 32.0
        assert rb["tracking_error_m_rms"] < 0.10
        assert _phases(log, rid)[-2:] == ["SLACKEN", "LAND"]
        assert _ended_landed(log, rid), rid


def test_sitl_single_quad_caging_walks_20_steps(tmp_path: Path) -> None:
    """single-quad-caging with one paper-class PX4 quadrotor (0.25 kg, 12.26 N, C on its
    U-shaped end-effector, the object's load fed forward): take-off 1 m behind the object,
    onto C, >= 20 WALK steps, stop, raise, land; the object never falls and rolls without
    slipping, the vehicle tilts against the load (thrust above its 20 % of hovering), tracks
    within 10 cm rms and ends landed and disarmed."""
    pytest.importorskip("mavsdk")
    from cli.commands.sitl import run_sitl

    rep = run_sitl("single-quad-caging", None, 60.0, tmp_path)
    assert rep["steps"] >= 20 and not rep["fell"], rep
    on_disk = json.loads((tmp_path / "report.json").read_text())
    assert "WALK" in on_disk["phases"] and on_disk["phases"][-2:] == ["RAISE", "IDLE"]
    rb = rep["robots"]["quad0"]
    assert rb["type"] == "px4" and not rb["final_armed"] and not rb["final_in_air"]
    assert rb["tracking_error_m_rms"] < 0.10
    assert 21.0 < rb["thrust_pct_mean"] < 30.0
    assert rep["slip_ratio"] == pytest.approx(1.0, abs=0.02)
    assert _ended_landed(RunLog(tmp_path / "run.mcap"), "quad0")


def test_sitl_single_quad_walks_the_papers_0p6_m_circle(tmp_path: Path) -> None:
    """Fig. 11(e): the single paper-class quadrotor steers the object along a circle of radius
    0.6 m (`rockwalk sitl --circle 0.6`), laid out from where it walks off: C' stays within a
    few cm of it while the object goes a good part of the way round, rolling without slipping
    at the paper's amplitude."""
    pytest.importorskip("mavsdk")
    from cli.commands.sitl import run_sitl

    rep = run_sitl("single-quad-caging", None, 120.0, tmp_path, circle=0.6)
    assert rep["outcome"] == "walked" and not rep["fell"], rep["outcome_reason"]
    assert rep["commands"]["circle"]["ok"] and rep["commands"]["circle"]["radius"] == 0.6
    ci = rep["circle"]
    assert ci is not None and ci["radius_m"] == 0.6 and ci["circle_points"] >= 100
    assert ci["circle_turn_deg"] > 120.0, ci
    assert ci["circle_radius_error_m_rms"] < 0.06 and ci["circle_radius_error_m_max_settled"] < 0.15
    assert abs(rep["amplitude_deg_mean"] - 40.0) < 2.0
    assert rep["slip_ratio"] == pytest.approx(1.0, abs=0.02)
