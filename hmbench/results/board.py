"""One dataset's leaderboard as data: the rows that every rendering draws from.

``build(sources, dataset)`` reads run.json documents and returns a ``Board``: the ranked
rows (numbers, not strings: a ``Row`` keeps the job and its ``Scores``), the jobs that were
not ranked, the columns (``Column``: header, cell text, and the group the terminal may
leave out), the notes under the table and the empty-bins notice. The Markdown leaderboard
(``leaderboard``), the fitted terminal table and plain text (``terminal``) and JSON and CSV
(``exports``) are renderings of it.

From a run document this reads ``protocol``, ``limit``, ``datasets[label]``
(``fingerprint``, ``dt_s``) and, per job, ``metrics`` (``Scores.to_dict()``), ``timing``
(``ms_per_pair_wall``, ``pairs_per_s``), ``tasks`` (``workers``, ``estimate_wall_s``,
``reused``), ``input_frames``, ``raised_pairs`` and ``trained_on``.

Sources are ``(tag, meta)`` pairs; tag None for a single run (rows are then not suffixed).
Leaderboards group the jobs of several runs by dataset label, fingerprint and limit
(``dataset_groups``): runs scored the same pairs only when all three agree.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

from hmbench.protocol import Protocol
from hmbench.results import JobResult, seeds
from hmbench.results.cells import (  # noqa: F401
    MISSING,
    first_line,
    fmt_1dp,
    fmt_bin,
    fmt_mae,
    fmt_quantity,
    fmt_spread,  # (re-exported: where they were before cells.py)
    fmt_wme,
)
from hmbench.results.metrics import BinError, Scores
from hmbench.results.paired import PairedDiff, comparisons_of, next_mark, paired_note

#: (tag, run.json document); tag None for a single run (rows are then not suffixed).
Source = tuple[str | None, dict[str, Any]]
#: The group of the columns a terminal table always shows.
KEY = "key"
#: The groups of columns it may leave out, most important first: a group is shown whole or not at all.
OPTIONAL_GROUPS = ("bins", "wall pairs/s", "ms/pair", "input frames", "bins used")


@dataclass
class DatasetGroup:
    """The jobs one leaderboard ranks: one dataset label, fingerprint and pair limit.

    Runs scored the same pairs only when all three agree, so rows from runs that differ in
    any of them go to separate leaderboards.

    Attributes:
        label: the dataset label (``synthetic``, ``recording:/data/x``).
        fingerprint: the dataset's fingerprint as recorded, or None.
        limit: the runs' ``--limit`` (pairs per split), or None.
        members: indices into the sources that scored this dataset.
        slug: file-name-safe and unique among the groups; names the group's figures.
        title: the section heading.
    """

    label: str
    fingerprint: str | None
    limit: int | None
    members: list[int] = field(default_factory=list)
    slug: str = ""
    title: str = ""


@dataclass(frozen=True)
class Row:
    """One ranked estimator: its job as run.json records it and its scores (degrees per Δt).

    Attributes:
        name: as the tables show it: the job's label (the estimator, ``(seed N)``,
            ``(median of K seeds)``) or a seed group's name (``(mean of K seeds)``), `` (tag)``
            with several runs, `` ‡`` when pairs raised.
        run: the run's tag, or None for a single run.
        job: the job; for a seed group, its first seed's (input frames, training) with the median
            of its seeds' timings.
        scores: its scores.
        key: what run.json's ``comparisons`` call it (the label, or the seed group's name).
        members: a seed group's rows of each seed, seeds ascending; () for one job.
        next_diff: with paired marks, the paired comparison with the next row (None for the
            last, or one not compared).
    """

    name: str
    run: str | None
    job: JobResult
    scores: Scores
    key: str = ""
    members: tuple[Row, ...] = ()
    next_diff: PairedDiff | None = None

    @property
    def raised(self) -> bool:
        """Whether pairs of its job (or of any of its seeds) raised and count as unanswered."""
        return any(j.raised_pairs for j in [self.job, *(m.job for m in self.members)])

    def spread(self, metric: str) -> tuple[float, float, float] | None:
        """A seed group's (standard deviation, min, max) over its seeds of ``"wme"`` or ``"mae"``; None otherwise."""
        values = [m.scores.wme_deg if metric == "wme" else m.scores.mae_deg for m in self.members]
        return seeds.spread(values)

    @property
    def bins(self) -> list[BinError]:
        """The protocol's bins, then the overflow."""
        return [*self.scores.per_bin, self.scores.overflow]

    @property
    def input_frames(self) -> int:
        return self.job.input_frames or 2

    @property
    def ms_per_pair(self) -> float | None:
        return _number((self.job.timing or {}).get("ms_per_pair_wall"))

    @property
    def pairs_per_s(self) -> float | None:
        return _number((self.job.timing or {}).get("pairs_per_s"))

    @property
    def workers(self) -> int:
        """Workers the job's estimate step ran on (1 when not recorded)."""
        workers = (self.job.tasks or {}).get("workers")
        return int(workers) if isinstance(workers, (int, float)) and workers >= 1 else 1

    @property
    def wall_pairs_per_s(self) -> float | None:
        """Test pairs per second of the whole parallel estimate step; None for a job on one worker, a
        resumed one (its step evaluated only some shards) or one without the step's time."""
        tasks = self.job.tasks or {}
        wall_s = tasks.get("estimate_wall_s")
        if self.workers <= 1 or tasks.get("reused") or not isinstance(wall_s, (int, float)) or wall_s <= 0:
            return None
        return self.scores.n / wall_s


