"""Leaderboards of runs, laid out like the paper's Table 1: Markdown for files, rich for the terminal.

Every function takes run.json documents (``results.load(dir).meta`` or
``RunWriter.run_meta``); the ``*_runs`` variants take several, as ``(tag, meta)`` pairs, and
put one leaderboard per dataset across them. One row per estimator that finished, sorted
by weighted mean error (WME); one column per ground-truth bin with ``mean ± std`` of the
absolute error, in degrees per ``Δt``; then the WME with its bootstrap 95% interval, the
bins it averages, coverage, ms/pair and pairs/s, and, when a job of the table ran on several
workers (``--executor process|dask``), the wall throughput of its whole parallel estimate
step. Jobs that failed, were skipped or interrupted are listed under the table with their
reason.

From a run document this reads ``protocol``, ``limit``, ``datasets[label]``
(``fingerprint``, ``version`` and ``dt_s`` when present), ``environment`` (see
``hmbench.environment``) and, per job, ``metrics`` (``Scores.to_dict()``), ``timing``
(``ms_per_pair_wall``, ``pairs_per_s``), ``tasks`` (``workers``, ``estimate_wall_s``,
``reused``) and ``estimator_info`` (``version``, ``config`` and ``training``, the training
profile of a learned estimator).

With ``with_paper`` the report ends with the paper's own Table 1 as a separate, labelled
reference table: those numbers come from another dataset. Its rows are what the runs'
estimators declare (``Estimator.paper``, recorded per job as ``paper``), so the core knows no
estimator's paper row, and a third-party re-implementation of a paper method gets one too.
"""

from __future__ import annotations

import json
import math
import re
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.table import Table
from rich.text import Text

from hmbench.errors import HmbenchError
from hmbench.results.metrics import Scores
from hmbench.results import JobResult
from hmbench.protocol import PAPER, PAPER_BIN_COUNTS, PAPER_CITATION, PAPER_LABEL, Protocol

MISSING = "–"

#: (tag, run.json document); tag None for a single run (rows are then not suffixed).
Source = tuple[str | None, dict[str, Any]]

@dataclass(frozen=True)
class FigureRef:
    """A figure a report embeds.

    Attributes:
        caption: what the figure shows (one sentence).
        link: path of the PNG relative to the report (forward slashes); None when the
            figure was not drawn.
        note: why it was not drawn, or a remark on how it was made.
    """

    caption: str
    link: str | None = None
    note: str | None = None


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


@dataclass
class _Board:
    """One dataset's leaderboard as strings, shared by the Markdown and rich renderings."""

    unit: str
    headers: list[str]
    rows: list[list[str]]
    notes: list[str]
    unranked: list[tuple[str, str, str]]  # estimator, status, reason


def markdown_table(run_meta: dict[str, Any], dataset: str) -> str:
    """The leaderboard of one dataset of one run as Markdown: units line, table, notes, unranked jobs."""
    return _markdown_board(_board([(None, run_meta)], dataset))


def rich_table(run_meta: dict[str, Any], dataset: str) -> Table:
    """The leaderboard of one dataset for the terminal, same columns as ``markdown_table``."""
    board = _board([(None, run_meta)], dataset)
    unranked = [f"not ranked: {name}: {status} — {reason}" for name, status, reason in board.unranked]
    caption = "\n".join((board.notes if board.rows else []) + unranked)
    table = Table(title=Text(f"{dataset}: absolute error, mean ± std, in {board.unit}"), caption=Text(caption),
                  caption_justify="left")
    for i, header in enumerate(board.headers):
        table.add_column(Text(header), justify="left" if i == 0 else "right")
    for row in board.rows:
        table.add_row(*(Text(cell) for cell in row))
    return table


def markdown_report(run_meta: dict[str, Any], *, with_paper: bool = False,
                    figures: Mapping[str, Sequence[FigureRef]] | None = None) -> str:
    """A whole run as Markdown: title, what makes it reproducible, then one table per dataset.

    Args:
        run_meta: the run.json document.
        with_paper: end with the paper's Table 1 as a labelled reference table.
        figures: figures to embed, by ``DatasetGroup.slug`` (see ``hmbench.figures``).
    """
    return markdown_report_runs([(None, run_meta)], with_paper=with_paper, figures=figures)


