"""`rockwalk step`: the path of the contact point G over one step and the annulus of G."""

from __future__ import annotations

import math

from cli.commands._foundation import add_object_args, object_and_pose, physics_errors
from cli.common import emit

KEYS = ("arc_length_m", "chord_m", "heading_change_deg", "annulus_inner_m",
        "annulus_outer_m", "object", "nutation_deg", "amplitude_deg")


def register(sub) -> None:
    p = sub.add_parser("step", help="path of G over one step, annulus of G (Sec. IV-B)")
    add_object_args(p, json_keys=KEYS)
    p.set_defaults(func=run)


def run(args) -> int:
    from dynamics import contact

    obj, nut, amp = object_and_pose(args)
    with physics_errors():
        s = contact.step_path(obj, nut, amp)
    emit({"arc_length_m": s.arc_length, "chord_m": s.chord,
          "heading_change_deg": math.degrees(s.heading_change),
          "annulus_inner_m": s.annulus_inner, "annulus_outer_m": s.annulus_outer,
          "object": obj.name, "nutation_deg": args.nutation, "amplitude_deg": args.amplitude},
         args.json, title=f"one step of {obj.name}")
    return 0
