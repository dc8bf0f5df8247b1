"""The pymunk surrogate of the lateral rocking plane (Sec. V-A1, Fig. 6a).

The plane is y_g z_g at the contact point G: y_g (pymunk x) tangent to the base at G, the tilt
direction; z up (pymunk y). The object is its cross-section there: the base rim seen along x_g
is the half-ellipse y = R sin(phi), z = R sin(theta) (1 - cos(phi)) (bottom curvature radius
R / sin(theta)), closed by the apex C at height L cos(theta); the point mass sits at CM
(height (R - x_CM) sin(theta) + z_CM cos(theta)) with a small radius of gyration (pymunk needs a
moment of inertia; the paper's model has none). The bottom is in frictional contact with a
rigid ground (pymunk's Coulomb contact: the object may roll, slide or lift off at G).

Robots are kinematic bodies. Cables are slack-capable: a one-sided elastic spring (tension
k (d - l) + c d', only while d > l; elasticity makes the tensions of a taut V with the ground
determinate) backed by a pymunk SlideJoint(min 0, max l (1 + max_strain)) as the hard stop.
Caging is a sliding pivot: a GrooveJoint along the object's rod through the robot's ring.

The cable formation is the planner's (planner.allocation): the robots' anchors and tensions for
the object at rest, projected on the lateral plane. A tilt moves every robot by u along y_g with
the minimum-jerk profile; the energy gained is E after minus E before (E = m g z_CM + kinetic),
both with the object held at rest: eq. (7)'s Ẽ per tilt.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np
import pymunk

from dynamics.kinematics import configuration
from dynamics.object import ObjectModel
from planner.allocation import SETTINGS, solve, static_force, team_for_setting
from planner.cables import CableError
from planner.trajectory import MIN_JERK_PEAK_ACC
from planner.wrench import lateral_limits
from planner.wrench_cone import planar_limits

DEFAULT_NUTATION_DEG = {"single-arm-caging": 30.0, "single-quad-caging": 35.0,
                        "dual-arm-cable": 46.4, "dual-quad-cable": 55.0}


@dataclass
class SurrogateConfig:
    """Parameters of the planar surrogate (SI units; angles in degrees where named _deg)."""

    setting: str = "dual-arm-cable"
    nutation_deg: float | None = None     # default per setting (DEFAULT_NUTATION_DEG)
    angle_deg: float | None = None        # angle between the cables (planner default)
    lengths: list[float] | None = None    # cable lengths (planner default 1 m)
    mu: float = 0.6                       # friction coefficient at G
    dt: float = 1.0 / 2000.0
    iterations: int = 30
    cable_stiffness: float | None = None  # N/m; default 5556 N/m per kg of object
    cable_damping: float | None = None    # N s/m, only while taut; default 16.7 per kg
    max_strain: float = 0.05              # hard stop of the SlideJoint
    gyration: float | None = None         # radius of gyration about CM (m); default L / 10
    bottom_vertices: int = 181
    pre_tilt: float = 0.10                # lateral offset of C at the end of the step (m)
    pre_tilt_time: float = 1.5
    tilt_time: float = 0.6                # the paper's tilts take 0.6 s (Fig. 7)
    settle_time: float = 1.0
    slip_speed: float = 0.01              # m/s of the contact point along the ground
    slack_tolerance: float = 1e-4         # m: a cable shorter than l - tol is slack
    lift_height: float = 1e-3             # m: lift-off when the lowest point is above this
    min_tension: float = 0.3              # N: least holding tension per cable (>= team t_min)

    def resolve(self, obj: ObjectModel) -> None:
        """Fill the defaults that scale with the object (same cable and rocking frequencies
        for every object: large-steel gets 10 kN/m, 30 N s/m and 0.15 m)."""
        if self.cable_stiffness is None:
            self.cable_stiffness = 10000.0 / 1.8 * obj.mass
        if self.cable_damping is None:
            self.cable_damping = 30.0 / 1.8 * obj.mass
        if self.gyration is None:
            self.gyration = 0.1 * obj.apex_height

    def validate(self) -> None:
        if self.setting not in SETTINGS:
            raise CableError(f"unknown setting '{self.setting}'; choose one of "
                             f"{', '.join(SETTINGS)}")
        for name in ("mu", "dt", "cable_stiffness", "gyration", "tilt_time", "settle_time",
                     "pre_tilt_time"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise CableError(f"surrogate: {name} must be > 0, got {v}")
        if self.pre_tilt < 0 or not math.isfinite(self.pre_tilt):
            raise CableError(f"surrogate: pre_tilt must be >= 0 m, got {self.pre_tilt}")


class _Cable:
    """One slack-capable cable from a kinematic robot body to C on the object."""

    def __init__(self, space: pymunk.Space, robot: pymunk.Body, obj: pymunk.Body,
                 c_local: tuple[float, float], length: float, cfg: SurrogateConfig) -> None:
        self.robot, self.obj, self.c_local, self.length = robot, obj, c_local, length
        self.k, self.c = cfg.cable_stiffness, cfg.cable_damping
        self.stop = pymunk.SlideJoint(robot, obj, (0, 0), c_local, 0.0,
                                      length * (1.0 + cfg.max_strain))
        self.stop.collide_bodies = False
        space.add(self.stop)
        self.tension = 0.0
        self.spring = 0.0

    def distance(self) -> tuple[float, float, float, float]:
        """(|robot - C|, unit vector from C to the robot (x, y), rate of lengthening)."""
        pc = self.obj.local_to_world(self.c_local)
        pr = self.robot.position
        dx, dy = pr.x - pc.x, pr.y - pc.y
        nd = math.hypot(dx, dy)
        ux, uy = (dx / nd, dy / nd) if nd > 1e-12 else (0.0, 1.0)
        vr = self.robot.velocity
        vc = self.obj.velocity_at_world_point(pc)
        return nd, ux, uy, (vr.x - vc.x) * ux + (vr.y - vc.y) * uy

    def apply(self) -> None:
        nd, ux, uy, rate = self.distance()
        s = nd - self.length
        t = self.k * s + self.c * rate if s > 0 else 0.0
        self.spring = max(t, 0.0)
        if self.spring > 0.0:
            pc = self.obj.local_to_world(self.c_local)
            self.obj.apply_force_at_world_point((self.spring * ux, self.spring * uy), pc)

    def measure(self, dt: float) -> None:
        self.tension = self.spring + abs(self.stop.impulse) / dt


@dataclass
class TiltResult:
    """One tilt of the surrogate: energy before/after, cable and contact events."""

    tilt_m: float
    duration_s: float
    peak_accel: float
    energy_before_j: float
    energy_after_j: float
    min_tension_n: float
    max_tension_n: float
    slack_events: int
    slip_events: int
    liftoff_events: int
    max_slip_speed: float
    a_max_left: float
    a_max_right: float
    tensions: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def energy_gain_j(self) -> float:
        return self.energy_after_j - self.energy_before_j


class PlanarSurrogate:
    """The lateral-plane world: object, ground, robots, cables or caging (module docstring)."""

    def __init__(self, obj: ObjectModel, cfg: SurrogateConfig | None = None) -> None:
        self.obj = obj
        self.cfg = cfg = copy.copy(cfg or SurrogateConfig())
        cfg.resolve(obj)
        cfg.validate()
        nut_deg = cfg.nutation_deg if cfg.nutation_deg is not None else \
            DEFAULT_NUTATION_DEG[cfg.setting]
        if not 0.0 < nut_deg < 90.0:
            raise CableError(f"nutation must be in (0, 90) deg, got {nut_deg}")
        th = math.radians(nut_deg)
        self.nutation = th
        R, L = obj.radius, obj.apex_height
        self.h_c = L * math.cos(th)
        self.h_cm = (R - obj.x_cm) * math.sin(th) + obj.z_cm * math.cos(th)
        self.space = space = pymunk.Space()
        space.gravity = (0.0, -obj.g)
        space.iterations = cfg.iterations
        ground = pymunk.Segment(space.static_body, (-100.0, 0.0), (100.0, 0.0), 0.0)
        ground.friction = cfg.mu
        space.add(ground)
        self.ground = ground
        # the cross-section, in body coordinates about CM
        phis = np.linspace(-math.pi / 2, math.pi / 2, cfg.bottom_vertices)
        verts = [(R * math.sin(p), R * math.sin(th) * (1 - math.cos(p)) - self.h_cm)
                 for p in phis]
        self.c_local = (0.0, self.h_c - self.h_cm)
        verts.append(self.c_local)
        self.body = body = pymunk.Body(obj.mass, obj.mass * cfg.gyration ** 2)
        body.position = (0.0, self.h_cm)
        shape = pymunk.Poly(body, verts)
        shape.friction = 1.0
        space.add(body, shape)
        self.shape = shape
        # the planner's formation at rest, on the lateral plane (heading pi/2: y_g = -x world)
        opts = {}
        if cfg.angle_deg is not None:
            opts["angle_deg"] = cfg.angle_deg
        if cfg.lengths is not None:
            opts["lengths"] = cfg.lengths
        self.team = team_for_setting(cfg.setting, obj, th, **opts)
        F, C, G = static_force(obj, th)
        self.force_at_c = F
        yg = np.array([-1.0, 0.0, 0.0])
        ez = np.array([0.0, 0.0, 1.0])
        self.robots: list[pymunk.Body] = []
        self.cables: list[_Cable] = []
        self.groove: pymunk.GrooveJoint | None = None
        c_world = np.array(body.local_to_world(self.c_local))
        if self.team.cable:
            anchors, sol = solve(self.team, C, F, math.pi / 2, G)
            if not sol.feasible:
                raise CableError(f"the planner's formation cannot hold the object: {sol.reason}")
            self.planned_tensions = sol.tensions
            self.lines: list[np.ndarray] = []
            for k, p in enumerate(anchors):
                d3 = p - C
                w = np.array([d3 @ yg, d3 @ ez])
                lam = float(np.linalg.norm(w))
                if lam < 1e-6:
                    raise CableError(f"cable {k} is normal to the lateral plane; no planar model")
                w /= lam
                self.lines.append(w)
                rb = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                rb.position = tuple(c_world + lam * w)
                space.add(rb)
                self.robots.append(rb)
                self.cables.append(_Cable(space, rb, body, self.c_local, lam, cfg))
            self.t_min = max(cfg.min_tension, max(r.t_min for r in self.team.robots))
            self.t_max = min(r.t_max for r in self.team.robots)
        else:
            self.planned_tensions = np.zeros(0)
            rb = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            rb.position = tuple(c_world)
            space.add(rb)
            self.robots.append(rb)
            half = 0.25 * self.h_c
            self.groove = pymunk.GrooveJoint(body, rb, (0.0, self.c_local[1] - half),
                                             (0.0, self.c_local[1] + half), (0.0, 0.0))
            self.groove.collide_bodies = False
            space.add(self.groove)
        self._geo_cache: tuple | None = None
        self._build_c_path()
        self._cx = 0.0
        for rb, p in zip(self.robots, self.robot_targets(0.0), strict=True):
            rb.position = tuple(p)
        self.t = 0.0
        self.y_cm0 = self.h_cm
        self._contact_prev = True
        self._slip_prev = False
        self._slack_prev = [False] * len(self.cables)
        self._reset_counters()

    def _build_c_path(self) -> None:
        """C's path when the object rolls without slipping on its bottom edge: with the contact
        at rim parameter phi the body is turned by beta = -atan(sin(theta) tan(phi)) and G sits
        at the arc length s(phi) along the ground. The robots follow C along this path (the
        formation translates with C), so a tilt is a move of C along y_g whose height follows
        the rolling, as the nutation does in 3D."""
        R, th = self.obj.radius, self.nutation
        ph = np.linspace(-math.radians(85.0), math.radians(85.0), 4001)
        bx = R * np.sin(ph)
        bz = R * math.sin(th) * (1 - np.cos(ph))
        ds = np.hypot(np.gradient(bx), np.gradient(bz))
        s = np.cumsum(ds)
        s -= np.interp(0.0, ph, s)
        beta = -np.arctan(math.sin(th) * np.tan(ph))
        rx, rz = -bx, self.h_c - bz                      # from the contact point to C, body
        cx = s + np.cos(beta) * rx - np.sin(beta) * rz
        cz = np.sin(beta) * rx + np.cos(beta) * rz
        if np.any(np.diff(cx) <= 0):
            raise CableError("C's rolling path is not monotonic along y_g for this object")
        mx, mz = -bx, self.h_cm - bz                    # from the contact point to CM, body
        cmx = s + np.cos(beta) * mx - np.sin(beta) * mz
        cmz = np.sin(beta) * mx + np.cos(beta) * mz
        self._path = (cx, cz - self.h_c, beta)
        self._path_g = s
        self._path_cm = (cmx, cmz)
        self._cz = cz

    def geometry(self, x: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(G, C, CM) in the plane when C has moved x along y_g by rolling."""
        if self._geo_cache is not None and self._geo_cache[0] == x:
            return self._geo_cache[1]
        out = self._geometry(x)
        self._geo_cache = (x, out)
        return out

    def _geometry(self, x: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cx = self._path[0]
        g = np.array([float(np.interp(x, cx, self._path_g)), 0.0])
        c = np.array([x, float(np.interp(x, cx, self._cz))])
        cm = np.array([float(np.interp(x, cx, self._path_cm[0])),
                       float(np.interp(x, cx, self._path_cm[1]))])
        return g, c, cm

    def force_needed(self, x: float, a_c: float) -> np.ndarray:
        """Horizontal force at C (in the plane) that holds the object rolled to x and gives C
        the lateral acceleration a_c by turning it about G: moments about G of gravity and of
        the inertia I_G = I + m |CM - G|^2 (the planner's force at C, in the plane)."""
        G, C, CM = self.geometry(x)
        m, g = self.obj.mass, self.obj.g
        h = C[1] - G[1]
        i_g = self.body.moment + m * float((CM - G) @ (CM - G))
        return np.array([(-(CM[0] - G[0]) * m * g + i_g * a_c / h) / h, 0.0])

    def tensions_for(self, x: float, force: np.ndarray) -> np.ndarray:
        """In-plane cable tensions delivering `force` at C up to the ground share along GC:
        the least total tension with every cable in [t_min, t_max] (the planner's rule,
        planner.cables). The 2D LP has one tension at its bound at the optimum, so for the V
        the vertices are enumerated in closed form; otherwise planner.cables solves it."""
        G, C, _ = self.geometry(x)
        gh = (C - G) / np.linalg.norm(C - G)
        W = self.lines
        n = len(W)
        best = None
        if n == 2:
            for k in range(2):
                j = 1 - k
                # [W_j, -gh] (t_j, s) = force - t_min W_k, by Cramer's rule
                a, b, c, d = W[j][0], -gh[0], W[j][1], -gh[1]
                det = a * d - b * c
                if abs(det) < 1e-12:
                    continue
                r0 = force[0] - self.t_min * W[k][0]
                r1 = force[1] - self.t_min * W[k][1]
                tj = (r0 * d - b * r1) / det
                t = np.empty(2)
                t[k], t[j] = self.t_min, tj
                if self.t_min - 1e-12 <= tj <= self.t_max and (best is None
                                                               or t.sum() < best.sum()):
                    best = t
        if best is None:
            from planner.cables import solve_tensions

            U = np.array([[w[0], 0.0, w[1]] for w in W])
            sol = solve_tensions(U, np.array([force[0], 0.0, force[1]]),
                                 np.array([gh[0], 0.0, gh[1]]), self.t_min, self.t_max)
            best = np.clip(sol.tensions, self.t_min, self.t_max)
        return best

    def robot_targets(self, x: float, a_c: float = 0.0) -> list[np.ndarray]:
        """Robot positions for C moved x along y_g with lateral acceleration a_c: the formation
        translated with C along its rolling path, each cable stretched to the tension the
        object needs there (T / stiffness) -- the planner's allocation in the plane."""
        c0 = np.array([0.0, self.h_c]) + self.c_offset(x)
        if not self.cables:
            return [c0]
        t = self.tensions_for(x, self.force_needed(x, a_c))
        self.planned_plane_tensions = t
        return [c0 + (cb.length + t[k] / self.cfg.cable_stiffness) * self.lines[k]
                for k, cb in enumerate(self.cables)]

    def c_offset(self, x: float) -> np.ndarray:
        """(dy_g, dz) of C from its equilibrium position when C has moved x along y_g."""
        cx, dz, _ = self._path
        if not cx[0] <= x <= cx[-1]:
            raise CableError(f"C offset {x:.3f} m along y_g leaves the rolling range "
                             f"[{cx[0]:.3f}, {cx[-1]:.3f}] m")
        return np.array([x, float(np.interp(x, cx, dz))])

    # -- stepping -------------------------------------------------------------------------

    def _reset_counters(self) -> None:
        self.slip_events = 0
        self.liftoff_events = 0
        self.slack_events = 0
        self.max_slip_speed = 0.0
        self.tension_log: list[list[float]] = []

    def energy(self) -> float:
        """E = m g (z_CM - z_CM at rest upright in the plane) + kinetic energy (J)."""
        b = self.body
        v = b.velocity
        ke = 0.5 * b.mass * (v.x * v.x + v.y * v.y) + 0.5 * b.moment * b.angular_velocity ** 2
        return self.obj.mass * self.obj.g * (b.position.y - self.y_cm0) + ke

    def contact(self) -> tuple[bool, float]:
        """(in contact with the ground, speed of the object's contact point along it)."""
        found: list[tuple[float, float]] = []

        def visit(arb: pymunk.Arbiter) -> None:
            if self.ground in arb.shapes:
                for pt in arb.contact_point_set.points:
                    v = self.body.velocity_at_world_point(pt.point_a)
                    found.append((abs(v.x), float(arb.total_impulse.length)))

        self.body.each_arbiter(visit)
        if not found:
            return False, 0.0
        return True, max(s for s, _ in found)

    def step(self, robot_targets: list[np.ndarray] | None = None) -> None:
        """Advance dt, the robots moving (kinematically) to robot_targets by the step's end."""
        dt = self.cfg.dt
        if robot_targets is not None:
            for rb, p in zip(self.robots, robot_targets, strict=True):
                rb.velocity = tuple((np.asarray(p) - np.array(rb.position)) / dt)
        for cb in self.cables:
            cb.apply()
        self.space.step(dt)
        self.t += dt
        for rb in self.robots:
            rb.velocity = (0.0, 0.0) if robot_targets is None else rb.velocity
        tens = []
        for k, cb in enumerate(self.cables):
            cb.measure(dt)
            d = cb.distance()[0]
            slack = d < cb.length - self.cfg.slack_tolerance
            if slack and not self._slack_prev[k]:
                self.slack_events += 1
            self._slack_prev[k] = slack
            tens.append(cb.tension)
        if self.groove is not None:
            tens.append(abs(self.groove.impulse) / dt)
        self.tension_log.append(tens)
        touching, vslip = self.contact()
        lifted = self.shape.bb.bottom > self.cfg.lift_height
        if lifted and self._contact_prev:
            self.liftoff_events += 1
        touching = touching and not lifted
        slipping = touching and vslip > self.cfg.slip_speed
        if slipping and not self._slip_prev:
            self.slip_events += 1
        self._slip_prev = slipping
        self._contact_prev = not lifted
        if touching:
            self.max_slip_speed = max(self.max_slip_speed, vslip)

    def move_robots(self, offset: float, duration: float) -> None:
        """Move C (the formation with it) by `offset` along y_g (pymunk x) with the
        minimum-jerk profile, its height following the rolling path (c_offset)."""
        x0 = self._cx
        n = max(1, int(round(duration / self.cfg.dt)))
        for i in range(1, n + 1):
            tau = i / n
            s = tau ** 3 * (10 - 15 * tau + 6 * tau * tau)
            acc = offset * (60 * tau - 180 * tau ** 2 + 120 * tau ** 3) / duration ** 2
            self._cx = x0 + offset * s
            self.step(self.robot_targets(self._cx, acc))
        self._cx = x0 + offset

    def hold(self, duration: float) -> None:
        """Keep C where it is (robots at the holding formation) for `duration`."""
        targets = self.robot_targets(self._cx)
        for _ in range(max(1, int(round(duration / self.cfg.dt)))):
            self.step(targets)

    # -- the experiments ------------------------------------------------------------------

    def wrench_limits(self) -> tuple[float, float]:
        """a_max^left, a_max^right of C (Fig. 6a) for the object where it is now, from the
        planner's cone geometry (planner.wrench_cone.planar_limits) with the lines of force of
        this setting: the cables (pull only) or the caging ring (normal to the rod, both
        ways). +y_g = pymunk +x is 'right'."""
        b = self.body
        cm = np.array(b.position)
        c = np.array(b.local_to_world(self.c_local))
        g = np.array([float(np.interp(self._cx, self._path[0], self._path_g)), 0.0])
        if self.cables:
            lines = [np.array(r.position) - c for r in self.robots]
            two = [False] * len(lines)
        else:
            lines = [np.array([math.cos(b.angle), math.sin(b.angle)])]
            two = [True]
        return planar_limits(g, cm, c, self.obj.mass, self.obj.g, self.cfg.mu, lines, two,
                             inertia=b.moment)

    def gait_limits(self) -> tuple[float, float]:
        """The gait's a_max (planner.wrench.lateral_limits: force at C horizontal) for the 3D
        object at the spin whose contact offset matches the surrogate's."""
        rho = self.obj.radius / math.sin(self.nutation)
        phi = math.asin(max(-1.0, min(1.0, rho * self.body.angle / self.obj.radius)))
        q = configuration(self.obj, np.zeros(3), self.nutation, phi=phi)
        lim = lateral_limits(self.obj, q, self.cfg.mu, floor=0.0)
        return lim.left, lim.right

    def settle_at_extreme(self) -> None:
        """The end of a step: the object held at rest with C offset by pre_tilt along +y_g."""
        if self.cfg.pre_tilt > 0:
            self.move_robots(self.cfg.pre_tilt, self.cfg.pre_tilt_time)
        self.hold(self.cfg.settle_time)

    def tilt(self, u: float, duration: float | None = None) -> TiltResult:
        """One tilt of size u (m, away from the equilibrium) from the held extreme."""
        if not (math.isfinite(u) and u >= 0):
            raise CableError(f"tilt must be a finite distance >= 0 m, got {u}")
        T = self.cfg.tilt_time if duration is None else duration
        if not (math.isfinite(T) and T > 0):
            raise CableError(f"tilt duration must be > 0 s, got {T}")
        left, right = self.wrench_limits()
        e0 = self.energy()
        self._reset_counters()
        self._slack_prev = [False] * len(self.cables)
        self.move_robots(u, T)
        self.hold(self.cfg.settle_time)
        e1 = self.energy()
        tl = np.array(self.tension_log) if self.tension_log else np.zeros((0, 0))
        return TiltResult(
            tilt_m=u, duration_s=T, peak_accel=MIN_JERK_PEAK_ACC * u / T ** 2,
            energy_before_j=e0, energy_after_j=e1,
            min_tension_n=float(tl.min()) if tl.size else 0.0,
            max_tension_n=float(tl.max()) if tl.size else 0.0,
            slack_events=self.slack_events, slip_events=self.slip_events,
            liftoff_events=self.liftoff_events, max_slip_speed=self.max_slip_speed,
            a_max_left=left, a_max_right=right, tensions=tl)


def fit_affine(x: np.ndarray, y: np.ndarray) -> dict[str, float]:
    """Least-squares y = slope x + intercept and its R^2."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    slope, intercept = np.polyfit(x, y, 1)
    res = y - (slope * x + intercept)
    ss = float(((y - y.mean()) ** 2).sum())
    r2 = 1.0 - float((res ** 2).sum()) / ss if ss > 0 else 1.0
    return {"slope": float(slope), "intercept": float(intercept), "r2": r2}


def tilt_sweep(obj: ObjectModel, cfg: SurrogateConfig, tilts: list[float],
               duration: float | None = None, progress=None) -> dict:
    """Energy pumped per tilt against the tilt (eq. 7), each tilt from the same held extreme."""
    results = []
    for u in tilts:
        sim = PlanarSurrogate(obj, cfg)
        sim.settle_at_extreme()
        results.append(sim.tilt(float(u), duration))
        if progress is not None:
            progress()
    gains = np.array([r.energy_gain_j for r in results])
    fit = fit_affine(np.array(tilts), gains) if len(tilts) >= 2 else {
        "slope": math.nan, "intercept": math.nan, "r2": math.nan}
    return {
        "tilts_m": [float(u) for u in tilts],
        "energy_gain_j": gains.tolist(),
        "fit": fit,
        "min_tension_n": min(r.min_tension_n for r in results),
        "max_tension_n": max(r.max_tension_n for r in results),
        "slack_events": int(sum(r.slack_events for r in results)),
        "slip_events": int(sum(r.slip_events for r in results)),
        "liftoff_events": int(sum(r.liftoff_events for r in results)),
        "peak_accel": [r.peak_accel for r in results],
        "a_max_left": results[0].a_max_left,
        "a_max_right": results[0].a_max_right,
    }
