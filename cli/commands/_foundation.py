"""Arguments shared by the foundation subcommands (period, step, passive, check, predict)."""

from __future__ import annotations

import math
from contextlib import contextmanager
from typing import Any

from cli.common import Range, add_json_flag, add_object_arg, load_object_arg, number

# the physics commands take any pose the model has: the base must only not tip past vertical
# (checked with the object: amplitude and nutation together)
NUTATION = Range(0.0, 90.0, "deg")
AMPLITUDE = Range(0.0, 180.0, "deg")
NUTATION_HELP = "nutation theta at the equilibrium phi = 0 for the height of C (C at L cos theta)"


def add_object_args(p: Any, amplitude: bool = True,
                    json_keys: tuple[str, ...] | None = None) -> None:
    add_object_arg(p, default=None)
    number(p, "--nutation", NUTATION, NUTATION_HELP, required=True)
    if amplitude:
        number(p, "--amplitude", AMPLITUDE, "spin amplitude: the object is released at rest at "
               "this spin (the base must not tip past vertical)", required=True)
    add_json_flag(p, json_keys)


def object_and_pose(args: Any, amplitude: bool = True):
    """(object, nutation rad, amplitude rad | None) from the parsed arguments."""
    obj = load_object_arg(args.object)
    nut = math.radians(args.nutation)
    amp = math.radians(args.amplitude) if amplitude else None
    return obj, nut, amp


@contextmanager
def physics_errors():
    """Turn the dynamics' ObjectError/ValueError into a one-line CliError."""
    from cli.common import CliError
    from dynamics.object import ObjectError

    try:
        yield
    except (ObjectError, ValueError) as e:
        raise CliError(str(e)) from None
