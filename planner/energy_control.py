"""Energy control (Sec. V-B1, eq. 8): a tilt of C at the end of every step, of size

    u[j] = u_ff[j] - (K_P E_e[j] + K_I sum_i E_e[i] + K_D (E_e[j] - E_e[j-1])),   E_e = E_d - E,

with E the oscillation energy of `dynamics.energy.oscillation_energy` (the one definition), read
at the end of the step when the object is momentarily at rest, so E is mostly potential.

Plant (eq. 7, Fig. 7): the change of energy over one step is affine in the tilt,
    E[j+1] - E[j] = kappa u[j] + c,
kappa the pumping gain (J/m) and c < 0 the loss of a free step. The feed-forward is the tilt
that makes the change zero, u_ff = -c / kappa. Both are identified online by recursive least
squares over the tilts (forgetting factor `forgetting`), started from the model's values.

Gains from a desired error response. With e = E_d - E and u - u_ff from (8),
    e[j+1] = e[j] + kappa (K_P e[j] + K_I S[j] + K_D (e[j] - e[j-1])),   S[j] = sum e,
whose characteristic polynomial is
    z^3 - (2 + kappa(K_P + K_I + K_D)) z^2 + (1 + kappa(K_P + 2 K_D)) z - kappa K_D.
Placing its roots at the chosen poles p1, p2, p3 (|p| < 1, per step) with
a2 = p1+p2+p3, a1 = p1p2+p1p3+p2p3, a0 = p1p2p3 gives
    kappa K_D = a0,  kappa K_P = a1 - 1 - 2 a0,  kappa K_I = a2 - 2 - kappa (K_P + K_D).
Poles (0.55, 0.55, 0) give a PI law (K_D = 0, which also keeps the noise of the energy
estimate out of a difference) whose error halves every step, with zero steady error against a
constant loss thanks to the integrator. The gait uses (0.85, 0.85, 0) (planner.gait.GaitConfig):
with an IMU-grade estimate the energy read per step is noisy by ~1.5 %, and each tilt also
turns the object, so a slower loop (error down 15 % per step, settled in ~20 steps) keeps the
tilt noise, and with it the heading noise, small. Since E_e
is E_d - E, the gains come out negative in the paper's sign convention (more tilt when E is
short). The gains are rescheduled whenever the identified kappa changes.

Saturation and anti-windup: u is clipped to [u_min, u_max]; when it saturates, the integral
is not accumulated (conditional integration), so a long swing-up does not wind the sum up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def design_gains(kappa: float, poles: tuple[float, float, float]) -> tuple[float, float, float]:
    """(K_P, K_I, K_D) placing the closed-loop error poles at `poles` for pumping gain kappa."""
    if not kappa > 0:
        raise ValueError(f"pumping gain kappa must be > 0, got {kappa}")
    p1, p2, p3 = poles
    if max(abs(p1), abs(p2), abs(p3)) >= 1:
        raise ValueError(f"poles must lie inside the unit circle, got {poles}")
    a2 = p1 + p2 + p3
    a1 = p1 * p2 + p1 * p3 + p2 * p3
    a0 = p1 * p2 * p3
    kd = a0
    kp = a1 - 1.0 - 2.0 * a0
    ki = a2 - 2.0 - kp - kd
    return kp / kappa, ki / kappa, kd / kappa


class AffineRLS:
    """Recursive least squares for y = kappa u + c (eq. 7) with forgetting."""

    def __init__(self, kappa0: float, c0: float, u_typical: float, forgetting: float = 0.99,
                 prior_weight: float = 5.0) -> None:
        # P = (sum x x^T)^-1: the prior counts as `prior_weight` tilts of size u_typical
        self.theta = np.array([kappa0, c0], dtype=float)
        self.P = np.diag([1.0 / (prior_weight * u_typical**2), 1.0 / prior_weight])
        self.lam = forgetting
        self.n = 0

    def update(self, u: float, y: float) -> None:
        if not (math.isfinite(u) and math.isfinite(y)):
            return
        x = np.array([u, 1.0])
        Px = self.P @ x
        k = Px / (self.lam + x @ Px)
        self.theta = self.theta + k * (y - x @ self.theta)
        self.P = (self.P - np.outer(k, Px)) / self.lam
        self.n += 1

    def restart(self, kappa0: float, loss0: float) -> None:
        """New prior (the tilt direction changed): identification and integral start over."""
        self.kappa0 = kappa0
        self.rls = AffineRLS(kappa0, -abs(loss0), u_typical=max(abs(loss0) / kappa0, 1e-3))
        self.sum_e = 0.0
        self.prev_e = None
        self.prev = None

    @property
    def kappa(self) -> float:
        return float(self.theta[0])

    @property
    def c(self) -> float:
        return float(self.theta[1])


@dataclass
class EnergyStep:
    """One evaluation of (8), logged for reports."""

    j: int
    energy: float
    error: float
    u_ff: float
    u: float
    saturated: bool


class EnergyController:
    """Eq. (8) with online identification of eq. (7); call `tilt(E)` once per end of step."""

    def __init__(self, kappa0: float, loss0: float, u_min: float, u_max: float,
                 poles: tuple[float, float, float] = (0.55, 0.55, 0.0),
                 identify: bool = True, kappa_range: tuple[float, float] = (0.3, 3.0)) -> None:
        if not u_max > u_min:
            raise ValueError(f"u_max ({u_max}) must exceed u_min ({u_min})")
        self.kappa0 = kappa0
        self.rls = AffineRLS(kappa0, -abs(loss0), u_typical=max(abs(loss0) / kappa0, 1e-3))
        self.u_min, self.u_max = u_min, u_max
        self.poles = poles
        self.identify = identify
        self.kappa_range = kappa_range
        self.setpoint = 0.0
        self.sum_e = 0.0
        self.prev_e: float | None = None
        self.prev: tuple[float, float] | None = None  # (E, u) of the last tilt
        self.j = 0
        self.log: list[EnergyStep] = []

    def restart(self, kappa0: float, loss0: float) -> None:
        """New prior (the tilt direction changed): identification and integral start over."""
        self.kappa0 = kappa0
        self.rls = AffineRLS(kappa0, -abs(loss0), u_typical=max(abs(loss0) / kappa0, 1e-3))
        self.sum_e = 0.0
        self.prev_e = None
        self.prev = None

    @property
    def kappa(self) -> float:
        lo, hi = self.kappa_range
        return float(np.clip(self.rls.kappa, lo * self.kappa0, hi * self.kappa0))

    @property
    def gains(self) -> tuple[float, float, float]:
        return design_gains(self.kappa, self.poles)

    def u_ff(self) -> float:
        return float(np.clip(-self.rls.c / self.kappa, self.u_min, self.u_max))

    def set_setpoint(self, e_desired: float, reset_integral: bool = False) -> None:
        self.setpoint = float(e_desired)
        if reset_integral:
            self.sum_e = 0.0
            self.prev_e = None

    def observe(self, energy: float) -> None:
        """Energy at an end of step without a tilt evaluation (identification only)."""
        if self.prev is not None and self.identify:
            e0, u0 = self.prev
            self.rls.update(u0, energy - e0)
        self.prev = None

    def tilt(self, energy: float, u_ff: float | None = None) -> float:
        """The tilt u[j] (m, signed: < 0 takes energy out) for the energy read at this end of
        step; also feeds the previous (u, energy change) pair to the identification."""
        if not math.isfinite(energy):
            return 0.0
        if self.prev is not None and self.identify:
            e0, u0 = self.prev
            self.rls.update(u0, energy - e0)
        kp, ki, kd = self.gains
        e = self.setpoint - energy
        de = 0.0 if self.prev_e is None else e - self.prev_e
        ff = self.u_ff() if u_ff is None else u_ff
        s_try = self.sum_e + e
        u = ff - (kp * e + ki * s_try + kd * de)
        sat = u > self.u_max or u < self.u_min
        if sat:
            u = float(np.clip(u, self.u_min, self.u_max))
            # conditional integration: accumulate only if this error moves u back inside
            pushes_up = -ki * e > 0
            if (u >= self.u_max and not pushes_up) or (u <= self.u_min and pushes_up):
                self.sum_e = s_try
        else:
            self.sum_e = s_try
        self.prev_e = e
        self.prev = (energy, u)
        self.j += 1
        self.log.append(EnergyStep(self.j, energy, e, ff, u, sat))
        return u
