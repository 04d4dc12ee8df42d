"""Leaderboards on stdout: ``--format`` of ``run`` and ``report``, and the terminal's table.

``table`` (``run``'s default): when stdout is a terminal, a table fitted to its width
(``results.terminal.fitted``); piped or redirected, plain aligned text with every column
(``results.terminal.plain``), whatever ``FORCE_COLOR`` says. ``md``: the Markdown
leaderboard. ``json`` and ``csv``: for scripts (``results.exports``). Messages stay on
stderr whatever the format.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import Any

import click

from hmbench.cli.output import out
from hmbench.results.board import Source

FORMATS = ("table", "md", "json", "csv")


def format_option(default: str, what: str) -> Callable[[Any], Any]:
    """``--format`` for a command whose stdout is ``what`` in the default format."""
    return click.option("--format", "format", type=click.Choice(FORMATS), default=default, show_default=True,
                        help=f"{what}: table (fitted to the terminal; plain aligned text when piped), md (Markdown), "
                             "json or csv (for scripts; numbers with units in the field names)")


def text(sources: Sequence[Source], fmt: str, *, paired: bool | None = None) -> str:
    """The leaderboards of ``sources`` as text in ``fmt`` (``table``: the plain text of a pipe); ``paired``:
    the "vs next" marks (None: for runs of several seeds, see ``board.build``)."""
    from hmbench.results import exports, leaderboard, terminal
    from hmbench.results.board import grouped

    if fmt == "md":
        return leaderboard.markdown_report_runs(sources, paired=paired)
    if fmt == "json":
        return exports.to_json(sources, paired=paired)
    if fmt == "csv":
        return exports.to_csv(sources, paired=paired)
    return "\n".join(terminal.plain(board) for _, board in grouped(sources, paired=paired))


def show(sources: Sequence[Source], fmt: str, *, see_all: str, paired: bool | None = None) -> None:
    """Print the leaderboards of ``sources`` to stdout in ``fmt``: ``table`` in a terminal is fitted to its
    width and names ``see_all``, where every column can be seen, when it leaves columns out."""
    from hmbench.results import terminal
    from hmbench.results.board import grouped

    if out.quiet:  # hmbench.run(quiet=True)
        return
    if fmt != "table" or not sys.stdout.isatty():  # not rich's is_terminal, which FORCE_COLOR turns on
        click.echo(text(sources, fmt, paired=paired), nl=False)
        return
    for _, board in grouped(sources, paired=paired):
        out.print(terminal.fitted(board, out.width, see_all=see_all))
