"""One service's warm-up and setup, then its real per-message path for a while, in a fresh process;
prints one JSON object: what the warm-up brought in, and every kernel signature compiled or
loaded after setup, where the service says ready (`late`; numba's compile events after it:
`compiles`). test_kernels_warm.py runs it.

    python tests/services/kernel_paths.py planner|estimator|sim|robot CONFIG

KERNEL_PATHS_WARMUP=gait: the planner warms up as it once did (only its Gait made), which
misses the kernels the gait first uses once it moves.

A fresh process, because kernels that another service or test loaded before would hide a miss.
Everything here that computes with compiled kernels (the world, the sensor models, the robots'
start positions) runs in a child process, so the service's process loads only what the service
itself uses. The service is the real class with its real handlers; only the bus (an in-memory
one that encodes and decodes every message as the wire does) and, for the planner and the
sim, the clock (simulated, so a walk through every gait phase takes seconds) are stand-ins.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import sys
import time
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path[:] = [str(ROOT)] + [p for p in sys.path if Path(p or ".").resolve() != ROOT / "tests"
                             / "services"]

from services.messages import (  # noqa: E402
    Keys,
    ObjectStateMsg,
    RobotStateMsg,
    SetpointMsg,
    _match,
    decode,
    encode,
    type_for_key,
)

STATE_HZ = 100.0
T0 = 1000.0  # the simulated clock's start


def wire(key: str, msg):
    """msg as a subscriber gets it: encoded (validated finite) and decoded by its key's type."""
    return decode(type_for_key(key) or type(msg), encode(msg))


class MemoryBus:
    """The services.bus.Bus calls a service makes, in memory."""

    def __init__(self) -> None:
        self.counters: dict[str, int] = {}
        self.subs: list[tuple[str, object]] = []
        self.last: dict[str, object] = {}
        self.puts = 0

    def put(self, key: str, msg, block: bool = False) -> None:
        self.last[key] = wire(key, msg)
        self.puts += 1

    def subscribe(self, pattern: str, handler) -> None:
        self.subs.append((pattern, handler))

    def queryable(self, key: str, handler) -> None:
        pass

    def liveliness_token(self, name: str) -> None:
        pass

    def close(self) -> None:
        pass

    def deliver(self, key: str, msg) -> None:
        m = wire(key, msg)
        for pattern, handler in self.subs:
            if _match(pattern, key):
                handler(key, m)


class Query:
    """A command query: no payload, the answer kept."""

    payload = None
    key_expr = "rw/1/ctl/planner"

    def __init__(self) -> None:
        self.answer: dict | None = None

    def reply(self, _key, data: bytes) -> None:
        self.answer = json.loads(data)


class Child:
    """The pipe to the child process; recv fails at once when the child died."""

    def __init__(self, conn, proc) -> None:
        self.conn, self.proc = conn, proc

    def send(self, obj) -> None:
        self.conn.send(obj)

    def recv(self, timeout: float = 120.0):
        t_end = time.monotonic() + timeout
        while not self.conn.poll(0.5):
            if not self.proc.is_alive() or time.monotonic() > t_end:
                raise RuntimeError(f"the world process died or hung (exit {self.proc.exitcode})")
        return self.conn.recv()


class Clock:
    def __init__(self, t: float) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