def markdown_report_runs(sources: Sequence[Source], *, with_paper: bool = False,
                         figures: Mapping[str, Sequence[FigureRef]] | None = None) -> str:
    """Several runs of one protocol as Markdown: one leaderboard per dataset across the runs.

    Args:
        sources: ``(tag, run.json document)`` pairs; with more than one, each row names its
            run's tag. Check protocols first with ``require_same_protocol``.
        with_paper, figures: see ``markdown_report``.
    """
    figures = figures or {}
    lines = ["# hmbench leaderboard", ""]
    for tag, meta in sources:
        status = meta.get("status")
        if status != "complete":
            which = "Run status" if tag is None else f"Run `{tag}` status"
            lines += [f"> {which}: **{status}**: jobs that failed, were skipped or were interrupted are listed as "
                      "not ranked under their dataset; jobs that never started are missing.", ""]
    lines += ["## Reproducibility", ""]
    for tag, meta in sources:
        if tag is not None:
            lines += [f"### Run `{tag}`", ""]
        lines += [*(f"- {item}" for item in _reproducibility(meta)), ""]
    for group in dataset_groups(sources):
        lines += [f"## {group.title}", ""]
        lines.append(_markdown_board(_board([sources[i] for i in group.members], group.label)))
        lines += _markdown_figures(figures.get(group.slug, ()))
    if with_paper:
        lines += ["", paper_table(sources, Protocol.from_dict(sources[0][1]["protocol"]))]
    return "\n".join(lines).rstrip("\n") + "\n"


def dataset_labels(run_meta: dict[str, Any]) -> list[str]:
    """Dataset labels: those described in the run, then any only its jobs name."""
    labels = list(run_meta.get("datasets") or {})
    for job in _jobs(run_meta):
        if job.dataset not in labels:
            labels.append(job.dataset)
    return labels


def dataset_groups(sources: Sequence[Source]) -> list[DatasetGroup]:
    """The leaderboards of ``sources``: one per dataset label, fingerprint and limit, in order of appearance."""
    groups: dict[tuple[Any, ...], DatasetGroup] = {}
    for i, (_, meta) in enumerate(sources):
        for label in dataset_labels(meta):
            fingerprint = _dataset_info(meta, label).get("fingerprint")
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


def require_same_protocol(runs: Sequence[tuple[Path, dict[str, Any]]]) -> Protocol:
    """The protocol all runs share; raises HmbenchError naming the first run.json that differs.

    Args:
        runs: ``(run.json path, run.json document)`` pairs.
    """
    (first_path, first_meta), *rest = runs
    protocol = Protocol.from_dict(first_meta["protocol"])
    for path, meta in rest:
        other = Protocol.from_dict(meta["protocol"])
        if other != protocol:
            raise HmbenchError(f"{path} was scored under another protocol than {first_path} "
                               f"({describe_protocol(other)} vs {describe_protocol(protocol)}); "
                               "its numbers do not compare",
                               hint="report or compare runs of one protocol (same --frame-step and --resolution)")
    return protocol


def describe_protocol(protocol: Protocol) -> str:
    """One line: frame step, resolution, stride and bin edges."""
    edges = ", ".join(f"{e:g}" for e in protocol.bin_edges_deg)
    return (f"Δt = {protocol.frame_step} frames, {protocol.width}×{protocol.height}, stride {protocol.pair_stride}, "
            f"bin edges [{edges}]°")


