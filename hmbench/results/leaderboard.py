"""Markdown leaderboards of runs, laid out like the paper's Table 1, and the paper's own table.

Every function takes run.json documents (``results.load(dir).meta`` or
``RunWriter.run_meta``); the ``*_runs`` variants take several, as ``(tag, meta)`` pairs, and
put one leaderboard per dataset across them (``board.dataset_groups``). Each is a rendering of
``board.build``: one row per estimator that finished, sorted by weighted mean error (WME);
one column per ground-truth bin with ``mean ± std`` of the absolute error, in degrees per
``Δt``; then the WME with its bootstrap 95% interval, the bins it averages, coverage,
ms/pair and pairs/s, and, when a job of the table ran on several workers (``--executor
process|dask``), the wall throughput of its whole parallel estimate step. When the test
pairs leave bins empty, a notice above the table says the WME is not comparable with a
full run's. Jobs that failed, were skipped or interrupted are listed under the table with
their reason.

Besides what ``board`` reads, the report's header reads ``environment`` (see
``hmbench.engine.environment``), ``command``, ``seed``, ``created``/``finished`` and, per job,
``estimator_info`` (``version``, ``config`` and ``training``, the training profile of a
learned estimator).

With ``with_paper`` the report ends with the paper's own Table 1 as a separate, labelled
reference table: those numbers come from another dataset. Its rows are what the runs'
estimators declare (``Estimator.paper``, recorded per job as ``paper``), so the core knows no
estimator's paper row, and a third-party re-implementation of a paper method gets one too.
"""

from __future__ import annotations

import json
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hmbench.errors import HmbenchError
from hmbench.protocol import PAPER, PAPER_BIN_COUNTS, PAPER_CITATION, PAPER_LABEL, Protocol
from hmbench.results.board import Board, Source, build, grouped, jobs_of
from hmbench.results.board import DatasetGroup as DatasetGroup  # re-exported: where they were before board.py
from hmbench.results.board import dataset_groups as dataset_groups
from hmbench.results.board import dataset_labels as dataset_labels
from hmbench.results.cells import fmt_1dp, fmt_mae, fmt_quantity, fmt_wme
from hmbench.results.seeds import is_multi_seed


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


def markdown_table(run_meta: dict[str, Any], dataset: str, *, paired: bool | None = None) -> str:
    """The leaderboard of one dataset of one run as Markdown: units line, table, notes, unranked jobs."""
    return _markdown_board(build([(None, run_meta)], dataset, paired=paired))


def markdown_report(run_meta: dict[str, Any], *, with_paper: bool = False,
                    figures: Mapping[str, Sequence[FigureRef]] | None = None, paired: bool | None = None) -> str:
    """A whole run as Markdown: title, what makes it reproducible, then one table per dataset.

    Args:
        run_meta: the run.json document.
        with_paper: end with the paper's Table 1 as a labelled reference table.
        figures: figures to embed, by ``DatasetGroup.slug`` (see ``hmbench.figures``).
        paired: the "vs next" marks (``board.build``; None: for runs of several seeds).
    """
    return markdown_report_runs([(None, run_meta)], with_paper=with_paper, figures=figures, paired=paired)


