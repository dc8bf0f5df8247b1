"""The caging coupling (sim/px4_emulator/coupling.py, multirotor.Load): a vehicle holding C in
its U-shaped end-effector and the object move as one system. The load is the DAE's affine map
of C's acceleration (the object's effective mass at C), solved in the vehicle's own step; the
SITL world's multi-rate loop (DAE 1 kHz, coupling 200 Hz, vehicle 250 Hz) must reproduce the
combined system vehicle + object integrated as one, for a paper-class 0.25 kg vehicle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics import dae
from dynamics.kinematics import configuration, consistent_velocity, points
from dynamics.object import load_object
from planner.allocation import static_force
from sim.px4_emulator.coupling import Attachment, ObjectLoad, caging_response
from sim.px4_emulator.multirotor import G, Load, Multirotor, MultirotorParams, PositionTarget
from sim.world import World

OBJ = load_object("large-steel")
P = np.array(OBJ.params, float)
# the paper's quadrotor class, as the single-quad-caging world file has it
PAPER_QUAD = MultirotorParams(mass=0.25, max_thrust_n=12.26, omega_att=25.0, tau_motor=0.02)
OFFSET = np.array([0.0, 0.0, -0.25])  # C below the vehicle (the caging team's end-effector)
VEHICLE_DT, TICK_DT, DAE_DT = 0.004, 0.005, 0.001  # the emulator, the sim service, the world


def _state(nutation_deg: float, phi: float = 0.0, phi_dot: float = 0.0) -> np.ndarray:
    q = np.asarray(configuration(OBJ, np.zeros(3), math.radians(nutation_deg), phi=phi), float)
    return np.concatenate([q, consistent_velocity(OBJ, q, phi_dot)])


def test_caging_response_is_the_daes_affine_map_and_an_effective_mass() -> None:
    """f0 + K a is the DAE's horizontal force at C for any C acceleration a (checked with the
    dense solve); K is symmetric, positive semi-definite and below the object's mass; at rest
    f0 is the statics' horizontal force (planner.allocation.static_force)."""
    rng = np.random.default_rng(3)
    for nut, phi, rate in ((8.0, 0.0, 0.0), (20.0, 0.4, 1.2), (30.0, -0.7, -0.8)):
        y = _state(nut, phi, rate)
        f0, K = caging_response(P, y, c_spin=0.01)
        assert np.all(K[2] == 0) and np.all(K[:, 2] == 0) and f0[2] == 0
        for _ in range(3):
            a = rng.normal(0.0, 4.0, 2)
            _, lam = dae.solve_dense(y, tuple(P), np.array([0, 0, 0, 0, a[0], a[1]]),
                                     c_spin=0.01)
            assert np.allclose(f0[:2] + K[:2, :2] @ a, lam[2:4], atol=1e-9)
        assert np.allclose(K, K.T, atol=1e-9)
        ev = np.linalg.eigvalsh(K[:2, :2])
        assert ev.min() > -1e-9 and 0.05 < ev.max() < OBJ.mass
    F, C, Gp = static_force(OBJ, math.radians(20.0))
    f0, _ = caging_response(P, _state(20.0))
    gh = (C - Gp) / np.linalg.norm(C - Gp)
    assert np.allclose(f0, F - (F[2] / gh[2]) * gh, atol=1e-9)  # the U's horizontal member


def test_the_step_solves_vehicle_plus_added_mass() -> None:
    """A hovering vehicle pushed by 1 N through a load with 0.15 kg of added mass along x
    accelerates as 0.40 kg would, and feels the 0.625 N that accelerates its own 0.25 kg;
    across x (no added mass there) 0.2 N accelerates only the vehicle."""
    v = Multirotor(PAPER_QUAD, np.array([0.0, 0.0, 2.0]))
    v.armed, v.on_ground, v.ground_z = True, False, 0.0
    v.thrust = v.thrust_sp = PAPER_QUAD.hover_thrust
    v.set_load(Load(np.array([1.0, 0.2, 0.0]), np.diag([0.15, 0.0, 0.0])))
    v.step(VEHICLE_DT)
    assert v.acceleration == pytest.approx([1.0 / 0.40, 0.2 / 0.25, 0.0], abs=1e-9)
    assert v.f_load == pytest.approx(PAPER_QUAD.mass * v.acceleration, abs=1e-9)
    v.set_load(np.array([1.0, 0.0, 0.0]))  # a plain force (a cable's) has no added mass
    assert not v.m_ext.any()


