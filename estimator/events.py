"""Step events from the object state (Sec. V-B): the end of a step, when the spin rate crosses
zero at an extreme of the rocking, and the middle of a step, when the spin crosses zero.

Both detections use hysteresis so that noisy estimates cannot chatter:
- the sign of the spin rate flips only once |phi_dot| exceeds `rate_band` on the other side, and
  only at an extreme with |phi| >= `min_extreme` (a small wobble is no step);
- the sign of the spin flips only once |phi| exceeds `spin_band` on the other side;
- events must alternate end, middle, end, ... and an event is refused within `refractory`
  seconds of the previous one.
A Schmitt trigger of band b on a signal with noise sigma fires falsely with a probability that
falls like exp(-b^2 / 2 sigma^2) per sample; the detection delay is b / |slope| (phi_ddot at the
extreme, phi_dot at the middle), a few milliseconds for the bands below.

The one detector of the project: the gait times its tilts by it (planner.gait), the estimator
reports the events of its state by it, and the simulations' truth is cut into steps by it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class StepEvent:
    """A detected event: kind 'end' (extreme of the rocking) or 'middle' (phi = 0)."""

    t: float
    kind: str
    phi: float       # spin at detection (rad)
    phi_dot: float   # spin rate at detection (rad/s)
    side: int        # end: sign of phi at the extreme (+1/-1); middle: sign of phi_dot
    extreme: float   # end: spin at the extreme (rad, tracked); middle: 0
    index: int       # number of end events so far (the step count)

    def to_dict(self) -> dict:
        return {"t": self.t, "kind": self.kind, "phi": self.phi, "phi_dot": self.phi_dot,
                "side": self.side, "extreme": self.extreme, "step": self.index}


def _schmitt(sign: int, x: float, band: float) -> tuple[int, bool]:
    """A Schmitt trigger on x of half-width band: the new sign (0 until |x| first exceeds the
    band) and whether it flipped (x beyond the band on the other side)."""
    if sign == 0:
        return (1 if x > 0 else -1) if abs(x) > band else 0, False
    if sign * x < -band:
        return -sign, True
    return sign, False


class StepDetector:
    """Feeds on (t, phi, phi_dot) samples; returns the events they complete."""

    def __init__(self, rate_band: float = 0.04, spin_band: float = math.radians(0.4),
                 min_extreme: float = math.radians(0.5), refractory: float = 0.08) -> None:
        if rate_band <= 0 or spin_band <= 0:
            raise ValueError("hysteresis bands must be > 0")
        self.rate_band = rate_band
        self.spin_band = spin_band
        self.min_extreme = min_extreme
        self.refractory = refractory
        self.reset()

    def reset(self) -> None:
        self._rate_sign = 0
        self._spin_sign = 0
        self._peak = 0.0
        self._last_kind = ""
        self._last_t = -math.inf
        self.steps = 0

    def update(self, t: float, phi: float, phi_dot: float) -> list[StepEvent]:
        out: list[StepEvent] = []
        if not (math.isfinite(phi) and math.isfinite(phi_dot)):
            return out
        # extreme tracking: the largest |phi| since the last middle
        if abs(phi) > abs(self._peak):
            self._peak = phi
        # spin rate with hysteresis
        self._rate_sign, turned = _schmitt(self._rate_sign, phi_dot, self.rate_band)
        if turned:
            # the rate turned: an extreme of sign -new_rate_sign just passed
            side = -self._rate_sign
            if (abs(self._peak) >= self.min_extreme and self._peak * side > 0
                    and self._last_kind != "end" and t - self._last_t >= self.refractory):
                self.steps += 1
                out.append(StepEvent(t, "end", phi, phi_dot, side, self._peak, self.steps))
                self._last_kind = "end"
                self._last_t = t
        # spin with hysteresis
        self._spin_sign, crossed = _schmitt(self._spin_sign, phi, self.spin_band)
        if crossed:
            if self._last_kind == "end" and t - self._last_t >= self.refractory:
                out.append(StepEvent(t, "middle", phi, phi_dot, self._spin_sign, 0.0,
                                     self.steps))
                self._last_kind = "middle"
                self._last_t = t
            self._peak = phi
        return out
