"""`rockwalk cables`: where the robots go and what the cables carry to hold C (Sec. VII-D/E)."""

from __future__ import annotations

import math

from cli.common import CliError, add_json_flag, emit, load_object_arg, parse_xy


def register(sub) -> None:
    p = sub.add_parser(
        "cables",
        help="solve the cable formation holding C: robot positions, tensions, internal force",
    )
    p.add_argument("--setting", default="dual-quad-cable",
                   help="single-arm-caging | single-quad-caging | dual-arm-cable | "
                        "dual-quad-cable (default dual-quad-cable)")
    p.add_argument("--object", default="large-steel", help="preset name or .toml file")
    p.add_argument("--nutation", type=float, default=55.0, help="nutation (deg), default 55")
    p.add_argument("--spin", type=float, default=0.0,
                   help="spin phi (deg) of the object, momentarily at rest (default 0)")
    p.add_argument("--angle", type=float, default=None,
                   help="angle between the two cables of the V (deg); for 3+ robots the "
                        "aperture of the cone of cables")
    p.add_argument("--lengths", default=None, help="cable lengths (m), comma separated: "
                   "one value or one per robot (default 1.0)")
    p.add_argument("--robots", type=int, default=None, help="number of cable robots "
                   "(3 = tetrahedron); default 2 for the cable settings")
    p.add_argument("--kinds", default=None, help="robot kinds for a mixed team, e.g. arm,quad")
    p.add_argument("--tilt", type=float, default=None,
                   help="tilt of the formation axis from vertical toward the lean (deg); "
                        "default: least total tension")
    p.add_argument("--c", default="0,0", help="horizontal position X,Y of C (m)")
    p.add_argument("--heading", type=float, default=90.0,
                   help="heading of the lean direction (deg from world x), default 90")
    p.add_argument("--t-min", type=float, default=None, help="least cable tension (N)")
    p.add_argument("--t-max", type=float, default=None, help="largest cable tension (N)")
    add_json_flag(p)
    p.set_defaults(func=run)


def _floats(s: str | None, what: str) -> list[float] | None:
    if s is None:
        return None
    try:
        v = [float(x) for x in s.split(",") if x.strip()]
    except ValueError:
        raise CliError(f"{what}: expected comma-separated numbers, got '{s}'") from None
    if not v or not all(math.isfinite(x) for x in v):
        raise CliError(f"{what}: expected finite numbers, got '{s}'")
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
    if args.robots is not None and args.robots < 1:
        raise CliError(f"--robots must be >= 1, got {args.robots} (N = 0 robots cannot hold C)")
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
