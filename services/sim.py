"""The sim service: the SITL world in real time, standing in for the hardware of a deployment.

It steps `sim.world.World` (the 3D DAE at `rate_hz`) to the monotonic clock, drives C by the
robots' measured motion (planner.allocation.c_from_robots, or the emulated vehicles' true
attachment points) and publishes the ground truth on the sim-only key `rw/1/sim/truth`. It is
added to a deployment by services/sitl.py, which points every hardware endpoint of the
deployment at the emulators this service hosts, on loopback:

- robots whose type has a device emulator (`Robot.emulator`): `ur`: one UR controller
  emulator per arm (sim/ur_emulator, its own process: ur_rtde's constructors hold the GIL) on
  the arm's `host`, with its base pose; the object's force at C goes to its wrench input.
  `px4`: one PX4 emulator per vehicle (sim/px4_emulator, threads of this process) sending to
  the vehicle's MAVSDK `udpin://127.0.0.1:PORT`; the vehicles are the physical robots of the
  world: C follows their true attachment points and the object's load acts on them
  (sim.px4_emulator.coupling.ObjectLoad). The emulated physics of a type comes from the world
  file (`emulators.<type>`).
- the deployment's sensor services: an `imu` service reads the world's IMU node (the sensor
  model sim.sensors.ImuModel, the node firmware's framing) on a socketcand CAN link at its
  `options.port`; a `mocap` service reads the world's mocap system (sim/mocap_emulator.py) at
  its `hostname`: the object's rigid body (sim.sensors.MocapModel) and every other listed body
  (the vehicles) at the same capture time.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import time
from dataclasses import replace
from typing import Any

import numpy as np

from firmware_bridge.robot import robot_class
from planner.cables import CableError
from services.base import ServiceBase
from services.messages import Keys, RobotStateMsg, SimTruthMsg
from sim.ur_emulator.ports import UR_LOCK, take_ur_lock, ur_ports_busy
from sim.world import World, common_time

# SITL fault injection: {robot_id: {"link": false}} cuts a radio, {"land": true} makes PX4 land
PX4_FAULTS = "px4-faults.json"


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


def loopback_udp_port(connection: str) -> int:
    """The port of a MAVSDK `udpin://127.0.0.1:PORT` connection (a SITL deployment's)."""
    head, _, port = connection.rpartition(":")
    if not (head in ("udpin://127.0.0.1", "udp://127.0.0.1") and port.isdigit()):
        raise RuntimeError(f"connection '{connection}' is not a loopback udpin:// endpoint: run "
                           "the deployment through `rockwalk sitl`, which points it at the "
                           "emulator")
    return int(port)


def _l(v) -> list[float]:
    return [float(x) for x in v]


class SimService(ServiceBase):
    kind = "sim"

    def __init__(self, dep, svc) -> None:
        super().__init__(dep, svc)
        self.p = svc.params
        self.tick_hz = min(self.p.rate_hz, self.p.tick_hz)
        self.world: World | None = None
        self.robot_ids = [s.robot_id for s in dep.robots()]
        self.robot_pos: dict[str, tuple[float, np.ndarray, np.ndarray, np.ndarray]] = {}
        self._robots_new = False
        self.t_next = {"truth": 0.0, "persist": 0.0}
        self.emulators: dict[str, Any] = {}  # robot_id -> UR EmulatorProcess
        self._lock_file: Any = None
        self.t_wrench = 0.0
        self._wrench_sum, self._wrench_n = np.zeros(3), 0
        self.t_ur_events = 0.0
        self._ur_events_seen: dict[str, int] = {}  # robot_id -> events already logged
        self.px4: dict[str, Any] = {}  # robot_id -> Px4Emulator (this process's threads)
        self.px4_load: Any = None
        self.px4_accel: Any = None
        self.t_px4_faults = 0.0
        self._slackened: dict[str, bool] = {}
        self.imu_nodes: list[tuple[Any, Any, Any]] = []  # (ImuModel, NodeFirmware, server)
        self.mocap: list[tuple[Any, Any]] = []  # (MocapFrames, MocapServer)
        self._forced_land: dict[str, bool] = {}

    def _emulated(self, kind: str) -> list:
        """The robot services whose type's device emulator is `kind`."""
        return [s for s in self.dep.robots() if robot_class(s.robot_type).emulator == kind]

    # --- UR arms ---------------------------------------------------------------------------
    def _start_ur(self) -> None:
        """One UR controller emulator per `ur` robot, under the UR ports lock."""
        from sim.ur_emulator.process import EmulatorProcess

        urs = self._emulated("ur")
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
            emu = EmulatorProcess(**kw, nice=-15).start()
            self.emulators[svc.robot_id] = emu
            self.log.info("UR controller emulator for %s on %s (%s, base %s)", svc.robot_id,
                          kw["host"], kw["model"], kw["base_position"])

    def _push_wrench(self, t: float) -> None:
        """The object's force on each UR arm's TCP (world frame) to its emulator, 20 Hz: the
        mean over the interval, as a force sensor reports it. One DAE step's value is not a
        force an arm feels: C follows the robots' reported motion, and a velocity step in it
        (a servo start) is an acceleration spike of ~100 m/s^2 for one step, 230 N in one
        sample on a 1.8 kg object, which protective-stopped both arms; its impulse is kept."""
        if not self.emulators:
            return
        from planner.allocation import force_at_c

        w = self.world
        f = np.asarray(force_at_c(w.obj, w.y[:5], w.y[5:], w.lam_mean), float)
        if np.all(np.isfinite(f)):
            self._wrench_sum += f
            self._wrench_n += 1
        if t < self.t_wrench or not self._wrench_n:
            return
        self.t_wrench = t + 0.05
        f = self._wrench_sum / self._wrench_n
        self._wrench_sum, self._wrench_n = np.zeros(3), 0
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

    # --- PX4 vehicles ----------------------------------------------------------------------
    def _start_px4(self, tm) -> None:
        """One PX4 emulator per `px4` robot, on the ground below its start, sending to the
        robot's MAVSDK port, coupled to the object through ObjectLoad force hooks."""
        from services.layout import initial_robot_positions
        from sim.px4_emulator import MultirotorParams, Px4Emulator
        from sim.px4_emulator.coupling import Attachment, ObjectLoad

        svcs = {s.robot_id: s for s in self._emulated("px4")}
        if not svcs:
            return
        if set(svcs) != set(self.robot_ids):
            raise RuntimeError("px4 robots in a mixed team are not supported by the SITL world "
                               f"yet: {sorted(svcs)} of {self.robot_ids}")
        starts = initial_robot_positions(self.dep)
        vehicle = dict(self.p.emulators.get("px4", {}))
        atts = []
        for r in tm.robots:
            off = np.asarray(svcs[r.id].params.backend.get("attachment_offset", [0, 0, 0]), float)
            if r.attachment == "caging":  # C = vehicle + the team's end-effector offset
                off = off + r.offset
            atts.append(Attachment(r.attachment, off, r.cable_length))
        self.px4_load = ObjectLoad(atts)
        self.px4_accel = self.px4_load.acceleration_filter()
        for i, r in enumerate(tm.robots):
            be = dict(svcs[r.id].params.backend)
            port = loopback_udp_port(str(be.get("connection", "")))
            ground = np.asarray(starts[r.id], float) - atts[i].offset
            if r.attachment == "caging":  # beside the object, not under it: 1 m behind
                ground = np.asarray(starts[r.id], float) + np.array([0.0, -1.0, 0.0])
            ground[2] = 0.0
            emu = Px4Emulator(port, sysid=1 + i, gps=False, position=ground,
                              params=MultirotorParams(**vehicle),
                              log=lambda m, rid=r.id: self.log.info("[px4 %s] %s", rid, m))
            emu.set_force_hook(self.px4_load.hook(i))
            self.px4[r.id] = emu.start()
            self.log.info("PX4 emulator for %s: to udp 127.0.0.1:%d, on the ground at %s",
                          r.id, port, np.round(ground, 3).tolist())

    def _step_px4(self, t: float) -> None:
        """Couple the vehicles and the object: hooks, C from the true attachment points, the
        load from the world's force at C; the vehicles' poses to the mocap system."""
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
        for frames, _ in self.mocap:
            for r, s in zip(self.robot_ids, snaps, strict=True):
                frames.track(r, float(s["t"]), s["position"], s["quaternion"])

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
        restores a vehicle's radio link (Px4Emulator.set_link) or makes its commander land
        (`"land": true`, Px4Emulator.force_land, once)."""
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
            if emu is not None and isinstance(f, dict) and f.get("land") and \
                    not self._forced_land.get(rid):
                self._forced_land[rid] = True
                self.log.warning("fault injection: %s lands (its own failsafe)", rid)
                emu.force_land("fault injection")

    def _couple(self, t: float, snaps: list[dict], vp: list[np.ndarray]) -> None:
        from planner.allocation import force_at_c

        w = self.world
        load = self.px4_load
        c = w.truth()["C"]
        # hooked only in offboard flight (the formation), never while climbing after take-off
        flying = [s["armed"] and not s["landed"] and s["mode"] != "AUTO.LAND" for s in snaps]
        load.update_hooks(c, vp, [f and s["mode"] == "OFFBOARD" for f, s in zip(
            flying, snaps, strict=True)], flying)
        # C's acceleration from the vehicles' (cables low-passed: ObjectLoad.acceleration_filter)
        acc = self.px4_accel.update([s["acceleration"] for s in snaps], 1.0 / self.tick_hz)
        for i, (r, s) in enumerate(zip(self.robot_ids, snaps, strict=True)):
            self.robot_pos[r] = (s["t"], load.attachment_point(i, s["position"]),
                                 np.asarray(s["velocity"], float), acc[i])
        self._drive_world()
        tr = w.truth()
        F = np.asarray(force_at_c(w.obj, w.y[:5], w.y[5:], w.lam), float)
        gh = tr["C"] - tr["G"]
        load.update(tr["C"], F, gh / np.linalg.norm(gh), vp, dt=1.0 / self.tick_hz)
        load.update_caging(w.p, w.y, w.c_spin)  # a caging vehicle's load: implicit, its step

    # --- sensors ---------------------------------------------------------------------------
    def _specs(self):
        from sim.sensors import ImuSpec, MocapSpec

        imu, mocap = ImuSpec(**self.p.imu), MocapSpec(**self.p.mocap)
        if self.p.sensors == "ideal":
            imu, mocap = imu.noise_free(), mocap.noise_free()
        return imu, mocap

    def _start_sensors(self, obj) -> None:
        """The world's IMU node on CAN for every `imu` service, its mocap system for every
        `mocap` service, at the endpoints the SITL deployment gave those services."""
        from firmware_bridge.can_codec import ImuCodec
        from firmware_bridge.can_transport import SocketcandServer
        from sim.imu_node_emulator import EmulatorConfig, NodeFirmware
        from sim.mocap_emulator import MocapFrames, MocapServer
        from sim.sensors import ImuModel, MocapModel

        imu_spec, mocap_spec = self._specs()
        t0 = self.world.t
        for k, s in enumerate(x for x in self.dep.services.values() if x.kind == "imu"):
            opts = dict(s.params.options)
            if s.params.interface != "socketcand" or "port" not in opts:
                raise RuntimeError(f"services.{s.name}: the world's IMU node speaks socketcand "
                                   "on loopback; run the deployment through `rockwalk sitl`")
            server = SocketcandServer(host=str(opts.get("host", "127.0.0.1")),
                                      port=int(opts["port"]), channel=s.params.channel)
            node = NodeFirmware(ImuCodec(), EmulatorConfig(object=obj.name,
                                                           node_id=s.params.node_id,
                                                           rate_hz=imu_spec.rate))
            node.t_boot = t0 - 0.05  # the node booted just before the world started
            model = ImuModel(obj, imu_spec, seed=self.p.seed + k, t0=t0)
            self.imu_nodes.append((model, node, server))
            self.log.info("IMU node %d of %s on socketcand %s:%d (%s, %.0f Hz)",
                          s.params.node_id, s.name, server.host, server.port,
                          s.params.channel, imu_spec.rate)
        for k, s in enumerate(x for x in self.dep.services.values() if x.kind == "mocap"):
            host, _, port = str(s.params.hostname).rpartition(":")
            if s.params.system != "sitl" or not port.isdigit():
                raise RuntimeError(f"services.{s.name}: the world's mocap system is `sitl` at "
                                   "HOST:PORT; run the deployment through `rockwalk sitl`")
            spec = mocap_spec
            if s.params.latency_s > 0:  # the system delivers as late as its bridge expects
                spec = replace(spec, latency=float(s.params.latency_s))
            model = MocapModel(obj, spec, seed=self.p.seed + 100 + k, t0=t0)
            frames = MocapFrames(model, spec.body, list(s.params.bodies) or [spec.body])
            server = MocapServer(host or "127.0.0.1", int(port))
            self.mocap.append((frames, server))
            self.log.info("mocap system of %s on %s:%d: bodies %s at %.0f Hz", s.name,
                          server.host, server.port, frames.bodies, spec.rate)

    def _sense(self, t: float) -> None:
        """What the emulated sensors deliver by world time t, onto their links."""
        y = self.world.y
        for model, node, server in self.imu_nodes:
            for smp in model.sample(t, y):
                _, frames = node.pack(smp, 25.0)
                for arb, data in frames:
                    if not server.send(arb, data):
                        self.count("imu_frames_untaken")
        for frames, server in self.mocap:
            for n, _, bodies in frames.sample(t, y):
                if not server.send(n, bodies):
                    self.count("mocap_frames_untaken")

    # --- lifecycle -------------------------------------------------------------------------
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
        for _, _, server in self.imu_nodes:
            with contextlib.suppress(Exception):
                server.close()
        for _, server in self.mocap:
            with contextlib.suppress(Exception):
                server.close()
        with contextlib.suppress(Exception):  # the reports must not block the shutdown
            self._poll_ur_events(0.0, final=True)
        self._stop_all(self.emulators, "UR")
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
        from sim.sensors import ImuModel, MocapModel

        imu, mocap = self._specs()
        return (ImuModel(obj, imu, seed=self.p.seed, t0=t0),
                MocapModel(obj, mocap, seed=self.p.seed, t0=t0))

    def warm_up(self) -> dict:
        """World.advance, the truth and the sensor models on a synthetic motion (sim.warmup),
        with a throwaway world of this deployment's object, step and rolling resistance."""
        from services.layout import q_start
        from sim.warmup import warm_up

        obj = self.dep.load_object()
        world = World(obj, q_start(self.dep), lambda ps, c, g: ps[0], dt=1.0 / self.p.rate_hz,
                      c_spin=self._c_spin(obj), t0=0.0,
                      fall_nutation=math.radians(self.p.fall_nutation_deg))
        sensors = self._sensor_models(obj, 0.0)
        out = warm_up(world, tick_hz=self.tick_hz, max_steps=int(0.05 * self.p.rate_hz) + 2,
                      sensors=sensors)
        if self._emulated("px4"):  # a caging vehicle's load (coupling.caging_response)
            from sim.px4_emulator.coupling import caging_response

            caging_response(world.p, world.y, world.c_spin)
        return out

    def setup(self) -> None:
        from planner.allocation import c_from_robots
        from planner.cables import stretch
        from services.layout import q_start, team

        self._start_ur()
        obj = self.dep.load_object()
        tm = team(self.dep)
        self.robot_ids = [r.id for r in tm.robots]

        def c_of(positions: list[np.ndarray], c: np.ndarray, g: np.ndarray) -> np.ndarray:
            """C for the robots' attachment points and the object's C and contact point G (a
            taut cable team puts C where its rods meet the sphere about G through C)."""
            if self.px4_load is not None:  # emulated vehicles: cables as rods while taut
                return self.px4_load.c_of(positions, c, g)
            return np.asarray(c_from_robots(tm, positions, c_hint=c,
                                            taut=self.p.cables == "rigid", contact=g)[0],
                              float)

        def stretch_of(positions: list[np.ndarray], c: np.ndarray) -> float:
            """The cable invariant: how far C is beyond the held cables."""
            if self.px4_load is not None:
                return self.px4_load.stretch(positions, c)
            return stretch(np.asarray(positions, float), tm.lengths, c)

        c_spin = self._c_spin(obj)
        if self.p.c_spin < 0:
            self.log.info("rolling resistance c_spin = %.4g N m s (loss %.3f per free step)",
                          c_spin, self.p.loss)
        self.world = World(obj, q_start(self.dep), c_of, dt=1.0 / self.p.rate_hz,
                           c_spin=c_spin, t0=time.monotonic(),
                           fall_nutation=math.radians(self.p.fall_nutation_deg),
                           cable_stretch=stretch_of if tm.cable else None)
        self._resume()
        self._start_px4(tm)
        self._start_sensors(obj)
        for rid in self.robot_ids:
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
            self.world.reset_state(y)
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
        self._robots_new = True  # the world takes them at its next tick (once per tick)

    def _drive_world(self) -> None:
        """C from every robot's latest attachment point, brought to a common time."""
        if all(r in self.robot_pos for r in self.robot_ids):
            t, pos, vel, acc = common_time([self.robot_pos[r] for r in self.robot_ids],
                                           self.world.max_extrapolation)
            try:
                self.world.set_robots(t, pos, vel, acc)
            except CableError as e:  # no C for where the robots are: the reference as it was
                self.count("infeasible_robots")
                n = self.extra_counters["infeasible_robots"]
                if n <= 5 or n % 100 == 0:
                    self.log.warning("the robots hold no C (%d so far): %s", n, e)

    def tick(self, now: float) -> None:
        w = self.world
        # starved of CPU, the world falls behind and catches up along the robots' recorded
        # motion (World.history); beyond max_lag_s it pauses instead (its data stays usable)
        if now - w.t > self.p.max_lag_s:
            self.deadline_misses += 1
            skipped = now - w.t - self.p.max_lag_s
            self.count("paused_ms", int(skipped * 1e3))
            if skipped > 0.1:  # a stall the robots' loops and the emulators will have seen
                self.log.warning("world starved of CPU: %.0f ms of its motion skipped",
                                 skipped * 1e3)
            w.t = now - self.p.max_lag_s
        if now - w.t > 2.0 / self.tick_hz:
            self.count("behind_ticks")
        self._step_px4(now)
        if self._robots_new:
            self._robots_new = False
            self._drive_world()
        w.advance(now, max_steps=int(0.05 * self.p.rate_hz) + 2, exact=True)
        t = w.t
        self._push_wrench(t)
        self._poll_ur_events(t)
        self._sense(t)
        if t >= self.t_next["truth"]:
            self.t_next["truth"] = t + 1.0 / self.p.truth_hz
            tr = w.truth()
            self.bus.put(Keys.SIM_TRUTH, SimTruthMsg(
                t_meas=t, q=_l(tr["q"]), qd=_l(tr["qd"]), G=_l(tr["G"]), D=_l(tr["D"]),
                C=_l(tr["C"]), energy=tr["energy"], energy_osc=tr["energy_osc"], valid=True,
                source="sim", lam=_l(tr["lam"]), fell=tr["fell"], c_robots=_l(tr["c_robots"]),
                t_pub=time.monotonic(), contact_path_m=tr["contact_path_m"],
                rim_arc_m=tr["rim_arc_m"], constraint_residual_max=tr["constraint_residual_max"],
                velocity_residual_max=tr["velocity_residual_max"], slide_m=tr["slide_m"],
                cable_stretch_max_m=tr["cable_stretch_max_m"]))
        if t >= self.t_next["persist"]:
            self.t_next["persist"] = t + 0.05
            self._persist()
