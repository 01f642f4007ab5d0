"""Rewrite the generated blocks of the reference pages (``make docs-ref``).

- ``reference/problem.md``: the problem-file schema, ``foldopt.problem.schema_text()``, between
  ``<!-- schema:start -->`` and ``<!-- schema:end -->``;
- ``reference/cli.md``: every subcommand's ``--help`` (the argparse parser
  ``foldopt.cli._parser()``, formatted at 100 columns), between ``<!-- cli:start -->`` and
  ``<!-- cli:end -->``.

The text around the blocks is written by hand. ``python docs/gen_reference.py --check`` exits 1
if a committed page differs from what this script generates (the test suite holds the same).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
#: Help is formatted at this width, whatever the terminal.
COLUMNS = 100


def schema_block() -> str:
    """The schema tables, as ``foldopt schema`` prints them."""
    from foldopt.problem import schema_text

    return schema_text().rstrip()


class _Formatter(argparse.HelpFormatter):
    """argparse's help at a fixed width, each option's metavar after each of its flags (as
    Python 3.10-3.12 print it; 3.13 prints ``-o, --out OUT``), so the page does not depend on
    the terminal or the Python version."""

    def __init__(self, prog: str) -> None:
        super().__init__(prog, width=COLUMNS)

    def _format_action_invocation(self, action: argparse.Action) -> str:
        if not action.option_strings or action.nargs == 0:
            return super()._format_action_invocation(action)
        args = self._format_args(action, self._get_default_metavar_for_optional(action))
        return ", ".join(f"{flag} {args}" for flag in action.option_strings)


def _help(parser: argparse.ArgumentParser) -> str:
    parser.formatter_class = _Formatter
    if hasattr(parser, "color"):  # Python >= 3.14
        parser.color = False
    return parser.format_help().rstrip()


def cli_block() -> str:
    """``foldopt --help`` and each subcommand's help, in the parser's order."""
    from foldopt.cli import _parser

    parser = _parser()
    parts = ["## `foldopt`", "", "```text", _help(parser), "```"]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                parts += ["", f"## `foldopt {name}`", "", "```text", _help(sub), "```"]
    return "\n".join(parts)


#: page (relative to ``docs/``) -> (marker name, the block's generator)
PAGES = {
    "reference/problem.md": ("schema", schema_block),
    "reference/cli.md": ("cli", cli_block),
}


def markers(name: str) -> tuple[str, str]:
    """The lines that open and close a generated block."""
    return f"<!-- {name}:start -->\n", f"\n<!-- {name}:end -->"


def block_of(text: str, name: str) -> str:
    """The generated block of a page's text (without its markers)."""
    start, end = markers(name)
    return text[text.index(start) + len(start) : text.index(end)]


def rewritten(text: str, name: str, block: str) -> str:
    """The page's text with its block replaced by ``block``."""
    start, end = markers(name)
    head = text[: text.index(start) + len(start)]
    return head + block + text[text.index(end) :]


def generate() -> dict[str, str]:
    """Each page's text as this script would write it."""
    pages = {}
    for page, (name, make) in PAGES.items():
        text = (DOCS / page).read_text()
        pages[page] = rewritten(text, name, make())
    return pages


def main(argv: list[str] | None = None) -> int:
    check = "--check" in (sys.argv[1:] if argv is None else argv)
    stale = []
    for page, text in generate().items():
        path = DOCS / page
        if path.read_text() != text:
            stale.append(page)
            if not check:
                path.write_text(text)
    verb = "out of date" if check else "rewritten"
    for page in stale:
        print(f"docs/{page}: {verb}")
    return 1 if check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
