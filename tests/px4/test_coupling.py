"""sim/px4_emulator/coupling.py: the object's load on the vehicles. Statics against the planner's
allocation, slack and hooking, the rod geometry of C, and (real MAVSDK against the emulator) a
vehicle of the paper's class holding a taut cable of the dual-quad V: its thrust rises from the
20 % of hovering to the paper's ~26 %."""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

from dynamics.object import load_object
from firmware_bridge.robot import Setpoint, create_robot
from planner.allocation import allocate, static_force, team_for_setting
from planner.gait import CSample
from sim.px4_emulator import MultirotorParams
from sim.px4_emulator.coupling import Attachment, ObjectLoad

OBJ = load_object("large-steel")
G0 = 9.80665
# the paper's quadrotors (Sec. VII-E): ~20 % thrust hovering, ~100 % lifting a 1 kg payload
PAPER_QUAD = MultirotorParams(mass=0.25, max_thrust_n=12.26)


def v_at_55() -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
    """Force at C, C, G and the allocation of the dual-quad V at rest at 55 deg."""
    team = team_for_setting("dual-quad-cable", OBJ, math.radians(55.0))
    F, C, G = static_force(OBJ, math.radians(55.0))
    targets = allocate(team, CSample(0.0, C, np.zeros(3), np.zeros(3)), F, math.pi / 2)
    return F, C, G, targets


def taut_load() -> ObjectLoad:
    load = ObjectLoad([Attachment("cable", np.zeros(3), 1.0)] * 2)
    load.hooked = [True, True]
    return load


def test_taut_cables_carry_the_allocations_tensions_toward_c() -> None:
    F, C, G, targets = v_at_55()
    load = taut_load()
    vp = [tg.position for tg in targets]
    gh = (C - G) / np.linalg.norm(C - G)
    ten = np.zeros(2)
    for _ in range(100):  # the low-passed tensions settle
        ten = load.update(C, F, gh, vp)
    assert load.taut == [True, True]
    for k, tg in enumerate(targets):
        assert ten[k] == pytest.approx(tg.tension_n, rel=1e-3)  # ~1.45 N each
        f = load.force(k, vp[k])
        u = (C - vp[k]) / np.linalg.norm(C - vp[k])
        assert np.allclose(f, ten[k] * u)
    # the vehicles' pull balances the force the object needs, up to the ground share along GC
    net = -(load.force(0, vp[0]) + load.force(1, vp[1]))
    r = net - F
    assert np.linalg.norm(r - (r @ gh) * gh) < 1e-3


def test_slack_unhooked_and_pushing_cables_carry_nothing() -> None:
    F, C, G, targets = v_at_55()
    gh = (C - G) / np.linalg.norm(C - G)
    vp = [tg.position for tg in targets]
    load = ObjectLoad([Attachment("cable", np.zeros(3), 1.0)] * 2)
    load.update(C, F, gh, vp)
    assert np.all(load.force(0, vp[0]) == 0.0)  # not hooked yet
    closer = [C + 0.9 * (p - C) for p in vp]  # 0.9 m from C on 1 m cables
    load.update_hooks(C, closer, [True, True], [True, True])
    assert load.hooked == [True, True]
    load.update(C, F, gh, closer)
    assert load.taut == [False, False] and np.all(load.force(0, closer[0]) == 0.0)
    # a cable that would have to push (C pushed along GC's opposite) goes slack
    load.update(C, F, gh, vp)
    assert load.taut == [True, True]
    load.update(C, -5 * F + np.array([0.0, 3.0, 0.0]), gh, vp)
    assert not all(load.taut)
    # paid out (slackening): slack although still at its length, until it came really inside
    load.slacken(1)
    load.update(C, F, gh, vp)
    assert not load.taut[1] and np.all(load.force(1, vp[1]) == 0.0)
    load.update(C, F, gh, closer)
    load.update(C, F, gh, vp)
    assert load.taut[1]
    # landing releases the cable
    load.update_hooks(C, vp, [False, False], [False, True])
    assert load.released == [True, False] and not load.engaged(0)


def test_the_cable_invariant_counts_only_the_cables_a_vehicle_holds() -> None:
    F, C, G, targets = v_at_55()
    vp = [tg.position for tg in targets]
    load = ObjectLoad([Attachment("cable", np.zeros(3), 1.0)] * 2)
    far = [C + 1.3 * (p - C) for p in vp]   # 1.3 m from C on 1 m cables
    assert load.stretch(far, C) == -math.inf   # unhooked: nothing holds C yet
    load.hooked = [True, False]
    assert load.stretch(far, C) == pytest.approx(0.3)
    assert load.stretch(vp, C) == pytest.approx(0.0, abs=1e-9)   # at its length: no stretch
    load.slacken(0)   # paid out: longer than its length, it holds nothing
    assert load.stretch(far, C) == -math.inf
    load.paid_out = [False, False]
    load.released = [True, False]   # landed and let go: the cable no longer holds C
    assert load.stretch(far, C) == -math.inf


