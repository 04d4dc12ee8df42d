"""``hmbench cache``: list hmbench's cache entries and clear chosen ones (see ``hmbench.cache``)."""

from __future__ import annotations

import json
from datetime import datetime
from pathlib import Path
from typing import Any

import click
from rich.table import Table
from rich.text import Text

from hmbench.cli.output import err, out
from hmbench.errors import HmbenchError


@click.group("cache", invoke_without_command=True)
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
@click.pass_context
def cache_(ctx: click.Context, as_json: bool) -> None:
    """List the cache's entries with kind, estimator, size, age and path, and their total.

    The cache holds trained estimators' state, the learned estimators' training data and
    the rates a forecast reads; hmbench cache clear removes entries. It is
    $HMBENCH_CACHE_DIR, by default the user cache directory.

    \b
    Examples:
      hmbench cache
      hmbench cache clear vgg-flow --dry-run
    """
    if ctx.invoked_subcommand is not None:
        return
    import time

    from hmbench import cache

    root = cache.cache_root()
    entries = cache.cache_entries(root)
    now_s = time.time()
    total_bytes = sum(e.size_bytes for e in entries)
    if as_json:
        click.echo(json.dumps({"root": str(root), "total_bytes": total_bytes,
                               "entries": [_cache_row(e, now_s) for e in entries]}, indent=2))
        return
    if not entries:
        err.print(f"the cache ({root}) is empty", highlight=False, soft_wrap=True)
        return
    caption = f"{_entries_text(len(entries))}, {_human_bytes(total_bytes)} in total"
    out.print(_cache_table(entries, now_s, Text(f"hmbench cache: {root}"), caption))


@cache_.command("clear", short_help="Remove entries by estimator, kind or age, or all.")
@click.argument("names", nargs=-1, metavar="[NAME]...")
@click.option("--older-than", "older_than_days", type=click.FloatRange(min=0), default=None, metavar="DAYS",
              help="only entries not written to for more than DAYS days")
@click.option("--all", "all_entries", is_flag=True, help="every entry (needed when no NAME or --older-than is given)")
@click.option("--include-in-progress", is_flag=True,
              help="also partial entries written to in the last hour (only when no other hmbench run is going)")
@click.option("--dry-run", is_flag=True, help="show what would be removed; remove nothing")
def cache_clear(names: tuple[str, ...], older_than_days: float | None, all_entries: bool,
                include_in_progress: bool, dry_run: bool) -> None:
    """Remove cache entries: those of NAME (an estimator, a kind such as cnn-data or fitted, or
    KIND/ESTIMATOR), those older than --older-than DAYS, or --all.

    Never asks: with neither NAME nor --older-than it removes nothing unless --all is given.
    Partial entries written to in the last hour are kept (another run may be writing them)
    unless --include-in-progress; links are never removed.

    \b
    Examples:
      hmbench cache clear flownet-only          # one estimator's trained state
      hmbench cache clear --older-than 30       # whatever was not written for a month
    """
    import time

    from hmbench import cache

    if names and all_entries:
        raise HmbenchError("give NAMEs or --all, not both")
    if not names and older_than_days is None and not all_entries:
        raise HmbenchError("say what to clear: NAME..., --older-than DAYS, or --all for every entry",
                           hint="`hmbench cache` lists the entries; --dry-run shows what would go")
    root = cache.cache_root()
    entries = cache.cache_entries(root)
    now_s = time.time()
    older_than_s = None if older_than_days is None else older_than_days * 86400.0
    plan = cache.plan_clear(entries, _cache_names(entries, names), older_than_s, now_s, include_in_progress)
    removed, failed = (plan.remove, []) if dry_run else _remove_cache_entries(plan.remove, root)
    if removed:
        verb = "would remove" if dry_run else "removed"
        out.print(_cache_table(removed, now_s, Text(f"{verb} from {root}"), None))
    freed = _human_bytes(sum(e.size_bytes for e in removed))
    if dry_run:
        err.print(f"would remove {_entries_text(len(removed))}, freeing {freed}", highlight=False)
    else:
        err.print(f"removed {_entries_text(len(removed))}, freed {freed}", highlight=False)
    if plan.in_progress:
        err.print(f"kept {len(plan.in_progress)} in-progress {_entries_text(len(plan.in_progress), False)} (written "
                  f"to in the last hour; another run may be writing them): --include-in-progress removes them",
                  highlight=False, soft_wrap=True)
    if plan.links:
        err.print(f"kept {len(plan.links)} link{'' if len(plan.links) == 1 else 's'} (never removed): "
                  f"{', '.join(str(e.path) for e in plan.links)}", highlight=False, soft_wrap=True)
    if failed:
        click.get_current_context().exit(1)


