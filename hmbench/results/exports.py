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
from hmbench.results.board import Board, DatasetGroup, Source, grouped
from hmbench.results.metrics import BinError

#: A row's fields, in order (``per_bin`` and ``overflow`` flattened in CSV).
ROW_FIELDS = ("estimator", "run", "status", "reason", "rank", "wme_deg", "wme_ci95_lo_deg", "wme_ci95_hi_deg",
              "mae_deg", "coverage_pct", "bins_used", "bins_total", "input_frames", "ms_per_pair", "pairs_per_s",
              "wall_pairs_per_s", "workers", "pairs", "raised_pairs")
#: The leaderboard's fields each CSV row starts with.
GROUP_FIELDS = ("dataset", "fingerprint", "limit", "empty_bins")
_BIN_KEYS = ("count", "mae_deg", "std_deg")


def to_json(sources: Sequence[Source]) -> str:
    """Every leaderboard of ``sources`` as a JSON list (see the module's docstring)."""
    return json.dumps([board_record(group, board) for group, board in grouped(sources)], indent=2,
                      ensure_ascii=False) + "\n"


def to_csv(sources: Sequence[Source]) -> str:
    """Every leaderboard of ``sources`` as CSV, one row per estimator x dataset."""
    rows: list[dict[str, Any]] = []
    bin_fields: list[str] = []
    for group, board in grouped(sources):
        record = board_record(group, board)
        head = {name: record[name] for name in GROUP_FIELDS}
        rows += [{**head, **_flat(row, board)} for row in record["rows"]]
        bin_fields = [f"{name}_{key}" for name in _bin_names(board) for key in _BIN_KEYS]  # one protocol
    fields = [*GROUP_FIELDS, *ROW_FIELDS, *bin_fields]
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
    out: list[dict[str, Any]] = []
    for rank, row in enumerate(board.rows, start=1):
        scores = row.scores
        lo, hi = scores.wme_ci95_deg
        out.append({
            "estimator": row.job.estimator, "run": row.run, "status": row.job.status, "reason": None, "rank": rank,
            "wme_deg": scores.wme_deg, "wme_ci95_lo_deg": lo, "wme_ci95_hi_deg": hi, "mae_deg": scores.mae_deg,
            "coverage_pct": 100.0 * scores.coverage, "bins_used": scores.nonempty_bins,
            "bins_total": len(scores.per_bin), "input_frames": row.input_frames, "ms_per_pair": row.ms_per_pair,
            "pairs_per_s": row.pairs_per_s, "wall_pairs_per_s": row.wall_pairs_per_s, "workers": row.workers,
            "pairs": scores.n, "raised_pairs": int((row.job.raised_pairs or {}).get("count", 0)),
            "per_bin": [_bin(b) for b in scores.per_bin], "overflow": _bin(scores.overflow),
        })
    for job in board.unranked:
        record: dict[str, Any] = dict.fromkeys(ROW_FIELDS)
        record.update(estimator=job.job.estimator, run=job.run, status=job.job.status, reason=job.reason,
                      per_bin=None, overflow=None)
        out.append(record)
    return out


def _bin(b: BinError) -> dict[str, Any]:
    return {"lo_deg": b.lo_deg, "hi_deg": b.hi_deg, "count": b.count, "mae_deg": b.mae_deg, "std_deg": b.std_deg}


def _flat(row: dict[str, Any], board: Board) -> dict[str, Any]:
    """A JSON row with ``per_bin`` and ``overflow`` as columns of their own."""
    flat = {name: row[name] for name in ROW_FIELDS}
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