@dataclass(frozen=True)
class Unranked:
    """A job that failed, was skipped or interrupted: listed under the table with its reason."""

    name: str
    run: str | None
    job: JobResult

    @property
    def reason(self) -> str:
        return first_line(self.job.error)


@dataclass(frozen=True)
class Column:
    """A column of the leaderboard: its header, the text of its cell in a row, and its group; ``narrow``,
    where given, is the cell on several lines for a column narrower than its cells."""

    header: str
    group: str
    cell: Callable[[Row], str]
    narrow: Callable[[Row], str] | None = None


@dataclass(frozen=True)
class Note:
    """A line under the table: ``text`` for the Markdown leaderboard, ``short`` for the terminal;
    ``group`` is the column group it explains (None: about the table as a whole)."""

    text: str
    short: str
    group: str | None = None


@dataclass(frozen=True)
class EmptyBins:
    """The protocol's bins (overflow excluded) that a dataset's test pairs leave empty.

    A WME averages the non-empty bins only, so one over a few slow bins is not comparable
    with a full run's.

    Attributes:
        empty: labels of the empty bins; bins: labels of all of them.
        last_edge_deg: the last bin edge, degrees per Δt.
        limit: the run's ``--limit``, or None.
    """

    empty: tuple[str, ...]
    bins: tuple[str, ...]
    last_edge_deg: float
    limit: int | None

    headline: ClassVar[str] = "WME not comparable with a full run's"

    def what(self) -> str:
        """``"9 of the 10 bins below 50° per Δt empty (5-10, ...)"``."""
        return (f"{len(self.empty)} of the {len(self.bins)} bins below {self.last_edge_deg:g}° per Δt empty "
                f"({', '.join(self.empty)})")

    def advice(self) -> str:
        """What to do about it."""
        if self.limit is not None:
            return (f"run without --limit (--limit {self.limit} scored the first {self.limit} pairs per split), "
                    "or on a dataset whose test pairs reach every bin")
        return "score a dataset whose test pairs reach every bin"

    def detail(self, dataset: str) -> str:
        """What the notice says after its headline."""
        used = len(self.bins) - len(self.empty)
        return (f"the test pairs of {dataset} leave {self.what()}, so the WMEs here average {used} "
                f"bin{'' if used == 1 else 's'}. To compare, {self.advice()}.")

    def notice(self, dataset: str) -> str:
        """The notice the terminal table and the Markdown leaderboard show, once per dataset."""
        return f"{self.headline}: {self.detail(dataset)}"


@dataclass
class Board:
    """One dataset's leaderboard as data.

    Attributes:
        dataset: the dataset label.
        protocol: the runs' protocol.
        unit: ``degrees per Δt = 5 frames (0.167 s)``.
        limit: the runs' ``--limit``, or None.
        rows: the ranked jobs, best WME first.
        unranked: the jobs that did not finish.
        columns: the columns in table order, every group.
        notes: the lines under the table.
        empty_bins: the bins the test pairs leave empty, or None when none is (or nothing ranked).
        paired: whether the rows carry the paired "vs next" mark (``Row.next_diff``).
    """

    dataset: str
    protocol: Protocol
    unit: str
    limit: int | None
    rows: list[Row]
    unranked: list[Unranked]
    columns: list[Column]
    notes: list[Note]
    empty_bins: EmptyBins | None
    paired: bool = False

    @property
    def bin_counts(self) -> list[int] | None:
        """Test pairs per bin, overflow last; None when nothing was ranked. Every estimator of a
        board scores the same test pairs, so the first row's counts are everyone's."""
        return [b.count for b in self.rows[0].bins] if self.rows else None


