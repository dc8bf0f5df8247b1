"""The stride of a walk, measured on the contact point G: one definition for `rockwalk simulate`
and `rockwalk report`.

Every step G traces an arc on the floor, alternately to the left and to the right, so G zigzags.
The paper's net forward distance is the displacement of the object, not of one zigzag vertex:
here it is the displacement of the centroid of G over the first swing pair (the two swings
between the end of WALK step 0 and the end of step 2) to the centroid over the last swing pair,
time-weighted along the path. The swing pairs' centroids lie n - 3 steps apart for n WALK steps
(pair k spans the ends of steps k .. k + 2), which is the count the stride per step divides by.

Along the commanded heading when one is given, otherwise along the direction of travel (then
the distance is the displacement's length, never negative). Beside it: the travel heading (the
direction of that displacement, deg from world x), the heading error (travel minus commanded,
wrapped to (-180, 180]) and how much the path turns between its first and second half (the
direction of the middle pair's centroid from the first against the last's from the middle,
counter-clockwise positive).

Pure: numpy only, time and data are arguments.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

MIN_STEPS = 4  # two distinct swing pairs need the ends of four steps


@dataclass(frozen=True)
class Stride:
    """The stride figures of one walk (angles in degrees; None where they cannot be measured)."""

    steps: int                      # WALK steps (ends of step given)
    net_forward_m: float            # centroid displacement along the reference direction
    forward_per_step_m: float       # net_forward_m / (steps - 3)
    travel_heading_deg: float | None
    heading_error_deg: float | None  # travel minus commanded; None without a command
    path_turn_deg: float | None     # second half's direction minus the first's
    commanded_heading_deg: float | None
    displacement_m: tuple[float, float]  # the centroid displacement (x, y)
    span_s: float                   # time between the centres of the first and last pair

    def as_dict(self) -> dict[str, float | int | None | list[float]]:
        """The figures under the keys of the simulate and report JSON."""
        return {"steps": self.steps, "net_forward_m": self.net_forward_m,
                "forward_per_step_m": self.forward_per_step_m,
                "travel_heading_deg": self.travel_heading_deg,
                "heading_error_deg": self.heading_error_deg,
                "path_turn_deg": self.path_turn_deg,
                "commanded_heading_deg": self.commanded_heading_deg,
                "displacement_m": list(self.displacement_m), "stride_span_s": self.span_s}


def _wrap_deg(a: float) -> float:
    """An angle (deg) wrapped to (-180, 180]."""
    w = math.degrees(math.atan2(math.sin(math.radians(a)), math.cos(math.radians(a))))
    return 180.0 if w == -180.0 else w


def centroid(t: np.ndarray, xy: np.ndarray, a: float, b: float) -> np.ndarray:
    """The time-weighted mean of the path xy(t) (n, 2) over [a, b], linear between samples
    (the ends interpolated; outside the samples the path is held at its first / last point)."""
    i, j = np.searchsorted(t, a, side="right"), np.searchsorted(t, b, side="left")
    ts = np.concatenate([[a], t[i:j], [b]])
    pts = np.column_stack([np.interp(ts, t, xy[:, 0]), np.interp(ts, t, xy[:, 1])])
    if not b > a:
        return pts[0]
    dt = np.diff(ts)
    return (0.5 * (pts[1:] + pts[:-1]) * dt[:, None]).sum(axis=0) / (b - a)


def pair_centroids(t: Sequence[float] | np.ndarray, g: Sequence[Sequence[float]] | np.ndarray,
                   step_ends: Sequence[float] | np.ndarray) -> np.ndarray:
    """The centroid of G (x, y) over every swing pair, (n - 2, 2) for n ends of step (pair k
    from the end of step k to the end of step k + 2): the object's position step by step."""
    t = np.asarray(t, float).ravel()
    g = np.asarray(g, float)
    e = np.sort(np.asarray(step_ends, float).ravel())
    if len(e) < 3 or len(t) < 2:
        return np.zeros((0, 2))
    order = np.argsort(t, kind="stable")
    t, xy = t[order], g[order, :2]
    return np.array([centroid(t, xy, float(e[k]), float(e[k + 2])) for k in range(len(e) - 2)])