def paper_table(sources: Sequence[Source], protocol: Protocol | None = None) -> str:
    """The paper's Table 1 rows of the runs' estimators as a Markdown reference table, labelled as such.

    Args:
        sources: the runs whose jobs' ``paper`` records give the rows (one per Table 1 row,
            in the paper's order, naming the hmbench estimators that re-implement it).
        protocol: the protocol of the runs it is set beside; when it differs from the
            paper's, a line says how.
    """
    rows: dict[int, tuple[dict[str, Any], list[str]]] = {}
    for _, meta in sources:
        for job in _jobs(meta):
            if job.paper:
                names = rows.setdefault(int(job.paper["table_row"]), (job.paper, []))[1]
                if job.estimator not in names:
                    names.append(job.estimator)
    edges = PAPER.bin_edges_deg
    headers = ["Reported in the paper", *(f"{lo:g}-{hi:g} ({n})" for lo, hi, n in zip(edges[:-1], edges[1:],
                                                                                        PAPER_BIN_COUNTS)), "WME"]
    lines = ["## Reference: the paper's Table 1 (not hmbench results)", "",
             f"Numbers {PAPER_LABEL}. Source: {PAPER_CITATION}; the rows of the methods these runs re-implement "
             "(the hmbench estimator in brackets), in the paper's order. Absolute error `mean ± std` in degrees per "
             "5 frames (≈ 0.17 s), frames at 128×128, (n) test pairs per bin; the paper reports no overflow bin, "
             "interval, coverage or timing.", ""]
    if protocol is not None and protocol != PAPER:
        lines += [f"These runs use another protocol ({describe_protocol(protocol)}) than the paper "
                  f"({describe_protocol(PAPER)}).", ""]
    if not rows:
        return "\n".join([*lines, "_None of these estimators re-implements a method of the paper._"]) + "\n"
    lines.append(_md_row(headers))
    lines.append("|" + "|".join([":---"] + ["---:"] * (len(headers) - 1)) + "|")
    for _, (paper, names) in sorted(rows.items()):
        name = f"{paper['method']} (paper; {', '.join(f'`{n}`' for n in names)})"
        lines.append(_md_row([name, *(f"{m:.1f} ± {s:.1f}" for m, s in paper["per_bin_deg"]),
                              f"{paper['wme_deg']:.1f}"]))
    return "\n".join(lines) + "\n"


def _board(sources: Sequence[Source], dataset: str) -> _Board:
    protocol = Protocol.from_dict(sources[0][1]["protocol"])
    labels = protocol.bin_labels()
    jobs = [(tag, job) for tag, meta in sources for job in _jobs(meta) if job.dataset == dataset]
    ranked = [(tag, job, Scores.from_dict(job.metrics)) for tag, job in jobs if job.status == "ok" and job.metrics]
    ranked.sort(key=lambda r: (math.isnan(r[2].wme_deg), r[2].wme_deg, r[1].estimator, r[0] or ""))

    if ranked:  # every estimator of a group scores the same test pairs, so the counts agree
        first = ranked[0][2]
        counts = [b.count for b in first.per_bin] + [first.overflow.count]
        bin_headers = [f"{label} ({n})" for label, n in zip(labels, counts)]
    else:
        bin_headers = list(labels)
    bin_headers[-1] += " †"
    headers = ["Estimator", *bin_headers, "WME [95% CI]", "MAE", "Bins used", "Input frames", "Coverage (%)",
               "ms/pair", "pairs/s"]
    rows = [_row(_name(tag, job) + (" ‡" if job.raised_pairs else ""), job, scores) for tag, job, scores in ranked]
    parallel = any(_workers(job) > 1 for _, job, _ in ranked)
    if parallel:  # only then: for serial jobs pairs/s already is the throughput
        headers.append("wall pairs/s (workers)")
        for row, (_, job, scores) in zip(rows, ranked):
            row.append(_wall_throughput(job, scores.n))

    dt_s = next((d for _, meta in sources if (d := _dataset_info(meta, dataset).get("dt_s"))), None)
    unit = f"degrees per Δt = {protocol.frame_step} frames" + (f" ({dt_s:.3g} s)" if dt_s else "")
    notes = [f"† {labels[-1]}: pairs at or above {protocol.bin_edges_deg[-1]:g}° per Δt; reported, not in the WME.",
             "WME: mean of the per-bin mean errors over the non-empty bins (Bins used); 95% CI from a bootstrap "
             "stratified by bin. MAE: mean absolute error over all pairs, overflow included (on footage that is "
             "mostly still, as real recordings are, it is what a user meets). Coverage: share of pairs with an "
             "answer; the others are scored as 0. ms/pair: median over batches of wall time per pair; pairs/s: over the whole test split."]
    if parallel:
        notes.append("wall pairs/s (workers): for a job that ran on several workers (`--executor process|dask`), "
                     "its test pairs over the wall time of the whole parallel estimate step (the workers reading "
                     "their shards' pairs and estimating at once, and gathering the results), with the number of "
                     "workers; its ms/pair and pairs/s are then per worker, timed around the estimator's calls. "
                     "– for a job that ran on one worker (its pairs/s is its throughput) and for a resumed job "
                     "(the step's time covers only the shards it evaluated).")
    if any((job.input_frames or 2) > 2 for _, job, _ in ranked):
        notes.append(f"Input frames: frames an estimator sees per pair. The paper's methods see 2 (the two-frame "
                     f"track); clip estimators see all {protocol.frame_step + 1} frames from the first to the "
                     "second (the clip track): more input than the paper's methods had.")
    notes += [f"‡ {_name(tag, job)}: {job.raised_pairs['count']} pair(s) raised an error and count as unanswered "
              f"(the first, {job.raised_pairs['first_pair_id']}: {_first_line(job.raised_pairs['first_error'])})."
              for tag, job, _ in ranked if job.raised_pairs]
    elsewhere: dict[str, list[str]] = {}
    for tag, job, _ in ranked:
        if job.trained_on and job.trained_on != dataset:
            elsewhere.setdefault(job.trained_on, []).append(_name(tag, job))
    notes += [f"Trained on {source}'s train split (`--train-on`), not on {dataset}'s: "
              f"{', '.join(f'`{n}`' for n in names)}." for source, names in elsewhere.items()]
    unranked = [(_name(tag, job), job.status, _first_line(job.error)) for tag, job in jobs if job.status != "ok"]
    return _Board(unit=unit, headers=headers, rows=rows, notes=notes, unranked=unranked)


