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

CONFIG = Path(__file__).resolve().parents[2] / "services" / "configs" / "single-arm-caging-ur.toml"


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
    assert arm.distance(start) > 2 * arm.margin_m
    # walking along +y (psi = 0) at the start height, rocking +-0.2 m sideways in x, C stays
    # well inside for a metre and the arm reaches its edge within 2 m
    ys = np.arange(0.0, 3.0, 0.01)
    d = np.array([min(arm.distance(start + np.array([x, y, 0.0])) for x in (-0.2, 0.0, 0.2))
                  for y in ys])
    y_edge = ys[np.argmax(d < arm.margin_m)]
    assert 1.0 < y_edge < 2.0


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_sitl_drives_a_ur10_through_ur_rtde_and_reports_it(tmp_path: Path) -> None:
    """End to end through the real ur_rtde against the emulator: the arm moves to the start,
    tracks the tip-forward (C ~0.43 m along +y), the object does not fall, and the report
    names the robot with its type and its tracking error."""
    pytest.importorskip("rtde_control")
    from cli.commands.sitl import run_sitl

    rep = run_sitl("single-arm-caging", "ur", 20.0, tmp_path)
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


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.xfail(strict=True, reason="rocks but does not walk forward yet: the UR10 servo lag "
                   "(~5 cm) shifts the tilts' phase (see docs/ur.md, Status)")
def test_sitl_walks_30_steps_with_a_ur10(tmp_path: Path) -> None:
    pytest.importorskip("rtde_control")
    from cli.commands.sitl import run_sitl

    rep = run_sitl("single-arm-caging", "ur", 90.0, tmp_path)
    assert rep["steps"] >= 30 and not rep["fell"] and rep["forward_per_step_m"] > 0.005
    assert rep["robots"]["arm0"]["tracking_error_m_rms"] < 0.05
