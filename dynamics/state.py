"""The object state exchanged between the estimator, the planner and the simulators."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ObjectState:
    """The object's state at time t (seconds, monotonic).

    q = (x_D, y_D, psi, theta, phi) and q_dot as in the paper; G, D, C are world positions of the
    contact point, the disk centre and the control point; energy is E = T + V (J) and
    energy_osc the oscillation energy above the equilibrium for the current height of C.
    `valid` is False when the source (estimator) does not trust it.
    """

    t: float
    q: np.ndarray
    qd: np.ndarray
    G: np.ndarray = field(default_factory=lambda: np.zeros(3))
    D: np.ndarray = field(default_factory=lambda: np.zeros(3))
    C: np.ndarray = field(default_factory=lambda: np.zeros(3))
    energy: float = 0.0
    energy_osc: float = 0.0
    energy_std: float = 0.0
    valid: bool = True

    @property
    def psi(self) -> float:
        return float(self.q[2])

    @property
    def theta(self) -> float:
        return float(self.q[3])

    @property
    def phi(self) -> float:
        return float(self.q[4])

    @property
    def phi_dot(self) -> float:
        return float(self.qd[4])