def _jobs(run_meta: dict[str, Any]) -> list[JobResult]:
    """The jobs of a run document, typed."""
    return [JobResult.from_json(job, f"results[{i}]") for i, job in enumerate(run_meta.get("results", []))]


def _name(tag: str | None, job: JobResult) -> str:
    return job.estimator + ("" if tag is None else f" ({tag})")


def _markdown_board(board: _Board) -> str:
    lines = [f"Absolute error in {board.unit}: `mean ± std` over the pairs in each ground-truth bin; "
             "(n) is the number of pairs in the bin. Sorted by WME.", ""]
    if board.rows:
        lines.append(_md_row(board.headers))
        lines.append("|" + "|".join([":---"] + ["---:"] * (len(board.headers) - 1)) + "|")
        lines.extend(_md_row(row) for row in board.rows)
        for note in board.notes:
            lines += ["", note]
    else:
        lines.append("_No estimator finished on this dataset._")
    if board.unranked:
        lines += ["", "Not ranked:", ""]
        lines += [f"- `{name}`: {status} — {reason}" for name, status, reason in board.unranked]
    return "\n".join(lines) + "\n"


def _markdown_figures(figures: Sequence[FigureRef]) -> list[str]:
    lines: list[str] = []
    for fig in figures:
        if fig.link is None:
            lines += [f"_Figure not drawn: {fig.caption}: {fig.note or 'no reason recorded'}._", ""]
            continue
        alt = fig.caption.replace("[", "(").replace("]", ")")
        lines += [f"![{alt}]({fig.link})", "", f"*{fig.caption}*" + (f" {fig.note}" if fig.note else ""), ""]
    return lines


def _row(name: str, job: JobResult, scores: Scores) -> list[str]:
    timing = job.timing or {}
    lo, hi = scores.wme_ci95_deg
    wme = _fmt_1dp(scores.wme_deg)
    if wme != MISSING and math.isfinite(lo) and math.isfinite(hi):
        wme += f" [{lo:.1f}, {hi:.1f}]"
    return [
        name,
        *(_fmt_bin(b.count, b.mae_deg, b.std_deg) for b in [*scores.per_bin, scores.overflow]),
        wme,
        _fmt_mae(scores.mae_deg),
        f"{scores.nonempty_bins}/{len(scores.per_bin)}",
        str(job.input_frames or 2),
        _fmt_1dp(100.0 * scores.coverage),
        _fmt_quantity(timing.get("ms_per_pair_wall")),
        _fmt_quantity(timing.get("pairs_per_s")),
    ]


def _workers(job: JobResult) -> int:
    """Workers the job's estimate step ran on (1 when not recorded)."""
    workers = (job.tasks or {}).get("workers")
    return int(workers) if isinstance(workers, (int, float)) and workers >= 1 else 1


def _wall_throughput(job: JobResult, n_pairs: int) -> str:
    """``"1530 (2)"``: test pairs per second of the whole parallel estimate step, and its workers; '–' for a
    job on one worker, a resumed one (its step evaluated only some shards) or one without the step's time."""
    tasks = job.tasks or {}
    wall_s = tasks.get("estimate_wall_s")
    workers = _workers(job)
    if workers <= 1 or tasks.get("reused") or not isinstance(wall_s, (int, float)) or wall_s <= 0:
        return MISSING
    return f"{_fmt_quantity(n_pairs / wall_s)} ({workers})"