def _cache_names(entries: list[Any], names: tuple[str, ...]) -> list[str]:
    """``names`` with estimator aliases turned into names; a name that matches nothing in the
    cache and is no registered estimator is a user error (a typo must not pass as 'nothing to do')."""
    from hmbench import cache, plugins

    unmatched = cache.unmatched_names(entries, names)
    if not unmatched:
        return list(names)
    registry = plugins.estimator_registry()
    resolved = [registry.alias_to_name.get(n, n) if n in unmatched else n for n in names]
    unknown = [n for n, r in zip(names, resolved) if n in unmatched and r not in registry.entries]
    if unknown:
        present = sorted({e.kind for e in entries} | {e.estimator for e in entries if e.estimator})
        raise HmbenchError(f"no cache entry belongs to {', '.join(map(repr, unknown))}",
                           hint=f"kinds and estimators in the cache: {', '.join(present) or '(none)'}")
    return resolved


def _remove_cache_entries(entries: list[Any], root: Path) -> tuple[list[Any], list[Any]]:
    """(removed, failed) after removing ``entries``; a failure is reported and the rest go on."""
    from hmbench import cache

    removed, failed = [], []
    for entry in entries:
        try:
            if cache.remove_entry(entry, root):
                removed.append(entry)
        except (HmbenchError, OSError) as exc:
            err.print(f"[red]not removed[/] {entry.path}: {exc}", highlight=False, soft_wrap=True)
            failed.append(entry)
    return removed, failed


def _cache_row(entry: Any, now_s: float) -> dict[str, Any]:
    """One cache entry for ``--json``."""
    modified = datetime.fromtimestamp(entry.modified_s).astimezone().isoformat(timespec="seconds")
    return {"kind": entry.kind, "estimator": entry.estimator, "key": entry.key, "path": str(entry.path),
            "size_bytes": entry.size_bytes, "modified": modified, "age_s": round(now_s - entry.modified_s, 1),
            "state": entry.state(now_s)}


def _cache_table(entries: list[Any], now_s: float, title: Text, caption: str | None) -> Table:
    """Cache entries as a table: kind, estimator, size, age (since the last write), state, path."""
    table = Table(title=title, caption=caption)
    for col in ("kind", "estimator", "size", "age", "state", "path"):
        table.add_column(col, justify="right" if col in ("size", "age") else "left")
    for e in entries:
        table.add_row(*(Text(c) for c in (e.kind, e.estimator or "–", _human_bytes(e.size_bytes),
                                          _human_age(now_s - e.modified_s), e.state(now_s), str(e.path))))
    return table


def _entries_text(count: int, with_count: bool = True) -> str:
    """``"1 entry"``, ``"3 entries"``; without the number when ``with_count`` is False."""
    word = "entry" if count == 1 else "entries"
    return f"{count} {word}" if with_count else word


def _human_bytes(size_bytes: int) -> str:
    """``size_bytes`` in decimal units, three digits: 512 B, 3.4 MB, 450 MB, 12.1 GB."""
    value, unit = float(size_bytes), "B"
    for larger in ("kB", "MB", "GB", "TB"):
        if value < 999.5:
            break
        value, unit = value / 1000, larger
    return f"{size_bytes} B" if unit == "B" else f"{value:.3g} {unit}"


def _human_age(age_s: float) -> str:
    """An age in its largest whole unit: 40 s, 12 min, 5 h, 3 d."""
    for unit, unit_s in (("d", 86400), ("h", 3600), ("min", 60)):
        if age_s >= unit_s:
            return f"{int(age_s // unit_s)} {unit}"
    return f"{max(int(age_s), 0)} s"
