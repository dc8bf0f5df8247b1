"""`rockwalk predict`: predicted rock-and-walk performance (Sec. VII-F1)."""

from __future__ import annotations

import math

from cli.commands._foundation import add_object_args, object_and_pose, physics_errors
from cli.common import Range, emit, number

KEYS = ("forward_per_step_m", "speed_m_s", "period_s", "tilt_m", "precession_deg",
        "amplitude_end_deg", "chord_m", "forward_compass_m", "object", "nutation_deg",
        "amplitude_deg", "loss")
LOSS = Range(0.0, 1.0)


def register(sub) -> None:
    p = sub.add_parser("predict", help="tilt, precession, forward distance per step, speed "
                       "(Sec. VII-F1)")
    add_object_args(p, json_keys=KEYS)
    number(p, "--loss", LOSS, "fraction of the oscillation energy lost per step, e.g. 0.04",
           metavar="FRACTION", required=True)
    p.set_defaults(func=run)


def run(args) -> int:
    from dynamics.predict import predict

    obj, nut, amp = object_and_pose(args)
    with physics_errors():
        p = predict(obj, nut, amp, args.loss)
    emit({"forward_per_step_m": p.forward_per_step, "speed_m_s": p.speed,
          "period_s": p.period, "tilt_m": p.tilt,
          "precession_deg": math.degrees(p.precession),
          "amplitude_end_deg": math.degrees(p.amplitude_end),
          "chord_m": p.chord, "forward_compass_m": p.forward_compass,
          "object": obj.name, "nutation_deg": args.nutation, "amplitude_deg": args.amplitude,
          "loss": args.loss}, args.json, title=f"rock-and-walk prediction for {obj.name}")
    return 0