# --- the child: everything that computes with kernels besides the service ---------------------
def _world_child(conn, config: str, mode: str) -> None:
    import numpy as np

    from planner.allocation import allocate, force_at_c, heading_from_psi
    from planner.gait import CSample
    from services.config import load_deployment
    from services.layout import c_start, initial_robot_positions, q_start, team
    from sim.closedloop import calibrate_c_spin
    from sim.world import World

    dep = load_deployment(config)
    obj = dep.load_object()
    starts = initial_robot_positions(dep)
    tm = team(dep)
    flight = {}
    for s in dep.services.values():
        if s.kind == "planner":
            flight = dict(s.params.flight)
    for r in tm.robots:  # a cable vehicle starts in the slack formation (services/robot.py)
        if any(s.robot_id == r.id and s.robot_type == "px4" for s in dep.robots()) and \
                r.attachment == "cable":
            from planner.flight import FlightConfig, slack_point

            starts[r.id] = slack_point(c_start(dep), starts[r.id], r.cable_length,
                                       FlightConfig(**flight).slack_m).tolist()
    conn.send(starts)
    g = dep.gait_config()
    c_spin = calibrate_c_spin(obj, float(g.nutation), float(g.amplitude), 0.04)
    world = World(obj, q_start(dep), lambda ps, c, g: ps[0], dt=1e-3, c_spin=c_spin, t0=T0)
    if mode == "sensors":  # an open-loop stream for the estimator: rock and walk
        from sim.sensors import ImuModel, ImuSpec, MocapModel, MocapSpec, scripted_walk

        sim = next((s for s in dep.services.values() if s.kind == "sim"), None)
        imu = ImuModel(obj, ImuSpec(**(sim.params.imu if sim else {})), t0=T0)
        mocap = MocapModel(obj, MocapSpec(**(sim.params.mocap if sim else {})), t0=T0)
        truth = scripted_walk(obj, 12.0)
        out = []
        heading = heading_from_psi(float(truth.y[0, 2]))
        for k in range(0, len(truth.t), 2):
            t = T0 + float(truth.t[k])
            y = truth.y[k]
            for smp in imu.sample(t, y):
                out.append((t, Keys.imu("object"), encode(_imu(smp))))
            for pose in mocap.sample(t, y):
                out.append((t, Keys.mocap(pose.body), encode(_mocap(pose))))
            if k % 10 == 0:  # the robots at 100 Hz, holding C where the truth has it
                c = truth.c[k]
                _, lam = _lam(obj, y, c)
                f = force_at_c(obj, y[:5], y[5:], lam)
                tg = allocate(tm, CSample(t, c, np.zeros(3), np.zeros(3)), f, heading)
                for r in tg:
                    pos = [float(v) for v in r.position]
                    out.append((t, Keys.robot_state(r.id), encode(RobotStateMsg(
                        t_meas=t, robot_id=r.id, position=pos, velocity=[0.0] * 3,
                        mode="sim", ok=True))))
                    out.append((t, Keys.mocap(r.id), encode(_mocap_body(t, r.id, pos))))
        conn.send(out)
        return
    while True:  # closed loop with the planner: C where the planner plans it (ideal robots)
        cmd = conn.recv()
        if cmd is None:
            return
        t, p, v, a = cmd
        if p is not None:  # else C stays where it is
            world.set_robots(t, [np.array(p)], [np.array(v)], [np.array(a)])
        world.advance(t + 1.0 / STATE_HZ, max_steps=100, exact=True)
        tr = world.truth()
        conn.send(encode(ObjectStateMsg(
            t_meas=float(world.t), q=_l(tr["q"]), qd=_l(tr["qd"]), G=_l(tr["G"]),
            D=_l(tr["D"]), C=_l(tr["C"]), energy=float(tr["energy"]),
            energy_osc=float(tr["energy_osc"]), valid=not tr["fell"], source="truth")))


def _l(v) -> list[float]:
    return [float(x) for x in v]


def _lam(obj, y, c):
    import numpy as np

    from dynamics import dae

    ref = np.array([c[0], c[1], 0.0, 0.0, 0.0, 0.0])
    return dae.accelerations(np.ascontiguousarray(y), np.array(obj.params), ref, np.zeros(3),
                             0.0, 0.0)


def _imu(s):
    from services.messages import ImuMsg

    return ImuMsg(t_meas=float(s.t), sensor_id="object", quat=_l(s.quat), gyro=_l(s.gyro),
                  accel=_l(s.accel))


def _mocap(p):
    from services.messages import MocapMsg

    return MocapMsg(t_meas=float(p.t), body=p.body, position=_l(p.position), quat=_l(p.quat))


