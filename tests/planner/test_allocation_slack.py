"""Which cables hold C (planner.allocation.taut_about): the estimator takes C from the
robots' positions only through taut cables."""

from __future__ import annotations

import math

import numpy as np

from dynamics.object import PRESETS
from planner.allocation import TAUT_TOL_M, taut_about, team_for_setting


def _v_team():
    return team_for_setting("dual-quad-cable", PRESETS["large-steel"], math.radians(55.0))


def test_the_slack_formation_reads_slack_and_the_taut_v_taut() -> None:
    team = _v_team()
    c = np.array([0.0, 0.0, 0.964])
    L = team.lengths
    u = np.array([[-0.8, -0.3, 0.5], [0.8, -0.3, 0.5]])
    u /= np.linalg.norm(u, axis=1)[:, None]
    taut = [c + L[i] * u[i] for i in range(2)]
    assert taut_about(team, taut, c) == [True, True]
    # the formation before pre-tension: 0.15 m inside each cable's length
    slack = [c + (L[i] - 0.15) * u[i] for i in range(2)]
    assert taut_about(team, slack, c) == [False, False]
    # an estimate of C a few cm off does not make a taut cable slack
    assert taut_about(team, taut, c + [0.0, 0.03, -0.02]) == [True, True]
    # one vehicle drifted in: only its cable
    one = [taut[0], c + (L[1] - TAUT_TOL_M - 0.01) * u[1]]
    assert taut_about(team, one, c) == [True, False]
    # a vehicle farther than its cable reaches has let go (landed away from the object)
    gone = [taut[0], c + (L[1] + 0.14) * u[1]]
    assert taut_about(team, gone, c) == [True, False]


def test_caging_robots_always_hold_c() -> None:
    team = team_for_setting("single-quad-caging", PRESETS["large-steel"], math.radians(30.0))
    assert taut_about(team, [np.zeros(3)], np.array([0.0, 0.0, 1.5])) == [True]
