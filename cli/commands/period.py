"""`rockwalk period`: the period of free rocking with C held fixed."""

from __future__ import annotations

from cli.commands._foundation import add_object_args, object_and_pose, physics_errors
from cli.common import emit

KEYS = ("period_s", "method", "linearized_period_s", "object", "nutation_deg",
        "amplitude_deg")


def register(sub) -> None:
    p = sub.add_parser("period", help="period of free rocking with C fixed (Sec. IV-A)")
    add_object_args(p, json_keys=KEYS)
    p.add_argument("--method", choices=("sim", "quadrature"), default="sim",
                   help="sim: the DAE simulated to its event times; quadrature: the energy "
                        "integral")
    p.set_defaults(func=run)


def run(args) -> int:
    from dynamics import period

    obj, nut, amp = object_and_pose(args)
    with physics_errors():
        T = period.period(obj, nut, amp, args.method)
        T_lin = period.linearized_period(obj, nut)
    emit({"period_s": T, "method": args.method, "linearized_period_s": T_lin,
          "object": obj.name, "nutation_deg": args.nutation, "amplitude_deg": args.amplitude},
         args.json, title=f"free rocking of {obj.name}")
    return 0
