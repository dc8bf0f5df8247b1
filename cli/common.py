"""Shared pieces of the `rockwalk` subcommands: the parser (one-line errors, defaults in the
help), number options with their unit and valid range, the settings, output as JSON or tables,
clean errors."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from planner.settings import DEFAULT_SETTING, DESCRIPTIONS, SETTINGS

__all__ = ["DEFAULT_SETTING", "ENDPOINT", "SETTINGS", "CliError", "HelpFormatter", "Parser",
           "Range", "add_json_flag", "add_object_arg", "add_setting_arg", "connect", "emit",
           "load_object_arg", "mcap_arg", "number", "parse_xy", "plots_dir", "progress"]


class CliError(Exception):
    """A user error: printed as one line, exit status 2, never a traceback."""


class HelpFormatter(argparse.HelpFormatter):
    """Every option's default at the end of its help, said one way: `(default: X)`; flags,
    required options and options without a fixed default say nothing."""

    def _get_help_string(self, action: argparse.Action) -> str:
        h = action.help or ""
        d = action.default
        if ("%(default)" in h or action.required or d is None or d is False or d == []
                or d is argparse.SUPPRESS or h is argparse.SUPPRESS
                or not (action.option_strings or action.nargs in ("?", "*"))):
            return h
        return h + " (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """argparse with the project's error style (one line, exit 2) and defaults in the help;
    its subparsers are made of this class too."""

    def __init__(self, *args: Any, **kw: Any) -> None:
        kw.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kw)

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        """As argparse's, and `given`: the dests of the options the user wrote (a default
        cannot be told from a value written out otherwise)."""
        argv = list(sys.argv[1:] if args is None else args)
        ns, rest = super().parse_known_args(argv, namespace)
        words = {a.split("=", 1)[0] for a in argv if a.startswith("-")}
        given = {act.dest for act in self._actions if words & set(act.option_strings)}
        ns.given = set(getattr(ns, "given", set())) | given
        return ns, rest


METAVARS = {"deg": "DEG", "m": "M", "s": "S", "ms": "MS", "Hz": "HZ", "kg": "KG", "N": "NEWTON",
            "m/s": "M/S", "m/s^2": "M/S2", "J": "J"}


class Range:
    """A number option's unit and valid range: the `type=` of the option (argparse turns a
    value outside into a one-line error) and the words of its help, so that the two agree.
    lo/hi None: unbounded; lo_in/hi_in: the bound is allowed."""

    def __init__(self, lo: float | None = None, hi: float | None = None, unit: str = "", *,
                 lo_in: bool = False, hi_in: bool = False, integer: bool = False) -> None:
        self.lo, self.hi, self.unit = lo, hi, unit
        self.lo_in, self.hi_in, self.integer = lo_in, hi_in, integer
        self.__name__ = "integer" if integer else "number"  # argparse names the type with it

    def words(self) -> str:
        u = f" {self.unit}" if self.unit else ""
        if self.lo is not None and self.hi is not None:
            a, b = "[" if self.lo_in else "(", "]" if self.hi_in else ")"
            return f"{a}{self.lo:g}, {self.hi:g}{b}{u}"
        if self.lo is not None:
            return f"{'>=' if self.lo_in else '>'} {self.lo:g}{u}"
        if self.hi is not None:
            return f"{'<=' if self.hi_in else '<'} {self.hi:g}{u}"
        return ""  # any finite number: the help says the unit with the metavar

    def phrase(self) -> str:
        """The range as the end of 'must be ...'."""
        w = self.words() or "finite"
        return f"in {w}" if self.lo is not None and self.hi is not None else w

    def contains(self, v: float) -> bool:
        if not math.isfinite(v):
            return False
        if self.lo is not None and not (v >= self.lo if self.lo_in else v > self.lo):
            return False
        return self.hi is None or (v <= self.hi if self.hi_in else v < self.hi)

    def __call__(self, text: str) -> float | int:
        try:
            v: float | int = int(text) if self.integer else float(text)
        except ValueError:
            kind = "an integer" if self.integer else "a number"
            raise argparse.ArgumentTypeError(f"expected {kind}, got '{text}'") from None
        if not self.contains(v):
            raise argparse.ArgumentTypeError(f"must be {self.phrase()}, got {text}")
        return v

    def check(self, flag: str, v: float) -> float:
        """The same check for a value that did not come through argparse."""
        if not self.contains(v):
            raise CliError(f"{flag} must be {self.phrase()}, got {v:g}")
        return v


def number(p: Any, flag: str, rng: Range, help: str, default: Any = None,
           metavar: str | None = None, default_text: str = "", **kw: Any) -> argparse.Action:
    """A number option whose help says what it is, its valid range (with the unit) and its
    default: argparse's `(default: X)`, or `default_text` for one that depends on others."""
    if metavar is None:
        metavar = METAVARS.get(rng.unit) or ("N" if rng.integer else "X")
    words = rng.words()
    h = f"{help}; {words}" if words else help
    if default_text:
        h += f" (default: {default_text})"
    return p.add_argument(flag, type=rng, default=default, metavar=metavar, help=h, **kw)


