"""Shared pieces of the `rockwalk` subcommands: output as JSON or tables, clean errors."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np


class CliError(Exception):
    """A user error: printed as one line, exit status 2, never a traceback."""


def add_json_flag(p: Any) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def _clean(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, (np.floating,)):
        v = float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.bool_,)):
        return bool(v)
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def emit(result: Mapping[str, Any], as_json: bool, title: str = "") -> None:
    """Print `result` as one JSON object, or as a readable two-column table."""
    result = _clean(result)
    if as_json:
        sys.stdout.write(json.dumps(result) + "\n")
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title or None, show_header=False)
    table.add_column("key", style="bold")
    table.add_column("value")
    for k, v in result.items():
        if isinstance(v, float):
            s = f"{v:.6g}"
        elif isinstance(v, (list, dict)):
            s = json.dumps(v)
            if len(s) > 100:
                s = s[:97] + "..."
        else:
            s = str(v)
        table.add_row(k, s)
    Console().print(table)


def progress(enabled: bool = True):
    """A rich progress bar on stderr (so stdout stays one JSON object)."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(
        TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
        TimeRemainingColumn(), console=Console(stderr=True), disable=not enabled, transient=True,
    )


def parse_xy(s: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in s.split(","))
    except ValueError:
        raise CliError(f"expected X,Y (two numbers), got '{s}'") from None
    return x, y


def load_object_arg(spec: str):
    from dynamics.object import ObjectError, load_object

    try:
        return load_object(spec)
    except ObjectError as e:
        raise CliError(str(e)) from None
