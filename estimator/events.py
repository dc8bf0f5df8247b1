"""Step events of rock and walk (paper Sec. V-B): the end of a step, when the spin rate phi_dot
crosses zero at a spin extreme (the object is at rest: time to tilt), and the middle of a step,
when the spin phi crosses zero (the equilibrium: time to correct the nutation).

The detector is shared by the estimator, the truth of the simulations and, if it wants, the
planner (which sits above the estimator and may import it). Crossing times are interpolated
linearly between samples; events must alternate sides, which removes the chatter of a noisy
estimate around a crossing.
"""

from __future__ import annotations

import math


class StepEventDetector:
    """Detects end-of-step and middle-of-step events in a stream (t, phi, phi_dot)."""

    def __init__(self, phi_min: float = math.radians(2.0),
                 phidot_min: float = math.radians(5.0), min_interval: float = 0.15) -> None:
        self.phi_min = phi_min
        self.phidot_min = phidot_min
        self.min_interval = min_interval
        self._prev: tuple[float, float, float] | None = None
        self._last_end: tuple[float, float] | None = None     # (t, sign of phi)
        self._last_mid: tuple[float, float] | None = None     # (t, sign of phi_dot)
        self.steps = 0

    def reset(self) -> None:
        self._prev = None

    def update(self, t: float, phi: float, phidot: float) -> list[dict]:
        """Feed one sample (t increasing); returns the events found since the previous one:
        {"t", "kind": "end"|"middle", "phi", "phi_dot", "side" (+1/-1), "step"}."""
        out: list[dict] = []
        if not (math.isfinite(t) and math.isfinite(phi) and math.isfinite(phidot)):
            return out
        prev = self._prev
        if prev is not None and t <= prev[0]:
            return out
        self._prev = (t, phi, phidot)
        if prev is None:
            return out
        t0, phi0, pd0 = prev
        if (pd0 > 0.0) != (phidot > 0.0) and pd0 != phidot:
            a = pd0 / (pd0 - phidot)
            te = t0 + a * (t - t0)
            phie = phi0 + a * (phi - phi0)
            side = 1.0 if phie > 0 else -1.0
            ok = abs(phie) >= self.phi_min
            if ok and self._last_end is not None:
                ok = side != self._last_end[1] and te - self._last_end[0] >= self.min_interval
            if ok:
                self._last_end = (te, side)
                self.steps += 1
                out.append({"t": te, "kind": "end", "phi": phie, "phi_dot": 0.0,
                            "side": side, "step": self.steps})
        if (phi0 > 0.0) != (phi > 0.0) and phi0 != phi:
            a = phi0 / (phi0 - phi)
            tm = t0 + a * (t - t0)
            pdm = pd0 + a * (phidot - pd0)
            side = 1.0 if pdm > 0 else -1.0
            ok = abs(pdm) >= self.phidot_min
            if ok and self._last_mid is not None:
                ok = side != self._last_mid[1] and tm - self._last_mid[0] >= self.min_interval
            if ok:
                self._last_mid = (tm, side)
                out.append({"t": tm, "kind": "middle", "phi": 0.0, "phi_dot": pdm,
                            "side": side, "step": self.steps})
        out.sort(key=lambda e: e["t"])
        return out
