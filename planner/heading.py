"""Heading control (Sec. V-B2) and the guidance on top of it.

The walking direction is the lean direction x_g = (-sin psi, cos psi), heading angle
psi + 90 deg, read at the middle of a step (phi = 0, the symmetric pose). The object is steered
by lessening one side's tilts (Sec. V-B2): a steer s in [-1, 1] scales the tilts at the extremes
of one side by (1 - |s|); the energy controller makes up for the difference on the other side.

Guidance modes, each giving a desired heading every step from the position of the control point's
foot C' (beyond the paper, whose long runs were steered by hand):
- heading: hold a heading;
- waypoint: head for a point, done within a tolerance;
- circle: follow a circle (centre, radius, direction) with radial-error feedback.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def wrap(a: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def heading_of(psi: float) -> float:
    """Walking heading (world angle of x_g) for precession psi."""
    return wrap(psi + math.pi / 2)


@dataclass
class Guidance:
    """What the object is asked to do: mode 'heading' | 'waypoint' | 'circle'."""

    mode: str = "heading"
    heading: float = 0.0                    # rad (heading mode)
    origin: tuple[float, float] = (0.0, 0.0)  # a point of the line (heading mode)
    target: tuple[float, float] = (0.0, 0.0)  # waypoint or circle centre
    radius: float = 0.0                     # circle radius (m)
    direction: int = 1                      # circle: +1 counter-clockwise, -1 clockwise
    tolerance: float = 0.05                 # waypoint reached within (m)


class HeadingController:
    """Desired heading from the guidance, and the steer from the heading error, a PID per step:
    the steer sets the turn per step (the heading integrates it), so the integral makes up for a
    constant turn (a circle) or a constant bias (asymmetric pumping) without a standing error;
    the derivative damps the loop."""

    def __init__(self, gain: float = 2.5, rate_gain: float = 4.0, steer_max: float = 0.8,
                 lookahead: float = 0.25, sign: int = 1, integral_gain: float = 0.0) -> None:
        self.gain = gain
        self.integral_gain = integral_gain
        self.integral_band = math.radians(12.0)
        self._sum = 0.0
        self.rate_gain = rate_gain
        self.steer_max = steer_max
        self.lookahead = lookahead
        self.sign = sign
        self.guidance: Guidance | None = None
        self._prev_err: float | None = None
        self.reached = False

    def set(self, guidance: Guidance) -> None:
        self.guidance = guidance
        self._prev_err = None
        self._sum = 0.0
        self.reached = False

    def desired_heading(self, pos: np.ndarray) -> float | None:
        g = self.guidance
        if g is None:
            return None
        x, y = float(pos[0]), float(pos[1])
        if g.mode == "heading":
            return g.heading
        if g.mode == "waypoint":
            dx, dy = g.target[0] - x, g.target[1] - y
            if math.hypot(dx, dy) <= g.tolerance:
                self.reached = True
            return math.atan2(dy, dx)
        if g.mode == "circle":
            rx, ry = x - g.target[0], y - g.target[1]
            r = math.hypot(rx, ry)
            ang = math.atan2(ry, rx)
            tangent = ang + g.direction * math.pi / 2
            # radial error: steer inward when outside, outward when inside
            corr = math.atan2(r - g.radius, self.lookahead)
            return wrap(tangent + g.direction * corr)
        raise ValueError(f"unknown guidance mode '{g.mode}'")

    def distance_to_go(self, pos: np.ndarray) -> float:
        g = self.guidance
        if g is None or g.mode != "waypoint":
            return math.inf
        return math.hypot(g.target[0] - pos[0], g.target[1] - pos[1])

    def steer(self, heading: float, desired: float | None) -> tuple[float, float]:
        """(steer in [-steer_max, steer_max], heading error) for the measured heading."""
        if desired is None:
            return 0.0, 0.0
        err = wrap(desired - heading)
        de = 0.0 if self._prev_err is None else wrap(err - self._prev_err)
        self._prev_err = err
        s_pd = self.gain * err + self.rate_gain * de
        s_try = self._sum + err
        s = self.sign * (s_pd + self.integral_gain * s_try)
        # anti-windup: integrate only near the heading (a large turn is the P and D terms'
        # job) and while the steer is not saturated (or when the sum unwinds)
        if abs(err) < self.integral_band and (
                abs(s) < self.steer_max or abs(s_pd + self.integral_gain * s_try) < abs(
                s_pd + self.integral_gain * self._sum)):
            self._sum = s_try
        s = self.sign * (s_pd + self.integral_gain * self._sum)
        return float(np.clip(s, -self.steer_max, self.steer_max)), err
