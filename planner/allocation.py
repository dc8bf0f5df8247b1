"""The robot allocation the planner publishes: one target per robot from the C target.

Settings (docs/architecture.md): `single-arm-caging`, `single-quad-caging` (one rigid
attachment: C =
robot position + offset, no cable), `dual-arm-cable`, `dual-quad-cable` (a V of two cables,
Sec. VII-D/E), and N-robot cable teams of mixed robot types (`n_robots`, `kinds`; three cables
form the tetrahedron of Sec. VII-F2b). The cable geometry and statics are in planner/cables.py.

Force at C (`force_at_c`). The DAE constrains C horizontally only, so its multipliers give a
horizontal force (lam[2], lam[3]) at C and put the whole vertical load on G. For a point mass
the forces at C and G are fixed only up to an internal force along the rigid segment GC: any
F = (lam_x, lam_y, 0) + s g_hat (g_hat = (C - G)/|C - G|) moves the object identically, with
the ground taking -s g_hat. We pick the member whose horizontal part has no component along
e = the horizontal direction from G toward C (the lean direction): then F keeps lam's lateral
part (perpendicular to e) and carries a vertical load
    f_z = -(lam . e) |C - G|_z / |C - G|_h,
which is the moment balance about the horizontal axis through G perpendicular to e: the moment
of lam's lean-direction part at the height of C equals that of f_z at C's horizontal distance
from G. At rest at phi = 0 this is m g times (horizontal offset of CM from G) / (that of C): the
share of the weight the robots carry (about 10 % for large-steel at 55 deg). Cable teams solve
for the ground share anyway; caging robots apply the horizontal member (torus and U-shaped
end-effectors slide along the rod, so they push horizontally).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dynamics import dae
from dynamics.kinematics import configuration, points
from dynamics.object import ObjectModel
from planner import cables
from planner.cables import CableError
from planner.settings import MAX_CABLE_ROBOTS, SETTINGS

KINDS = ("arm", "quad", "sim")
# default tension bounds per robot kind (N): quadrotor ~ its spare thrust (100 % thrust lifts a
# 1 kg payload, Sec. VII-E), UR10 arm ~ its 10 kg payload
T_MIN = 0.1
T_MAX = {"arm": 98.0, "quad": 9.0, "sim": 1e4}
# smallest cable elevation above the horizontal per kind: a quadrotor stays above C
MIN_ELEVATION_DEG = {"arm": 0.0, "quad": 10.0, "sim": 0.0}
DEFAULT_ANGLE_DEG = {"dual-arm-cable": 76.8, "dual-quad-cable": 120.0}
DEFAULT_LENGTH = 1.0
# the options of team_for_setting (also the keys of a deployment file's [deployment].team)
TEAM_OPTIONS = ("angle_deg", "lengths", "n_robots", "kinds", "ids", "offset", "tilt_deg",
                "t_min", "t_max")
# single-quad-caging: C sits this far below the vehicle (U-shaped end-effector under the body)
QUAD_CAGING_OFFSET = np.array([0.0, 0.0, -0.25])


@dataclass
class RobotSpec:
    """One robot of a team: `kind` arm|quad|sim, `attachment` caging|cable; caging robots hold
    C at position + offset (world frame), cable robots hold C by a cable of `cable_length`."""

    id: str
    kind: str
    attachment: str
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    cable_length: float = 0.0
    t_min: float = T_MIN
    t_max: float = math.inf

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise CableError(f"robot '{self.id}': kind must be one of {', '.join(KINDS)}, "
                             f"got '{self.kind}'")
        if self.attachment not in ("caging", "cable"):
            raise CableError(f"robot '{self.id}': attachment must be caging or cable, got "
                             f"'{self.attachment}'")
        self.offset = np.asarray(self.offset, float).reshape(3)
        if self.attachment == "cable" and not (math.isfinite(self.cable_length)
                                               and self.cable_length > 0):
            raise CableError(f"robot '{self.id}': cable_length must be > 0 m, got "
                             f"{self.cable_length}")
        if not math.isfinite(self.t_max):
            self.t_max = T_MAX[self.kind]


@dataclass
class Team:
    """The robots holding C and the formation's shape: `angle_deg` between the cables of the V
    (aperture of the cone for N >= 3), `tilt` of the formation axis from the vertical toward
    the lean direction (rad). `heading` is the last heading allocated (used by c_from_robots
    when no hint is given)."""

    setting: str
    robots: list[RobotSpec]
    angle_deg: float | None
    obj: ObjectModel | None = None
    nutation: float = 0.0
    tilt: float = 0.0
    heading: float = math.pi / 2
    last_directions: np.ndarray | None = None
    nominal_tilt: float | None = None

    @property
    def cable(self) -> bool:
        return self.robots[0].attachment == "cable"

    @property
    def lengths(self) -> np.ndarray:
        return np.array([r.cable_length for r in self.robots])

    @property
    def min_elevation(self) -> float:
        return math.radians(max(MIN_ELEVATION_DEG[r.kind] for r in self.robots))

    @property
    def max_lift(self) -> float:
        return self.obj.mass * self.obj.g if self.obj is not None else math.inf

    def directions(self, heading: float) -> np.ndarray:
        """Unit vectors from C toward each robot (cable teams of N >= 2)."""
        return cables.cable_directions(len(self.robots), math.radians(self.angle_deg or 0.0),
                                       self.tilt, heading)


@dataclass
class RobotTarget:
    """Position target (world, m) with velocity feed-forward for one robot, and the expected
    cable tension (caging: the force the end-effector applies). `slack` marks a cable whose
    tension would fall below its t_min (the formation cannot deliver the force)."""

    id: str
    position: np.ndarray
    velocity: np.ndarray
    tension_n: float
    slack: bool = False


def heading_from_psi(psi: float) -> float:
    """Heading angle of the lean (walking) direction x_g for the object's precession psi."""
    return psi + math.pi / 2