def _combined(y0: np.ndarray, pv0: np.ndarray, thrust_h: np.ndarray, seconds: float,
              dt: float = 5e-4) -> tuple[np.ndarray, np.ndarray]:
    """The reference: vehicle (horizontal point mass m, a fixed horizontal thrust, drag) and
    object integrated as one system, (m + K) a = thrust - drag v - f0, RK4 at dt with the
    object projected onto C = vehicle + offset. Returns the vehicle's horizontal positions and
    the object's q at every dt."""
    m, drag = PAPER_QUAD.mass, PAPER_QUAD.drag_n_per_mps

    def deriv(y: np.ndarray, pv: np.ndarray, vv: np.ndarray):
        f0, K = caging_response(P, y)
        a = np.linalg.solve(m * np.eye(2) + K[:2, :2], thrust_h - drag * vv - f0[:2])
        c = pv + OFFSET[:2]
        qdd, _ = dae.accelerations(y, P, np.array([c[0], c[1], vv[0], vv[1], a[0], a[1]]),
                                   np.zeros(3), 0.0, 0.0)
        return np.concatenate([y[5:], qdd]), vv, a

    y, pv, vv = y0.copy(), pv0.copy(), np.zeros(2)
    xs, qs = [pv.copy()], [y[:5].copy()]
    for _ in range(int(round(seconds / dt))):
        k1 = deriv(y, pv, vv)
        k2 = deriv(y + 0.5 * dt * k1[0], pv + 0.5 * dt * k1[1], vv + 0.5 * dt * k1[2])
        k3 = deriv(y + 0.5 * dt * k2[0], pv + 0.5 * dt * k2[1], vv + 0.5 * dt * k2[2])
        k4 = deriv(y + dt * k3[0], pv + dt * k3[1], vv + dt * k3[2])
        y = y + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        pv = pv + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        vv = vv + dt / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        c = pv + OFFSET[:2]
        dae.project(y, P, np.array([c[0], c[1], vv[0], vv[1], 0.0, 0.0]))
        xs.append(pv.copy())
        qs.append(y[:5].copy())
    return np.array(xs), np.array(qs)


class _SitlLoop:
    """The SITL world's coupling loop as services/sim.py runs it, on a simulated clock: the
    World (DAE at 1 kHz) driven at 200 Hz by the vehicle's true attachment point, velocity and
    acceleration, the ObjectLoad's caging load from the world's state, one Multirotor stepped
    at 250 Hz with the load its force hook would return. `implicit=False` drops the added
    mass (the load as a plain force, for the test's control)."""

    def __init__(self, y0: np.ndarray, implicit: bool = True) -> None:
        c0 = points(OBJ, y0[:5])["C"]
        self.load = ObjectLoad([Attachment("caging", OFFSET)])
        self.world = World(OBJ, y0[:5], self.load.c_of, dt=DAE_DT, t0=0.0,
                           fall_nutation=math.radians(80.0))
        self.world.reset_state(y0)
        self.vehicle = Multirotor(PAPER_QUAD, c0 - OFFSET)
        self.vehicle.armed, self.vehicle.on_ground, self.vehicle.ground_z = True, False, -10.0
        self.accel = self.load.acceleration_filter()
        self.load.update_hooks(c0, [self.vehicle.position], [True], [True])
        self.implicit = implicit
        self.t = 0.0

    def tick(self) -> None:
        """One sim-service tick: C from the vehicle, the load from the world, the world on."""
        v = self.vehicle
        w = self.world
        acc = self.accel.update([v.acceleration], TICK_DT)
        w.set_robots(self.t, [self.load.attachment_point(0, v.position)], [v.velocity.copy()],
                     acc)
        self.load.update_caging(w.p, w.y, w.c_spin)
        w.advance(self.t + TICK_DT, max_steps=10, exact=True)

    def run(self, seconds: float, control) -> tuple[list[float], list[np.ndarray],
                                                    list[np.ndarray]]:
        """Step for `seconds`; `control(vehicle, t)` sets the thrust setpoint before each
        vehicle step. Returns the times, vehicle positions and object q at each vehicle step."""
        ts, xs, qs = [], [], []
        t_tick, t_veh = 0.0, 0.0
        while t_veh < seconds - 1e-9:
            if t_tick <= t_veh + 1e-12:
                self.t = t_tick
                self.tick()
                t_tick += TICK_DT
            v = self.vehicle
            control(v, t_veh)
            ld = self.load.load(0, v.position)
            v.set_load(ld if self.implicit else Load(ld.force, np.zeros((3, 3))))
            v.step(VEHICLE_DT)
            t_veh += VEHICLE_DT
            ts.append(t_veh)
            xs.append(v.position.copy())
            qs.append(self.world.y[:5].copy())
        return ts, xs, qs


def _fixed_thrust(thrust_h: np.ndarray):
    """A vehicle held at the attitude that gives `thrust_h` horizontally and balances its
    weight (no position controller): the test of the coupled dynamics alone."""
    f = np.array([thrust_h[0], thrust_h[1], PAPER_QUAD.mass * G])
    mag = float(np.linalg.norm(f))

    def control(v: Multirotor, t: float) -> None:
        del t
        v.thrust = v.thrust_sp = mag / PAPER_QUAD.max_thrust_n
        v.thrust_dir_sp = f / mag
        v.z_axis = f / mag
        v.z_axis_rate[:] = 0.0

    return control


