"""A motion-controlled robot as the closed-loop simulation sees it: its position follows the
target with a pure latency and a first-order lag (time constant tau),

    p'(t) = (r(t - latency) - p(t)) / tau,

integrated exactly for a target that is linear between samples. The output carries the velocity
and acceleration the DAE's C constraint needs (v = p', a = (r' - v) / tau)."""

from __future__ import annotations

import math

import numba as nb
import numpy as np


@nb.njit(cache=True)
def lag_track(p0: np.ndarray, r: np.ndarray, rd: np.ndarray, tau: float, h: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions, velocities, accelerations (n, 3) at the n sample times of the target r
    (n, 3) with rate rd, spaced h, starting from p0 at the first sample."""
    n = r.shape[0]
    p = np.empty((n, 3))
    v = np.empty((n, 3))
    a = np.empty((n, 3))
    e = math.exp(-h / tau)
    for i in range(3):
        p[0, i] = p0[i]
    for k in range(1, n):
        for i in range(3):
            # exact solution for r linear on [t_{k-1}, t_k]: r = r0 + s (t - t0)
            s = (r[k, i] - r[k - 1, i]) / h
            d0 = p[k - 1, i] - r[k - 1, i] + s * tau
            p[k, i] = r[k, i] - s * tau + d0 * e
    for k in range(n):
        for i in range(3):
            v[k, i] = (r[k, i] - p[k, i]) / tau
            a[k, i] = (rd[k, i] - v[k, i]) / tau
    return p, v, a


class RobotModel:
    """One robot: latency (s) and lag (s). `track` advances it over a chunk of target samples."""

    def __init__(self, p0: np.ndarray, lag: float = 0.02, latency: float = 0.0) -> None:
        if not lag > 0:
            raise ValueError(f"robot lag must be > 0 s, got {lag}")
        if latency < 0:
            raise ValueError(f"latency must be >= 0 s, got {latency}")
        self.p = np.array(p0, float).reshape(3)
        self.lag = lag
        self.latency = latency

    def track(self, r: np.ndarray, rd: np.ndarray, h: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """r, rd: target and its rate at the chunk's sample times (already delayed by the
        latency); the first sample is the current time."""
        p, v, a = lag_track(self.p, np.ascontiguousarray(r), np.ascontiguousarray(rd),
                            self.lag, h)
        self.p = p[-1].copy()
        return p, v, a
