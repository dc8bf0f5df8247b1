"""The direction of travel the gait steers on (planner.gait.TravelTrack): a walk that stands
out of the scatter of its positions gives its direction, a wobble the size of the stride gives
none, and the lean is turned around only for a walk clearly against it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics.object import PRESETS
from planner.gait import TRAVEL_WINDOW, Gait, GaitConfig, TravelTrack


def _walk(track: TravelTrack, heading: float, stride: float, wobble: float, lean: float,
          steps: int, rng: np.random.Generator) -> list[np.ndarray | None]:
    u = np.array([math.cos(heading), math.sin(heading)])
    seen = []
    for k in range(steps):
        track.add(k * stride * u + rng.normal(0.0, wobble, 2), lean)
        seen.append(track.displacement())
    return seen


def test_a_walk_out_of_its_scatter_gives_its_direction_and_learns_the_bias() -> None:
    rng = np.random.default_rng(1)
    tr = TravelTrack(0.1)
    # 5 mm a step toward 100 deg, positions good to 1 mm, leaning toward 90 deg
    _walk(tr, math.radians(100.0), 5e-3, 1e-3, math.radians(90.0), 40, rng)
    d = tr.displacement()
    assert d is not None
    assert math.degrees(math.atan2(d[1], d[0])) == pytest.approx(100.0, abs=3.0)
    assert np.hypot(*d) == pytest.approx(TRAVEL_WINDOW * 5e-3, abs=1e-3)
    assert not tr.backward
    # the bias has learnt most of the 10 deg between the lean and the walk
    assert math.degrees(tr.heading(math.radians(90.0))) == pytest.approx(100.0, abs=2.0)


def test_a_wobble_as_large_as_the_walk_gives_no_direction() -> None:
    rng = np.random.default_rng(2)
    tr = TravelTrack(0.1)
    # 1 mm a step under 1 cm of scatter: over a window it cannot be told from the wobble
    seen = _walk(tr, math.radians(90.0), 1e-3, 1e-2, math.radians(90.0), 60, rng)
    windows = seen[TRAVEL_WINDOW:]
    assert sum(d is None for d in windows) >= 0.9 * len(windows)
    # the odd chance reading moves the heading of travel by a few degrees at most
    assert abs(math.degrees(tr.bias)) < 5.0


def test_backward_only_for_a_walk_clearly_against_the_lean() -> None:
    rng = np.random.default_rng(3)
    lean = math.radians(90.0)
    side = TravelTrack(0.0)
    _walk(side, 0.0, 5e-3, 5e-4, lean, 20, rng)   # sideways: no flip
    assert side.displacement() is not None and not side.backward
    back = TravelTrack(0.0)
    _walk(back, math.radians(-90.0), 5e-3, 5e-4, lean, 20, rng)  # against the lean
    assert back.backward
    assert math.degrees(back.heading(lean)) == pytest.approx(-90.0, abs=1e-6)


def test_a_configured_heading_is_held_from_the_start() -> None:
    gait = Gait(PRESETS["large-steel"], GaitConfig(heading=90.0), np.array([0.0, 0.0, 1.0]))
    g = gait.heading_ctl.guidance
    assert g is not None and g.mode == "heading"
    assert math.degrees(g.heading) == pytest.approx(90.0)
    with pytest.raises(ValueError, match="heading"):
        GaitConfig(heading=math.nan).validate()


def test_a_short_swing_of_the_track_does_not_turn_the_direction_about() -> None:
    lean = math.radians(90.0)
    tr = TravelTrack(0.1)
    pos = np.zeros(2)
    fwd, back = np.array([0.0, 5e-3]), np.array([0.0, -5e-3])
    wobble = np.array([[1e-4, 0.0], [-1e-4, 0.0]])
    for k in range(20):                      # walking with the lean
        pos = pos + fwd
        tr.add(pos + wobble[k % 2], lean)
    assert not tr.backward
    bias = tr.bias
    for k in range(5):                       # a fast turn swings the track back for a while
        pos = pos + back
        tr.add(pos + wobble[k % 2], lean)
    assert not tr.backward
    assert abs(tr.bias - bias) < math.radians(1.0)  # and teaches the bias nothing
    for k in range(3 * TRAVEL_WINDOW):       # it keeps going back: the direction turns
        pos = pos + back
        tr.add(pos + wobble[k % 2], lean)
    assert tr.backward