def build(sources: Sequence[Source], dataset: str, *, paired: bool | None = None) -> Board:
    """The leaderboard of ``dataset`` across ``sources`` (one protocol: the first's).

    ``paired``: mark whether each row differs from the next (run.json's ``comparisons``); None:
    only for runs of several seeds, so that a one-seed run's board stays as it always was.
    """
    protocol = Protocol.from_dict(sources[0][1]["protocol"])
    limit = sources[0][1].get("limit")
    jobs = [(tag, job) for tag, meta in sources for job in jobs_of(meta) if job.dataset == dataset]
    rows = _ranked_rows(sources, dataset, jobs)
    if paired is None:
        paired = any(seeds.is_multi_seed(meta) for _, meta in sources)
    if paired:
        rows = _with_next_diffs(sources, dataset, rows)
    dt_s = next((d for _, meta in sources if (d := dataset_info(meta, dataset).get("dt_s"))), None)
    unit = f"degrees per Δt = {protocol.frame_step} frames" + (f" ({dt_s:.3g} s)" if dt_s else "")
    parallel = any(r.workers > 1 for r in rows)  # only then: for serial jobs pairs/s already is the throughput
    counts = [b.count for b in rows[0].bins] if rows else None
    return Board(dataset=dataset, protocol=protocol, unit=unit, limit=limit, rows=rows,
                 unranked=[Unranked(run_name(tag, job), tag, job) for tag, job in jobs if job.status != "ok"],
                 columns=_columns(protocol, counts, parallel, any(r.members for r in rows), paired),
                 notes=_notes(protocol, dataset, rows, parallel) + _seed_notes(sources, jobs, rows, paired),
                 empty_bins=None if counts is None else empty_bins(protocol, counts[:-1], limit), paired=paired)


def _ranked_rows(sources: Sequence[Source], dataset: str, jobs: list[tuple[str | None, JobResult]]) -> list[Row]:
    """The finished jobs as rows, best WME first; a learned estimator's seeds as one row of their seed group."""
    rows: list[Row] = []
    grouped: set[tuple[str | None, str]] = set()
    finished = {(tag, job.label): job for tag, job in jobs if job.status == "ok" and job.metrics}
    for tag, meta in sources:
        for group in seeds.groups_of(meta, dataset):
            members = [Row(run_name(tag, job), tag, job, Scores.from_dict(job.metrics or {}), job.label)
                       for label in group.jobs if (job := finished.get((tag, label))) is not None]
            if not members:
                continue
            grouped |= {(tag, label) for label in group.jobs}
            first = replace(members[0].job, timing=seeds.median_timing([m.job for m in members]))
            row = Row(group.name + ("" if tag is None else f" ({tag})"), tag, first, group.scores, group.name,
                      tuple(members))
            rows.append(replace(row, name=row.name + (" ‡" if row.raised else "")))
    rows += [Row(run_name(tag, job) + (" ‡" if job.raised_pairs else ""), tag, job, Scores.from_dict(job.metrics or {}),
                 job.label) for (tag, label), job in finished.items() if (tag, label) not in grouped]
    return sorted(rows, key=lambda r: (math.isnan(r.scores.wme_deg), r.scores.wme_deg, r.key, r.run or ""))


def _with_next_diffs(sources: Sequence[Source], dataset: str, rows: list[Row]) -> list[Row]:
    """``rows`` with each one's paired comparison with the next row of the same run, where recorded."""
    recorded = {tag: comparisons_of(meta, dataset) for tag, meta in sources}
    out: list[Row] = []
    for row, below in zip(rows, [*rows[1:], None]):
        diff = None if below is None or below.run != row.run else recorded[row.run].get((row.key, below.key))
        out.append(replace(row, next_diff=diff))
    return out


def empty_bins(protocol: Protocol, counts: Sequence[int], limit: int | None) -> EmptyBins | None:
    """The empty bins among ``counts`` (test pairs per bin, overflow excluded), or None when none is."""
    labels = protocol.bin_labels()[:-1]
    empty = tuple(label for label, n in zip(labels, counts) if n == 0)
    return EmptyBins(empty, tuple(labels), protocol.bin_edges_deg[-1], limit) if empty else None


def run_empty_bins(run_meta: dict[str, Any], dataset: str) -> tuple[EmptyBins | None, tuple[str, ...]]:
    """The empty bins of ``dataset`` in a run and the labels of its non-empty ones (both from its
    first ok job); ``(None, ())`` when no job of the dataset finished."""
    protocol = Protocol.from_dict(run_meta["protocol"])
    for job in jobs_of(run_meta):
        if job.dataset == dataset and job.status == "ok" and job.metrics:
            counts = [b.count for b in Scores.from_dict(job.metrics).per_bin]
            nonempty = tuple(label for label, n in zip(protocol.bin_labels(), counts) if n > 0)
            return empty_bins(protocol, counts, run_meta.get("limit")), nonempty
    return None, ()