class FormationHeading:
    """The heading a cable formation is oriented by: the lean heading (heading_from_psi),
    slowly followed. The precession rocks with every step and is undefined near upright; a
    formation turned with it swings its anchors about C, and when C follows the anchors (the
    robots really hold the cables) that swing twists the object and feeds back into psi
    (the tip-forward from upright diverges in spin). So the heading is held while the
    nutation is below `min_nutation` and otherwise follows at most `max_rate` (rad/s) through
    a first-order lag of `tau` seconds: a walk turns the formation, a step does not.
    `max_rate` = 0 holds the heading fixed (a formation of fixed-base arms: the V translates
    with C, so every anchor's target is C's target shifted, as smooth as C's)."""

    def __init__(self, heading: float, tau: float = 3.0, max_rate: float = math.radians(10.0),
                 min_nutation: float = math.radians(10.0)) -> None:
        self.heading = float(heading)
        self.tau = tau
        self.max_rate = max_rate
        self.min_nutation = min_nutation
        self.t: float | None = None

    def update(self, t: float, psi: float, nutation: float) -> float:
        """The formation heading at time t for the object's precession and nutation."""
        dt = 0.0 if self.t is None else max(t - self.t, 0.0)
        self.t = t
        if not (math.isfinite(psi) and math.isfinite(nutation)) or nutation < self.min_nutation:
            return self.heading
        err = math.remainder(heading_from_psi(psi) - self.heading, math.tau)
        step = err * min(dt / self.tau, 1.0) if self.tau > 0 else err
        step = max(-self.max_rate * dt, min(self.max_rate * dt, step))
        self.heading = math.remainder(self.heading + step, math.tau)
        return self.heading


