"""`rockwalk objects`: the object presets."""

from __future__ import annotations

from cli.common import add_json_flag, emit

KEYS = ("objects",)


def register(sub) -> None:
    p = sub.add_parser("objects", help="list the object presets (the names --object takes)")
    add_json_flag(p, KEYS)
    p.set_defaults(func=run)


def run(args) -> int:
    from dynamics.object import PRESETS

    objs = {name: o.to_dict() for name, o in PRESETS.items()}
    if args.json:
        emit({"objects": objs}, True)
        return 0
    from rich.console import Console
    from rich.table import Table

    t = Table(title="object presets (SI units)")
    for col in ("name", "mass", "radius", "apex_height", "x_cm", "z_cm"):
        t.add_column(col)
    for o in objs.values():
        t.add_row(*(str(o[c]) for c in ("name", "mass", "radius", "apex_height", "x_cm", "z_cm")))
    Console().print(t)
    return 0
