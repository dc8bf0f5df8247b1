"""planner.allocation.heading_from_robots: the formation heading the robots hold."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics.object import PRESETS
from planner.allocation import heading_from_robots, team_for_setting
from planner.cables import CableError


@pytest.fixture(scope="module")
def teams():
    obj = PRESETS["large-steel"]
    return {s: team_for_setting(s, obj, math.radians(40.0))
            for s in ("dual-arm-cable", "dual-quad-cable", "single-arm-caging")}


@pytest.mark.parametrize("setting", ["dual-arm-cable", "dual-quad-cable"])
@pytest.mark.parametrize("heading_deg", [0.0, 37.0, -100.0, 179.0])
def test_recovers_the_heading_of_a_formation(teams, setting, heading_deg) -> None:
    team = teams[setting]
    c = np.array([0.3, -0.2, 1.4])
    h = math.radians(heading_deg)
    P = c + team.lengths[:, None] * team.directions(h)
    assert math.remainder(heading_from_robots(team, c, list(P)) - h, math.tau) == \
        pytest.approx(0.0, abs=1e-9)


def test_slack_and_noisy_robots_give_the_nearest_heading(teams) -> None:
    """Robots 15 cm short of their cables and 2 cm off: the heading is still within ~2 deg."""
    team = teams["dual-quad-cable"]
    rng = np.random.default_rng(3)
    c = np.zeros(3)
    h = math.radians(25.0)
    P = c + (team.lengths[:, None] - 0.15) * team.directions(h) + rng.normal(0, 0.02, (2, 3))
    err = math.remainder(heading_from_robots(team, c, list(P)) - h, math.tau)
    assert abs(math.degrees(err)) < 3.0


def test_refuses_a_caging_team_and_bad_positions(teams) -> None:
    with pytest.raises(CableError):
        heading_from_robots(teams["single-arm-caging"], np.zeros(3), [np.zeros(3)])
    team = teams["dual-arm-cable"]
    with pytest.raises(CableError):
        heading_from_robots(team, np.zeros(3), [np.zeros(3), np.full(3, np.nan)])
    with pytest.raises(CableError):
        heading_from_robots(team, np.zeros(3), [np.array([0, 0, 2.0])] * 2)
