"""Arguments shared by the foundation subcommands (period, step, passive, check, predict)."""

from __future__ import annotations

import math
from contextlib import contextmanager
from typing import Any

from cli.common import CliError, add_json_flag, load_object_arg


def add_object_args(p: Any, amplitude: bool = True) -> None:
    p.add_argument("--object", required=True,
                   help="a preset name (see `rockwalk objects`) or a TOML file")
    p.add_argument("--nutation", required=True, type=float, metavar="DEG",
                   help="nutation at the equilibrium phi = 0 for the height of C (deg)")
    if amplitude:
        p.add_argument("--amplitude", required=True, type=float, metavar="DEG",
                       help="spin amplitude: released at rest at this spin (deg)")
    add_json_flag(p)


def angle(value: float, name: str, lo: float, hi: float) -> float:
    """deg -> rad, with a one-line error naming the limit."""
    if not math.isfinite(value) or not lo < value < hi:
        raise CliError(f"--{name} {value} deg is outside ({lo:g}, {hi:g}) deg")
    return math.radians(value)


def object_and_pose(args: Any, amplitude: bool = True):
    """(object, nutation rad, amplitude rad | None) from the parsed arguments."""
    obj = load_object_arg(args.object)
    nut = angle(args.nutation, "nutation", 0.0, 90.0)
    amp = angle(args.amplitude, "amplitude", 0.0, 180.0) if amplitude else None
    return obj, nut, amp


@contextmanager
def physics_errors():
    """Turn the dynamics' ObjectError/ValueError into a one-line CliError."""
    from dynamics.object import ObjectError

    try:
        yield
    except (ObjectError, ValueError) as e:
        raise CliError(str(e)) from None
