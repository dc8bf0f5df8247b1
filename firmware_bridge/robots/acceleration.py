"""The acceleration a robot backend reports: from successive measured velocities, low-passed.

Neither RTDE nor MAVSDK's position telemetry carries an acceleration, but the consumers of a
robot's state need one: the SITL world (sim/world.py) extrapolates C with it between states,
and without it C's velocity steps at every state and the object is driven wrongly. Pure: the
caller gives the sample times.
"""

from __future__ import annotations

import numpy as np


class VelocityDifferentiator:
    """a = d v / d t of successive samples, low-passed with `tau_s`; a gap shorter than
    `min_dt_s` or longer than `max_gap_s` (a stall, a reconnect) restarts the difference
    without touching the filtered value."""

    def __init__(self, tau_s: float, min_dt_s: float = 1e-3, max_gap_s: float = 0.5) -> None:
        if not tau_s > 0:
            raise ValueError(f"tau_s must be > 0, got {tau_s}")
        self.tau_s = tau_s
        self.min_dt_s = min_dt_s
        self.max_gap_s = max_gap_s
        self.value = np.zeros(3)
        self._prev: tuple[float, np.ndarray] | None = None

    def update(self, t: float, velocity: np.ndarray) -> np.ndarray:
        """Feed the velocity measured at t; returns (a copy of) the filtered acceleration.
        A non-finite velocity is ignored."""
        v = np.asarray(velocity, float)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            return self.value.copy()
        if self._prev is not None:
            dt = t - self._prev[0]
            if dt < self.min_dt_s:
                return self.value.copy()  # the same sample again: keep the older reference
            if dt < self.max_gap_s:
                a = (v - self._prev[1]) / dt
                self.value = self.value + min(1.0, dt / self.tau_s) * (a - self.value)
        self._prev = (float(t), v.copy())
        return self.value.copy()