def _mocap_body(t, body, pos):
    from services.messages import MocapMsg

    return MocapMsg(t_meas=t, body=body, position=pos, quat=[1.0, 0.0, 0.0, 0.0])


# --- the service under test --------------------------------------------------------------------
def _service(kind: str, config: str):
    from services.config import load_deployment
    from services.run import service_class

    dep = load_deployment(config)
    svc = next(s for s in dep.services.values() if s.kind == kind)
    return service_class(kind)(dep, svc)


def _planner(svc, conn, clock: Clock, ready) -> dict:
    from services.planner import QUERY

    starts = conn.recv()
    bus = svc.bus
    svc.setup()
    ready()  # the service would say ready here
    state_key = Keys.OBJECT_STATE
    t = clock.t
    phases_seen: list[str] = []
    n = 0
    commands = {"start": None, "stop": None}
    while t < T0 + 150.0:
        # ideal robots: where the planner last sent them (or their start)
        for rid, p in starts.items():
            sp = bus.last.get(Keys.setpoint(rid))
            pos = sp.position if isinstance(sp, SetpointMsg) else p
            bus.deliver(Keys.robot_state(rid), RobotStateMsg(
                t_meas=t, robot_id=rid, position=list(pos), velocity=[0.0] * 3, mode="sim",
                ok=True, armed=True, in_air=True))  # a vehicle flies (the planner checks)
        if svc.gait is None:
            conn.send((t, None, None, None))  # before the gait: C held where it is
        else:
            p, v, a = svc.gait.traj.eval(t)
            conn.send((t, _l(p), _l(v), _l(a)))
        msg = decode(ObjectStateMsg, conn.recv())
        t = clock.t = msg.t_meas
        bus.deliver(state_key, msg)
        while not svc.queue.empty():
            svc.handle(*svc.queue.get_nowait())
        if n % 2 == 0:
            svc.tick(t)
        n += 1
        g = svc.gait
        if g is None:
            continue
        ph = str(g.phase)
        if not phases_seen or phases_seen[-1] != ph:
            phases_seen.append(ph)
        if commands["start"] is None and t > T0 + 0.5:
            commands["start"] = Query()
            svc.handle(QUERY, ("start", commands["start"]))
        if ph == "WALK" and g.walk_steps >= 3 and commands["stop"] is None:
            commands["stop"] = Query()
            svc.handle(QUERY, ("stop", commands["stop"]))
        flight_done = svc.flight is None or svc.flight.phase == "DONE"
        if ph in ("ABORT",) or (commands["stop"] is not None and ph == "IDLE" and flight_done):
            break
    conn.send(None)
    return {"phases": phases_seen, "walk_steps": int(svc.gait.walk_steps) if svc.gait else 0,
            "states": n, "setpoints": bus.puts, "reasons": list(svc.gait.reasons),
            "flight": svc.flight.phase if svc.flight is not None else None,
            "start": commands["start"].answer if commands["start"] else None}


def _estimator(svc, conn, ready) -> dict:
    conn.recv()  # the robots' starts
    stream = conn.recv()
    svc.setup()
    ready()  # the service would say ready here
    bus = svc.bus
    n = 0
    for _t, key, data in sorted(stream, key=lambda x: x[0]):
        bus.deliver(key, decode(type_for_key(key), data))
        while not svc.queue.empty():
            svc.handle(*svc.queue.get_nowait())
            n += 1
    last = bus.last.get(Keys.OBJECT_STATE)
    if last is not None:  # the state after a gap in the stream: predicted past the last sample
        svc.est.state(float(last.t_meas) + 0.3)
    return {"messages": n, "valid": bool(last.valid) if last else False,
            "counters": dict(svc.est.counters)}


