"""dynamics.walk.stride on synthetic zigzags of the contact point G: a straight walk, a turning
one, a backward one, irregular sampling, too few steps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics.walk import MIN_STEPS, pair_centroids, stride


def zigzag(n: int, step_m: float, heading_deg: float = 90.0, turn_deg_per_step: float = 0.0,
           width_m: float = 0.15, period_s: float = 0.9, rate_hz: float = 100.0,
           rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """G(t) of an object that walks n steps: its centre advances `step_m` per step along a
    heading that turns `turn_deg_per_step` per step, and G swings on a circular arc from one
    side to the other every step (the vertices `width_m` either side of the centre line).
    Returns (t, G (m, 3), the ends of step)."""
    ends = period_s * np.arange(n + 1)
    centre = [np.zeros(2)]
    head = [math.radians(heading_deg)]
    for _ in range(n):
        h = head[-1]
        centre.append(centre[-1] + step_m * np.array([math.cos(h), math.sin(h)]))
        head.append(h + math.radians(turn_deg_per_step))
    m = int(n * period_s * rate_hz) + 1
    t = np.sort(rng.uniform(0, ends[-1], m)) if rng is not None else np.linspace(0, ends[-1], m)
    g = np.zeros((len(t), 3))
    for i, ti in enumerate(t):
        k = min(int(ti // period_s), n - 1)
        s = (ti - ends[k]) / period_s  # 0..1 within step k
        h = head[k] + s * (head[k + 1] - head[k])
        u = np.array([math.cos(h), math.sin(h)])
        nrm = np.array([-u[1], u[0]])
        c = centre[k] + s * (centre[k + 1] - centre[k])
        side = (-1.0) ** k
        lateral = side * width_m * math.cos(math.pi * s)  # +w -> -w (or back) over the step
        bulge = 0.02 * math.sin(math.pi * s)  # the arc bows forward
        g[i, :2] = c + lateral * nrm + bulge * u
    return t, g, ends[1:]


def test_straight_zigzag_measures_the_step_and_the_heading() -> None:
    t, g, ends = zigzag(30, 0.012, heading_deg=90.0)
    s = stride(t, g, ends, commanded_heading_deg=90.0)
    assert s.steps == 30
    assert s.forward_per_step_m == pytest.approx(0.012, rel=1e-3)
    assert s.net_forward_m == pytest.approx(0.012 * 27, rel=1e-3)  # pair centroids 27 apart
    assert s.travel_heading_deg == pytest.approx(90.0, abs=0.05)
    assert s.heading_error_deg == pytest.approx(0.0, abs=0.05)
    assert s.path_turn_deg == pytest.approx(0.0, abs=0.05)
    # the vertices alone (what a per-step C or G difference sees) swing 0.3 m sideways
    assert abs(g[:, 0]).max() > 0.14


def test_the_commanded_heading_projects_a_walk_that_goes_elsewhere() -> None:
    t, g, ends = zigzag(30, 0.01, heading_deg=30.0)
    s = stride(t, g, ends, commanded_heading_deg=90.0)
    assert s.travel_heading_deg == pytest.approx(30.0, abs=0.1)
    assert s.heading_error_deg == pytest.approx(-60.0, abs=0.1)  # travel minus commanded
    assert s.net_forward_m == pytest.approx(0.27 * math.cos(math.radians(60.0)), rel=1e-3)
    free = stride(t, g, ends)  # no command: along the direction of travel
    assert free.net_forward_m == pytest.approx(0.27, rel=1e-3)
    assert free.heading_error_deg is None and free.commanded_heading_deg is None


def test_a_backward_walk_is_negative_along_its_command() -> None:
    t, g, ends = zigzag(20, 0.01, heading_deg=-90.0)
    s = stride(t, g, ends, commanded_heading_deg=90.0)
    assert s.net_forward_m == pytest.approx(-0.17, rel=1e-3)
    assert s.forward_per_step_m < 0
    assert abs(s.heading_error_deg) == pytest.approx(180.0, abs=0.1)
    assert s.travel_heading_deg == pytest.approx(-90.0, abs=0.1)


@pytest.mark.parametrize("turn", [1.0, -2.0])
def test_a_turning_walk_reports_the_turn_of_its_path(turn: float) -> None:
    n = 41
    t, g, ends = zigzag(n, 0.02, heading_deg=0.0, turn_deg_per_step=turn)
    s = stride(t, g, ends)
    # the chords of the two halves of an arc turned by (n - 3) * turn differ by half of it
    assert s.path_turn_deg == pytest.approx(turn * (n - 3) / 2, rel=0.06)
    assert math.copysign(1.0, s.path_turn_deg) == math.copysign(1.0, turn)
    # the travel heading is the chord's: half the total turn from the start heading
    assert s.travel_heading_deg == pytest.approx(turn * (n - 1) / 2, abs=abs(turn) * 2)


def test_the_centroids_are_time_weighted_not_sample_counts() -> None:
    t, g, ends = zigzag(25, 0.015, heading_deg=45.0)
    rng = np.random.default_rng(3)
    t2, g2, _ = zigzag(25, 0.015, heading_deg=45.0, rng=rng, rate_hz=300.0)
    a, b = stride(t, g, ends, 45.0), stride(t2, g2, ends, 45.0)
    assert b.net_forward_m == pytest.approx(a.net_forward_m, rel=2e-3)
    assert b.path_turn_deg == pytest.approx(a.path_turn_deg, abs=0.1)
    c = pair_centroids(t, g, ends)
    assert c.shape == (23, 2)
    d = np.diff(c, axis=0) @ np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)])
    assert np.allclose(d, 0.015, rtol=1e-2)  # the object's own advance, step by step


def test_too_few_steps_measure_nothing() -> None:
    t, g, ends = zigzag(MIN_STEPS - 1, 0.02)
    s = stride(t, g, ends, 90.0)
    assert s.steps == MIN_STEPS - 1 and s.net_forward_m == 0.0
    assert s.travel_heading_deg is None and s.path_turn_deg is None
    with pytest.raises(ValueError, match="samples"):
        stride(t[:-1], g, ends)


def test_circle_fit_measures_the_radial_error_and_the_turn():
    from dynamics.walk import circle_fit

    a = np.radians(np.arange(0.0, 300.0, 5.0))  # 60 points, 295 deg clockwise about (1, 2)
    r = 0.6 + np.where(np.arange(60) < 20, 0.1, 0.01)  # 10 cm out at first, then 1 cm
    xy = np.c_[1.0 + r * np.cos(-a), 2.0 + r * np.sin(-a)]
    f = circle_fit(xy, (1.0, 2.0), 0.6)
    assert f.points == 60 and f.turn_deg == pytest.approx(-295.0)
    assert f.radius_error_m_max == pytest.approx(0.1)
    assert f.radius_error_m_max_settled == pytest.approx(0.01)  # after the first 20
    assert f.radius_error_m_rms == pytest.approx(np.sqrt((20 * 0.01 + 40 * 1e-4) / 60))
    assert set(f.as_dict()) == {"circle_radius_error_m_rms", "circle_radius_error_m_max",
                                "circle_radius_error_m_max_settled", "circle_turn_deg",
                                "circle_points"}
    with pytest.raises(ValueError, match="radius must be > 0"):
        circle_fit(xy, (1.0, 2.0), 0.0)
    with pytest.raises(ValueError, match="at least one point"):
        circle_fit(np.zeros((0, 2)), (0.0, 0.0), 0.6)
