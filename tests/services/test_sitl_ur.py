"""The UR SITL: the workspace-edge stop decision (fast) and the whole walk with a UR10 driven
only through ur_rtde against the UR controller emulator (slow)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from services.config import load_deployment
from services.layout import initial_robot_positions
from services.planner import ArmReach, edge_action
from services.sitl import field_file

CONFIG = field_file("single-arm-caging")


def test_edge_action_stops_a_walk_near_the_edge_and_aborts_outside() -> None:
    assert edge_action("WALK", 0.5, 0.15) is None
    assert edge_action("WALK", 0.1, 0.15) == "stop"
    assert edge_action("SWING_UP", 0.1, 0.15) == "stop"
    # STOP and RAISE near the edge carry on: raising the object is the clean way out
    assert edge_action("STOP", 0.1, 0.15) is None
    assert edge_action("RAISE", 0.05, 0.15) is None
    assert edge_action("RAISE", -0.01, 0.15) == "abort"
    assert edge_action("WALK", math.nan, 0.15) == "abort"
    assert edge_action("IDLE", -1.0, 0.15) is None


def test_ur_deployment_starts_c_inside_the_workspace_and_the_edge_lies_ahead() -> None:
    dep = load_deployment(CONFIG)
    (svc,) = dep.robots()
    assert svc.robot_type == "ur"
    arm = ArmReach(dict(svc.params.backend))
    start = np.asarray(initial_robot_positions(dep)["arm0"], float)
    assert arm.distance(start) > arm.margin_m + 0.05
    # walking along +y (psi = 0) at the start height, rocking sideways in x (about [-0.22,
    # 0.05] m measured), C stays inside for a metre and the arm reaches its edge within 2 m
    ys = np.arange(0.0, 3.0, 0.01)
    d = np.array([min(arm.distance(start + np.array([x, y, 0.0])) for x in (-0.22, 0.0, 0.05))
                  for y in ys])
    y_edge = ys[np.argmax(d < arm.margin_m)]
    assert 1.0 < y_edge < 2.0


def test_ur_deployment_rocks_c_where_the_arm_moves_it_with_joint_speed_to_spare() -> None:
    """Up to the edge, C's motion at the deployment's 40 deg with the model's tilts (measured
    in SITL: sideways within [-0.25, 0.04] m at up to 0.8 m/s, along the walk up to 0.75 m/s)
    needs at most 0.85 of any joint's speed limit on the branch the arm starts on, and the
    worst lies where C passes the base (y ~ 0.5 m); over the first and last 0.3 m of the walk
    less than 0.7. The servo stream keeps to 0.7 of the limits (servo_speed_frac), so the arm
    lags the short peaks by millimetres instead of tripping a protective stop. At the former
    base, beside the path at shoulder height, the elbow needed ~1 of its limit per 0.7 m/s."""
    from firmware_bridge import ur_kinematics as K
    from firmware_bridge.robot import create_robot
    from firmware_bridge.robots.ur import base_to_world
    from sim.ur_emulator.controller import HOME_Q

    dep = load_deployment(CONFIG)
    (svc,) = dep.robots()
    robot = create_robot("ur", "arm0", dict(svc.params.backend))
    start = np.asarray(initial_robot_positions(dep)["arm0"], float)
    # the branch the arm starts on: prepare()'s moveL from the controller's home
    home = base_to_world(robot.base, K.fk_pose(robot.model, HOME_Q, robot.tcp)[:3])
    q = HOME_Q.copy()
    for s in np.linspace(0.0, 1.0, 25):
        q = robot.solve(home + s * (start - home), q)
    worst: dict[float, float] = {}
    for y in np.round(np.arange(0.0, 1.11, 0.05), 2):
        for x in (-0.25, -0.1, 0.0, 0.04):
            for z in (1.41, 1.50):
                qp = robot.solve(np.array([x, y, z]), q)
                j = K.jacobian(robot.model, qp, robot.tcp)
                for v in ((0.8, 0, 0), (0, 0.75, 0)):
                    qd = np.linalg.lstsq(j, np.array([*v, 0.0, 0.0, 0.0]), rcond=None)[0]
                    r = float(np.max(np.abs(qd) / np.asarray(robot.model.qd_max)))
                    worst[y] = max(worst.get(y, 0.0), r)
        q = robot.solve(np.array([0.0, y, 1.41]), q)
    assert max(worst.values()) < 0.85, worst
    ends = [r for y, r in worst.items() if y <= 0.3 or y >= 0.8]
    assert max(ends) < 0.7, worst


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_sitl_drives_a_ur10_through_ur_rtde_and_reports_it(tmp_path: Path) -> None:
    """End to end through the real ur_rtde against the emulator: the arm moves to the start,
    tracks the tip-forward (C ~0.43 m along +y), the object does not fall, and the report
    names the robot with its type and its tracking error."""
    pytest.importorskip("rtde_control")
    from cli.commands.sitl import run_sitl

    rep = run_sitl("single-arm-caging", None, 20.0, tmp_path)
    on_disk = json.loads((tmp_path / "report.json").read_text())
    arm = on_disk["robots"]["arm0"]
    assert arm["type"] == "ur" and arm["model"] == "ur10" and arm["host"] == "127.0.0.1"
    assert arm["tracking_samples"] > 100
    assert arm["tracking_error_m_rms"] is not None and arm["tracking_error_m_rms"] > 0.0
    assert arm["travel_m"] > 0.3  # the tip-forward was executed by the arm
    # the tip-forward (C 0.43 m along +y, up to 0.27 m/s) is tracked: 2-8 mm rms measured
    from analysis.report import RunLog, _tracking_error

    log = RunLog(tmp_path / "run.mcap")
    tip = [sp for sp in log.setpoint_rows["arm0"] if sp.get("phase") == "TIP_FORWARD"]
    rms, n = _tracking_error(log.robot_states["arm0"], tip)
    assert n > 100 and rms is not None and rms < 0.02
    assert "TIP_FORWARD" in rep["phases"]
    assert not rep["fell"]


def _closed_loop_forward_per_step(config: Path, steps: int = 100) -> float:
    """Forward per WALK step of the same gait in sim/closedloop.py (the DAE with C exactly
    where a robot with 10 ms latency and a 20 ms lag puts it)."""
    from services.layout import q_start
    from sim.closedloop import ClosedLoopSim, SimConfig

    dep = load_deployment(config)
    q0 = q_start(dep)
    sim = ClosedLoopSim(dep.load_object(), dep.gait_config(),
                        SimConfig(setting=dep.deployment.setting, latency_ms=10.0, lag=0.02),
                        c0=np.array([q0[0], q0[1], 0.0]), psi0=float(q0[2]))
    return float(sim.run(steps).summary["forward_per_step_m"])


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_sitl_walks_30_steps_with_a_ur10_and_stops_at_the_workspace_edge(tmp_path: Path) -> None:
    """240 s through ur_rtde: >= 30 walking steps at the amplitude set, as far per step as the
    closed-loop simulation of the same gait walks, tracked within a centimetre; the planner
    sees the workspace edge coming and stops and raises the object before the run's end (the
    CLI's final stop finds the gait IDLE), with no abort. (Until the robots' states carried
    C's acceleration the SITL world slid the object and this walk made 1.2-1.4 cm per step,
    reaching the edge within 90 s; the DAE and the SITL now agree on ~3.5 mm, docs/ur.md.)"""
    pytest.importorskip("rtde_control")
    from cli.commands.sitl import run_sitl

    rep = run_sitl("single-arm-caging", None, 240.0, tmp_path)
    assert rep["steps"] >= 30 and not rep["fell"]
    ref = _closed_loop_forward_per_step(CONFIG)
    assert 0.7 < rep["forward_per_step_m"] / ref < 1.4, (rep["forward_per_step_m"], ref)
    amplitude = load_deployment(CONFIG).gait_config().amplitude
    assert abs(rep["amplitude_deg_mean"] - amplitude) < 3.0
    assert rep["robots"]["arm0"]["tracking_error_m_rms"] < 0.015
    assert rep["robots"]["arm0"]["rejected"] == 0
    assert "ABORT" not in rep["phases"]
    assert rep["phases"][-3:] == ["STOP", "RAISE", "IDLE"]
    # the stop came from the workspace edge, not from the end of the run
    assert rep["commands"]["stop"]["ok"] is False
    assert "nothing to stop" in rep["commands"]["stop"]["error"]


DUAL = field_file("dual-arm-cable")


def tracking_lag(states: list[dict], setpoints: list[dict], phases: tuple[str, ...] = ("WALK",)
                 ) -> tuple[float, float]:
    """(lag s, residual RMS m) of an arm's measured attachment point behind its setpoint
    stream: the shift in 0..150 ms (1 ms steps) that best lays the setpoint path (at its
    publication times) onto the measured path (at its measurement times), over `phases`."""
    sp = [s for s in setpoints if s.get("phase") in phases and "position" in s]
    ts = np.array([float(s["t_pub"]) for s in sp])
    ps = np.array([s["position"] for s in sp], float)
    st = [s for s in states if ts[0] + 0.2 <= float(s["t_meas"]) <= ts[-1] and not s.get("holding")]
    tm = np.array([float(s["t_meas"]) for s in st])
    pm = np.array([s["position"] for s in st], float)
    best = (0.0, math.inf)
    for lag in np.arange(0.0, 0.151, 0.001):
        ref = np.column_stack([np.interp(tm - lag, ts, ps[:, i]) for i in range(3)])
        rms = float(np.sqrt(np.mean(np.sum((pm - ref) ** 2, axis=1))))
        if rms < best[1]:
            best = (float(lag), rms)
    return best


def test_dual_arm_ur_deployment_starts_both_anchors_inside_on_their_own_controllers() -> None:
    dep = load_deployment(DUAL)
    arms = {s.robot_id: s for s in dep.robots()}
    assert sorted(arms) == ["arm0", "arm1"]
    assert len({str(s.params.backend["host"]) for s in arms.values()}) == 2
    start = initial_robot_positions(dep)
    for rid, s in arms.items():
        assert s.robot_type == "ur"
        assert all(v == 0.0 for v in s.params.backend["tcp"])  # the cable is anchored at the TCP
        reach = ArmReach(dict(s.params.backend))
        assert reach.distance(np.asarray(start[rid], float)) > reach.margin_m + 0.05


def test_dual_arm_ur_formation_keeps_its_heading_so_each_anchor_moves_as_c_does() -> None:
    """Two fixed-base arms on cables: the V keeps its start heading whatever the precession
    does (the quad/sim teams still follow the lean heading), so each anchor's target is C's
    target shifted by a constant: as acceleration-bounded as C's (c_accel_max) and, relative to
    its own base, the single arm's C path (same base geometry): inside the reach along the
    walk, the rocking within 70 % of every joint's speed limit."""
    from firmware_bridge import ur_kinematics as K
    from firmware_bridge.robot import create_robot
    from firmware_bridge.robots.ur import base_to_world
    from planner.allocation import allocate, heading_from_psi, static_force
    from planner.gait import CSample
    from services.layout import c_start, team
    from services.planner import formation_heading
    from sim.ur_emulator.controller import HOME_Q

    dep = load_deployment(DUAL)
    tm = team(dep)
    arms = {s.robot_id: s for s in dep.robots()}
    fh = formation_heading(tm, set(arms), heading_from_psi(0.0))
    walking = formation_heading(tm, set(), heading_from_psi(0.0))  # e.g. quadrotors
    for k in range(200):  # 4 s of rocking precession (+-0.4 rad) at 20 deg of nutation
        psi = 0.4 * math.sin(2.0 * math.pi * k * 0.02 / 1.2)
        h_fixed = fh.update(k * 0.02, psi, math.radians(20.0))
        h_walk = walking.update(k * 0.02, psi + 0.3, math.radians(20.0))
    assert h_fixed == heading_from_psi(0.0)
    assert abs(h_walk - heading_from_psi(0.0)) > 0.05
    c0 = np.asarray(c_start(dep), float)
    F, _, _ = static_force(tm.obj, math.radians(20.0))
    offsets = None
    robots = {rid: create_robot("ur", rid, dict(s.params.backend)) for rid, s in arms.items()}
    q = {}
    for rid, rb in robots.items():  # the branch prepare() starts on, from the home pose
        start = np.asarray(initial_robot_positions(dep)[rid], float)
        home = base_to_world(rb.base, K.fk_pose(rb.model, HOME_Q, rb.tcp)[:3])
        q[rid] = HOME_Q.copy()
        for s in np.linspace(0.0, 1.0, 25):
            q[rid] = rb.solve(home + s * (start - home), q[rid])
    worst = 0.0
    for y in np.arange(0.0, 1.1, 0.05):
        for x in (-0.22, 0.0, 0.05):
            c = c0 + np.array([x, y, 1.41 - c0[2]])
            v = np.array([0.7, 0.0, 0.0])
            tg = allocate(tm, CSample(0.0, c, v, np.zeros(3)), F, h_fixed)
            off = np.array([t.position - c for t in tg])
            if offsets is None:
                offsets = off
            np.testing.assert_allclose(off, offsets, atol=1e-9)  # the V only translates
            for t in tg:
                np.testing.assert_allclose(t.velocity, v)  # so C's velocity is exact
                rb = robots[t.id]
                assert ArmReach(dict(arms[t.id].params.backend)).distance(t.position) > 0.0
                qp = rb.solve(t.position, q[t.id])
                j = K.jacobian(rb.model, qp, rb.tcp)
                qd = np.linalg.lstsq(j, np.r_[v, 0.0, 0.0, 0.0], rcond=None)[0]
                worst = max(worst, float(np.max(np.abs(qd) / np.asarray(rb.model.qd_max))))
    assert worst < 0.7, worst


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_sitl_dual_arm_cable_walks_with_two_ur10_in_step(tmp_path: Path) -> None:
    """Two UR10 (127.0.0.1, 127.0.0.2) through ur_rtde hold the V of cables (its heading fixed,
    so the anchors move as C does): >= 20 walking steps in 45 s (32 and 34 measured), no abort,
    no refused setpoint, and the two arms follow their (simultaneous) setpoints with the same
    lag. Bound 15 ms: both setpoints come from one C sample, so a lag difference shears the V
    by v * dlag, 1 cm at the anchors' ~0.7 m/s peak (0.6 deg of the V on 1 m cables); the
    state sampling of the two robot services at 100 Hz alone leaves a few ms."""
    pytest.importorskip("rtde_control")
    from analysis.report import RunLog
    from cli.commands.sitl import run_sitl

    rep = run_sitl("dual-arm-cable", None, 45.0, tmp_path)
    assert not rep["fell"] and "ABORT" not in rep["phases"], rep.get("phases")
    assert rep["steps"] >= 20
    log = RunLog(tmp_path / "run.mcap")
    lags = {}
    for rid in ("arm0", "arm1"):
        assert rep["robots"][rid]["type"] == "ur" and rep["robots"][rid]["rejected"] == 0
        lag, rms = tracking_lag(log.robot_states[rid], log.setpoint_rows[rid])
        assert rms < 0.01, (rid, lag, rms)
        lags[rid] = lag
    assert abs(lags["arm0"] - lags["arm1"]) <= 0.015, lags
