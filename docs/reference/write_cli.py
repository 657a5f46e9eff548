"""Write docs/reference/cli.md from the parsers themselves: `make reference` (or
`.venv/bin/python docs/reference/write_cli.py`)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
os.environ["COLUMNS"] = "100"  # argparse wraps the help to the terminal: one width for the page

from toolchain.cli import COMMANDS, build_parser  # noqa: E402

HEADER = """# Reference: the command line

Every command, with its arguments as `idtool COMMAND --help` prints them. The page is the
parsers' own help text, written by `make reference` (docs/reference/write_cli.py);
tests/test_reference.py checks that it names every option of every command. Each command is a
thin layer over a library call: docs/overview.md, "Layout".
"""


def main() -> None:
    parser = build_parser(None)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    parts = [HEADER, "```\n" + parser.format_help().rstrip() + "\n```\n"]
    parts += [f"## `idtool {name}`\n\n```\n" + sub.choices[name].format_help().rstrip() + "\n```\n" for name in COMMANDS]
    (REPO / "docs" / "reference" / "cli.md").write_text("\n".join(parts))


if __name__ == "__main__":
    main()
