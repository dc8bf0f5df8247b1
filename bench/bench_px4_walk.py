"""Offline harness of the PX4 SITL walk, faster than real time: the SITL world without processes,
bus or MAVLink.

The same parts the SITL run steps, called directly in one loop on a simulated clock:
- the world (sim.world.World, the 3D DAE at 1 kHz) with C from the vehicles' true attachment
  points and the load through sim.px4_emulator.coupling.ObjectLoad (as services/sim.py, 200 Hz);
- one sim.px4_emulator.multirotor.Multirotor per vehicle with its PX4 position controller and
  the MPC_* parameters of the deployment's `px4_params` (as the emulator, 250 Hz);
- the planner (planner.gait.Gait, planner.allocation.allocate, planner.flight.FlightPlan) on the
  true object state at 100 Hz, as services/planner.py;
- the setpoint path: the latest planner setpoint reaches the vehicle `--latency-ms` later and is
  re-sent at 50 Hz (the px4 backend's stream); the planner sees each vehicle's position at 50 Hz
  with the same latency (the robot state).
The vehicles start in the slack formation in offboard, hooked; then pre-tension, the gait,
`stop` at --duration, raise, slacken; the run ends at LAND (or when the object fell).

    .venv/bin/python bench/bench_px4_walk.py [--config docker/config/field-dual-quad-cable.toml]
        [--duration 60] [--latency-ms 20] [--gait KEY=VALUE]... [--flight KEY=VALUE]...
        [--px4 NAME=VALUE]... [--emulator KEY=VALUE]... [--json]

Prints steps (WALK step records, as the SITL report counts them), the amplitude at the step
extremes, each vehicle's thrust % (mean, max) and tracking error (rms of |position - target|
while taut), the largest nutation and the nutation's range while the gait walks
(nutation_walk_deg), whether the object fell, the real-time factor, the stride
of the contact point G (dynamics.walk: net_forward_m, forward_per_step_m, travel_heading_deg,
heading_error_deg, path_turn_deg, as `rockwalk report`), and the swing-up's steps and seconds
from the start command to the first WALK step.
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dynamics import dae  # noqa: E402
from dynamics.state import ObjectState  # noqa: E402
from dynamics.walk import stride  # noqa: E402
from planner.allocation import FormationHeading, allocate, force_at_c, heading_from_psi  # noqa: E402
from planner.flight import FlightConfig, FlightPlan, slack_point  # noqa: E402
from planner.gait import Gait  # noqa: E402
from services.config import load_deployment  # noqa: E402
from services.layout import c_start, initial_robot_positions, q_start, team  # noqa: E402
from sim.px4_emulator.coupling import Attachment, ObjectLoad  # noqa: E402
from sim.px4_emulator.multirotor import Multirotor, MultirotorParams, PositionTarget  # noqa: E402
from sim.px4_emulator.params import ParamTable, apply_gains  # noqa: E402
from sim.world import World  # noqa: E402

VEHICLE_DT = 0.004  # the emulator's physics tick (250 Hz)
SIM_DT = 0.005  # the sim service's tick (200 Hz)
PLANNER_DT = 0.01  # object states at 100 Hz
STREAM_DT = 0.02  # the px4 backend's setpoint stream (50 Hz)


def _kv(items: list[str]) -> dict:
    out = {}
    for it in items:
        k, _, v = it.partition("=")
        try:
            out[k.strip()] = ast.literal_eval(v.strip())
        except (ValueError, SyntaxError):
            out[k.strip()] = v.strip()
    return out


def run(config: Path, duration: float = 60.0, latency_s: float = 0.02,
        gait_over: dict | None = None, flight_over: dict | None = None,
        px4_over: dict | None = None, emu_over: dict | None = None,
        t_end_max: float = 60.0, trace: bool = False, ideal: bool = False,
        keep: bool = False) -> dict:
    """One walk of a deployment file (a field file: as `rockwalk sitl` runs it, with its
    world); returns the figures (and the trace if asked; keep=True: also the gait under
    "gait", for analysis)."""
    import tempfile

    from cli.commands.sitl import sitl_config

    text, _, _ = sitl_config(str(config))
    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as f:
        f.write(text)
    dep = load_deployment(f.name)
    Path(f.name).unlink()
    if gait_over:
        dep.gait = {**dep.gait, **gait_over}
    obj = dep.load_object()
    tm = team(dep)
    gcfg = dep.gait_config()
    ids = [r.id for r in tm.robots]
    robots = {s.robot_id: s for s in dep.robots()}
    plan_p = dep.service("planner").params
    sim_p = dep.service("sim").params
    fcfg = FlightConfig(**{**dict(plan_p.flight), **(flight_over or {})})
    lengths = [r.cable_length if r.attachment == "cable" else None for r in tm.robots]
    flight = FlightPlan(ids, lengths, fcfg)

    # the world and the load, as services/sim.py
    atts = []
    be_off = []  # the backend's attachment_offset: setpoints and states are of that point
    for r in tm.robots:
        be = dict(robots[r.id].params.backend)
        off = np.asarray(be.get("attachment_offset", [0, 0, 0]), float)
        be_off.append(off.copy())
        if r.attachment == "caging":
            off = off + r.offset
        atts.append(Attachment(r.attachment, off, r.cable_length))
    load = ObjectLoad(atts)
    c0 = c_start(dep)
    c_spin = sim_p.c_spin
    if c_spin < 0:
        from sim.closedloop import calibrate_c_spin

        c_spin = calibrate_c_spin(obj, float(gcfg.nutation), float(gcfg.amplitude), sim_p.loss)
    world = World(obj, q_start(dep), load.c_of, dt=1.0 / sim_p.rate_hz, c_spin=c_spin, t0=0.0,
                  fall_nutation=math.radians(sim_p.fall_nutation_deg))

    # the vehicles, flying their slack formation points in offboard
    starts = initial_robot_positions(dep)
    vehicles = []
    for i, r in enumerate(tm.robots):
        be = dict(robots[r.id].params.backend)
        mp = MultirotorParams(**{**dict(sim_p.emulators.get("px4", {})), **(emu_over or {})})
        table = ParamTable({**dict(be.get("px4_params", {})), **(px4_over or {})})
        if r.attachment == "cable":
            p0 = slack_point(c0, np.asarray(starts[r.id], float), r.cable_length, fcfg.slack_m)
        else:
            p0 = np.asarray(starts[r.id], float)
        m = Multirotor(mp, p0 - be_off[i])
        apply_gains(m.gains, table)
        m.armed, m.on_ground, m.ground_z = True, False, -10.0
        m.thrust = m.thrust_sp = mp.hover_thrust
        vehicles.append(m)
    sp_vehicle = [PositionTarget(v.position.copy()) for v in vehicles]
    accel = load.acceleration_filter()
    kin_acc = [np.zeros(3) for _ in vehicles]  # --ideal: the acceleration of the setpoint path
    load.update_hooks(c0, [v.position for v in vehicles], [True] * len(vehicles),
                      [True] * len(vehicles))

    gait = Gait(obj, gcfg, c0.copy())
    formation = FormationHeading(heading_from_psi(float(q_start(dep)[2])))
    params = np.array(obj.params, float)
    pending: deque = deque()  # (t_arrive, i, PositionTarget, C's planned acceleration)
    measured: deque = deque()  # (t_arrive, {id: position})
    robot_pos: dict[str, np.ndarray] = {}
    targets_now: dict[str, tuple] = {}
    start_pending = False
    stopped = False
    slackened = False
    t = 0.0
    k = 0
    tr_rows: list[list[float]] = []
    err2 = [0.0] * len(vehicles)
    nerr = [0] * len(vehicles)
    thr: list[list[float]] = [[] for _ in vehicles]
    nut_max = 0.0
    nut_walk = [math.inf, -math.inf]  # the nutation's range while the gait walks
    g_t: list[float] = []  # the contact point's path (truth, 100 Hz): the stride
    g_xy: list[np.ndarray] = []
    t_walk0 = math.nan
    wall0 = time.perf_counter()
    next_stream = 0.0
    t_stop = None
    while True:
        t = k * 0.001
        k += 1
        # planner, 100 Hz (setpoints land at the vehicles latency_s later, at 50 Hz)
        if k % 10 == 1:
            tr = world.truth()
            if tr["fell"]:
                break
            nut_max = max(nut_max, abs(float(tr["q"][3])))
            if gait.phase == "WALK":
                th = float(tr["q"][3])
                nut_walk = [min(nut_walk[0], th), max(nut_walk[1], th)]
            g_t.append(t)
            g_xy.append(np.asarray(tr["G"], float)[:2].copy())
            st = ObjectState(t=t, q=tr["q"], qd=tr["qd"], G=tr["G"], D=tr["D"], C=tr["C"],
                             energy=tr["energy"], energy_osc=tr["energy_osc"], energy_std=0.0,
                             valid=True)
            while measured and measured[0][0] <= t:
                robot_pos.update(measured.popleft()[1])
            gait.update(st)
            now = t + 0.003
            cs = gait.sample(now)
            y = np.concatenate([st.q, st.qd])
            ref = np.array([cs.position[0], cs.position[1], cs.velocity[0], cs.velocity[1],
                            cs.acceleration[0], cs.acceleration[1]])
            _, lam = dae.accelerations(y, params, ref, np.zeros(3), 0.0, 0.0)
            force = force_at_c(obj, st.q, st.qd, lam)
            heading = formation.update(now, st.psi, float(st.q[3]))
            tgs = allocate(tm, cs, force, heading, g_point=st.G)
            flight.on_gait(now, str(gait.phase))
            if t >= 1.0 and flight.phase == "FORMATION" and not start_pending:
                flight.pretension(now)
                start_pending = True
            loads, c_acc = flight.feedforward(st.C, st.G, force, cs.acceleration, robot_pos)
            out = flight.targets(now, cs.position, {tg.id: (tg.position, tg.velocity)
                                                    for tg in tgs}, robot_pos,
                                 {tg.id: tg.tension_n for tg in tgs},
                                 c_acceleration=c_acc, loads=loads)
            if start_pending and flight.phase == "TAUT" and str(gait.phase) == "IDLE" and \
                    not gait.steps:
                gait.command("start", now)
                start_pending = False
                t_walk0 = now
            if not start_pending and not stopped and flight.phase == "TAUT" and \
                    now - t_walk0 >= duration:
                gait.command("stop", now)
                stopped, t_stop = True, now
            if flight.phase in ("LAND", "DONE"):
                break
            if flight.phase == "SLACKEN" and not slackened:  # as services/sim.py on SLACKEN
                slackened = True
                for i in range(len(vehicles)):
                    if load.taut[i]:
                        load.slacken(i)
            if t_stop is not None and now - t_stop > t_end_max:
                break
            for i, rid in enumerate(ids):
                if rid in out:
                    p, v, a = out[rid]
                    targets_now[rid] = (p, v, a)
                    pending.append((t + latency_s, i, PositionTarget(
                        p - be_off[i], v.copy(), a.copy()), cs.acceleration.copy()))
            if trace:
                tr_rows.append([t, *tr["q"], *tr["C"], float(gait.energy.setpoint) if hasattr(
                    gait.energy, "setpoint") else 0.0, tr["energy_osc"],
                    *[float(x) for v in vehicles for x in v.position],
                    *[float(load._tension[j]) for j in range(len(vehicles))],
                    *[v.thrust_pct for v in vehicles],
                    *[float(x) for rid in ids
                      for x in targets_now.get(rid, (np.full(3, np.nan),))[0]],
                    *[float(x) for x in cs.position]])
        # the backend's stream: the newest arrived planner setpoint, every 20 ms
        if t >= next_stream - 1e-9:
            next_stream += STREAM_DT
            while pending and pending[0][0] <= t:
                _, i, sp, a_kin = pending.popleft()
                sp_vehicle[i] = sp
                kin_acc[i] = a_kin
        # the robot states (vehicle position, EKF2 ~ truth) reach the planner, 50 Hz
        if k % 20 == 1:
            measured.append((t + latency_s, {rid: vehicles[i].position + be_off[i]
                                             for i, rid in enumerate(ids)}))
        # the sim service's tick, 200 Hz: couple, drive the world, the load
        if k % 5 == 1:
            vp = [v.position.copy() for v in vehicles]
            world.set_robots(t, [load.attachment_point(i, p) for i, p in enumerate(vp)],
                             [v.velocity.copy() for v in vehicles],
                             accel.update([v.acceleration for v in vehicles], SIM_DT))
            trw = world.truth()
            F = np.asarray(force_at_c(obj, world.y[:5], world.y[5:], world.lam), float)
            gh = trw["C"] - trw["G"]
            load.update(trw["C"], F, gh / np.linalg.norm(gh), vp, dt=SIM_DT)
            load.update_caging(world.p, world.y, world.c_spin)
            world.advance(t + SIM_DT, max_steps=10, exact=True)
        # the vehicles, 250 Hz
        if k % 4 == 1:
            for i, v in enumerate(vehicles):
                if ideal:  # kinematic vehicles on their setpoints (the gait's own check)
                    sp = sp_vehicle[i]
                    if np.all(np.isfinite(sp.position)):
                        v.position = sp.position.copy()
                        v.velocity = np.asarray(sp.velocity, float).copy()
                        v.acceleration = kin_acc[i].copy()
                    thr[i].append(v.thrust_pct)
                    continue
                v.control(sp_vehicle[i], VEHICLE_DT)
                v.set_load(load.load(i, v.position))
                v.step(VEHICLE_DT)
                thr[i].append(v.thrust_pct)
                rid = ids[i]
                if flight.phase == "TAUT" and rid in targets_now:
                    e = v.position + be_off[i] - targets_now[rid][0]
                    err2[i] += float(e @ e)
                    nerr[i] += 1
        if t > duration + t_end_max + 30:
            break
    wall = time.perf_counter() - wall0
    walk = [s for s in gait.steps if s.phase == "WALK"]
    ext = np.array([abs(s.extreme) for s in walk])
    net = 0.0
    if len(walk) > 1:
        net = float(np.linalg.norm(np.asarray(walk[-1].c)[:2] - np.asarray(walk[0].c)[:2]))
    res = {
        "steps": len(walk), "all_steps": len(gait.steps), "net_m": net,
        "amplitude_deg_mean": float(np.degrees(ext.mean())) if len(ext) else 0.0,
        "amplitude_deg_std": float(np.degrees(ext.std())) if len(ext) else 0.0,
        "swingup_amplitude_deg_max": float(np.degrees(max(
            (abs(s.extreme) for s in gait.steps if s.phase == "SWING_UP"), default=0.0))),
        "fell": bool(world.fell), "nutation_max_deg": math.degrees(nut_max),
        "nutation_walk_deg": ([math.degrees(v) for v in nut_walk] if walk else None),
        "phases": list(gait.phases), "flight_phase": flight.phase,
        "abort_reason": next((e.get("reason") for e in gait.events if e.get("kind") == "abort"),
                             None),
        "t_end": t, "realtime_factor": t / wall, **world.invariants(),
        "robots": {rid: {"thrust_pct_mean": float(np.mean(thr[i])),
                         "thrust_pct_max": float(np.max(thr[i])),
                         "tracking_error_m_rms": math.sqrt(err2[i] / nerr[i]) if nerr[i]
                         else None} for i, rid in enumerate(ids)},
    }
    # the stride of G over the WALK steps (dynamics.walk, as `rockwalk report` and simulate)
    guid = gait.heading_ctl.guidance
    cmd = math.degrees(guid.heading) if guid is not None and guid.mode == "heading" else None
    st_ = stride(np.array(g_t), np.array(g_xy).reshape(-1, 2), [s.t for s in walk], cmd)
    sw = [s for s in gait.steps if s.phase == "SWING_UP"]
    res.update({k: v for k, v in st_.as_dict().items() if k != "displacement_m"})
    res["swingup_steps"] = len(sw)
    # from the start command to the first WALK step (tip-forward + swing-up)
    res["swingup_s"] = (walk[0].t - t_walk0) if walk else None
    if trace:
        res["trace"] = tr_rows
    if keep:
        res["gait"] = gait
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "docker/config/field-dual-quad-cable.toml"),
                    help="a field deployment file (default: the dual-quad-cable one)")
    ap.add_argument("--duration", type=float, default=60.0, help="walking s before stop")
    ap.add_argument("--latency-ms", type=float, default=20.0)
    ap.add_argument("--gait", action="append", default=[], help="GaitConfig KEY=VALUE")
    ap.add_argument("--flight", action="append", default=[], help="FlightConfig KEY=VALUE")
    ap.add_argument("--px4", action="append", default=[], help="PX4 parameter NAME=VALUE")
    ap.add_argument("--emulator", action="append", default=[], help="MultirotorParams K=V")
    ap.add_argument("--ideal", action="store_true", help="kinematic vehicles (on setpoint)")
    ap.add_argument("--trace", help="write the trace (npy) here")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    res = run(Path(a.config), a.duration, a.latency_ms / 1e3, _kv(a.gait), _kv(a.flight),
              _kv(a.px4), _kv(a.emulator), trace=bool(a.trace), ideal=a.ideal)
    if a.trace:
        np.save(a.trace, np.array(res.pop("trace")))
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k}: {v}")


if __name__ == "__main__":
    main()
