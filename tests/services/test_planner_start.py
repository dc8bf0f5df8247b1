"""The planner makes its gait only from a state whose C is where the caging robots hold it."""

from __future__ import annotations

import numpy as np
import pytest

from services.config import load_deployment
from services.layout import team
from services.planner import START_TOLERANCE_M, start_gap
from services.sitl import field_file


@pytest.fixture(scope="module")
def caging():
    return team(load_deployment(field_file("single-arm-caging")))


@pytest.fixture(scope="module")
def cables():
    return team(load_deployment(field_file("dual-arm-cable")))


def test_the_gap_is_the_distance_to_where_the_robot_holds_c(caging) -> None:
    r = caging.robots[0]
    held = np.array([0.1, -0.2, 1.5])
    pos = {r.id: (held - np.asarray(r.offset, float)).tolist()}
    assert start_gap(caging, held, pos) == pytest.approx(0.0, abs=1e-12)
    # the SITL case: an IMU-only start put the estimated C 0.42 m off
    far = held + np.array([0.13, 0.40, 0.0])
    assert start_gap(caging, far, pos) == pytest.approx(np.hypot(0.13, 0.40))
    assert start_gap(caging, far, pos) > START_TOLERANCE_M


def test_no_gap_before_the_robots_report_or_for_cables(caging, cables) -> None:
    assert start_gap(caging, np.zeros(3), {}) is None
    pos = {r.id: [0.0, 0.0, 2.0] for r in cables.robots}
    assert start_gap(cables, np.zeros(3), pos) is None
