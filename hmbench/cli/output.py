"""What the command line shows: the two consoles, progress bars, and rows as tables or JSON.

Data (tables, JSON) goes to stdout (``out``); progress and messages to stderr (``err``).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import click
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, Task, TextColumn, TimeRemainingColumn
from rich.table import Table
from rich.text import Text

from hmbench.reporter import Reporter
from hmbench.results.store import JobResult

# Piped output keeps wide tables whole instead of squeezing them to 80 columns.
out = Console(width=None if sys.stdout.isatty() else 240)
err = Console(stderr=True)


@contextmanager
def quiet(enabled: bool = True) -> Iterator[None]:
    """Silence both consoles for the block (``hmbench.run(quiet=True)``); nested blocks restore them."""
    before = out.quiet, err.quiet
    if enabled:
        out.quiet = err.quiet = True
    try:
        yield
    finally:
        out.quiet, err.quiet = before


class RichReporter(Reporter):
    """Progress bars on stderr (transient); where stderr is not a terminal, a line as each step starts."""

    def __init__(self, progress: Progress):
        self.progress = progress
        self.task: Any = None
        self.description = ""

    def job_started(self, estimator: str, dataset: str, phase: str, total: int | None) -> None:
        if self.task is not None:
            self.progress.remove_task(self.task)
        self.description = f"{phase} {estimator} on {dataset}"
        self.task = self.progress.add_task(self.description, total=total)
        if not err.is_terminal:  # a log file gets no bar: one line per step, so a long one is not silence
            err.print(self.description + (f" ({total:,} pairs)" if total else "") + " ...", highlight=False,
                      soft_wrap=True)

    def advance(self, n: int) -> None:
        if self.task is not None:
            self.progress.advance(self.task, n)

    def tasks_done(self, done: int, total: int) -> None:
        if self.task is not None:
            self.progress.update(self.task, description=f"{self.description} ({done}/{total} tasks)")

    def job_finished(self, result: JobResult) -> None:
        if self.task is not None:
            self.progress.remove_task(self.task)
            self.task = None
        status = result.status
        name = f"{result.label} on {result.dataset}"
        if status == "ok":
            timing = result.timing or {}
            pps = timing.get("pairs_per_s")
            wme = result.wme_deg
            wme_text = "no pairs below the last bin edge" if wme is None else f"WME {wme:.2f}° per Δt"
            err.print(f"[green]ok[/] {name}: {wme_text}" + (f", {pps:.0f} pairs/s" if pps else ""), highlight=False)
        else:
            colour = "yellow" if status == "skipped" else "red"
            err.print(f"[{colour}]{status}[/] {name}: {result.error}", highlight=False, soft_wrap=True)

    def message(self, text: str) -> None:
        err.print(text, highlight=False, soft_wrap=True)


class _RateColumn(ProgressColumn):
    def render(self, task: Task) -> Text:
        return Text(f"{task.speed:.0f} pairs/s" if task.speed else "")


def progress() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), _RateColumn(),
                    TimeRemainingColumn(), console=err, transient=True, disable=not err.is_terminal)


def print_rows(rows: list[dict[str, Any]], as_json: bool, title: str, columns: tuple[str, ...],
                cells: Any) -> None:
    """Rows as JSON (``--json``) or as a rich table whose cells come from ``cells(row)``."""
    if as_json:
        click.echo(json.dumps(rows, indent=2))
        return
    table = Table(title=title)
    for col in columns:
        table.add_column(col)
    for r in rows:
        table.add_row(*cells(r))
    out.print(table)
