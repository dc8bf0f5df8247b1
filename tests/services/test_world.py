"""sim/world.py, the SITL world: the DAE driven by the robots' measured motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics.kinematics import configuration, points
from dynamics.object import load_object
from sim.world import World

OBJ = load_object("large-steel")


def _world(phi_dot0: float = 0.0, **kw) -> tuple[World, np.ndarray]:
    c0 = np.array([0.0, 0.0, OBJ.height_for_nutation(math.radians(20.0))])
    q0 = configuration(OBJ, c0, math.radians(20.0))
    w = World(OBJ, q0, lambda ps, c, g: ps[0], phi_dot0=phi_dot0, **kw)
    return w, points(OBJ, q0)["C"]


def test_free_rocking_with_c_held_conserves_energy_and_is_symmetric():
    w, c = _world(phi_dot0=0.8)
    w.set_robots(0.0, [c], [np.zeros(3)])
    e0 = w.truth()["energy"]
    phis = []
    for _ in range(400):
        w.advance(w.t + 0.01)
        phis.append(w.y[4])
    assert abs(w.truth()["energy"] - e0) < 1e-9 * max(1.0, abs(e0))
    assert max(phis) == pytest.approx(-min(phis), rel=1e-3)
    assert np.allclose(w.truth()["C"][:2], c[:2], atol=1e-9)  # C stays where the robot is


def test_exact_advance_ends_at_the_requested_time_and_matches_the_fixed_grid():
    """The sim service advances to `now` itself (a shorter last step), so the state it
    publishes is not up to dt old; irregular ends change neither the energy nor the motion."""
    w, c = _world(phi_dot0=0.8)
    ref, _ = _world(phi_dot0=0.8)
    for x in (w, ref):
        x.set_robots(0.0, [c], [np.zeros(3)])
    e0 = w.truth()["energy"]
    rng = np.random.default_rng(3)
    t_end = 2.0
    while w.t < t_end - 1e-9:
        t_to = min(w.t + float(rng.uniform(0.0003, 0.0071)), t_end)
        w.advance(t_to, exact=True)
        assert w.t == pytest.approx(t_to, abs=1e-12)
    ref.advance(t_end, max_steps=10_000)
    assert ref.t == pytest.approx(t_end, abs=1e-9)
    assert abs(w.truth()["energy"] - e0) < 1e-9 * max(1.0, abs(e0))
    assert np.allclose(w.y, ref.y, atol=1e-7)  # RK4 at both step patterns: the same motion


def test_c_follows_the_robots_and_is_held_when_they_go_silent():
    w, c = _world()
    v = np.array([0.05, 0.0, 0.0])
    for k in range(100):  # robot states at 100 Hz, the world at 1 kHz in between
        t = 0.01 * k
        w.set_robots(t, [c + v * t], [v], [np.zeros(3)])
        w.advance(t + 0.01)
    assert w.truth()["C"][0] == pytest.approx(c[0] + 0.05 * 1.0, abs=1e-6)
    x_last = w.truth()["C"][0]
    w.advance(w.t + 0.5)  # silence: extrapolated for at most 0.1 s, then held
    assert w.truth()["C"][0] == pytest.approx(x_last + 0.05 * 0.09, abs=2e-3)
    x_held = w.truth()["C"][0]
    w.advance(w.t + 0.2)
    assert w.truth()["C"][0] == pytest.approx(x_held, abs=1e-9)


def test_fall_is_detected_and_freezes():
    w, c = _world(fall_nutation=math.radians(25.0))
    # drag C away fast: the nutation grows past the fall limit
    for k in range(200):
        t = 0.01 * k
        w.set_robots(t, [c + np.array([0.0, -0.8 * t, 0.0])], [np.array([0.0, -0.8, 0.0])])
        w.advance(t + 0.01)
        if w.fell:
            break
    assert w.fell and w.truth()["fell"]
    y = w.y.copy()
    w.advance(w.t + 1.0)
    assert np.array_equal(w.y, y)


def _kick_response(with_acceleration: bool) -> tuple[float, float]:
    """|phi| max within 1.2 s of a 8 cm sideways min-jerk move of C in 0.3 s, sampled at
    200 Hz as the sim service does (the robots' states), and the same with the exact C
    trajectory at every DAE step (1 kHz)."""
    from dynamics import dae
    from dynamics.kinematics import consistent_velocity
    from planner.trajectory import Move

    nut = math.radians(55.0)
    c0 = np.array([0.0, 0.0, OBJ.height_for_nutation(nut)])
    q0 = configuration(OBJ, c0, nut)
    c = points(OBJ, q0)["C"]
    move = Move(0.05, 0.3, np.array([0.08, 0.0, 0.0]))
    w = World(OBJ, q0, lambda ps, c, g: ps[0])
    phis = []
    for k in range(240):
        t = 0.005 * k
        p, v, a = (x[0] for x in move.eval_many(np.array([t])))
        w.set_robots(t, [c + p], [v], [a] if with_acceleration else None)
        w.advance(t + 0.005, max_steps=10, exact=True)
        phis.append(abs(w.y[4]))
    y = np.concatenate([q0, consistent_velocity(OBJ, q0, 0.0)])
    n = 1200
    ts = 1e-3 * (np.arange(n)[:, None] + np.array([0.0, 0.5, 1.0])[None, :])
    p, v, a = move.eval_many(ts.ravel())
    refs = np.empty((n, 3, 6))
    refs[..., 0:2] = (c[:2] + p[:, :2]).reshape(n, 3, 2)
    refs[..., 2:4] = v[:, :2].reshape(n, 3, 2)
    refs[..., 4:6] = a[:, :2].reshape(n, 3, 2)
    traj = np.empty((n, 10))
    dae.rk4_run(y, np.array(OBJ.params), refs, np.zeros(3), 0.0, 1e-3, traj, np.empty((0, 4)),
                np.empty(0))
    return max(phis), float(np.abs(traj[:, 4]).max())


def test_a_tilt_of_c_rocks_the_object_as_the_exact_trajectory_does():
    """A sideways tilt of C sampled at 200 Hz rocks the object as the exact trajectory at
    every DAE step does, whether the robots report their acceleration or not: the world joins
    each new state to the reference without a jump, and what is left its projection absorbs
    by rolling (the mass-weighted correction), not by turning the object about the vertical
    (the PX4 swing-up once stalled at ~1 deg for a reference whose velocity stepped)."""
    world, exact = _kick_response(with_acceleration=True)
    assert exact > math.radians(1.0)
    assert world == pytest.approx(exact, rel=0.05)
    stepped, _ = _kick_response(with_acceleration=False)
    assert stepped == pytest.approx(exact, rel=0.05)


def _rock_with_noisy_states(noise_m: float, seed: int = 1) -> dict:
    """The object rocked by a sideways sine of C for 6 s, the robot's states at 200 Hz with
    position noise and without acceleration (the worst a robot may report)."""
    nut = math.radians(30.0)
    c0 = np.array([0.0, 0.0, OBJ.height_for_nutation(nut)])
    q0 = configuration(OBJ, c0, nut)
    c = points(OBJ, q0)["C"]
    w = World(OBJ, q0, lambda ps, c, g: ps[0])
    rng = np.random.default_rng(seed)
    amp, om = 0.06, 2 * math.pi * 0.8
    for k in range(1200):
        t = 0.005 * k
        p = c + np.array([amp * math.sin(om * t), 0.0, 0.0]) + rng.normal(0, noise_m, 3)
        v = np.array([amp * om * math.cos(om * t), 0.0, 0.0])
        w.set_robots(t, [p], [v])
        w.advance(t + 0.005, max_steps=10, exact=True)
    return w.truth()


def test_the_world_rolls_without_slipping_on_noisy_robot_states():
    """Rolling without slipping: the contact point's path on the floor is as long as the arc
    its rim rolls through, even when the robots' states jitter by a millimetre (a projection
    that met each jump by translating the object made it 40 % longer)."""
    tr = _rock_with_noisy_states(1e-3)
    assert tr["rim_arc_m"] > 0.3   # it rocked
    assert tr["slip_ratio"] == pytest.approx(1.0, abs=0.005)
    assert tr["slide_m"] < 1e-4 * tr["rim_arc_m"]
    clean = _rock_with_noisy_states(0.0)
    assert clean["slip_ratio"] == pytest.approx(1.0, abs=1e-6)
    assert clean["constraint_residual_max"] < 1e-6   # the joined reference is continuous
    assert tr["constraint_residual_max"] > clean["constraint_residual_max"]


def _cable_pair_world() -> tuple[World, np.ndarray, np.ndarray]:
    """The object at nutation 40 deg held by two taut 1 m cables from anchors 1 m apart
    (planner.cables.locate_c_taut with the object's contact point), the cable invariant on:
    (world, cable lengths, anchors)."""
    from planner.cables import locate_c_taut, stretch

    nut = math.radians(40.0)
    c0 = np.array([0.0, 0.0, OBJ.height_for_nutation(nut)])
    q0 = configuration(OBJ, c0, nut)
    c = points(OBJ, q0)["C"]
    L = np.array([1.0, 1.0])
    anchors0 = np.array([c + [-0.5, -0.3, 0.0], c + [0.5, -0.3, 0.0]])
    anchors0[:, 2] = c[2] + np.sqrt(L[0] ** 2 - 0.5 ** 2 - 0.3 ** 2)
    w = World(OBJ, q0, lambda ps, c, g: locate_c_taut(np.array(ps), L, c, contact=g)[0],
              cable_stretch=lambda ps, c: stretch(np.array(ps), L, c))
    return w, L, anchors0


def test_a_cable_pair_puts_c_on_its_rods_at_the_objects_height():
    """Two taut cables (planner.cables.locate_c_taut with the object's contact point): the
    object's own C stays at each cable's length from its anchor while the anchors move (C
    where the V's circle meets the sphere about G through C)."""
    w, L, anchors0 = _cable_pair_world()
    err = []
    for k in range(600):
        t = 0.005 * k
        d = np.array([0.05 * math.sin(2 * math.pi * 0.7 * t), 0.0, 0.0])
        v = np.array([0.05 * 2 * math.pi * 0.7 * math.cos(2 * math.pi * 0.7 * t), 0.0, 0.0])
        P = anchors0 + d
        w.set_robots(t, list(P), [v, v])
        w.advance(t + 0.005, max_steps=10, exact=True)
        cw = w.truth()["C"]
        err.append(max(abs(np.linalg.norm(cw - P[i]) - L[i]) for i in range(2)))
    tr = w.truth()
    assert tr["rim_arc_m"] > 0.05
    assert max(err[20:]) < 2e-3   # on the rods (to the extrapolation between states)
    assert tr["slip_ratio"] == pytest.approx(1.0, abs=0.005)
    # the cable invariant sees the same: never beyond the rods by more than their noise
    assert 0.0 <= tr["cable_stretch_max_m"] < 2e-3 and w.stretch_checks > 500


def test_anchors_lifted_beyond_the_objects_reach_break_the_cable_invariant():
    """The DAE takes only C's horizontal motion: anchors that rise higher than the rolling
    object can follow (as arms holding C at a stale height do) leave the object's C beyond the
    cables, which the rolling invariants cannot see; the cable invariant measures it."""
    from analysis.truth import STRETCH_TOLERANCE_M

    w, L, anchors0 = _cable_pair_world()
    lift = 0.6   # 0.3 m the object follows by standing up (40 -> 20 deg); not 0.6 m
    for k in range(600):   # 0.6 m up in 2 s, then held for 1 s
        t = 0.005 * k
        P = anchors0 + np.array([0.0, 0.0, lift * min(t / 2.0, 1.0)])
        v = np.array([0.0, 0.0, lift / 2.0 if t < 2.0 else 0.0])
        w.set_robots(t, list(P), [v, v])
        w.advance(t + 0.005, max_steps=10, exact=True)
    tr = w.truth()
    gap = max(np.linalg.norm(tr["C"] - P[i]) - L[i] for i in range(2))
    assert gap > 0.1   # the object's C really is beyond its cables
    assert tr["cable_stretch_max_m"] == pytest.approx(gap, abs=0.01)
    assert tr["cable_stretch_max_m"] > STRETCH_TOLERANCE_M


def test_the_arms_feel_the_mean_force_of_the_interval_and_its_impulse_is_kept() -> None:
    """services/sim.py pushes each UR emulator the object's force on its TCP at 20 Hz: the
    mean over the interval (as a force sensor reports it), not one DAE step's sample, so a
    one-tick spike of the multipliers (a velocity step of C) is spread over 50 ms, its impulse
    kept, instead of protective-stopping the arms at 230 N."""
    from planner.allocation import force_at_c
    from services.sim import SimService

    w, c = _world()
    w.set_robots(0.0, [c], [np.zeros(3)])
    pushed: list[np.ndarray] = []

    class Emulator:  # records what the world sends
        def call(self, method: str, force: np.ndarray) -> None:
            assert method == "set_tcp_wrench_world"
            pushed.append(np.array(force))

    svc = SimService.__new__(SimService)
    svc.world, svc.robot_ids, svc.emulators = w, ["arm0", "arm1"], {"arm0": Emulator()}
    svc.t_wrench, svc._wrench_sum, svc._wrench_n = 0.0, np.zeros(3), 0
    svc.extra_counters = {}
    lam_rest = w.lam_mean.copy()
    forces = []
    for k in range(11):  # ticks of 5 ms: a push at 0 s, then one at 50 ms
        w.lam_mean = lam_rest + (np.array([0.0, 0.0, 400.0, 0.0]) if k == 5 else 0.0)
        forces.append(force_at_c(w.obj, w.y[:5], w.y[5:], w.lam_mean))
        svc._push_wrench(0.005 * k)
    assert len(pushed) == 2
    spike = np.linalg.norm(forces[5]) / 2  # what one sample would have put on each arm
    assert spike > 150.0  # above the UR's default force limit
    mean = -np.mean(forces[1:11], axis=0) / 2
    np.testing.assert_allclose(pushed[1], mean, atol=1e-9)
    assert np.linalg.norm(pushed[1]) < spike / 5  # spread over the interval


def test_robots_are_brought_to_a_common_time_by_no_more_than_max_extrapolation():
    """Two arms' states, one held back 1 s by a starved process: the fresh one is rewound
    along its motion by at most max_extrapolation (0.1 s), never by the whole second (which,
    along its velocity and acceleration, put two arms 3.5 m apart on 1 m cables)."""
    from sim.world import common_time

    old = (10.0, np.array([-0.6, 0.0, 1.7]), np.array([0.2, 0.0, 0.0]), np.zeros(3))
    new = (11.0, np.array([0.6, 0.0, 1.7]), np.array([1.0, 0.0, 0.0]),
           np.array([4.0, 0.0, 0.0]))
    t, pos, vel, acc = common_time([old, new], 0.1)
    assert t == 10.0
    assert np.allclose(pos[0], old[1]) and np.allclose(vel[0], old[2])  # at its own time
    s = -0.1  # the fresh one: 0.1 s back along its motion, not 1 s
    assert np.allclose(pos[1], new[1] + new[2] * s + 0.5 * new[3] * s * s)
    assert np.allclose(vel[1], new[2] + new[3] * s) and np.allclose(acc[1], new[3])
    assert np.linalg.norm(pos[1] - pos[0]) < 1.2 + 0.2
    # within the bound, exactly along the motion
    near = (10.05, new[1], new[2], new[3])
    _, pos, _, _ = common_time([old, near], 0.1)
    assert np.allclose(pos[1], new[1] - 0.05 * new[2] + 0.5 * 0.0025 * new[3])
