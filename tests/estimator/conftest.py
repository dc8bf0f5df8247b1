"""Shared truth and estimator runs for the estimator tests (computed once per session)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest

from dynamics import kinematics
from dynamics.energy import mechanical_energy, oscillation_energy
from dynamics.object import PRESETS, ObjectModel
from dynamics.state import ObjectState
from sim.estimated import EstimatedObserver
from sim.sensors import MocapSpec, Truth, scripted_walk

DURATION = 10.0
DROPOUT = (5.0, 5.5)
SETTLE = 2.0


@dataclass
class Run:
    """States read at 100 Hz from one estimator run and their errors against the truth."""

    obs: EstimatedObserver
    k: list[int] = field(default_factory=list)
    states: list[ObjectState] = field(default_factory=list)

    def errors(self, truth: Truth, obj: ObjectModel, t_min: float = SETTLE,
               t_max: float = math.inf) -> dict[str, np.ndarray]:
        e: dict[str, list[float]] = {k: [] for k in ("t", "phi", "theta", "psi", "phidot", "G",
                                                     "E", "E_true", "E_abs", "E_std")}
        for k, st in zip(self.k, self.states, strict=True):
            t = float(truth.t[k])
            if not t_min <= t <= t_max:
                continue
            y = truth.y[k]
            e["t"].append(t)
            e["phi"].append(st.q[4] - y[4])
            e["theta"].append(st.q[3] - y[3])
            e["psi"].append(math.remainder(st.q[2] - y[2], 2 * math.pi))
            e["phidot"].append(st.qd[4] - y[9])
            g = kinematics.points(obj, y[:5])["G"]
            e["G"].append(float(np.hypot(*(st.G[:2] - g[:2]))))
            eo = oscillation_energy(obj, y[:5], y[5:])
            e["E"].append(st.energy_osc - eo)
            e["E_true"].append(eo)
            e["E_abs"].append(st.energy - mechanical_energy(obj, y[:5], y[5:]))
            e["E_std"].append(st.energy_std)
        return {k: np.array(v) for k, v in e.items()}


def rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(v))))


def run_estimator(obj: ObjectModel, truth: Truth, mode: str, seed: int = 1,
                  dropout: tuple[float, float] | None = DROPOUT, every: int = 10,
                  hook: Callable[[EstimatedObserver, float], None] | None = None,
                  **kw: object) -> Run:
    """Sensors sampled from the truth at 1 kHz, the state read every `every` steps; `hook`
    is called before each step (to restart or disturb the estimator)."""
    mocap = kw.pop("mocap", None) or MocapSpec(dropouts=[dropout] if dropout else [])
    obs = EstimatedObserver(obj, seed=seed, mode=mode, mocap=mocap, **kw)  # type: ignore[arg-type]
    run = Run(obs)
    for k in range(len(truth.t)):
        t = float(truth.t[k])
        if hook is not None:
            hook(obs, t)
        obs.feed(obs.sample(t, truth.y[k]))
        if k % every == 0:
            run.k.append(k)
            run.states.append(obs.estimator.state(t))
    return run


@pytest.fixture(scope="session")
def obj() -> ObjectModel:
    return PRESETS["large-steel"]


@pytest.fixture(scope="session")
def truth(obj: ObjectModel) -> Truth:
    return scripted_walk(obj, DURATION)


@pytest.fixture(scope="session")
def runs(obj: ObjectModel, truth: Truth) -> dict[str, Run]:
    return {m: run_estimator(obj, truth, m) for m in ("fused", "imu_only", "mocap_only")}


@pytest.fixture(scope="session")
def helpers() -> dict:
    return {"run": run_estimator, "rms": rms, "DROPOUT": DROPOUT, "SETTLE": SETTLE}