def _sim(svc, conn, clock: Clock, ready) -> dict:
    starts = conn.recv()
    svc.setup()
    ready()  # the service would say ready here
    bus = svc.bus
    rate = 100.0
    n_ticks = int(4.0 * svc.tick_hz)
    t = clock.t
    for k in range(n_ticks):
        t = clock.t = t + 1.0 / svc.tick_hz
        if k % max(1, int(svc.tick_hz / rate)) == 0:  # the robots sway sideways, 0.8 Hz
            s = 0.01 * math.sin(2 * math.pi * 0.8 * (t - T0))
            ds = 0.01 * 2 * math.pi * 0.8 * math.cos(2 * math.pi * 0.8 * (t - T0))
            for rid, p in starts.items():
                bus.deliver(Keys.robot_state(rid), RobotStateMsg(
                    t_meas=t, robot_id=rid, position=[p[0] + s, p[1], p[2]],
                    velocity=[ds, 0.0, 0.0], mode="sim", ok=True))
            while not svc.queue.empty():
                svc.handle(*svc.queue.get_nowait())
        svc.tick(t)
    return {"ticks": n_ticks, "world_t": float(svc.world.t - T0), "puts": bus.puts,
            "fell": bool(svc.world.fell)}


def _robot(svc, conn, ready) -> dict:
    starts = conn.recv()
    svc.setup()
    ready()  # the service would say ready here
    p = starts[svc.robot_id]
    n = 0
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:
        now = time.monotonic()
        s = 0.01 * math.sin(2 * math.pi * 0.8 * now)
        svc.bus.deliver(Keys.setpoint(svc.robot_id), SetpointMsg(
            t_meas=now, robot_id=svc.robot_id, position=[p[0] + s, p[1], p[2]],
            velocity=[0.0] * 3, acceleration=[0.0] * 3, deadline=now + 0.5, t_pub=now,
            seq=n, phase="WALK"))
        while not svc.queue.empty():
            svc.handle(*svc.queue.get_nowait())
        svc.tick(time.monotonic())
        n += 1
        time.sleep(0.005)
    svc.teardown()
    return {"setpoints": n, "state": svc.bus.last.get(Keys.robot_state(svc.robot_id)) is not None}


def main(kind: str, config: str) -> dict:
    from services import kernels

    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_world_child, args=(child, config,
                                                  "sensors" if kind == "estimator" else "loop"),
                       daemon=True)
    proc.start()
    parent = Child(parent, proc)
    clock = Clock(T0)
    if kind in ("planner", "sim"):  # the simulated clock, in the service's module only
        import importlib

        mod = importlib.import_module(f"services.{kind}")
        mod.time = types.SimpleNamespace(monotonic=clock, perf_counter=time.perf_counter)
    svc = _service(kind, config)
    svc.bus = MemoryBus()
    if os.environ.get("KERNEL_PATHS_WARMUP") == "gait":  # the planner's old warm-up, to show
        from planner.gait import Gait  # what this check catches
        from services.layout import c_start

        svc.warm_up = lambda: Gait(svc.obj, svc.dep.gait_config(), c_start(svc.dep)) and None
    w = svc.run_warm_up()
    watch = kernels.CompileWatch()
    before: dict = {}

    def ready() -> None:  # after setup(), where ServiceBase.run says ready
        before.update(kernels.signatures())
        watch.__enter__()

    if kind == "planner":
        run = _planner(svc, parent, clock, ready)
    elif kind == "estimator":
        run = _estimator(svc, parent, ready)
    elif kind == "sim":
        run = _sim(svc, parent, clock, ready)
    else:
        run = _robot(svc, parent, ready)
    watch.__exit__()
    late = kernels.new_signatures(before, kernels.signatures())
    if kind in ("sim", "robot"):
        parent.send(None)
    proc.join(timeout=5.0)
    return {"kind": kind, "config": config, "warmup": {
        "seconds": round(w.seconds, 2), "signatures": len(w.signatures), "compiled": w.compiled,
        "detail": w.detail}, "late": late,
        "compiles": [f"{c.kernel}{c.args}" for c in watch.compiles], "run": run}


if __name__ == "__main__":
    sys.stdout.write(json.dumps(main(sys.argv[1], sys.argv[2]), default=str) + "\n")
