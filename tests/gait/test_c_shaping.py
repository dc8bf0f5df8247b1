"""The C target shaped for a robot with an acceleration limit (GaitConfig.c_accel_max): the
superposed moves of C stay within it, the moves still end where they were meant to, and a
closed-loop walk with an arm-like lag keeps walking with the shaped target."""

from __future__ import annotations

import math

import numpy as np

from dynamics.object import load_object
from planner.gait import GaitConfig
from planner.trajectory import CTrajectory, Move
from sim.closedloop import ClosedLoopSim, SimConfig


def _peak_acc(traj: CTrajectory, t0: float, t1: float) -> float:
    _, _, a = traj.eval_many(np.linspace(t0, t1, 2000))
    return float(np.max(np.hypot(a[:, 0], a[:, 1])))


def test_add_limited_bounds_the_superposed_acceleration_and_keeps_the_end_point() -> None:
    a_max = 5.0
    plain, shaped = CTrajectory(np.zeros(3)), CTrajectory(np.zeros(3))
    moves = [Move(0.0, 0.2, np.array([0.15, 0.0, 0.0]), kind="tilt"),
             Move(0.1, 0.25, np.array([0.03, 0.06, 0.0]), kind="nutation")]
    for m in moves:
        plain.add(m)
        shaped.add_limited(m, a_max, v_max=1.0)
    # unshaped: a 0.15 m minimum-jerk tilt in 0.2 s peaks at 10/sqrt(3) * 0.15 / 0.04 m/s^2
    assert _peak_acc(plain, 0.0, 1.0) > 20.0
    assert _peak_acc(shaped, 0.0, 3.0) <= a_max * 1.01
    v_pk, _ = shaped.peak(0.0, 3.0)
    assert v_pk <= 1.0 * 1.01
    # the same displacements, only slower
    np.testing.assert_allclose(shaped.end_position(), plain.end_position(), atol=1e-12)
    assert all(s.duration >= m.duration for s, m in zip(shaped.moves, moves, strict=True))
    assert shaped.moves[0].duration < 1.0  # stretched only as much as needed (~0.42 s)
    t_end = max(m.t_end for m in shaped.moves)
    np.testing.assert_allclose(shaped.eval(t_end + 1e-6)[0], plain.end_position(), atol=1e-9)


def test_halt_with_an_acceleration_limit_comes_to_rest_within_it() -> None:
    traj = CTrajectory(np.zeros(3))
    traj.add(Move(0.0, 1.0, np.array([0.5, 0.0, 0.0])))  # 0.94 m/s at t = 0.5
    v = traj.eval(0.5)[1]
    fast, slow = CTrajectory(np.zeros(3)), CTrajectory(np.zeros(3))
    for tr in (fast, slow):
        tr.add(Move(0.0, 1.0, np.array([0.5, 0.0, 0.0])))
    fast.halt(0.5, 0.2)
    slow.halt(0.5, 0.2, a_max=3.0)
    assert _peak_acc(fast, 0.5, 2.0) > 6.0
    assert _peak_acc(slow, 0.5, 5.0) <= 3.0 * 1.01
    end = slow.moves[0].t_end
    p, v_end, a_end = slow.eval(end + 1e-6)
    assert np.allclose(v_end, 0.0) and np.allclose(a_end, 0.0)
    # it stops ahead of where it was, by about v T / 2
    assert 0.0 < p[0] - traj.eval(0.5)[0][0] <= float(v[0]) * slow.moves[0].duration


def _walk(cfg: GaitConfig, steps: int = 20) -> tuple[dict, float]:
    """A closed-loop walk with an arm-like lag (50 ms, 20 ms latency); the largest horizontal
    acceleration of the C target the gait sampled over the run."""
    sim = ClosedLoopSim(load_object("large-steel"), cfg, SimConfig(lag=0.05, latency_ms=20.0))
    acc: list[float] = []
    step = sim.step_chunk

    def chunk() -> None:
        step()
        a = sim.gait.sample(sim.t).acceleration
        acc.append(math.hypot(a[0], a[1]))

    sim.step_chunk = chunk
    res = sim.run(steps, max_time=60.0)
    return res.summary, max(acc)


def test_a_walk_with_the_arm_shaping_keeps_the_c_target_within_the_limit() -> None:
    shaped, a_shaped = _walk(GaitConfig(nutation=20.0, amplitude=25.0, c_accel_max=5.0,
                                        tilt_mode="y_g"))
    assert a_shaped <= 5.0 * 1.01
    assert shaped["steps"] >= 20 and not shaped["fell"], shaped["reasons"]
    assert abs(shaped["amplitude_deg_mean"] - 25.0) < 2.0
    assert shaped["forward_per_step_m"] > 0.001
    # the default gait (sim robots) is untouched: its tilts need far more
    default, a_default = _walk(GaitConfig(nutation=20.0, amplitude=25.0, tilt_mode="y_g"))
    assert a_default > 8.0 and default["steps"] >= 20