def _reproducibility(run_meta: dict[str, Any]) -> list[str]:
    """The header bullets of ``markdown_report``; absent fields read 'not recorded'."""
    env = run_meta.get("environment") or {}
    versions = env.get("versions") or {}
    protocol = Protocol.from_dict(run_meta["protocol"])
    labels = protocol.bin_labels()
    command = run_meta.get("command")
    if isinstance(command, list):
        command = shlex.join(command)
    commit = env.get("git_commit")
    git = "not recorded" if not commit else f"`{commit}`" + (" (with uncommitted changes)" if env.get("git_dirty") else "")

    items = [
        f"Date: {_known(run_meta.get('created'))} (finished {_known(run_meta.get('finished'))})",
        f"Command: `{command}`" if command else "Command: not recorded",
        f"Seed: {_known(run_meta.get('seed'))}"
        + (f"; bootstrap resamples: {run_meta['bootstrap_resamples']}" if run_meta.get("bootstrap_resamples") else ""),
        f"Protocol: Δt = {protocol.frame_step} frames, frames resized to {protocol.width}×{protocol.height}, "
        f"pair stride {protocol.pair_stride}; ground-truth bins {', '.join(labels[:-1])} and {labels[-1]} "
        "(overflow, not in the WME); speeds and errors in degrees per Δt",
    ]
    if run_meta.get("limit") is not None:
        items.append(f"Limit: first {run_meta['limit']} pairs per split (`--limit`), not the full dataset")
    for label, info in (run_meta.get("datasets") or {}).items():
        items.append(f"Dataset `{label}`: fingerprint `{_known(info.get('fingerprint'))}`, "
                     f"version {_known(info.get('version'))}")
    items += [
        ("Software: " + ", ".join(f"{name} {_known(v)}" for name, v in versions.items())) if versions
        else "Software: not recorded",
        f"Git commit: {git}",
        f"CPU: {_known(env.get('cpu_model'))}, {_known(env.get('logical_cpus'))} logical CPUs; "
        f"torch threads {_known(env.get('torch_threads'))}, OpenCV threads {_known(env.get('opencv_threads'))}; "
        f"{_known(env.get('platform'))}, host {_known(env.get('hostname'))}",
    ]
    for name, info in _estimator_infos(run_meta).items():
        item = f"Estimator `{name}`: version {_known(info.get('version'))}"
        if info.get("config"):
            item += f", config `{json.dumps(info['config'], sort_keys=True)}`"
        if info.get("training"):
            item += f", training `{json.dumps(info['training'], sort_keys=True)}`"
        items.append(item)
    return items


def _estimator_infos(run_meta: dict[str, Any]) -> dict[str, dict[str, Any]]:
    infos: dict[str, dict[str, Any]] = {}
    for job in _jobs(run_meta):
        if job.estimator_info:
            infos.setdefault(job.estimator, job.estimator_info)
    return infos


def _dataset_info(run_meta: dict[str, Any], label: str) -> dict[str, Any]:
    return (run_meta.get("datasets") or {}).get(label) or {}


def _md_row(cells: list[str]) -> str:
    return "| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |"


def _fmt_mae(mae_deg: float) -> str:
    """Two decimals below 10° per Δt: still footage is told apart in hundredths of a degree."""
    if not math.isfinite(mae_deg):
        return MISSING
    return f"{mae_deg:.2f}" if mae_deg < 10 else f"{mae_deg:.1f}"


def _fmt_bin(count: int, mae_deg: float, std_deg: float) -> str:
    return MISSING if count == 0 else f"{mae_deg:.1f} ± {std_deg:.1f}"


def _fmt_1dp(value: float) -> str:
    return f"{value:.1f}" if math.isfinite(value) else MISSING


def _fmt_quantity(value: float | None) -> str:
    """Three significant digits below 100, whole numbers above; '–' when unknown."""
    if value is None or not math.isfinite(value):
        return MISSING
    return f"{value:.0f}" if abs(value) >= 100 else f"{value:.3g}"


def _first_line(text: str | None) -> str:
    return text.strip().splitlines()[0] if text and text.strip() else "no reason recorded"


def _known(value: Any) -> str:
    return "not recorded" if value is None else str(value)
