"""Leaderboards for scripts: JSON (one object per leaderboard) and CSV (one row per estimator x dataset).

Both are renderings of ``board.build`` with the numbers as run.json records them (not the
tables' rounded text). Units are in the field names: errors in degrees per Δt (``_deg``),
``coverage_pct`` in percent, ``ms_per_pair`` (median over batches of wall time per pair),
``pairs_per_s`` (over the whole test split), ``wall_pairs_per_s`` (the whole parallel
estimate step of a job on several ``workers``; null otherwise). A missing value is null in
JSON and an empty cell in CSV.

JSON: a list with one object per leaderboard (dataset, fingerprint and ``--limit``, as
``board.dataset_groups`` groups them): ``dataset``, ``fingerprint``, ``limit``, ``unit``,
``frame_step``, ``bins`` (``label``, ``lo_deg``, ``hi_deg``, ``count``; the overflow bin last,
``hi_deg`` null), ``empty_bins`` and ``empty_bin_labels`` (the protocol's bins below the last
edge that hold no test pair), ``comparable`` (false when any is empty: the WME is then not
comparable with a full run's) and ``rows``: the ranked jobs, best WME first, then the jobs that
did not finish (``status`` and ``reason``, values null). A row's ``per_bin`` and ``overflow``
hold each bin's ``count``, ``mae_deg`` and ``std_deg``.

A leaderboard of a run of several seeds (``--seeds``) adds to each row ``SEED_FIELDS``:
``kind`` (``seed group``, ``ensemble``, ``run once``, or ``seed`` for one seed's own job),
``seed``, ``seeds`` (a group's or an ensemble's seeds) and the seeds' ``wme_sd_deg`` (standard
deviation, n − 1), ``wme_min_deg``, ``wme_max_deg`` and the same of ``mae``; a seed group's
JSON row holds its seeds' rows in ``per_seed``, and in CSV they follow it as rows of their own
(``kind`` seed, no ``rank``). With the paired marks (``board.build``'s ``paired``), each row
adds ``PAIRED_FIELDS``: ``differs_from_next`` and the WME difference to the next row with its
paired 95% interval (null for the last row).

CSV: the same row fields, each leaderboard's ``dataset``, ``fingerprint``, ``limit`` and
``empty_bins`` first, and ``per_bin``/``overflow`` flattened to ``bin_<lo>_<hi>_count``,
``bin_<lo>_<hi>_mae_deg``, ``bin_<lo>_<hi>_std_deg`` (``0-5`` -> ``bin_0_5_...``, a decimal
point as ``p``) and ``overflow_count``, ``overflow_mae_deg``, ``overflow_std_deg``.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
from collections.abc import Sequence
from typing import Any

from hmbench.files import json_safe
from hmbench.results.board import Board, DatasetGroup, Row, Source, grouped
from hmbench.results.metrics import BinError
from hmbench.results.store import JobResult

#: A row's fields, in order (``per_bin`` and ``overflow`` flattened in CSV).
ROW_FIELDS = ("estimator", "run", "status", "reason", "rank", "wme_deg", "wme_ci95_lo_deg", "wme_ci95_hi_deg",
              "mae_deg", "coverage_pct", "bins_used", "bins_total", "input_frames", "ms_per_pair", "pairs_per_s",
              "wall_pairs_per_s", "workers", "pairs", "raised_pairs")
#: A row's fields on a board of several seeds.
SEED_FIELDS = ("kind", "seed", "seeds", "wme_sd_deg", "wme_min_deg", "wme_max_deg", "mae_sd_deg", "mae_min_deg",
               "mae_max_deg")
#: A row's fields on a board with paired marks.
PAIRED_FIELDS = ("differs_from_next", "next_wme_diff_deg", "next_wme_diff_ci95_lo_deg", "next_wme_diff_ci95_hi_deg")
#: The leaderboard's fields each CSV row starts with.
GROUP_FIELDS = ("dataset", "fingerprint", "limit", "empty_bins")
_BIN_KEYS = ("count", "mae_deg", "std_deg")


def to_json(sources: Sequence[Source], *, paired: bool | None = None) -> str:
    """Every leaderboard of ``sources`` as a JSON list (see the module's docstring; ``paired``: ``board.build``'s)."""
    return json.dumps([board_record(group, board) for group, board in grouped(sources, paired=paired)], indent=2,
                      ensure_ascii=False) + "\n"


def to_csv(sources: Sequence[Source], *, paired: bool | None = None) -> str:
    """Every leaderboard of ``sources`` as CSV, one row per estimator x dataset (and per seed)."""
    rows: list[dict[str, Any]] = []
    bin_fields: list[str] = []
    extra: list[str] = []
    for group, board in grouped(sources, paired=paired):
        record = board_record(group, board)
        head = {name: record[name] for name in GROUP_FIELDS}
        rows += [{**head, **_flat(row, board)} for ranked in record["rows"]
                 for row in [ranked, *ranked.get("per_seed", ())]]
        bin_fields = [f"{name}_{key}" for name in _bin_names(board) for key in _BIN_KEYS]  # one protocol
        extra += [f for f in _extra_fields(board) if f not in extra]
    fields = [*GROUP_FIELDS, *ROW_FIELDS, *extra, *bin_fields]
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=fields, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    return text.getvalue()


def board_record(group: DatasetGroup, board: Board) -> dict[str, Any]:
    """One leaderboard as a JSON-safe object (see the module's docstring)."""
    counts = board.bin_counts
    labels = board.protocol.bin_labels()
    edges = board.protocol.bin_edges_deg
    bins = [{"label": label, "lo_deg": lo, "hi_deg": hi, "count": None if counts is None else counts[i]}
            for i, (label, lo, hi) in enumerate(zip(labels, edges, [*edges[1:], None]))]
    empty = list(board.empty_bins.empty) if board.empty_bins is not None else []
    record: dict[str, Any] = json_safe({
        "dataset": board.dataset, "fingerprint": group.fingerprint, "limit": group.limit, "unit": board.unit,
        "frame_step": board.protocol.frame_step, "bins": bins, "empty_bins": len(empty), "empty_bin_labels": empty,
        "comparable": board.empty_bins is None, "rows": rows(board),
    })
    return record


def rows(board: Board) -> list[dict[str, Any]]:
    """The board's jobs as records: ranked first (``rank`` 1, 2, ...), then those that did not finish."""
    seeded = _seeded(board)
    out: list[dict[str, Any]] = []
    for rank, row in enumerate(board.rows, start=1):
        record = _ranked(row, rank)
        if seeded:
            record.update(_seed_fields(row))
            if row.members:
                record["per_seed"] = [{**_ranked(m, None), **_seed_fields(m)} for m in row.members]
        if board.paired:
            diff = row.next_diff
            lo, hi = diff.ci95_deg if diff is not None else (None, None)
            record.update(differs_from_next=None if diff is None else diff.differs,
                          next_wme_diff_deg=None if diff is None else diff.diff_deg,
                          next_wme_diff_ci95_lo_deg=lo, next_wme_diff_ci95_hi_deg=hi)
        out.append(record)
    for job in board.unranked:
        record = dict.fromkeys(ROW_FIELDS)
        record.update(estimator=job.job.estimator, run=job.run, status=job.job.status, reason=job.reason,
                      per_bin=None, overflow=None)
        if seeded:
            record.update(dict.fromkeys(SEED_FIELDS), kind=_kind(job.job), seed=job.job.seed)
        if board.paired:
            record.update(dict.fromkeys(PAIRED_FIELDS))
        out.append(record)
    return out


def _ranked(row: Row, rank: int | None) -> dict[str, Any]:
    scores = row.scores
    lo, hi = scores.wme_ci95_deg
    return {
        "estimator": row.job.estimator, "run": row.run, "status": row.job.status, "reason": None, "rank": rank,
        "wme_deg": scores.wme_deg, "wme_ci95_lo_deg": lo, "wme_ci95_hi_deg": hi, "mae_deg": scores.mae_deg,
        "coverage_pct": 100.0 * scores.coverage, "bins_used": scores.nonempty_bins,
        "bins_total": len(scores.per_bin), "input_frames": row.input_frames, "ms_per_pair": row.ms_per_pair,
        "pairs_per_s": row.pairs_per_s, "wall_pairs_per_s": row.wall_pairs_per_s, "workers": row.workers,
        "pairs": scores.n, "raised_pairs": sum(int((m.job.raised_pairs or {}).get("count", 0))
                                               for m in (row.members or (row,))),
        "per_bin": [_bin(b) for b in scores.per_bin], "overflow": _bin(scores.overflow),
    }


def _seeded(board: Board) -> bool:
    """Whether the board is of a run of several seeds (its rows then carry ``SEED_FIELDS``)."""
    jobs = [r.job for r in board.rows] + [u.job for u in board.unranked]
    return any(r.members for r in board.rows) or any(j.seed is not None or j.ensemble for j in jobs)


def _kind(job: JobResult, group: bool = False) -> str:
    if group:
        return "seed group"
    if job.ensemble:
        return "ensemble"
    return "run once" if job.seed is None else "seed"


def _seed_fields(row: Row) -> dict[str, Any]:
    wme, mae = row.spread("wme"), row.spread("mae")
    ensemble = row.job.ensemble or {}
    return {"kind": _kind(row.job, bool(row.members)), "seed": None if row.members else row.job.seed,
            "seeds": [m.job.seed for m in row.members] if row.members else ensemble.get("seeds"),
            **_spread_fields("wme", wme), **_spread_fields("mae", mae)}


def _spread_fields(metric: str, spread: tuple[float, float, float] | None) -> dict[str, Any]:
    sd, lo, hi = spread if spread is not None else (None, None, None)
    return {f"{metric}_sd_deg": sd, f"{metric}_min_deg": lo, f"{metric}_max_deg": hi}


def _extra_fields(board: Board) -> list[str]:
    return [*(SEED_FIELDS if _seeded(board) else ()), *(PAIRED_FIELDS if board.paired else ())]


def _bin(b: BinError) -> dict[str, Any]:
    return {"lo_deg": b.lo_deg, "hi_deg": b.hi_deg, "count": b.count, "mae_deg": b.mae_deg, "std_deg": b.std_deg}


def _flat(row: dict[str, Any], board: Board) -> dict[str, Any]:
    """A JSON row with ``per_bin`` and ``overflow`` as columns of their own."""
    flat = {name: row.get(name) for name in (*ROW_FIELDS, *_extra_fields(board))}
    names = _bin_names(board)
    bins = [*(row["per_bin"] or [None] * (len(names) - 1)), row["overflow"]]
    for name, b in zip(names, bins):
        for key in _BIN_KEYS:
            flat[f"{name}_{key}"] = None if b is None else b[key]
    return flat


def _bin_names(board: Board) -> list[str]:
    """``bin_0_5``, ..., ``overflow``: the CSV's prefix for each bin's columns."""
    edges = board.protocol.bin_edges_deg
    return [f"bin_{_edge(lo)}_{_edge(hi)}" for lo, hi in itertools.pairwise(edges)] + ["overflow"]


def _edge(value: float) -> str:
    return f"{value:g}".replace(".", "p").replace("-", "m")
