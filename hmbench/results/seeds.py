"""Several training seeds in one run (``--seeds``): a learned estimator's seeds as one leaderboard row.

A run with several seeds trains and scores each learned estimator once per seed; each seed is
a job of its own (``JobResult.seed``, named ``vgg-flow (seed 1)``). At the end of the run
``paired.run_statistics`` scores each estimator's seeds together as a ``SeedGroup``, recorded
in run.json's ``seed_groups``: its errors are the seeds' errors averaged pair by pair, so its
WME, MAE and per-bin means are the means over the seeds, and its 95% interval is a bootstrap
over the pairs of that mean error. The leaderboard shows the group as one row, named
``vgg-flow (mean of 3 seeds)``, with the seeds' spread (standard deviation and range of WME and
MAE), and the seeds themselves in a table under it. Estimators that do not train from a seed
run once and keep their own name; the leaderboard says so (``run_once_note``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from hmbench.results.metrics import Scores
from hmbench.results.store import JobResult


def mean_name(estimator: str, seeds: int) -> str:
    """The leaderboard's name of an estimator's mean over ``seeds`` seeds."""
    return f"{estimator} (mean of {seeds} seeds)"


@dataclass(frozen=True)
class SeedGroup:
    """One learned estimator's seeds on one dataset, scored together (run.json ``seed_groups``).

    Attributes:
        dataset: the dataset label.
        estimator: the estimator's registry name.
        name: ``mean_name(estimator, len(seeds))``.
        seeds: the seeds whose jobs finished, ascending; jobs: those jobs' labels, in that order.
        scores: of the seeds' errors averaged pair by pair (coverage, RMSE and Pearson r:
            means over the seeds).
    """

    dataset: str
    estimator: str
    name: str
    seeds: tuple[int, ...]
    jobs: tuple[str, ...]
    scores: Scores

    def to_json(self) -> dict[str, Any]:
        return {"dataset": self.dataset, "estimator": self.estimator, "name": self.name, "seeds": list(self.seeds),
                "jobs": list(self.jobs), "metrics": self.scores.to_dict()}

    @classmethod
    def from_json(cls, record: dict[str, Any]) -> SeedGroup:
        return cls(str(record["dataset"]), str(record["estimator"]), str(record["name"]),
                   tuple(int(s) for s in record["seeds"]), tuple(str(j) for j in record["jobs"]),
                   Scores.from_dict(record["metrics"]))


def is_multi_seed(run_meta: dict[str, Any]) -> bool:
    """Whether the run trained its learned estimators from several seeds (``--seeds``)."""
    return len(run_meta.get("seeds") or ()) > 1


def groups_of(run_meta: dict[str, Any], dataset: str) -> list[SeedGroup]:
    """The seed groups run.json records for ``dataset`` ([] for a one-seed run)."""
    return [SeedGroup.from_json(g) for g in run_meta.get("seed_groups") or () if g.get("dataset") == dataset]


def seed_members(jobs: Sequence[JobResult]) -> dict[str, list[JobResult]]:
    """The finished seeds' jobs of each learned estimator that has at least two, by estimator, seeds ascending."""
    members: dict[str, list[JobResult]] = {}
    for job in jobs:
        if job.status == "ok" and job.metrics and job.seed is not None and job.ensemble is None:
            members.setdefault(job.estimator, []).append(job)
    return {name: sorted(group, key=lambda j: j.seed or 0) for name, group in members.items() if len(group) > 1}


def run_once(run_meta: dict[str, Any], jobs: Sequence[JobResult]) -> list[str]:
    """In a run of several seeds: the estimators of ``jobs`` that ran once (they do not train from a seed)."""
    if not is_multi_seed(run_meta):
        return []
    return list(dict.fromkeys(j.estimator for j in jobs if j.seed is None and j.ensemble is None))


def median_timing(jobs: Sequence[JobResult]) -> dict[str, Any]:
    """A seed group's timing: the median over its seeds of each of their timings' numbers."""
    keys = dict.fromkeys(k for job in jobs for k, v in (job.timing or {}).items() if _is_number(v))
    out: dict[str, Any] = {}
    for key in keys:
        values = sorted(float(v) for job in jobs if isinstance(v := (job.timing or {}).get(key), (int, float))
                        and not isinstance(v, bool))
        mid = len(values) // 2
        out[key] = values[mid] if len(values) % 2 else (values[mid - 1] + values[mid]) / 2
    return out


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def spread(values: Sequence[float]) -> tuple[float, float, float] | None:
    """(standard deviation with n − 1, min, max) of the finite ``values``; None for fewer than two."""
    finite = [v for v in values if math.isfinite(v)]
    if len(finite) < 2:
        return None
    mean = sum(finite) / len(finite)
    return math.sqrt(sum((v - mean) ** 2 for v in finite) / (len(finite) - 1)), min(finite), max(finite)


def seeds_note(seeds: Sequence[int]) -> tuple[str, str]:
    """The note under a board with rows of several seeds: (Markdown text, the terminal's short line)."""
    listed = ",".join(str(s) for s in seeds)
    text = (f"`NAME (mean of K seeds)`: a learned estimator trained and scored once per seed (`--seeds {listed}`); its "
            "bins, WME and MAE are the means over its seeds (the seeds' errors averaged pair by pair), its 95% CI a "
            "bootstrap over the pairs of that mean error: it covers the choice of pairs, not of seeds. WME spread, "
            "MAE spread: the standard deviation over the seeds (n − 1) and their lowest and highest value; ms/pair and "
            "pairs/s: the median over the seeds. Each seed's own row is in the table below.")
    short = (f"NAME (mean of K seeds): means over the seeds of --seeds {listed} (95% CI over pairs, not seeds); "
             "spread: standard deviation over the seeds (n − 1) and their range.")
    return text, short


def run_once_note(names: Sequence[str]) -> tuple[str, str]:
    """The note naming the estimators that ran once in a run of several seeds."""
    listed = ", ".join(f"`{n}`" for n in names)
    text = f"Run once, as they do not train from a seed (`--seeds` does not reach them): {listed}."
    return text, text.replace("`", "")


def ensemble_note() -> tuple[str, str]:
    """The note of a board with seed ensembles (``--ensemble``)."""
    text = ("`NAME (median of K seeds)`: a seed ensemble (`--ensemble`), one model made of the estimator's K seeds: "
            "for each pair the median of their speeds (and the component-wise median of their angular velocities); "
            "it trained nothing. Its ms/pair and pairs/s are those of running all K seeds.")
    short = ("NAME (median of K seeds): per pair the median of the K seeds' predictions (--ensemble); timing: "
             "all K seeds.")
    return text, short
