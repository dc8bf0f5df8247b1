"""The `rockwalk` command. Each module in cli/commands registers its own subcommands
(`register(subparsers)`), so a new command is a new file."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

import cli.commands as commands
from cli.common import CliError, Parser


def version() -> str:
    """The installed package's version (its metadata, from pyproject.toml)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as v

    try:
        return v("rockwalk")
    except PackageNotFoundError:
        return "unknown (not installed: pip install -e .)"


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="rockwalk",
        description="Rock-and-walk manipulation: dynamics, gait, simulation, SITL and field tools.",
    )
    parser.add_argument("--version", action="version", version=f"rockwalk {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        mod = importlib.import_module(f"cli.commands.{info.name}")
        if hasattr(mod, "register"):
            mod.register(sub)
    return parser


def subcommands(parser: argparse.ArgumentParser | None = None) -> dict[str, list[str]]:
    """Every subcommand: name -> its own sub-subcommands (e.g. emulate -> [px4, ur])."""
    parser = parser or build_parser()
    out: dict[str, list[str]] = {}
    for a in parser._actions:  # noqa: SLF001 - argparse has no public accessor
        if isinstance(a, argparse._SubParsersAction):  # noqa: SLF001
            for name, p in a.choices.items():
                inner = [list(b.choices) for b in p._actions  # noqa: SLF001
                         if isinstance(b, argparse._SubParsersAction)]  # noqa: SLF001
                out[name] = inner[0] if inner else []
    return out


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version, or a bad argument (its one line printed)
        return e.code if isinstance(e.code, int) else 2
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    name = " ".join(str(v) for v in (args.command, getattr(args, "device", None)) if v)
    try:
        rc = args.func(args)
    except CliError as e:
        print(f"rockwalk {name}: error: {str(e) or type(e).__name__}", file=sys.stderr)
        return 2
    except OSError as e:  # a file or device the user named: missing, a directory, no rights
        what = f"{e.filename2} -> {e.filename}: " if getattr(e, "filename2", None) else \
            f"{e.filename}: " if getattr(e, "filename", None) else ""
        print(f"rockwalk {name}: error: {what}{e.strerror or str(e) or type(e).__name__}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"rockwalk {name}: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
