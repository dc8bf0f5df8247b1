"""`rockwalk check`: does the object have the passive oscillation at this nutation?"""

from __future__ import annotations

from cli.commands._foundation import add_object_args, object_and_pose, physics_errors
from cli.common import emit

KEYS = ("oscillates", "reason", "curvature_J_per_rad2", "max_spin_deg", "lowest_spin_deg",
        "object", "nutation_deg")


def register(sub) -> None:
    p = sub.add_parser("check", help="availability of the passive oscillation (Sec. IV-C)")
    add_object_args(p, amplitude=False, json_keys=KEYS)
    p.set_defaults(func=run)


def run(args) -> int:
    from dynamics.availability import check

    obj, nut, _ = object_and_pose(args, amplitude=False)
    with physics_errors():
        a = check(obj, nut)
    emit({**a.to_dict(), "object": obj.name, "nutation_deg": args.nutation}, args.json,
         title=f"passive oscillation of {obj.name}")
    return 0