def _columns(protocol: Protocol, counts: list[int] | None, parallel: bool, seeded: bool, paired: bool
             ) -> list[Column]:
    labels = protocol.bin_labels()
    headers = labels if counts is None else [f"{label} ({n})" for label, n in zip(labels, counts)]
    headers[-1] += " †"
    columns = [Column("Estimator", KEY, lambda r: r.name)]
    columns += [Column(header, "bins", _bin_cell(i)) for i, header in enumerate(headers)]
    columns += [
        Column("WME [95% CI]", KEY, lambda r: fmt_wme(r.scores), lambda r: fmt_wme(r.scores).replace(" [", "\n[")),
        *([Column("vs next", KEY, lambda r: next_mark(r.next_diff))] if paired else []),
        Column("MAE", KEY, lambda r: fmt_mae(r.scores.mae_deg)),
        *([Column("WME spread", KEY, lambda r: fmt_spread(r.spread("wme"))),
           Column("MAE spread", KEY, lambda r: fmt_spread(r.spread("mae"), ".2f"))] if seeded else []),
        Column("Bins used", "bins used", lambda r: f"{r.scores.nonempty_bins}/{len(r.scores.per_bin)}"),
        Column("Input frames", "input frames", lambda r: str(r.input_frames)),
        Column("Coverage (%)", KEY, lambda r: fmt_1dp(100.0 * r.scores.coverage)),
        Column("ms/pair", "ms/pair", lambda r: fmt_quantity(r.ms_per_pair)),
        Column("pairs/s", KEY, lambda r: fmt_quantity(r.pairs_per_s)),
    ]
    if parallel:
        columns.append(Column("wall pairs/s (workers)", "wall pairs/s", fmt_wall_throughput))
    return columns


def _bin_cell(i: int) -> Callable[[Row], str]:
    """The cell of bin ``i`` (the overflow is the last)."""
    return lambda row: fmt_bin(row.bins[i])


def _notes(protocol: Protocol, dataset: str, rows: list[Row], parallel: bool) -> list[Note]:
    overflow = protocol.bin_labels()[-1]
    last = protocol.bin_edges_deg[-1]
    dagger = f"† {overflow}: pairs at or above {last:g}° per Δt; reported, not in the WME."
    notes = [
        Note(dagger, dagger, "bins"),
        Note("WME: mean of the per-bin mean errors over the non-empty bins (Bins used); 95% CI from a bootstrap "
             "stratified by bin. MAE: mean absolute error over all pairs, overflow included (on footage that is "
             "mostly still, as real recordings are, it is what a user meets). Coverage: share of pairs with an "
             "answer; the others are scored as 0. ms/pair: median over batches of wall time per pair; pairs/s: "
             "over the whole test split.",
             "WME: mean of the per-bin mean errors over the non-empty bins, 95% CI by bootstrap; MAE: over all "
             "pairs; Coverage: pairs answered (the others scored as 0); pairs/s: over the whole test split."),
    ]
    if parallel:
        notes.append(Note(
            "wall pairs/s (workers): for a job that ran on several workers (`--executor process|dask`), its test "
            "pairs over the wall time of the whole parallel estimate step (the workers reading their shards' pairs "
            "and estimating at once, and gathering the results), with the number of workers; its ms/pair and "
            "pairs/s are then per worker, timed around the estimator's calls. – for a job that ran on one worker "
            "(its pairs/s is its throughput) and for a resumed job (the step's time covers only the shards it "
            "evaluated).",
            "wall pairs/s (workers): test pairs over the wall time of a job's whole parallel estimate step; its "
            "ms/pair and pairs/s are then per worker.", "wall pairs/s"))
    if any(r.input_frames > 2 for r in rows):
        notes.append(Note(
            f"Input frames: frames an estimator sees per pair. The paper's methods see 2 (the two-frame track); "
            f"clip estimators see all {protocol.frame_step + 1} frames from the first to the second (the clip "
            "track): more input than the paper's methods had.",
            f"Input frames: clip estimators see all {protocol.frame_step + 1} frames of a pair, more input than "
            "the paper's methods (2).", "input frames"))
    for job, tag in [(j, r.run) for r in rows for j in ([m.job for m in r.members] or [r.job])]:
        if job.raised_pairs:
            raised = job.raised_pairs
            text = (f"‡ {run_name(tag, job)}: {raised['count']} pair(s) raised an error and count as unanswered "
                    f"(the first, {raised['first_pair_id']}: {first_line(raised['first_error'])}).")
            notes.append(Note(text, text))
    elsewhere: dict[str, list[str]] = {}
    for r in rows:
        if r.job.trained_on and r.job.trained_on != dataset:
            elsewhere.setdefault(r.job.trained_on, []).append(run_name(r.run, r.job))
    for source, names in elsewhere.items():
        text = (f"Trained on {source}'s train split (`--train-on`), not on {dataset}'s: "
                f"{', '.join(f'`{n}`' for n in names)}.")
        notes.append(Note(text, text))
    return notes


