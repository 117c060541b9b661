"""Render docs/cli-reference.md from the commands' own help: nothing on that page is typed by hand.

Usage:  python docs/render_cli.py          (rewrites docs/cli-reference.md)

Each command's `--help`, as `tubedagger` prints it at a width of 100 columns. tests/test_docs_site.py
renders it again and fails on any difference, so the page changes with the commands or not at all.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "cli-reference.md"
WIDTH = "100"


def help_text(argv: list[str]) -> str:
    """What `tubedagger *argv --help` prints (tyro's help, without colour, at `WIDTH` columns)."""
    from tubedagger.cli import main

    out = io.StringIO()
    previous = {k: os.environ.get(k) for k in ("COLUMNS", "NO_COLOR", "TERM")}
    os.environ.update(COLUMNS=WIDTH, NO_COLOR="1", TERM="dumb")
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            try:
                main([*argv, "--help"])
            except SystemExit:
                pass
    finally:
        for key, value in previous.items():
            os.environ.pop(key, None) if value is None else os.environ.__setitem__(key, value)
    return "\n".join(line.rstrip() for line in out.getvalue().strip().splitlines())


def page() -> str:
    from tubedagger.cli import COMMANDS
    from tubedagger.cli_tube import TUBE_COMMANDS

    commands = [[name] for name in COMMANDS]
    commands += [["tube", name] for name in TUBE_COMMANDS]
    parts = ["# Command-line reference", "",
             "Every command's `--help`, rendered by `python docs/render_cli.py` (a test checks that it is",
             "current). The guide to using them is [the command line](cli.md).", ""]
    for argv in [[]] + commands:
        parts += [f"## `{' '.join(['tubedagger', *argv])}`", "", "```text", help_text(argv), "```", ""]
    return "\n".join(parts)


if __name__ == "__main__":
    PAGE.write_text(page())
    print(f"wrote {PAGE.relative_to(ROOT)}", file=sys.stderr)