def markdown_report_runs(sources: Sequence[Source], *, with_paper: bool = False,
                         figures: Mapping[str, Sequence[FigureRef]] | None = None,
                         paired: bool | None = None) -> str:
    """Several runs of one protocol as Markdown: one leaderboard per dataset across the runs.

    Args:
        sources: ``(tag, run.json document)`` pairs; with more than one, each row names its
            run's tag. Check protocols first with ``require_same_protocol``.
        with_paper, figures, paired: see ``markdown_report``.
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
    for group, board in grouped(sources, paired=paired):
        lines += [f"## {group.title}", ""]
        lines.append(_markdown_board(board))
        lines += _markdown_figures(figures.get(group.slug, ()))
    if with_paper:
        lines += ["", paper_table(sources, Protocol.from_dict(sources[0][1]["protocol"]))]
    return "\n".join(lines).rstrip("\n") + "\n"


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
        for job in jobs_of(meta):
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


def _markdown_board(board: Board) -> str:
    lines = [f"Absolute error in {board.unit}: `mean ± std` over the pairs in each ground-truth bin; "
             "(n) is the number of pairs in the bin. Sorted by WME.", ""]
    if board.empty_bins is not None:
        lines += [f"> **{board.empty_bins.headline}:** {board.empty_bins.detail(board.dataset)}", ""]
    if board.rows:
        lines.append(_md_row([c.header for c in board.columns]))
        lines.append("|" + "|".join([":---"] + ["---:"] * (len(board.columns) - 1)) + "|")
        lines.extend(_md_row([c.cell(row) for c in board.columns]) for row in board.rows)
        for note in board.notes:
            lines += ["", note.text]
        lines += _per_seed_table(board)
    else:
        lines.append("_No estimator finished on this dataset._")
    if board.unranked:
        lines += ["", "Not ranked:", ""]
        lines += [f"- `{u.name}`: {u.job.status} — {u.reason}" for u in board.unranked]
    return "\n".join(lines) + "\n"


def _per_seed_table(board: Board) -> list[str]:
    """Under a board with seed groups: each group's seeds, one row each, in the board's order."""
    groups = [row for row in board.rows if row.members]
    if not groups:
        return []
    lines = ["", "Per seed:", "", _md_row(["Estimator", "Seed", "WME [95% CI]", "MAE", "Coverage (%)", "pairs/s"]),
             "|:---|---:|---:|---:|---:|---:|"]
    for group in groups:
        lines += [_md_row([m.name, str(m.job.seed), fmt_wme(m.scores), fmt_mae(m.scores.mae_deg),
                           fmt_1dp(100.0 * m.scores.coverage), fmt_quantity(m.pairs_per_s)]) for m in group.members]
    return lines


def _markdown_figures(figures: Sequence[FigureRef]) -> list[str]:
    lines: list[str] = []
    for fig in figures:
        if fig.link is None:
            lines += [f"_Figure not drawn: {fig.caption}: {fig.note or 'no reason recorded'}._", ""]
            continue
        alt = fig.caption.replace("[", "(").replace("]", ")")
        lines += [f"![{alt}]({fig.link})", "", f"*{fig.caption}*" + (f" {fig.note}" if fig.note else ""), ""]
    return lines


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
    dirty = " (with uncommitted changes)" if env.get("git_dirty") else ""
    git = "not recorded" if not commit else f"`{commit}`{dirty}"

    items = [
        f"Date: {_known(run_meta.get('created'))} (finished {_known(run_meta.get('finished'))})",
        f"Command: `{command}`" if command else "Command: not recorded",
        _seed_item(run_meta),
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
    seeded = {job.estimator for job in jobs_of(run_meta) if job.seed is not None}
    for name, info in _estimator_infos(run_meta).items():
        item = f"Estimator `{name}`: version {_known(info.get('version'))}"
        if info.get("config"):
            config = {**info["config"], **({"seed": "each of the seeds"} if name in seeded else {})}
            item += f", config `{json.dumps(config, sort_keys=True)}`"
        if info.get("training"):
            item += f", training `{json.dumps(info['training'], sort_keys=True)}`"
        items.append(item)
    return items


def _seed_item(run_meta: dict[str, Any]) -> str:
    """The header's seed bullet: one seed (as it always read), or the seeds of ``--seeds``."""
    resamples = run_meta.get("bootstrap_resamples")
    resamples = f"; bootstrap resamples: {resamples}" if resamples else ""
    if not is_multi_seed(run_meta):
        return f"Seed: {_known(run_meta.get('seed'))}" + resamples
    listed = ", ".join(str(s) for s in run_meta["seeds"])
    ensemble = "; seed ensembles (`--ensemble`)" if run_meta.get("ensemble") else ""
    return (f"Seeds: {listed} (each learned estimator trained and scored once per seed){ensemble}; bootstrap seed "
            f"{_known(run_meta.get('seed'))}" + resamples)


def _estimator_infos(run_meta: dict[str, Any]) -> dict[str, dict[str, Any]]:
    infos: dict[str, dict[str, Any]] = {}
    for job in jobs_of(run_meta):
        if job.estimator_info:
            infos.setdefault(job.estimator, job.estimator_info)
    return infos


def _md_row(cells: list[str]) -> str:
    return "| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |"


def _known(value: Any) -> str:
    return "not recorded" if value is None else str(value)
