"""The sim service: the SITL world in real time. It steps `sim.world.World` (the 3D DAE at
`rate_hz`) to the monotonic clock, drives C by the robots' measured states
(`rw/1/robot/<id>/state` through planner.allocation.c_from_robots), publishes the ground truth
on the sim-only key `rw/1/sim/truth` and emulated sensors on `rw/1/sensor/imu/object` and
`rw/1/sensor/mocap/object` (the simulated sensor bridges).

Robots of type `ur`: the sim service is their controller too. It starts one UR controller
emulator per such robot (sim/ur_emulator, in its own process: ur_rtde's constructors hold the
GIL) on the robot's `host`, with the robot's base pose, under the machine-wide lock of the UR
standard ports (UR_LOCK). The robot service's `ur` backend reads the emulator's actual TCP over
RTDE and publishes it as the robot state, so C follows the arm's measured TCP as for any robot;
the object's force at C goes to the emulator's wrench input (actual_TCP_force).

Robots of type `px4`: the sim service hosts one PX4 emulator per such robot (sim/px4_emulator,
threads of this process, on free loopback ports chosen per run; the MAVSDK connection strings
go to the robot services through the run dir, PX4_READY). The vehicles are the physical
robots of the world: C follows their true attachment points (vehicle + attachment_offset),
and the object's load acts on them through the emulators' force hooks
(sim.px4_emulator.coupling.ObjectLoad: cable tension along the actual cables, or the caging
force). Their mocap poses go out on `rw/1/sensor/mocap/<robot_id>` (the robot service forwards
them to EKF2 as vision). Vehicle parameters: the robot backend's `emulator` table
(sim.px4_emulator.MultirotorParams fields).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import socket
import time
from typing import Any

import numpy as np

from dynamics.kinematics import body_rotation, euler_rates_to_body
from planner.cables import CableError
from services.base import ServiceBase
from services.messages import ImuMsg, Keys, MocapMsg, RobotStateMsg, SimTruthMsg
from services.viz import _quat
from sim.ur_emulator.ports import UR_LOCK, take_ur_lock, ur_ports_busy
from sim.world import World

UR_READY = "ur-emulators.ready"  # in the run dir while this service's emulators are up
PX4_READY = "px4-emulators.json"  # in the run dir: {"robots": {robot_id: connection}}
PX4_FAULTS = "px4-faults.json"  # SITL fault injection: {robot_id: {"link": false}} cuts a radio


def _free_udp_port() -> int:
    """A free UDP port on 127.0.0.1 (the MAVSDK client listens there, the emulator sends to
    it), so two runs or a test never collide."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
    finally:
        s.close()


def emulator_kwargs(backend: dict[str, Any]) -> dict[str, Any]:
    """URControllerEmulator arguments from a `ur` robot's backend config: same host, model and
    base pose as the robot service uses."""
    from firmware_bridge.robots.ur import BasePose
    from firmware_bridge.ur_kinematics import matrix_to_rotvec

    base = BasePose.from_config(backend)
    return {"host": str(backend.get("host", "127.0.0.1")),
            "model": str(backend.get("model", "ur10")),
            "base_position": tuple(float(v) for v in base.position),
            "base_rotation": tuple(float(v) for v in matrix_to_rotvec(base.rotation))}


def _l(v) -> list[float]:
    return [float(x) for x in v]


def _wxyz(R: np.ndarray) -> list[float]:
    q = _quat(R)
    return [float(q["w"]), float(q["x"]), float(q["y"]), float(q["z"])]