def add_setting_arg(p: Any, default: str = DEFAULT_SETTING) -> argparse.Action:
    """--setting: one of the four settings, the same list and words in every command (the
    commands about cables default to a cable setting)."""
    return p.add_argument(
        "--setting", default=default, choices=SETTINGS, metavar="SETTING",
        help="how the robots hold C, one of: "
             + ", ".join(f"{k} ({v})" for k, v in DESCRIPTIONS.items()))


OBJECT_HELP = ("a preset (see `rockwalk objects`) or a TOML file with name, mass, radius, "
               "apex_height, x_cm, z_cm (SI)")


def add_object_arg(p: Any, default: str | None = "large-steel") -> argparse.Action:
    """--object: a preset name or a TOML file, said the same way in every command."""
    if default is None:
        return p.add_argument("--object", required=True, metavar="OBJECT", help=OBJECT_HELP)
    return p.add_argument("--object", default=default, metavar="OBJECT", help=OBJECT_HELP)


def add_json_flag(p: Any, keys: tuple[str, ...] | list[str] | None = None,
                  note: str = "", what: str = "one JSON object") -> None:
    """--json; `keys`: the keys the object always has, said in the help (and tested)."""
    h = f"print {what} on stdout instead of tables"
    if keys:
        h += f" (keys: {', '.join(keys)}{note})"
    elif note:
        h += f" ({note})"
    p.add_argument("--json", action="store_true", help=h)


ENDPOINT = re.compile(r"^(tcp|tls|udp|quic)/(\[[0-9a-fA-F:]+\]|[^:/\s]+):(\d+)$")


def connect(router: str | None, timeout: float = 2.0):
    """A zenoh client session on the router (`router`, else $RW_ROUTER, else the default);
    a bad endpoint or no router there is a CliError that says what to start."""
    import os

    from services.bus import DEFAULT_ROUTER, BusConfig, open_session

    ep = router or os.environ.get("RW_ROUTER") or DEFAULT_ROUTER
    m = ENDPOINT.match(ep)
    if not m or not 1 <= int(m.group(3)) <= 65535:
        raise CliError(f"router '{ep}' is not an endpoint like tcp/127.0.0.1:7447")
    try:
        return open_session(BusConfig(mode="client", connect=[ep]), timeout=timeout)
    except ConnectionError:
        raise CliError(f"no zenoh router at {ep}: start the deployment (`rockwalk launch "
                       "CONFIG`) or give its router with --router or $RW_ROUTER") from None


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
    """'X,Y' -> (x, y), two finite numbers."""
    try:
        x, y = (float(v) for v in s.split(","))
    except ValueError:
        raise CliError(f"expected X,Y (two numbers), got '{s}'") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise CliError(f"expected X,Y (two finite numbers), got '{s}'")
    return x, y


def plots_dir(path: Any, flag: str = "--plots") -> Path:
    """The directory for plots, made if missing; checked before the work so that a bad path
    costs nothing (a file there, no rights: a CliError)."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise CliError(f"{flag} {out}: a file of that name exists; give a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CliError(f"{flag} {out}: cannot make the directory ({e.strerror})") from None
    return out


def mcap_arg(path: Any) -> Path:
    """A run's MCAP log named on the command line: it exists, is a file, is MCAP."""
    from services.mcaplog import check_mcap

    p = Path(path)
    if not p.exists():
        raise CliError(f"{p} does not exist")
    if p.is_dir():
        hint = f" (e.g. {p / 'run.mcap'})" if (p / "run.mcap").is_file() else ""
        raise CliError(f"{p} is a directory; give the run's .mcap file{hint}")
    try:
        check_mcap(p)
    except ValueError as e:
        raise CliError(str(e)) from None
    return p


def load_object_arg(spec: str):
    """--object: the preset or the TOML file's object; a CliError names what is wrong."""
    from dynamics.object import ObjectError, load_object

    try:
        return load_object(spec)
    except ObjectError as e:
        raise CliError(str(e)) from None
