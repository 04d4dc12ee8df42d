"""Paired comparisons: two estimators' WME difference on the same pairs, with its 95% interval.

Two estimators scored on the same test pairs are best compared pair by pair, not by whether
their intervals overlap: a pair that is hard for one is usually hard for the other, and that
shared part of the noise cancels in the difference. The interval here is a paired bootstrap
stratified by bin (``metrics.bootstrap_wmes``: each resample redraws the same pair indices for
both, as many from each bin as it holds), percentile, ``PAIRED_RESAMPLES`` resamples; a
difference ``differs`` when its interval excludes 0.

``run_statistics(run, seed)`` is what a run records when it ends: for each dataset, each
learned estimator's seeds scored together (``seeds.SeedGroup``, run.json ``seed_groups``, in a
run of several seeds) and every two of the leaderboard's rows compared (``comparisons``): the
jobs of a one-seed run; in a run of several seeds the seed groups (their seeds' errors averaged
pair by pair), the ensembles and the estimators that ran once. The leaderboard marks whether
each row differs from the next (``comparisons_of``). ``paired_change`` is ``hmbench compare``'s
test of one job in two runs on the same pairs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from hmbench.results import seeds
from hmbench.results.metrics import Scores, bin_index, bootstrap_wmes, score_errors
from hmbench.results.store import JobResult, Run

PAIRED_RESAMPLES = 1000


@dataclass(frozen=True)
class PairedDiff:
    """The WME of ``b`` minus that of ``a`` on the same pairs of ``dataset``, in degrees per Δt.

    Attributes:
        dataset: the dataset label; a, b: the two rows' names (job labels or seed groups).
        wme_a_deg, wme_b_deg: their WMEs.
        ci95_deg: (lo, hi) paired bootstrap 95% interval of ``wme_b_deg - wme_a_deg``.
        pairs: test pairs compared.
    """

    dataset: str
    a: str
    b: str
    wme_a_deg: float
    wme_b_deg: float
    ci95_deg: tuple[float, float]
    pairs: int

    @property
    def diff_deg(self) -> float:
        return self.wme_b_deg - self.wme_a_deg

    @property
    def differs(self) -> bool:
        """Whether the interval excludes 0 (False when it is unknown)."""
        lo, hi = self.ci95_deg
        return bool(lo > 0 or hi < 0)

    def swapped(self) -> PairedDiff:
        """The same comparison as ``a`` minus ``b``."""
        lo, hi = self.ci95_deg
        return PairedDiff(self.dataset, self.b, self.a, self.wme_b_deg, self.wme_a_deg, (-hi, -lo), self.pairs)

    def to_json(self) -> dict[str, Any]:
        lo, hi = self.ci95_deg
        return {"dataset": self.dataset, "a": self.a, "b": self.b, "wme_a_deg": _json(self.wme_a_deg),
                "wme_b_deg": _json(self.wme_b_deg), "wme_diff_deg": _json(self.diff_deg),
                "wme_diff_ci95_deg": [_json(lo), _json(hi)], "differs": self.differs, "pairs": self.pairs}

    @classmethod
    def from_json(cls, record: dict[str, Any]) -> PairedDiff:
        lo, hi = record["wme_diff_ci95_deg"]
        return cls(str(record["dataset"]), str(record["a"]), str(record["b"]), _float(record["wme_a_deg"]),
                   _float(record["wme_b_deg"]), (_float(lo), _float(hi)), int(record["pairs"]))


def compare_all(dataset: str, names: Sequence[str], errors: np.ndarray, truth_deg: np.ndarray,
                bin_edges_deg: Sequence[float], seed: int, n_boot: int = PAIRED_RESAMPLES) -> list[PairedDiff]:
    """Every two rows of ``errors`` compared: ``PairedDiff(a=names[i], b=names[j])`` for i < j.

    Args:
        dataset: the label recorded with each comparison.
        names: (R,) the rows' names.
        errors: (R, N) float absolute errors, degrees per Δt, on the same N pairs.
        truth_deg: (N,) their ground truth, degrees per Δt (it decides each pair's bin).
        bin_edges_deg: the protocol's bin edges; seed, n_boot: the bootstrap's.
    """
    if len(names) < 2:
        return []
    n_bins = len(bin_edges_deg) - 1
    index = bin_index(truth_deg, bin_edges_deg)
    wmes = [_wme(row, index, n_bins) for row in errors]
    draws = bootstrap_wmes(errors, index, n_bins, seed, n_boot)
    out: list[PairedDiff] = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            ci = (math.nan, math.nan)
            if draws is not None:
                lo, hi = np.percentile(draws[j] - draws[i], [2.5, 97.5])
                ci = (float(lo), float(hi))
            out.append(PairedDiff(dataset, names[i], names[j], wmes[i], wmes[j], ci, int(errors.shape[1])))
    return out


def _wme(errors: np.ndarray, index: np.ndarray, n_bins: int) -> float:
    """The mean of the per-bin mean errors over the non-empty bins (overflow left out), as ``metrics.score``."""
    counts = np.bincount(index, minlength=n_bins + 1)[:n_bins]
    sums = np.bincount(index, weights=errors, minlength=n_bins + 1)[:n_bins]
    nonempty = counts > 0
    return float((sums[nonempty] / counts[nonempty]).mean()) if nonempty.any() else math.nan


def pair_errors(rows: pd.DataFrame) -> tuple[list[str], np.ndarray, np.ndarray]:
    """One job's rows of predictions.csv as (pair ids, truth (N,), absolute errors (N,)), degrees per Δt.

    Convention: as ``metrics.score``, a prediction that is not finite is scored as 0.
    """
    dt_s = rows["dt_s"].to_numpy(dtype=np.float64)
    truth = rows["truth_deg_s"].to_numpy(dtype=np.float64) * dt_s
    pred = rows["prediction_deg_s"].to_numpy(dtype=np.float64) * dt_s
    return [str(i) for i in rows["pair_id"]], truth, np.abs(np.where(np.isfinite(pred), pred, 0.0) - truth)


def aligned(reference: Sequence[str], ids: Sequence[str], values: np.ndarray) -> np.ndarray | None:
    """``values`` (one per id of ``ids``) in the order of ``reference``; None when the ids are not the same set."""
    if list(ids) == list(reference):
        return values
    position = {pair_id: i for i, pair_id in enumerate(ids)}
    if len(position) != len(ids) or set(position) != set(reference) or len(reference) != len(ids):
        return None
    return values[[position[pair_id] for pair_id in reference]]


def run_statistics(run: Run, seed: int, n_boot: int = PAIRED_RESAMPLES) -> dict[str, list[dict[str, Any]]]:
    """What a run records of its finished jobs when it ends: ``seed_groups`` and ``comparisons`` (see the module).

    Jobs whose rows are not on the same pairs as the dataset's first job are left out (no job of
    hmbench's own runs is: every job of a dataset scores its whole test split).
    """
    edges = list(run.protocol.bin_edges_deg)
    jobs = [JobResult.from_json(job) for job in run.meta["results"]]
    frames = {key: frame for key, frame in run.predictions.groupby(["estimator", "dataset"], sort=False)}
    multi = seeds.is_multi_seed(run.meta)
    groups: list[dict[str, Any]] = []
    comparisons: list[dict[str, Any]] = []
    for dataset in dict.fromkeys(job.dataset for job in jobs):
        finished = [j for j in jobs if j.dataset == dataset and j.status == "ok" and j.metrics]
        rows_of = [(job, pair_errors(frame)) for job in finished
                   if (frame := frames.get((job.label, dataset))) is not None]
        if not rows_of:
            continue
        reference, truth = rows_of[0][1][0], rows_of[0][1][1]
        # Each job's errors in the first job's pair order; None for a job of other pairs.
        errors = {job.label: aligned(reference, ids, err) for job, (ids, _, err) in rows_of}
        names: list[str] = []
        rows: list[np.ndarray] = []
        members = seeds.seed_members(finished) if multi else {}
        for estimator, group in members.items():
            member_errors = [e for job in group if (e := errors.get(job.label)) is not None]
            if len(member_errors) < len(group):
                continue
            mean_errors = np.mean(np.stack(member_errors), axis=0)
            record = seeds.SeedGroup(dataset, estimator, seeds.mean_name(estimator, len(group)),
                                     tuple(int(j.seed or 0) for j in group), tuple(j.label for j in group),
                                     _group_scores(group, truth, mean_errors, edges, seed, n_boot))
            groups.append(record.to_json())
            names.append(record.name)
            rows.append(mean_errors)
        grouped = {job.label for group in members.values() for job in group}
        for job in finished:
            job_errors = errors.get(job.label)
            if job.label not in grouped and job_errors is not None:
                names.append(job.label)
                rows.append(job_errors)
        if len(rows) > 1:
            differences = compare_all(dataset, names, np.stack(rows), truth, edges, seed, n_boot)
            comparisons += [d.to_json() for d in differences]
    return {"seed_groups": groups, "comparisons": comparisons} if multi else {"comparisons": comparisons}


def _group_scores(group: Sequence[JobResult], truth_deg: np.ndarray, mean_errors: np.ndarray, edges: list[float],
                  seed: int, n_boot: int) -> Scores:
    """The scores of a seed group's averaged errors; coverage and Pearson r are the means of its seeds'."""
    scores = [Scores.from_dict(job.metrics or {}) for job in group]
    pearsons = [s.pearson_r for s in scores if math.isfinite(s.pearson_r)]
    return score_errors(truth_deg, mean_errors, edges, coverage=float(np.mean([s.coverage for s in scores])),
                        pearson=float(np.mean(pearsons)) if pearsons else math.nan, seed=seed, n_boot=n_boot)


def comparisons_of(run_meta: dict[str, Any], dataset: str) -> dict[tuple[str, str], PairedDiff]:
    """The comparisons run.json records for ``dataset``, by (a, b) and (b, a) alike ({} when none)."""
    out: dict[tuple[str, str], PairedDiff] = {}
    for record in run_meta.get("comparisons") or ():
        if record.get("dataset") == dataset:
            diff = PairedDiff.from_json(record)
            out[(diff.a, diff.b)], out[(diff.b, diff.a)] = diff, diff.swapped()
    return out


def paired_change(dataset: str, name: str, base_rows: pd.DataFrame, new_rows: pd.DataFrame,
                  bin_edges_deg: Sequence[float], seed: int, n_boot: int = PAIRED_RESAMPLES) -> PairedDiff | None:
    """One job's WME change from a base run to a new one on the same pairs (``a`` the base, ``b`` the new).

    Returns None when the two runs' rows of the job are not the same pairs: other pair ids, or
    the same ids with another truth (the caller says so).
    """
    base_ids, truth, base_errors = pair_errors(base_rows)
    new_ids, new_truth, new_errors = pair_errors(new_rows)
    new_aligned, truth_aligned = aligned(base_ids, new_ids, new_errors), aligned(base_ids, new_ids, new_truth)
    if new_aligned is None or truth_aligned is None or not base_ids:
        return None
    if not np.allclose(truth, truth_aligned, rtol=1e-9, atol=1e-9):  # the same ids, other pairs
        return None
    diff = compare_all(dataset, [f"{name} (base)", f"{name} (new)"], np.stack([base_errors, new_aligned]), truth,
                       bin_edges_deg, seed, n_boot)[0]
    return diff


def next_mark(diff: PairedDiff | None) -> str:
    """A leaderboard row's "vs next" cell: ``≠`` when it differs from the next row, ``≈`` when their order
    may be chance, ``–`` for the last row or one not compared."""
    if diff is None:
        return "–"
    return "≠" if diff.differs else "≈"


def paired_note(seeded: bool) -> tuple[str, str]:
    """The note of the "vs next" column: (Markdown text, the terminal's short line)."""
    text = ("vs next: `≠` where this row's WME differs from the next row's: the 95% CI of their difference, a paired "
            f"bootstrap over the same test pairs stratified by bin ({PAIRED_RESAMPLES} resamples), excludes 0; `≈` "
            "where it does not, so the two could swap places on other pairs; `–` for the last row (or a next row from "
            "another run). run.json's `comparisons` holds every two rows' difference and interval.")
    short = "vs next: ≠ the WME differs from the next row's (paired bootstrap 95% CI excludes 0), ≈ it may not."
    if seeded:
        text += (" A row of several seeds is compared by its seeds' mean error: the interval covers the choice of "
                 "pairs, not of seeds (see the spread).")
        short += " Seed groups: over pairs, not seeds."
    return text, short


def _json(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _float(value: Any) -> float:
    return math.nan if value is None else float(value)