class SimService(ServiceBase):
    kind = "sim"

    def __init__(self, dep, svc) -> None:
        super().__init__(dep, svc)
        self.p = svc.params
        self.tick_hz = min(self.p.rate_hz, self.p.tick_hz)
        self.world: World | None = None
        self.robot_ids = [s.robot_id for s in dep.robots()]
        self.robot_pos: dict[str, tuple[float, np.ndarray, np.ndarray]] = {}
        self.t_next = {"truth": 0.0, "imu": 0.0, "mocap": 0.0, "persist": 0.0}
        self._prev_vd: tuple[float, np.ndarray] | None = None
        self.rng = np.random.default_rng(self.p.seed)
        self.emulators: dict[str, Any] = {}
        self._lock_file: Any = None
        self.t_wrench = 0.0
        self.t_ur_events = 0.0
        self._ur_events_seen: dict[str, int] = {}  # robot_id -> events already logged
        self.px4: dict[str, Any] = {}  # robot_id -> Px4Emulator (this process's threads)
        self.px4_load: Any = None
        self.px4_accel: Any = None
        self.t_px4_mocap = 0.0
        self.t_px4_faults = 0.0
        self._slackened: dict[str, bool] = {}

    def _start_emulators(self) -> None:
        """One UR controller emulator per `ur` robot, under the UR ports lock."""
        from sim.ur_emulator.process import EmulatorProcess

        urs = [s for s in self.dep.robots() if s.robot_type == "ur"]
        if not urs:
            return
        self._lock_file = open(UR_LOCK, "w")  # noqa: SIM115 - released in teardown
        if not take_ur_lock(self._lock_file, 300.0):  # a tests/ur run holds it per test
            raise RuntimeError(f"the UR emulator lock {UR_LOCK} is held by another run "
                               "(tests/ur or another SITL): wait for it")
        for svc in urs:
            kw = emulator_kwargs(dict(svc.params.backend))
            why = ur_ports_busy(kw["host"])
            if why:
                raise RuntimeError(f"cannot start the UR emulator of {svc.robot_id}: {why}")
            emu = EmulatorProcess(**kw, nice=-5).start()
            self.emulators[svc.robot_id] = emu
            self.log.info("UR controller emulator for %s on %s (%s, base %s)", svc.robot_id,
                          kw["host"], kw["model"], kw["base_position"])
        # the robot services connect only to our emulators (not to another run's)
        self.ready_file.write_text(json.dumps({"robots": list(self.emulators)}))

    @property
    def ready_file(self):
        return self.dep.run_dir / UR_READY

    def _push_wrench(self, t: float) -> None:
        """The object's force on each UR arm's TCP (world frame) to its emulator, 20 Hz."""
        if not self.emulators or t < self.t_wrench:
            return
        self.t_wrench = t + 0.05
        from planner.allocation import force_at_c

        w = self.world
        f = np.asarray(force_at_c(w.obj, w.y[:5], w.y[5:], w.lam), float)
        share = -f / len(self.robot_ids)  # the robots' force on the object, reversed
        for rid, emu in self.emulators.items():
            if rid in self.robot_ids and np.all(np.isfinite(share)):
                try:
                    emu.call("set_tcp_wrench_world", share)
                except (RuntimeError, OSError, EOFError) as e:
                    self.count("wrench_errors")
                    self.log.warning("wrench to the %s emulator: %s", rid, e)

    def _poll_ur_events(self, t: float, final: bool = False) -> None:
        """Each UR emulator's new events (program, protective stop with its joint, limit and
        pose, watchdog) into this service's log at 2 Hz; `final`: also write every recorded
        protective-stop report to the run dir (ur-<robot>-faults.json)."""
        if not self.emulators or (t < self.t_ur_events and not final):
            return
        self.t_ur_events = t + 0.5
        for rid, emu in self.emulators.items():
            try:
                new = emu.call("events_since", self._ur_events_seen.get(rid, 0))
                reports = emu.get("fault_reports") if final else []
            except (RuntimeError, OSError, EOFError) as e:
                self.log.warning("events of the %s emulator: %s", rid, e)
                continue
            self._ur_events_seen[rid] = self._ur_events_seen.get(rid, 0) + len(new)
            for te, msg in new:
                warn = "PROTECTIVE" in msg or "EMERGENCY" in msg or "watchdog" in msg
                (self.log.warning if warn else self.log.info)("[ur %s t=%.2f] %s", rid, te, msg)
            if reports:
                out = self.dep.run_dir / f"ur-{rid}-faults.json"
                out.write_text(json.dumps(reports, indent=1))
                self.log.warning("%d protective-stop report(s) of %s in %s", len(reports), rid,
                                 out)

    def _start_px4(self, tm) -> None:
        """One PX4 emulator per `px4` robot, on the ground below its start, coupled to the
        object through ObjectLoad force hooks; connection strings to PX4_READY."""
        from services.layout import initial_robot_positions
        from sim.px4_emulator import MultirotorParams, Px4Emulator
        from sim.px4_emulator.coupling import AccelerationFilter, Attachment, ObjectLoad

        svcs = {s.robot_id: s for s in self.dep.robots() if s.robot_type == "px4"}
        if not svcs:
            return
        if set(svcs) != set(self.robot_ids):
            raise RuntimeError("px4 robots in a mixed team are not supported by the SITL world "
                               f"yet: {sorted(svcs)} of {self.robot_ids}")
        starts = initial_robot_positions(self.dep)
        atts = []
        for r in tm.robots:
            off = np.asarray(svcs[r.id].params.backend.get("attachment_offset", [0, 0, 0]), float)
            if r.attachment == "caging":  # C = vehicle + the team's end-effector offset
                off = off + r.offset
            atts.append(Attachment(r.attachment, off, r.cable_length))
        self.px4_load = ObjectLoad(atts)
        self.px4_accel = AccelerationFilter(len(atts))
        conns = {}
        for i, r in enumerate(tm.robots):
            be = dict(svcs[r.id].params.backend)
            ground = np.asarray(starts[r.id], float) - atts[i].offset
            if r.attachment == "caging":  # beside the object, not under it: 1 m behind
                ground = np.asarray(starts[r.id], float) + np.array([0.0, -1.0, 0.0])
            ground[2] = 0.0
            port = _free_udp_port()
            emu = Px4Emulator(port, sysid=1 + i, gps=False, position=ground,
                              params=MultirotorParams(**dict(be.get("emulator", {}))),
                              px4_params=dict(be.get("px4_params", {})),
                              log=lambda m, rid=r.id: self.log.info("[px4 %s] %s", rid, m))
            emu.set_force_hook(self.px4_load.hook(i))
            self.px4[r.id] = emu.start()
            conns[r.id] = f"udpin://127.0.0.1:{port}"
            self.log.info("PX4 emulator for %s: %s, on the ground at %s", r.id, conns[r.id],
                          np.round(ground, 3).tolist())
        tmp = self.px4_ready_file.with_suffix(".tmp")
        tmp.write_text(json.dumps({"robots": conns}))
        tmp.replace(self.px4_ready_file)

    @property
    def px4_ready_file(self):
        return self.dep.run_dir / PX4_READY

    def _step_px4(self, t: float) -> None:
        """Couple the vehicles and the object: hooks, C from the true attachment points, the
        load from the world's force at C; the vehicles' mocap poses at mocap_hz."""
        if not self.px4:
            return
        self._px4_faults(t)
        snaps = [self.px4[r].snapshot() for r in self.robot_ids]
        vp = [s["position"] for s in snaps]
        try:
            self._couple(t, snaps, vp)
        except CableError as e:  # e.g. the vehicles farther apart than their cables reach
            self.count("coupling_errors")
            self.log.warning("vehicle-object coupling: %s", e)
        if t >= self.t_px4_mocap:
            self.t_px4_mocap = t + 1.0 / self.p.mocap_hz
            for r, s in zip(self.robot_ids, snaps, strict=True):
                self.bus.put(Keys.mocap(r), MocapMsg(t_meas=float(s["t"]), body=r,
                                                     position=_l(s["position"]),
                                                     quat=_l(s["quaternion"])))

    def _on_px4_setpoint(self, key: str, msg) -> None:
        """A vehicle told to slacken its cable pays it out: the cable goes slack at once (the
        rod model would otherwise push C as the vehicle closes in); it tightens again only
        when pulled to its length. A flag write on the zenoh thread."""
        if msg.phase in ("SLACKEN", "LAND") and self.px4_load is not None:
            i = self.robot_ids.index(msg.robot_id)
            if self.px4_load.taut[i] and not self._slackened.get(msg.robot_id):
                self._slackened[msg.robot_id] = True
                self.px4_load.slacken(i)

    def _px4_faults(self, t: float) -> None:
        """SITL fault injection (tests): the run dir's PX4_FAULTS file, read at 2 Hz, cuts or
        restores a vehicle's radio link (Px4Emulator.set_link)."""
        if t < self.t_px4_faults:
            return
        self.t_px4_faults = t + 0.5
        try:
            faults = json.loads((self.dep.run_dir / PX4_FAULTS).read_text())
        except (OSError, ValueError):
            return
        for rid, f in faults.items() if isinstance(faults, dict) else ():
            emu = self.px4.get(rid)
            if emu is not None and isinstance(f, dict) and "link" in f:
                up = bool(f["link"])
                if emu.link_up != up:
                    self.log.warning("fault injection: %s radio link %s", rid,
                                     "restored" if up else "cut")
                    emu.set_link(up)

    def _couple(self, t: float, snaps: list[dict], vp: list[np.ndarray]) -> None:
        from planner.allocation import force_at_c

        w = self.world
        load = self.px4_load
        c = w.truth()["C"]
        # hooked only in offboard flight (the formation), never while climbing after take-off
        flying = [s["armed"] and not s["landed"] and s["mode"] != "AUTO.LAND" for s in snaps]
        load.update_hooks(c, vp, [f and s["mode"] == "OFFBOARD" for f, s in zip(
            flying, snaps, strict=True)], flying)
        # C's acceleration from the vehicles' (low-passed: coupling.AccelerationFilter)
        acc = self.px4_accel.update([s["acceleration"] for s in snaps], 1.0 / self.tick_hz)
        for i, (r, s) in enumerate(zip(self.robot_ids, snaps, strict=True)):
            self.robot_pos[r] = (s["t"], load.attachment_point(i, s["position"]),
                                 np.asarray(s["velocity"], float), acc[i])
        self._drive_world()
        tr = w.truth()
        F = np.asarray(force_at_c(w.obj, w.y[:5], w.y[5:], w.lam), float)
        gh = tr["C"] - tr["G"]
        load.update(tr["C"], F, gh / np.linalg.norm(gh), vp, dt=1.0 / self.tick_hz)

    def _stop_all(self, emulators: dict[str, Any], what: str) -> None:
        """Stop every emulator of a kind, the others even if one fails."""
        for emu in emulators.values():
            try:
                emu.stop()
            except Exception as e:  # noqa: BLE001 - stop the others anyway
                self.log.warning("stopping a %s emulator: %s", what, e)
        emulators.clear()

    def teardown(self) -> None:
        self._stop_all(self.px4, "PX4")
        self.px4_ready_file.unlink(missing_ok=True)
        with contextlib.suppress(Exception):  # the reports must not block the shutdown
            self._poll_ur_events(0.0, final=True)
        self._stop_all(self.emulators, "UR")
        if self._lock_file is not None:
            self.ready_file.unlink(missing_ok=True)
        if self._lock_file is not None:
            fcntl.flock(self._lock_file, fcntl.LOCK_UN)
            self._lock_file.close()
            self._lock_file = None

    def _c_spin(self, obj) -> float:
        """The rolling resistance: as configured, or (c_spin < 0) from the energy lost per
        free step, as sim/closedloop calibrates it."""
        if self.p.c_spin >= 0:
            return self.p.c_spin
        from sim.closedloop import calibrate_c_spin

        g = self.dep.gait_config()
        return calibrate_c_spin(obj, float(g.nutation), float(g.amplitude), self.p.loss)

    def _sensor_models(self, obj, t0: float) -> tuple:
        """The IMU and mocap models (sim.sensors) as configured, from time t0."""
        from sim.sensors import ImuModel, ImuSpec, MocapModel, MocapSpec

        return (ImuModel(obj, ImuSpec(**self.p.imu), seed=self.p.seed, t0=t0),
                MocapModel(obj, MocapSpec(**self.p.mocap), seed=self.p.seed, t0=t0))

    def warm_up(self) -> dict:
        """World.advance, the truth and the sensor models on a synthetic motion (sim.warmup),
        with a throwaway world of this deployment's object, step and rolling resistance."""
        from services.layout import q_start
        from sim.warmup import warm_up

        obj = self.dep.load_object()
        world = World(obj, q_start(self.dep), lambda ps: ps[0], dt=1.0 / self.p.rate_hz,
                      c_spin=self._c_spin(obj), t0=0.0,
                      fall_nutation=math.radians(self.p.fall_nutation_deg))
        sensors = self._sensor_models(obj, 0.0) if self.p.sensors == "models" else ()
        return warm_up(world, tick_hz=self.tick_hz, max_steps=int(0.05 * self.p.rate_hz) + 2,
                       sensors=sensors)

    def setup(self) -> None:
        from planner.allocation import c_from_robots
        from services.layout import c_start, q_start, team

        self._start_emulators()
        obj = self.dep.load_object()
        tm = team(self.dep)
        order = [r.id for r in tm.robots]
        self.robot_ids = order

        self._start_px4(tm)

        def c_of(positions: list[np.ndarray]) -> np.ndarray:
            hint = self.world.truth()["C"] if self.world is not None else None
            if self.px4_load is not None:  # emulated vehicles: cables as rods while taut
                return self.px4_load.c_of(positions, c_start(self.dep) if hint is None
                                          else hint)
            return np.asarray(c_from_robots(tm, positions, c_hint=hint,
                                            taut=self.p.cables == "rigid")[0], float)

        c_spin = self._c_spin(obj)
        if self.p.c_spin < 0:
            self.log.info("rolling resistance c_spin = %.4g N m s (loss %.3f per free step)",
                          c_spin, self.p.loss)
        self.world = World(obj, q_start(self.dep), c_of, dt=1.0 / self.p.rate_hz,
                           c_spin=c_spin, t0=time.monotonic(),
                           fall_nutation=math.radians(self.p.fall_nutation_deg))
        self._resume()
        self.imu_model = self.mocap_model = None
        if self.p.sensors == "models":
            self.imu_model, self.mocap_model = self._sensor_models(obj, self.world.t)
        for rid in order:
            if rid not in self.px4:  # a px4 vehicle's truth drives the world instead
                self.bus.subscribe(Keys.robot_state(rid), self.enqueue)
            else:  # its setpoints only for the slackening (see _on_px4_setpoint)
                self.bus.subscribe(Keys.setpoint(rid), self._on_px4_setpoint)

    @property
    def state_file(self):
        return self.dep.run_dir / "sim-world.json"

    def _resume(self) -> None:
        """A restarted world continues from the persisted state (the physical object does not
        jump back to the start because its simulator process restarted)."""
        try:
            d = json.loads(self.state_file.read_text())
            y = np.array(d["y"], float)
        except (OSError, ValueError, KeyError):
            return
        if y.shape == (10,) and np.all(np.isfinite(y)):
            self.world.y = y
            self.world.c_obs = self.world.truth()["C"]
            self.log.info("resumed the world from %s", self.state_file)

    def _persist(self) -> None:
        tmp = self.state_file.with_suffix(".tmp")
        try:
            tmp.write_text(json.dumps({"y": self.world.y.tolist(), "t": self.world.t}))
            tmp.replace(self.state_file)
        except OSError:
            pass

    def handle(self, key: str, msg: RobotStateMsg) -> None:
        self.robot_pos[msg.robot_id] = (msg.t_meas, np.array(msg.position),
                                        np.array(msg.velocity), np.array(msg.acceleration))
        self._drive_world()

    def _drive_world(self) -> None:
        """C from every robot's latest attachment point, brought to a common time."""
        if all(r in self.robot_pos for r in self.robot_ids):
            t = min(self.robot_pos[r][0] for r in self.robot_ids)
            # each robot brought to the common time t along its own motion
            pos, vel, acc = [], [], []
            for r in self.robot_ids:
                tr, p, v, a = self.robot_pos[r]
                s = t - tr
                pos.append(p + v * s + 0.5 * a * s * s)
                vel.append(v + a * s)
                acc.append(a)
            self.world.set_robots(t, pos, vel, acc)

    def tick(self, now: float) -> None:
        w = self.world
        # starved of CPU, the world falls behind and catches up along the robots' recorded
        # motion (World.history); beyond max_lag_s it pauses instead (its data stays usable)
        if now - w.t > self.p.max_lag_s:
            self.deadline_misses += 1
            self.count("paused_ms", int((now - w.t - self.p.max_lag_s) * 1e3))
            w.t = now - self.p.max_lag_s
        if now - w.t > 2.0 / self.tick_hz:
            self.count("behind_ticks")
        self._step_px4(now)
        w.advance(now, max_steps=int(0.05 * self.p.rate_hz) + 2, exact=True)
        t = w.t
        self._push_wrench(t)
        self._poll_ur_events(t)
        if t >= self.t_next["truth"]:
            self.t_next["truth"] = t + 1.0 / self.p.truth_hz
            tr = w.truth()
            self.bus.put(Keys.SIM_TRUTH, SimTruthMsg(
                t_meas=t, q=_l(tr["q"]), qd=_l(tr["qd"]), G=_l(tr["G"]), D=_l(tr["D"]),
                C=_l(tr["C"]), energy=tr["energy"], energy_osc=tr["energy_osc"], valid=True,
                source="sim", lam=_l(tr["lam"]), fell=tr["fell"], c_robots=_l(tr["c_robots"]),
                t_pub=time.monotonic()))
        if self.imu_model is not None:  # sensor models: their own rates, noise and latency
            y = w.y
            for smp in self.imu_model.sample(t, y):
                self.bus.put(Keys.imu("object"), ImuMsg(
                    t_meas=float(smp.t), sensor_id="object", quat=_l(smp.quat),
                    gyro=_l(smp.gyro), accel=_l(smp.accel)))
            for pose in self.mocap_model.sample(t, y):
                self.bus.put(Keys.mocap(pose.body), MocapMsg(
                    t_meas=float(pose.t), body=pose.body, position=_l(pose.position),
                    quat=_l(pose.quat)))
            return
        if t >= self.t_next["mocap"]:
            self.t_next["mocap"] = t + 1.0 / self.p.mocap_hz
            q = w.y[:5]
            tr = w.truth()
            self.bus.put(Keys.mocap("object"), MocapMsg(
                t_meas=t, body="object", position=_l(tr["D"]), quat=_wxyz(body_rotation(q))))
        if t >= self.t_next["persist"]:
            self.t_next["persist"] = t + 0.05
            self._persist()
        if t >= self.t_next["imu"]:
            self.t_next["imu"] = t + 1.0 / self.p.imu_hz
            self.bus.put(Keys.imu("object"), self._imu(t))

    def _imu(self, t: float) -> ImuMsg:
        """Noise-free IMU at the disk centre D: orientation, body rates, specific force."""
        w = self.world
        q, qd = w.y[:5], w.y[5:]
        R = body_rotation(q)
        gyro = euler_rates_to_body(q, qd[2:5])
        vd = np.array([qd[0], qd[1], 0.0])
        acc = np.zeros(3)
        if self._prev_vd is not None and t > self._prev_vd[0]:
            acc = (vd - self._prev_vd[1]) / (t - self._prev_vd[0])
        self._prev_vd = (t, vd)
        f = R.T @ (acc + np.array([0.0, 0.0, w.obj.g]))
        return ImuMsg(t_meas=t, sensor_id="object", quat=_wxyz(R), gyro=_l(gyro), accel=_l(f))