def _heading_deg(d: np.ndarray) -> float | None:
    if not float(np.hypot(d[0], d[1])) > 1e-12:
        return None
    return math.degrees(math.atan2(float(d[1]), float(d[0])))


def stride(t: Sequence[float] | np.ndarray, g: Sequence[Sequence[float]] | np.ndarray,
           step_ends: Sequence[float] | np.ndarray,
           commanded_heading_deg: float | None = None) -> Stride:
    """The stride of a walk from the path of its contact point G (t (n,), g (n, 2 or 3), only
    x and y are used) and the times of the ends of its WALK steps. Fewer than MIN_STEPS ends:
    no distance is measurable (zero, headings None)."""
    t = np.asarray(t, float).ravel()
    g = np.asarray(g, float)
    e = np.sort(np.asarray(step_ends, float).ravel())
    n = int(len(e))
    cmd = None if commanded_heading_deg is None or not math.isfinite(
        float(commanded_heading_deg)) else float(commanded_heading_deg)
    if len(t) != len(g):
        raise ValueError(f"G has {len(g)} samples for {len(t)} times")
    if n < MIN_STEPS or len(t) < 2:
        return Stride(n, 0.0, 0.0, None, None, None, cmd, (0.0, 0.0), 0.0)
    order = np.argsort(t, kind="stable")
    t, xy = t[order], g[order, :2]
    pairs = n - 2  # pair k: from the end of step k to the end of step k + 2

    def c(k: int) -> np.ndarray:
        return centroid(t, xy, float(e[k]), float(e[k + 2]))

    first, last = c(0), c(pairs - 1)
    d = last - first
    travel = _heading_deg(d)
    if cmd is None:
        net = float(np.hypot(d[0], d[1]))
        err = None
    else:
        h = math.radians(cmd)
        net = float(d[0] * math.cos(h) + d[1] * math.sin(h))
        err = None if travel is None else _wrap_deg(travel - cmd)
    turn = None
    if pairs >= 3:
        mid = c(pairs // 2)
        h1, h2 = _heading_deg(mid - first), _heading_deg(last - mid)
        if h1 is not None and h2 is not None:
            turn = _wrap_deg(h2 - h1)
    span = 0.5 * (float(e[-1]) + float(e[-3])) - 0.5 * (float(e[0]) + float(e[2]))
    return Stride(n, net, net / (n - 3), travel, err, turn, cmd,
                  (float(d[0]), float(d[1])), span)


@dataclass(frozen=True)
class CircleFit:
    """How a walk followed a commanded circle: the radial error of its points (m, rms and
    largest; settled: after the first `settle` points, the circle being laid out from the
    pose the walk started in) and the angle it swept about the centre (deg, counter-clockwise
    positive)."""

    radius_error_m_rms: float
    radius_error_m_max: float
    radius_error_m_max_settled: float
    turn_deg: float
    points: int

    def as_dict(self) -> dict[str, float | int]:
        return {f"circle_{k}": v for k, v in asdict(self).items()}


def circle_fit(xy: Sequence[Sequence[float]] | np.ndarray, centre: Sequence[float],
               radius: float, settle: int = 20) -> CircleFit:
    """The points `xy` (N x 2, in walking order, e.g. C' at every end of step) against the
    circle of `centre` and `radius`; `settle` points are left out of the settled error when
    more than settle + 5 are given."""
    p = np.asarray(xy, float).reshape(-1, 2)
    if len(p) == 0:
        raise ValueError("circle_fit needs at least one point")
    if not (radius > 0 and math.isfinite(radius)):
        raise ValueError(f"circle radius must be > 0, got {radius}")
    d = p - np.asarray(centre, float)[:2]
    err = np.hypot(d[:, 0], d[:, 1]) - radius
    tail = err[settle:] if len(err) > settle + 5 else err
    ang = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    return CircleFit(float(np.sqrt(np.mean(err ** 2))), float(np.max(np.abs(err))),
                     float(np.max(np.abs(tail))), float(math.degrees(ang[-1] - ang[0])),
                     len(p))
