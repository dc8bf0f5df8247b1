"""`rockwalk predict`: predicted rock-and-walk performance (Sec. VII-F1)."""

from __future__ import annotations

import math

from cli.commands._foundation import add_object_args, object_and_pose, physics_errors
from cli.common import CliError, emit


def register(sub) -> None:
    p = sub.add_parser("predict", help="tilt, precession, forward distance per step, speed "
                       "(Sec. VII-F1)")
    add_object_args(p)
    p.add_argument("--loss", required=True, type=float, metavar="FRACTION",
                   help="fraction of the oscillation energy lost per step, e.g. 0.04")
    p.set_defaults(func=run)


def run(args) -> int:
    from dynamics.predict import predict

    obj, nut, amp = object_and_pose(args)
    if not math.isfinite(args.loss) or not 0.0 < args.loss < 1.0:
        raise CliError(f"--loss {args.loss} is outside (0, 1): give a fraction such as 0.04")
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