def test_a_vehicle_holding_c_moves_as_vehicle_plus_object() -> None:
    """A 0.25 kg vehicle holding C of large-steel at nutation 20 deg, its attitude fixed so that
    it pushes 1.0 N forward and 0.5 N sideways against the object's 1.1 N: through the SITL
    loop (1 kHz / 200 Hz / 250 Hz) vehicle and object follow the combined system to within a
    few mm and a few tenths of a degree over 1 s while the pair travels ~0.37 m and the object
    rocks; the load without the object's effective mass misses the combined motion by more
    than ten times as much."""
    y0 = _state(20.0)
    c0 = points(OBJ, y0[:5])["C"]
    push = np.array([0.5, 1.0])
    seconds = 1.0
    xr, qr = _combined(y0, (c0 - OFFSET)[:2], push, seconds)
    assert 0.2 < np.linalg.norm(xr[-1] - xr[0]) < 0.5  # a real motion of the pair
    assert abs(math.degrees(qr[-1, 4])) > 2.0  # the sideways push rocks it
    assert 10.0 < math.degrees(qr[:, 3].min())  # and it stays clear of upright

    def miss(implicit: bool) -> tuple[float, float]:
        ts, xs, qs = _SitlLoop(y0, implicit).run(seconds, _fixed_thrust(push))
        k = np.rint(np.array(ts) / 5e-4).astype(int)
        dx = max(float(np.linalg.norm(x[:2] - xr[i])) for i, x in zip(k, xs, strict=True))
        dq = max(float(np.max(np.abs(q[3:5] - qr[i, 3:5]))) for i, q in zip(k, qs,
                                                                             strict=True))
        return dx, math.degrees(dq)

    dx, dq = miss(True)
    assert dx < 0.004 and dq < 0.4, (dx, dq)
    dx0, _ = miss(False)
    assert dx0 > 10 * dx and dx0 > 0.05, (dx0, dx)


def _hold(feedforward: bool, seconds: float) -> tuple[_SitlLoop, np.ndarray, np.ndarray]:
    """PX4's position controller (the single-quad-caging tuning) holding C of large-steel at
    nutation 20 deg from the hook on (the vehicle level at hover thrust), with or without the
    flight plan's load feed-forward (the acceleration that balances the load of the current
    state). Returns the loop, the times and the horizontal distances from C's start."""
    y0 = _state(20.0)
    loop = _SitlLoop(y0)
    c0 = points(OBJ, y0[:5])["C"]
    v = loop.vehicle
    g = v.gains
    g.xy_p, g.xy_vel_p, g.xy_vel_i, g.z_p, g.z_vel_p, g.tilt_max_deg = 2.0, 5.0, 2.0, 1.5, \
        10.0, 60.0
    v.thrust = v.thrust_sp = PAPER_QUAD.hover_thrust
    target = c0 - OFFSET

    def control(veh: Multirotor, t: float) -> None:
        del t
        acc = np.zeros(3)
        if feedforward:
            acc = caging_response(P, loop.world.y)[0] / PAPER_QUAD.mass
        veh.control(PositionTarget(target.copy(), np.zeros(3), acc), VEHICLE_DT)

    ts, xs, _ = loop.run(seconds, control)
    err = np.array([np.linalg.norm(x[:2] - target[:2]) for x in xs])
    return loop, np.array(ts), err


def test_the_coupled_hold_is_stable_at_the_sitl_rates() -> None:
    """With the load fed forward the 0.25 kg vehicle takes the 1.1 N step of the hook within
    5 cm, then the pair settles (C within 5 mm after 3 s, no growing oscillation over 8 s) at
    the thrust that tilting against the load takes (sqrt(W^2 + F^2) / T_max = 21.9 %).
    Without it, its position loop (m MPC_XY_P MPC_XY_VEL_P_ACC = 2.5 N/m) gives way to the
    object, whose load grows as it rights itself: C sags by more than 20 cm."""
    loop, ts, err = _hold(True, 8.0)
    assert err.max() < 0.05, err.max()
    assert err[ts > 3.0].max() < 0.005, err[ts > 3.0].max()
    assert err[ts > 6.0].max() <= err[(ts > 3.0) & (ts < 5.0)].max() + 1e-4
    assert not loop.world.fell
    assert abs(math.degrees(loop.world.y[3]) - 20.0) < 0.5
    f0, _ = caging_response(P, _state(20.0))
    expected = 100 * math.hypot(PAPER_QUAD.mass * G, float(np.linalg.norm(f0))) / (
        PAPER_QUAD.max_thrust_n)
    assert loop.vehicle.thrust_pct == pytest.approx(expected, abs=0.3)
    _, _, err0 = _hold(False, 4.0)
    assert err0.max() > 0.2, err0.max()
