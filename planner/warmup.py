"""The planner's warm-up: the whole chain it runs per object state, on a synthetic walk, so every
compiled kernel of that chain is compiled (or loaded from numba's cache) before the planner
serves a real state.

numba compiles a kernel at its first call, once per argument type signature; the gait reaches
some kernels only once it moves (the contact-force check at the tip-forward, the shaping of C's
moves, the pumping model on entering WALK). So the warm-up closes the gait on the 3D DAE with
ideal robots (C exactly where the gait plans it) from upright through TIP_FORWARD, SWING_UP and
a few WALK steps, a heading command, STOP and RAISE back to IDLE, and per state runs what the
planner service runs: gait update and sample, the DAE multipliers for the C reference, the force
at C, the formation heading, the allocation (cable solve) and, with flying robots, the flight
plan's pre-tension, feed-forward and targets through slackening and landing. Same object,
configs and team as the service, and the same argument types (float64 arrays, Python floats).
Pure: time is simulated.
"""

from __future__ import annotations

import math

import numpy as np

from dynamics import dae
from dynamics.energy import mechanical_energy, oscillation_energy
from dynamics.kinematics import consistent_velocity, points
from dynamics.object import ObjectModel
from dynamics.state import ObjectState
from planner.allocation import FormationHeading, Team, allocate, force_at_c, heading_from_psi
from planner.cables import CableError
from planner.flight import FlightPlan
from planner.gait import Gait, GaitConfig

STATE_HZ = 100.0  # the object state rate of the SITL and the field estimator
DT = 1e-3  # the DAE step


def object_state(obj: ObjectModel, t: float, y: np.ndarray) -> ObjectState:
    """The ObjectState a planner gets for the true state y, with the types of one decoded
    from the bus (float64 arrays, Python floats)."""
    q = np.array(y[:5], float)
    qd = np.array(y[5:], float)
    P = points(obj, q)
    return ObjectState(t=float(t), q=q, qd=qd, G=np.array(P["G"], float),
                       D=np.array(P["D"], float), C=np.array(P["C"], float),
                       energy=float(mechanical_energy(obj, q, qd)),
                       energy_osc=float(oscillation_energy(obj, q, qd)), energy_std=0.0,
                       valid=True)


def chain(obj: ObjectModel, params: np.ndarray, gait: Gait, team: Team,
          formation: FormationHeading, state: ObjectState, t: float,
          flight: FlightPlan | None, measured: dict[str, np.ndarray]) -> dict:
    """One state through the planner's per-state chain (services/planner.py): the C sample,
    the multipliers of the DAE for it, the force at C, the formation heading, the allocation
    and the flight plan. Returns robot id -> (position, velocity, acceleration)."""
    c = gait.sample(t)
    y = np.concatenate([state.q, state.qd])
    ref = np.array([c.position[0], c.position[1], c.velocity[0], c.velocity[1],
                    c.acceleration[0], c.acceleration[1]])
    _, lam = dae.accelerations(y, params, ref, np.zeros(3), 0.0, 0.0)
    force = force_at_c(obj, state.q, state.qd, lam)
    heading = formation.update(t, state.psi, float(state.q[3]))
    try:
        targets = allocate(team, c, force, heading, g_point=state.G)
    except CableError:
        return {}
    out = {tg.id: (np.asarray(tg.position, float), np.asarray(tg.velocity, float), np.zeros(3))
           for tg in targets}
    if flight is not None:
        flight.on_gait(t, str(gait.phase))
        loads, c_acc = flight.feedforward(state.C, state.G, force, c.acceleration, measured)
        flown = flight.targets(t, c.position,
                               {tg.id: (tg.position, tg.velocity) for tg in targets},
                               measured, {tg.id: tg.tension_n for tg in targets},
                               c_acceleration=c_acc, loads=loads)
        out.update(flown)
    return out


def warm_up(obj: ObjectModel, config: GaitConfig, team: Team, q0: np.ndarray,
            flight: FlightPlan | None = None, walk_steps: int = 3, c_spin: float = 0.0,
            max_time: float = 90.0) -> dict:
    """Run the planner's chain over a synthetic walk from the configuration q0 (upright, C
    where the deployment starts it): start (with flying robots: pre-tension first, the gait
    starts once taut), `walk_steps` WALK steps, a heading command, stop, back to IDLE (and
    the flight plan to DONE). `team` and `flight` are used up (the allocation and the flight
    plan keep state): pass fresh ones. Returns the phases reached, steps and simulated time.
    """
    params = np.array(obj.params, float)
    y = np.concatenate([np.asarray(q0, float), consistent_velocity(obj, np.asarray(q0, float),
                                                                   0.0)])
    state = object_state(obj, 0.0, y)
    gait = Gait(obj, config, np.asarray(state.C, float).copy())
    formation = FormationHeading(heading_from_psi(state.psi))
    measured: dict[str, np.ndarray] = {}
    chunk = int(round(1.0 / (STATE_HZ * DT)))
    refs = np.empty((chunk, 3, 6))
    offsets = DT * np.array([0.0, 0.5, 1.0])
    started = pretensioned = turned = stopped = False
    t = 0.0
    n = 0
    while t < max_time:
        state = object_state(obj, t, y)
        gait.update(state)
        phase = str(gait.phase)
        if t >= 0.3 and not started:
            if flight is not None and not pretensioned:
                pretensioned = flight.pretension(t)
            if flight is None or flight.phase == "TAUT":
                started = bool(gait.command("start", t).get("ok"))
        if phase == "WALK" and gait.walk_steps >= 1 and not turned:
            turned = True
            gait.command("heading", t, deg=math.degrees(formation.heading))
        if phase == "WALK" and gait.walk_steps >= walk_steps and not stopped:
            stopped = bool(gait.command("stop", t).get("ok"))
        for rid, (pos, _vel, _acc) in chain(obj, params, gait, team, formation, state, t,
                                             flight, measured).items():
            measured[rid] = pos  # ideal robots: where they were told to be
        n += 1
        done = (stopped and phase == "IDLE") or phase == "ABORT"
        if done and (flight is None or flight.phase in ("DONE", "FORMATION")):
            break
        ts = t + DT * np.arange(chunk)[:, None] + offsets[None, :]
        p, v, a = gait.traj.eval_many(ts.ravel())
        refs[..., 0:2] = p[:, :2].reshape(chunk, 3, 2)
        refs[..., 2:4] = v[:, :2].reshape(chunk, 3, 2)
        refs[..., 4:6] = a[:, :2].reshape(chunk, 3, 2)
        dae.rk4_run(y, params, refs, np.zeros(3), c_spin, DT, np.empty((0, 10)),
                    np.empty((0, 4)), np.empty(0))
        t += chunk * DT
        if not np.all(np.isfinite(y)):
            break
    return {"phases": list(gait.phases), "walk_steps": int(gait.walk_steps),
            "states": n, "sim_time_s": round(t, 3),
            "flight": flight.phase if flight is not None else None}
