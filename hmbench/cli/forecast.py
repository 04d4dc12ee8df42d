"""How a run's forecast reads: one line before a run that trains, a table for ``--dry-run``."""

from __future__ import annotations

from rich.table import Table
from rich.text import Text

from hmbench.engine.costs import Forecast


def forecast_line(result: Forecast) -> str:
    """One line for the terminal: what trains, what is cached, and the expected time."""
    trains = result.trainings
    cached = [j for j in result.jobs if j.action == "cached"]
    total_s, known = result.total_s()
    parts = [f"{len(result.jobs)} job(s)"]
    if trains and result.seeds:
        parts.append(_seed_trainings(result))
    elif trains:
        names = ", ".join(sorted({j.estimator for j in trains}))
        parts.append(f"{len(trains)} train first ({names})")
    if cached:
        parts.append(f"{len(cached)} use a cached training")
    ensembles = [j for j in result.jobs if j.action == "ensemble"]
    if ensembles:
        parts.append(f"{len(ensembles)} seed ensemble(s), no training")
    skipped = [j for j in result.jobs if j.action == "skip"]
    if skipped:
        parts.append(f"{len(skipped)} skipped")
    untimed = sum(1 for j in result.jobs if j.action != "skip" and None in (j.fit_s, j.estimate_s))
    if known:
        when = f"expected time about {format_duration(total_s)}"
    elif total_s >= 1:
        when = f"expected time over {format_duration(total_s)}: {untimed} job(s) never timed on this machine"
    else:
        when = f"expected time unknown: {untimed} job(s) never timed on this machine"
    return "plan: " + ", ".join(parts) + f"; {when}"


def _seed_trainings(result: Forecast) -> str:
    """``"27 trainings, about 81 min (9 estimator(s) × seeds 0, 1, 2: ...)"``: every seed's training counted."""
    trains = result.trainings
    seeded = sorted({j.estimator for j in trains if j.seed is not None})
    once = sorted({j.estimator for j in trains if j.seed is None})
    fits = [j.fit_s for j in trains]
    known = [s for s in fits if s is not None]
    if len(known) == len(fits):
        when = f"about {format_duration(sum(known))}"
    else:
        when = f"{len(fits) - len(known)} never timed here" + (
            f", the others about {format_duration(sum(known))}" if known else "")
    listed = ", ".join(str(s) for s in result.seeds)
    what = [f"{len(seeded)} estimator(s) × seeds {listed}: {', '.join(seeded)}"] if seeded else []
    what += [f"once: {', '.join(once)}"] if once else []
    return f"{len(trains)} trainings, {when} ({'; '.join(what)})"


def forecast_table(result: Forecast) -> Table:
    """The forecast as a table: one row per job."""
    ensemble = ("ensemble: the median of its seeds' predictions (--ensemble), no training; "
                if any(j.action == "ensemble" for j in result.jobs) else "")
    table = Table(title=Text("hmbench run --dry-run: the plan"), caption=Text(
        "train: no fitted state in the cache, it trains first; cached: its fitted state is in the cache, or an "
        "earlier job of the run trains it; "
        f"{ensemble}times from rates measured on this machine, else the estimator's typical time scaled to this "
        "machine's speed"), caption_justify="left")
    for col in ("estimator", "dataset", "will", "fit", "estimate", "from"):
        table.add_column(Text(col), justify="right" if col in ("fit", "estimate") else "left", overflow="fold")
    for j in result.jobs:
        will = j.action if j.reason is None else f"{j.action}: {j.reason}"
        table.add_row(Text(j.name), Text(j.dataset), Text(will), Text(_cell(j.fit_s, j.action)),
                      Text(_cell(j.estimate_s, j.action)), Text(j.basis if j.action != "skip" else ""))
    return table


def _cell(seconds: float | None, action: str) -> str:
    if action == "skip":
        return ""
    return "?" if seconds is None else format_duration(seconds)


def format_duration(seconds: float) -> str:
    """``"45 s"``, ``"12 min"``, ``"1 h 05 min"``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    minutes = round(seconds / 60)
    return f"{minutes} min" if minutes < 60 else f"{minutes // 60} h {minutes % 60:02d} min"
