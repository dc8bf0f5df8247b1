"""The SITL world's warm-up: `World.advance` and the sensor models on a synthetic motion, so every
compiled kernel the sim service steps is compiled (or loaded from numba's cache) before the
world starts its clock.

numba compiles a kernel at its first call, once per argument type signature. The caller passes
a throwaway World made with the same object, step, rolling resistance and fall limit as its own
(C taken as the one "robot" point), and sensor models made as its own; the warm-up sways C
sideways so the object rocks, feeds the robots' state ahead of the world's time now and then
(the catch-up along the recorded motion), and per tick advances exactly to the tick's time,
reads the truth and the force at C, and samples the sensors. Pure: time is simulated.
"""

from __future__ import annotations

import math

import numpy as np

from planner.allocation import force_at_c
from sim.world import World


def warm_up(world: World, seconds: float = 1.0, tick_hz: float = 200.0,
            robot_hz: float = 100.0, max_steps: int | None = None, sensors: tuple = (),
            c_amplitude: float = 0.01, c_hz: float = 0.8) -> dict:
    """Step `world` (throwaway, its c_from_robots the identity on one point) for `seconds`
    ticks of 1 / tick_hz; `sensors`: models with `sample(t, y)` (sim.sensors). max_steps: the
    service's per-tick limit of DAE steps (default: 50 ms of them, plus two)."""
    if max_steps is None:
        max_steps = int(0.05 / world.dt) + 2
    t0 = world.t
    c0 = np.asarray(world.truth()["C"], float)
    w = 2.0 * math.pi * c_hz
    n_ticks = int(round(seconds * tick_hz))
    every = max(1, int(round(tick_hz / robot_hz)))
    samples = 0
    for k in range(1, n_ticks + 1):
        t = t0 + k / tick_hz
        if k % every == 0:
            s = t - t0 + (0.004 if k % (4 * every) == 0 else 0.0)  # now and then ahead
            c = c0 + np.array([c_amplitude * math.sin(w * s), 0.0, 0.0])
            v = np.array([c_amplitude * w * math.cos(w * s), 0.0, 0.0])
            a = np.array([-c_amplitude * w * w * math.sin(w * s), 0.0, 0.0])
            world.set_robots(t0 + s, [c], [v], [a])
        world.advance(t, max_steps=max_steps, exact=True)
        truth = world.truth()
        force_at_c(world.obj, world.y[:5], world.y[5:], world.lam)
        for model in sensors:
            samples += len(model.sample(world.t, world.y))
        if truth["fell"]:
            break
    return {"ticks": n_ticks, "dae_steps": int(world.steps), "samples": samples,
            "fell": bool(world.fell)}