def test_taut_cables_are_rods_and_c_is_where_the_object_has_it_on_their_circle() -> None:
    F, C, G, targets = v_at_55()
    load = taut_load()
    load.taut = [True, True]
    vp = [tg.position for tg in targets]
    hint = C + np.array([0.02, 0.01, -0.03])
    c = load.c_of(vp, hint)
    for p in vp:
        assert np.linalg.norm(c - p) == pytest.approx(1.0, abs=1e-9)
    # the nearest such point: moving along the circle gets no closer to the hint
    assert np.linalg.norm(c - hint) <= np.linalg.norm(C - hint) + 1e-9
    # the vehicles move together: C moves with them
    shift = np.array([0.05, 0.1, 0.0])
    assert np.allclose(load.c_of([p + shift for p in vp], c + shift), c + shift, atol=1e-9)
    # with the object's contact point: on the rods and on the sphere about G through the
    # object's C, the point the object can reach by rolling (its height is the object's)
    c = load.c_of(vp, hint, G)
    for p in vp:
        assert np.linalg.norm(c - p) == pytest.approx(1.0, abs=1e-9)
    assert np.linalg.norm(c - G) == pytest.approx(np.linalg.norm(hint - G), abs=1e-9)
    # no taut cable: C stays where the object has it
    load.taut = [False, False]
    assert np.allclose(load.c_of(vp, hint), hint)


def test_a_taut_cable_raises_the_thrust_to_the_papers_26_percent(make_emulator, mocap, arun
                                                                 ) -> None:
    """A paper-class vehicle flown by the px4 backend (real MAVSDK) holds the left cable of the
    V at 55 deg (the right anchor held fixed): thrust 20 % hovering, ~26 % loaded (the paper:
    25.9 and 26.9 %), as the tension vector predicts; the position loop holds the anchor
    within the cable's slack (it sags under a load of half the vehicle's weight)."""
    F, C, G, targets = v_at_55()
    gh = (C - G) / np.linalg.norm(C - G)
    a0, a1 = (np.asarray(tg.position, float) for tg in targets)
    emu = make_emulator(gps=False, position=(a0[0], a0[1], 0.0), params=PAPER_QUAD)
    robot = create_robot("px4", "q0", {
        "connection": f"udpin://127.0.0.1:{emu.client[1]}", "takeoff_altitude_m": 1.0,
        "fence_min": [-4.0, -4.0, 0.0], "fence_max": [4.0, 4.0, 3.0], "max_speed": 2.0,
        "px4_params": {"MPC_XY_P": 1.8, "MPC_XY_VEL_P_ACC": 4.5, "MPC_XY_VEL_I_ACC": 2.0,
                       "MPC_Z_P": 1.5, "MPC_Z_VEL_P_ACC": 6.0}})
    load = ObjectLoad([Attachment("cable", np.zeros(3), 1.0)] * 2)
    emu.set_force_hook(load.hook(0))
    u = (a0 - C) / np.linalg.norm(a0 - C)
    target = a0 + 0.01 * u  # 1 cm past the cable's length: taut

    async def couple() -> None:
        while True:
            load.update(C, F, gh, [emu.snapshot()["position"], a1], dt=0.01)
            await asyncio.sleep(0.01)

    async def thrust_over(seconds: float) -> tuple[float, float]:
        thr, err = [], []
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            await robot.send(Setpoint(position=target, deadline=time.monotonic() + 0.2))
            st = await robot.state()
            thr.append(st.extras["thrust_pct"])
            err.append(float(np.linalg.norm(st.position - target)))
            await asyncio.sleep(0.05)
        return float(np.mean(thr)), float(np.sqrt(np.mean(np.square(err))))

    async def main() -> tuple[float, float, float, float]:
        feed = asyncio.create_task(mocap(emu, robot.push_mocap))
        coupling = asyncio.create_task(couple())
        try:
            await robot.connect()
            await robot.prepare(Setpoint(position=target))
            await thrust_over(1.0)
            hover, _ = await thrust_over(2.0)
            load.hooked = [True, True]
            await thrust_over(4.0)  # the integrator takes the load up
            loaded, err = await thrust_over(3.0)
            return hover, loaded, err, float(load._tension[0])
        finally:
            load.hooked = [False, False]  # released before landing, as the gait's SLACKEN does
            try:
                await robot.finish(wait=True)
            finally:
                feed.cancel()
                coupling.cancel()
                await robot.close()

    hover, loaded, err, tension = arun(main(), 90.0)
    assert hover == pytest.approx(20.0, abs=0.7)
    assert tension == pytest.approx(targets[0].tension_n, rel=0.05)  # ~1.45 N
    f = PAPER_QUAD.mass * G0 * np.array([0.0, 0.0, 1.0]) + tension * u  # thrust vector needed
    expected = 100.0 * np.linalg.norm(f) / PAPER_QUAD.max_thrust_n
    assert 25.0 < expected < 28.0
    assert loaded == pytest.approx(expected, abs=1.0)
    print(f"hover {hover:.1f} %, loaded {loaded:.1f} % (expected {expected:.1f} %), "
          f"tension {tension:.2f} N, anchor error {err * 100:.1f} cm rms")
    assert err < 0.15  # the anchor stays within the formation's slack of its target
