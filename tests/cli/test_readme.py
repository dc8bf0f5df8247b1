"""Every `rockwalk ...` command in the README's code blocks parses: argparse accepts it (the
commands are not run). Diagram blocks (ASCII art with arrows) are not commands."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from cli.main import build_parser

README = Path(__file__).resolve().parents[2] / "README.md"
ART = re.compile(r"-->|--\+|\+--|<--")


def commands_in_code_blocks(text: str) -> list[str]:
    """The `rockwalk ...` lines of the fenced code blocks (a `$ ` prompt, `# comments` and
    backslash continuations handled), block diagrams left out."""
    out: list[str] = []
    for block in re.findall(r"^```[^\n]*\n(.*?)^```", text, flags=re.S | re.M):
        if ART.search(block):
            continue
        joined = re.sub(r"\s*\\\n\s*", " ", block)
        for line in joined.splitlines():
            line = line.strip().removeprefix("$ ")
            if line.startswith("rockwalk ") or line == "rockwalk":
                out.append(line)
    return out


def parses(line: str) -> str | None:
    """None if argparse accepts the command line, else its error."""
    argv = shlex.split(line, comments=True)[1:]
    parser = build_parser()
    errors: list[str] = []

    def error(message: str):
        errors.append(message)
        raise SystemExit(2)

    stack = [parser]
    while stack:  # every (sub)subparser reports to us instead of exiting the process
        p = stack.pop()
        p.error = error
        for a in p._actions:
            if a.__class__.__name__ == "_SubParsersAction":
                stack += list(a.choices.values())
    try:
        parser.parse_args(argv)
    except SystemExit:
        return errors[0] if errors else None  # --help, --version
    return None


def test_the_extractor_finds_commands_and_a_bad_one_fails():
    text = ("```\n$ rockwalk simulate --steps 3 --json   # three steps\n"
            "rockwalk cables --setting dual-quad-cable \\\n  --angle 120\nmake test\n```\n"
            "```\nplanner --> robot\nrockwalk ctl --queryables x\n```\n"
            "```sh\nrockwalk simulate --stpes 3\n```\n")
    cmds = commands_in_code_blocks(text)
    assert cmds == ["rockwalk simulate --steps 3 --json   # three steps",
                    "rockwalk cables --setting dual-quad-cable --angle 120",
                    "rockwalk simulate --stpes 3"]
    assert parses(cmds[0]) is None and parses(cmds[1]) is None
    assert "unrecognized arguments: --stpes" in parses(cmds[2])


@pytest.mark.parametrize("line", commands_in_code_blocks(README.read_text()) or ["(none)"])
def test_every_readme_command_parses(line):
    if line == "(none)":
        pytest.skip("the README's code blocks show no rockwalk command")
    assert parses(line) is None, f"README: `{line}` does not parse: {parses(line)}"


DOCS = [README, *sorted((README.parent / "docs").rglob("*.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def relative_links(text: str) -> list[str]:
    """The Markdown link targets of a text that point into the repository (no scheme, no
    same-page anchor), without their #fragment."""
    return [t.split("#")[0] for t in LINK.findall(text)
            if not re.match(r"[a-z][a-z0-9+.-]*:", t) and not t.startswith("#")]


def test_the_link_extractor_keeps_only_relative_links():
    text = ("[a](docs/x.md) [b](https://example.org) [c](#top) [d](docs/y.md#part) "
            "[e](mailto:a@b)")
    assert relative_links(text) == ["docs/x.md", "docs/y.md"]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(README.parent)))
def test_every_relative_link_resolves_to_a_file_in_the_repository(doc: Path):
    root = README.parent.resolve()
    for target in relative_links(doc.read_text()):
        path = (doc.parent / target).resolve()
        assert path.exists(), f"{doc.name}: link {target} points at nothing"
        assert path.is_relative_to(root), f"{doc.name}: link {target} leaves the repository"