def _seed_notes(sources: Sequence[Source], jobs: list[tuple[str | None, JobResult]], rows: list[Row],
                paired: bool) -> list[Note]:
    """The notes of a board with seeds (groups, ensembles, estimators run once) and paired marks."""
    notes: list[Note] = []
    if any(r.members for r in rows):
        listed = next(m["seeds"] for _, m in sources if seeds.is_multi_seed(m))
        notes.append(Note(*seeds.seeds_note(listed)))
    if any(r.job.ensemble for r in rows):
        notes.append(Note(*seeds.ensemble_note()))
    once = list(dict.fromkeys(name for tag, meta in sources
                              for name in seeds.run_once(meta, [job for t, job in jobs if t == tag])))
    if once:
        notes.append(Note(*seeds.run_once_note(once)))
    if paired and len(rows) > 1:
        notes.append(Note(*paired_note(any(r.members for r in rows))))
    return notes


def dataset_labels(run_meta: dict[str, Any]) -> list[str]:
    """Dataset labels: those described in the run, then any only its jobs name."""
    labels = list(run_meta.get("datasets") or {})
    for job in jobs_of(run_meta):
        if job.dataset not in labels:
            labels.append(job.dataset)
    return labels


def dataset_groups(sources: Sequence[Source]) -> list[DatasetGroup]:
    """The leaderboards of ``sources``: one per dataset label, fingerprint and limit, in order of appearance."""
    groups: dict[tuple[Any, ...], DatasetGroup] = {}
    for i, (_, meta) in enumerate(sources):
        for label in dataset_labels(meta):
            fingerprint = dataset_info(meta, label).get("fingerprint")
            limit = meta.get("limit")
            group = groups.setdefault((label, fingerprint, limit), DatasetGroup(label, fingerprint, limit))
            group.members.append(i)
    labels = [g.label for g in groups.values()]
    slugs: set[str] = set()
    for n, group in enumerate(groups.values()):
        details = [f"fingerprint `{group.fingerprint}`"] if group.fingerprint else []
        if group.limit is not None:
            details.append(f"first {group.limit} pairs per split")
        group.title = group.label + (f" ({', '.join(details)})" if details else "")
        slug = re.sub(r"[^A-Za-z0-9._-]+", "_", str(group.label)).strip("._") or "dataset"
        if labels.count(group.label) > 1 or slug in slugs:
            slug += f"-{n + 1}"
        slugs.add(slug)
        group.slug = slug
    return list(groups.values())


def grouped(sources: Sequence[Source], *, paired: bool | None = None) -> list[tuple[DatasetGroup, Board]]:
    """Every leaderboard of ``sources`` with its group, in ``dataset_groups`` order (``paired``: see ``build``)."""
    return [(group, build([sources[i] for i in group.members], group.label, paired=paired))
            for group in dataset_groups(sources)]


def jobs_of(run_meta: dict[str, Any]) -> list[JobResult]:
    """The jobs of a run document, typed."""
    return [JobResult.from_json(job, f"results[{i}]") for i, job in enumerate(run_meta.get("results", []))]


def run_name(tag: str | None, job: JobResult) -> str:
    """The job's label (``JobResult.label``), with `` (tag)`` when rows come from several runs."""
    return job.label + ("" if tag is None else f" ({tag})")


def dataset_info(run_meta: dict[str, Any], label: str) -> dict[str, Any]:
    """What the run recorded of a dataset (``fingerprint``, ``version``, ``dt_s``); {} when nothing."""
    info = (run_meta.get("datasets") or {}).get(label)
    return info if isinstance(info, dict) else {}


def fmt_wall_throughput(row: Row) -> str:
    """``"1530 (2)"``: the parallel step's pairs/s and its workers; '–' where ``Row.wall_pairs_per_s`` is None."""
    wall = row.wall_pairs_per_s
    return MISSING if wall is None else f"{fmt_quantity(wall)} ({row.workers})"


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None