def heading_from_robots(team: Team, c: np.ndarray, positions: list[np.ndarray]) -> float:
    """The formation heading whose cable directions best match where the robots are relative
    to C (least squares about the vertical). The heading the planner starts from: it holds the
    robots where they are, where a heading from the precession (undefined near upright) would
    swing every anchor about C at the first setpoint."""
    P = np.asarray(positions, float).reshape(-1, 3)
    if not team.cable or P.shape[0] != len(team.robots) or not np.all(np.isfinite(P)):
        raise CableError("heading_from_robots needs a cable team's finite robot positions")
    u = team.directions(0.0)[:, :2]
    w = P[:, :2] - np.asarray(c, float)[:2]
    cross = float(np.sum(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]))
    dot = float(np.sum(u[:, 0] * w[:, 0] + u[:, 1] * w[:, 1]))
    if math.hypot(cross, dot) < 1e-9:
        raise CableError("the robots are straight above C: no formation heading")
    return math.atan2(cross, dot)


def force_at_c(obj: ObjectModel, q: np.ndarray, qd: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """3-vector force the robots apply at C (module docstring): lam[2:4] plus the vertical
    load from the moment balance about G. `qd` is accepted for the interface; the force
    depends on the state only through lam and the geometry."""
    del qd
    P = points(obj, np.asarray(q, float))
    r = P["C"] - P["G"]
    fh = np.array([float(lam[2]), float(lam[3]), 0.0])
    dh = math.hypot(r[0], r[1])
    if dh < 1e-6 * obj.apex_height:
        return fh        # GC vertical: a vertical load is free (the ground takes it)
    e = np.array([r[0] / dh, r[1] / dh, 0.0])
    fe = float(fh @ e)
    return fh - fe * e + np.array([0.0, 0.0, -fe * r[2] / dh])


def static_force(obj: ObjectModel, nutation: float, psi: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(force at C, C, G) holding the object at rest at phi = 0 and the given nutation."""
    q = configuration(obj, np.zeros(3), nutation, psi=psi)
    P = points(obj, q)
    y = np.concatenate([q, np.zeros(5)])
    ref = np.array([P["C"][0], P["C"][1], 0.0, 0.0, 0.0, 0.0])
    _, lam = dae.accelerations(y, np.array(obj.params), ref, np.zeros(3), 0.0, 0.0)
    return force_at_c(obj, q, np.zeros(5), lam), P["C"], P["G"]


def _g_hat(team: Team, c: np.ndarray, heading: float, g_point: np.ndarray | None) -> np.ndarray:
    if g_point is not None:
        r = np.asarray(c, float) - np.asarray(g_point, float)
        return r / np.linalg.norm(r)
    th = team.nutation
    if team.obj is not None and 0.0 < c[2] < team.obj.apex_height:
        th = math.acos(c[2] / team.obj.apex_height)
    f = cables.formation_frame(heading)[:, 0]
    return math.sin(th) * f + math.cos(th) * cables.EZ


def team_for_setting(setting: str, obj: ObjectModel, nutation: float, **opts) -> Team:
    """The team of a setting. opts: angle_deg, lengths (list, m), n_robots (cable settings;
    3 = tetrahedron), kinds (list of arm|quad|sim, for mixed teams), ids, offset (caging),
    tilt_deg (formation tilt; default: the least total tension holding the object at rest),
    t_min, t_max (N, all robots)."""
    if setting not in SETTINGS:
        raise CableError(f"unknown setting '{setting}'; choose one of {', '.join(SETTINGS)}")
    if not 0.0 < nutation < math.pi / 2:
        raise CableError(f"nutation must be in (0, 90) deg, got {math.degrees(nutation):.2f}")
    unknown = set(opts) - set(TEAM_OPTIONS)
    if unknown:
        raise CableError(f"unknown team option(s): {', '.join(sorted(unknown))}")
    base_kind = "arm" if "-arm-" in setting else "quad"
    if setting.endswith("caging"):
        n = 1 if opts.get("n_robots") is None else int(opts["n_robots"])
        if n != 1:
            raise CableError(f"{setting} holds C with one robot, got n_robots = {n}")
        kinds = list(opts.get("kinds") or [base_kind])
        off = opts.get("offset")
        if off is None:
            off = np.zeros(3) if base_kind == "arm" else QUAD_CAGING_OFFSET
        spec = RobotSpec(id=(opts.get("ids") or [f"{kinds[0]}0"])[0], kind=kinds[0],
                         attachment="caging", offset=np.asarray(off, float))
        return Team(setting, [spec], None, obj=obj, nutation=nutation)
    n = opts.get("n_robots")
    n = 2 if n is None else int(n)
    if not 1 <= n <= MAX_CABLE_ROBOTS:
        raise CableError(f"a cable team has 1..{MAX_CABLE_ROBOTS} robots, got n_robots = {n}")
    kinds = list(opts.get("kinds") or [base_kind] * n)
    if len(kinds) != n:
        raise CableError(f"kinds has {len(kinds)} entries for {n} robots")
    lengths = opts.get("lengths")
    lengths = [DEFAULT_LENGTH] * n if lengths is None else [float(v) for v in lengths]
    if len(lengths) == 1 and n > 1:
        lengths = lengths * n
    if len(lengths) != n:
        raise CableError(f"lengths has {len(lengths)} values for {n} robots (give 1 or {n})")
    ids = list(opts.get("ids") or [f"{k}{i}" for i, k in enumerate(kinds)])
    if len(ids) != n or len(set(ids)) != n:
        raise CableError(f"ids must be {n} distinct names, got {ids}")
    angle = opts.get("angle_deg")
    angle = DEFAULT_ANGLE_DEG[setting] if angle is None else float(angle)
    if n >= 2 and not 0.0 < angle < 180.0:
        raise CableError(f"angle between cables must be in (0, 180) deg, got {angle}")
    robots = []
    for i in range(n):
        kw = {}
        if opts.get("t_min") is not None:
            kw["t_min"] = float(opts["t_min"])
        if opts.get("t_max") is not None:
            kw["t_max"] = float(opts["t_max"])
        robots.append(RobotSpec(id=ids[i], kind=kinds[i], attachment="cable",
                                cable_length=lengths[i], **kw))
    team = Team(setting, robots, angle if n >= 2 else None, obj=obj, nutation=nutation)
    if n >= 2:
        if opts.get("tilt_deg") is not None:
            team.tilt = math.radians(float(opts["tilt_deg"]))
        else:
            F, C, G = static_force(obj, nutation)
            gh = (C - G) / np.linalg.norm(C - G)
            team.tilt = cables.best_tilt(n, math.radians(angle), team.heading, F, gh,
                                         [r.t_min for r in robots], [r.t_max for r in robots],
                                         team.max_lift, team.min_elevation)
    return team


def solve(team: Team, c: np.ndarray, force: np.ndarray, heading: float,
          g_point: np.ndarray | None = None) -> tuple[np.ndarray, cables.CableSolution]:
    """Robot anchor positions (n, 3) and the cable statics for C at `c` and the force at C."""
    c = np.asarray(c, float).reshape(3)
    F = np.asarray(force, float).reshape(3)
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(F)) and math.isfinite(heading)):
        raise CableError("C target, force and heading must be finite")
    gh = _g_hat(team, c, heading, g_point)
    n = len(team.robots)
    if n == 1:
        U = cables.single_cable_direction(F, gh, team.min_elevation)[None, :]
    else:
        U = team.directions(heading)
    sol = cables.solve_tensions(U, F, gh, [r.t_min for r in team.robots],
                                [r.t_max for r in team.robots], team.max_lift)
    anchors = c + team.lengths[:, None] * U
    low = int(np.argmin(anchors[:, 2]))
    if anchors[low, 2] < 0.0:
        raise CableError(f"robot {team.robots[low].id} would be below the ground "
                         f"(z = {anchors[low, 2]:.3f} m): tilt the formation up or shorten "
                         "its cable")
    return anchors, sol


def retilt(team: Team, c: np.ndarray, force: np.ndarray, heading: float,
           g_point: np.ndarray | None = None) -> bool:
    """Re-orient the formation when its tilt cannot deliver the force: back to the nominal
    tilt (least internal force at rest) if that works, else the feasible tilt nearest to the
    current one. Needed where the point-mass object would stand up by itself (small nutation,
    CM behind G: a V tilted backward cannot push C forward, one tilted forward pulls it).
    Returns whether the tilt changed."""
    if len(team.robots) < 2:
        return False
    if team.nominal_tilt is None:
        team.nominal_tilt = team.tilt
    c = np.asarray(c, float).reshape(3)
    gh = _g_hat(team, c, heading, g_point)
    lo = [r.t_min for r in team.robots]
    hi = [r.t_max for r in team.robots]
    n, ang = len(team.robots), math.radians(team.angle_deg or 0.0)

    def ok(tl: float) -> bool:
        U = cables.cable_directions(n, ang, tl, heading)
        if np.min(U[:, 2]) < math.sin(team.min_elevation) - 1e-9:
            return False
        return cables.solve_tensions(U, force, gh, lo, hi, team.max_lift).feasible

    if ok(team.tilt):
        if team.tilt != team.nominal_tilt and ok(team.nominal_tilt):
            team.tilt = team.nominal_tilt
            return True
        return False
    if ok(team.nominal_tilt):
        team.tilt = team.nominal_tilt
        return True
    grid = np.linspace(-math.radians(80.0), math.radians(80.0), 161)
    feas = [float(t) for t in grid if ok(float(t))]
    if not feas:
        return False
    team.tilt = min(feas, key=lambda t: abs(t - team.tilt))
    return True


def allocate(team: Team, c, force: np.ndarray, heading: float,
             g_point: np.ndarray | None = None, strict: bool = False,
             adapt_tilt: bool = False) -> list[RobotTarget]:
    """One target per robot for the C sample `c` (planner.gait.CSample: position, velocity)
    and the force the object needs at C (force_at_c). `heading`: angle of the lean direction
    x_g (heading_from_psi). `g_point`: the contact point G if known (exact GC direction;
    otherwise from the height of C). The formation translates with C, so every robot gets C's
    velocity as feed-forward. strict=True raises CableError when the tensions leave
    [t_min, t_max]; otherwise such cables are flagged `slack` (positions stay the formation's).
    adapt_tilt=True re-orients the formation first when it cannot deliver the force (retilt);
    the robots then swing around C, so it suits the tip-forward and raise phases."""
    pos = np.asarray(c.position, float).reshape(3)
    vel = np.asarray(c.velocity, float).reshape(3)
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
        raise CableError("C target position and velocity must be finite")
    F = np.asarray(force, float).reshape(3)
    team.heading = float(heading)
    if not team.cable:
        gh = _g_hat(team, pos, heading, g_point)
        fh = F - (F[2] / gh[2]) * gh if abs(gh[2]) > 1e-9 else F
        return [RobotTarget(r.id, pos - r.offset, vel.copy(), float(np.linalg.norm(fh)))
                for r in team.robots]
    if adapt_tilt:
        retilt(team, pos, F, heading, g_point)
    anchors, sol = solve(team, pos, F, heading, g_point)
    team.last_directions = (anchors - pos) / team.lengths[:, None]
    if strict and not sol.feasible:
        raise CableError(sol.reason)
    out = []
    for k, r in enumerate(team.robots):
        t = float(sol.tensions[k])
        out.append(RobotTarget(r.id, anchors[k], vel.copy(), max(t, 0.0),
                               slack=(not sol.feasible) and t <= r.t_min + 1e-9))
    return out


def c_from_robots(team: Team, positions: list[np.ndarray], c_hint: np.ndarray | None = None,
                  taut: bool = False, contact: np.ndarray | None = None
                  ) -> tuple[np.ndarray, list[bool]]:
    """Where C is, from the robots' measured positions, and which cables are taut.

    Caging: C = position + offset (always engaged). Cables: C is the point within every cable's
    reach nearest to `c_hint` (where the object puts C, e.g. the simulated or estimated C);
    without a hint, the formation's nominal C for the last allocated heading. A cable is slack
    when C is closer to its robot than its length. taut=True: the cables are rigid rods
    (cables.locate_c_taut), the model of the closed-loop simulation; with the object's contact
    point `contact` (G) C is where the rods meet the sphere about G through the hint."""
    P = np.asarray(positions, float).reshape(-1, 3)
    if P.shape[0] != len(team.robots):
        raise CableError(f"{P.shape[0]} robot positions for a team of {len(team.robots)}")
    if not np.all(np.isfinite(P)):
        raise CableError("robot positions must be finite")
    if not team.cable:
        cs = P + np.array([r.offset for r in team.robots])
        return cs.mean(axis=0), [True] * len(team.robots)
    L = team.lengths
    if c_hint is None:
        if team.last_directions is not None:
            U = team.last_directions
        elif len(team.robots) == 1:
            U = cables.EZ[None, :]
        else:
            U = team.directions(team.heading)
        c_hint = (P - L[:, None] * U).mean(axis=0)
    if taut:
        return cables.locate_c_taut(P, L, np.asarray(c_hint, float), contact=contact)
    return cables.locate_c(P, L, np.asarray(c_hint, float))


TAUT_TOL_M = 0.08  # a cable robot within this of its length from C holds a taut cable


def taut_about(team: Team, positions: list[np.ndarray], c: np.ndarray,
               tol: float = TAUT_TOL_M) -> list[bool]:
    """Which of the team's cables hold C at `c`: its robot is within `tol` of the cable's length
    from C. Closer, the cable is slack (the formation before pre-tension flies 0.15 m inside);
    farther, the robot has let go (a cable does not stretch). Through any other than a taut
    cable the robots' positions say nothing of where C is. Caging robots always hold C."""
    P = np.asarray(positions, float).reshape(-1, 3)
    if not team.cable:
        return [True] * len(team.robots)
    d = np.linalg.norm(P - np.asarray(c, float)[None, :], axis=1)
    return [bool(abs(di - li) <= tol) for di, li in zip(d, team.lengths, strict=True)]


@dataclass
class RobotMeasurement:
    """What a robot reports that reveals its cable's tension: a quadrotor its thrust's vertical
    component (N), mass (kg) and vertical acceleration; an arm the force on its tool (N, world
    frame, payload compensated). Fields a robot does not have stay None."""

    thrust_z: float | None = None
    mass: float | None = None
    accel_z: float = 0.0
    tool_force: np.ndarray | None = None


def measured_tensions(team: Team, positions: list[np.ndarray], c: np.ndarray,
                      measurements: list[RobotMeasurement | None]) -> list[float | None]:
    """Per robot, the cable tension estimated from its own measurement (None where it has none:
    caging robots, or no data); the slack test of c_from_robots is the geometric one."""
    if len(measurements) != len(team.robots) or len(positions) != len(team.robots):
        raise CableError(f"need one position and one measurement per robot "
                         f"({len(team.robots)})")
    g = team.obj.g if team.obj is not None else 9.81
    out: list[float | None] = []
    for r, p, m in zip(team.robots, positions, measurements, strict=True):
        if r.attachment != "cable" or m is None:
            out.append(None)
        elif m.tool_force is not None:
            out.append(cables.tension_from_wrench(m.tool_force, p, c))
        elif m.thrust_z is not None and m.mass is not None:
            out.append(cables.tension_from_thrust(m.thrust_z, m.mass, m.accel_z, p, c, g))
        else:
            out.append(None)
    return out
