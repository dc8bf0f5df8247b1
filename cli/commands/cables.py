"""`rockwalk cables`: where the robots go and what the cables carry to hold C (Sec. VII-D/E)."""

from __future__ import annotations

import math

from cli.common import (
    CliError,
    Range,
    add_json_flag,
    add_object_arg,
    add_setting_arg,
    emit,
    load_object_arg,
    number,
    parse_xy,
)
from planner.settings import MAX_CABLE_ROBOTS

KEYS = ("setting", "object", "c", "force_at_c_n", "robots", "min_tension_n",
        "internal_force_n", "residual_n")
NUTATION = Range(0.0, 90.0, "deg")
SPIN = Range(-90.0, 90.0, "deg")
ANGLE = Range(0.0, 180.0, "deg")
TILT = Range(-90.0, 90.0, "deg")
ANY_DEG = Range(unit="deg")
T_MIN = Range(0.0, None, "N", lo_in=True)
T_MAX = Range(0.0, None, "N")


ROBOTS = Range(1, MAX_CABLE_ROBOTS, lo_in=True, hi_in=True, integer=True)


def register(sub) -> None:
    p = sub.add_parser(
        "cables",
        help="solve the cable formation holding C: robot positions, tensions, internal force",
    )
    add_setting_arg(p, default="dual-quad-cable")
    add_object_arg(p)
    number(p, "--nutation", NUTATION, "nutation theta of the object", default=55.0)
    number(p, "--spin", SPIN, "spin phi of the object, momentarily at rest", default=0.0)
    number(p, "--angle", ANGLE, "angle between the two cables of the V; for 3 or more robots "
           "the aperture of the cone of cables",
           default_text="the setting's: 76.8 dual-arm-cable, 120 dual-quad-cable")
    p.add_argument("--lengths", metavar="M[,M...]", help="cable lengths, > 0 m, comma "
                   "separated: one for every robot or one per robot (default: 1 m each)")
    number(p, "--robots", ROBOTS, "number of robots (3 on cables: a tetrahedron)",
           default_text="2 for the cable settings, 1 for caging")
    p.add_argument("--kinds", metavar="KIND[,KIND...]", help="robot kinds for a mixed team, "
                   "one per robot, each arm, quad or sim, e.g. arm,quad (default: the "
                   "setting's)")
    number(p, "--tilt", TILT, "tilt of the formation axis from vertical toward the lean",
           default_text="the tilt of least total tension")
    p.add_argument("--c", default="0,0", metavar="X,Y", help="horizontal position of C (m)")
    number(p, "--heading", ANY_DEG, "heading of the lean direction, from world x", default=90.0)
    number(p, "--t-min", T_MIN, "least cable tension", default_text="0.1 N")
    number(p, "--t-max", T_MAX, "largest cable tension",
           default_text="per robot kind: arm 98 N, quad 9 N")
    add_json_flag(p, KEYS)
    p.set_defaults(func=run)


def _floats(s: str | None, what: str) -> list[float] | None:
    if s is None:
        return None
    try:
        v = [float(x) for x in s.split(",") if x.strip()]
    except ValueError:
        raise CliError(f"{what}: expected comma-separated numbers, got '{s}'") from None
    if not v or not all(math.isfinite(x) and x > 0 for x in v):
        raise CliError(f"{what}: expected numbers > 0, got '{s}'")
    return v


def run(args) -> int:
    import numpy as np

    from dynamics import dae
    from dynamics.kinematics import configuration, points
    from dynamics.object import ObjectError
    from planner.allocation import allocate, force_at_c, solve, team_for_setting
    from planner.cables import CableError

    obj = load_object_arg(args.object)
    x, y = parse_xy(args.c)
    opts = {"angle_deg": args.angle, "lengths": _floats(args.lengths, "--lengths"),
            "n_robots": args.robots, "t_min": args.t_min, "t_max": args.t_max,
            "tilt_deg": args.tilt}
    if args.kinds:
        opts["kinds"] = [k.strip() for k in args.kinds.split(",")]
    try:
        nut = math.radians(args.nutation)
        psi = math.radians(args.heading) - math.pi / 2
        q = configuration(obj, np.array([x, y, 0.0]), nut, phi=math.radians(args.spin),
                          psi=psi)
        pts = points(obj, q)
        ref = np.array([pts["C"][0], pts["C"][1], 0.0, 0.0, 0.0, 0.0])
        yv = np.concatenate([q, np.zeros(5)])
        _, lam = dae.accelerations(yv, np.array(obj.params), ref, np.zeros(3), 0.0, 0.0)
        F = force_at_c(obj, q, np.zeros(5), lam)
        team = team_for_setting(args.setting, obj, nut, **opts)
        head = math.radians(args.heading)
        from types import SimpleNamespace

        cs = SimpleNamespace(position=pts["C"], velocity=np.zeros(3))
        targets = allocate(team, cs, F, head, g_point=pts["G"], strict=True)
        out = {"setting": args.setting, "object": obj.name, "c": pts["C"],
               "force_at_c_n": F}
        if team.cable:
            anchors, sol = solve(team, pts["C"], F, head, pts["G"])
            U = (anchors - pts["C"]) / team.lengths[:, None]
            ang = [math.degrees(math.acos(max(-1.0, min(1.0, float(U[i] @ U[j])))))
                   for i in range(len(U)) for j in range(i + 1, len(U))]
            out.update({
                "robots": [{"id": t.id, "position": t.position, "tension_n": t.tension_n}
                           for t in targets],
                "min_tension_n": float(sol.tensions.min()),
                "internal_force_n": sol.internal_force,
                "residual_n": sol.residual,
                "ground_share_n": sol.ground_share,
                "tilt_deg": math.degrees(team.tilt),
                "angles_between_cables_deg": ang,
            })
        else:
            out.update({
                "robots": [{"id": t.id, "position": t.position, "tension_n": t.tension_n}
                           for t in targets],
                "min_tension_n": min(t.tension_n for t in targets),
                "internal_force_n": 0.0,
                "residual_n": 0.0,
            })
    except (CableError, ObjectError) as e:
        raise CliError(str(e)) from None
    if args.json:
        emit(out, True)
        return 0
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"{args.setting}: {obj.name} at nutation {args.nutation:g} deg")
    for col in ("robot", "x (m)", "y (m)", "z (m)", "tension (N)"):
        t.add_column(col)
    for r in out["robots"]:
        t.add_row(r["id"], *(f"{v:.4f}" for v in r["position"]), f"{r['tension_n']:.4f}")
    Console().print(t)
    emit({k: v for k, v in out.items() if k != "robots"}, False)
    return 0
