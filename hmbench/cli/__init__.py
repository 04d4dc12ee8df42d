"""The ``hmbench`` command line: the group, and one module per command group.

- ``benchmark``: ``run`` (and ``--resume``), ``train``; ``predict``: ``predict``;
  ``report``: ``report``, ``compare``; ``score``: ``score`` (predictions made elsewhere);
  ``cache``: ``cache``, ``cache clear``;
  ``inventory``: ``list``, ``plugins``.
- ``options``: the options ``run``, ``train`` and ``predict`` share, declared once, and the
  plan made of them; ``output``: the two consoles, progress bars, rows as tables or JSON.

Plugins add their own commands (``hookspecs.register_commands``) and run options. Data
(tables, JSON) goes to stdout; progress and messages to stderr. User errors print one line
plus a hint and exit 2; a run with a failed job exits 1. ``python -m hmbench.cli`` is
``hmbench``.
"""

from __future__ import annotations

from typing import Any

import click

import hmbench
from hmbench.cli.output import err
from hmbench.errors import HmbenchError


class _CLIGroup(click.Group):
    """Turns HmbenchError into one clear line, a hint and the error's exit code."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except HmbenchError as exc:
            err.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
            if exc.hint:
                err.print(f"[bold]hint:[/] {exc.hint}", highlight=False, soft_wrap=True)
            ctx.exit(exc.exit_code)


@click.group(cls=_CLIGroup)
@click.version_option(hmbench.__version__, prog_name="hmbench")
def main() -> None:
    """Benchmark head-motion estimators on egocentric video."""


def _add_commands() -> None:
    from hmbench import plugins
    from hmbench.cli.benchmark import run, train
    from hmbench.cli.cache import cache_
    from hmbench.cli.inventory import list_, plugins_
    from hmbench.cli.predict import predict
    from hmbench.cli.report import compare, report
    from hmbench.cli.score import score

    for command in (run, train, list_, plugins_, predict, report, compare, score, cache_):
        main.add_command(command)
    plugins.add_plugin_commands(main)


_add_commands()
