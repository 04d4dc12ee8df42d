"""What a run will cost before it starts: which jobs train, which read the cache, and how long they take.

``forecast(plan)`` sets up every job as the run would (``fitting.set_up_job``, the fitted
state's cache key) without fitting or estimating anything, and estimates each job's time
from the rates measured on this machine (``hmbench.engine.rates``), else from what the
estimator declares scaled to this machine's speed; with neither, its time is unknown and
the forecast says so. ``hmbench run`` prints a summary before training, and ``--dry-run``
the whole forecast instead of running. With several seeds (``--seeds``) every seed of a
learned estimator is a job of its own, with its own training (its own cache key), so three
seeds of nine networks are 27 trainings; a seed ensemble costs nothing.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from hmbench import cache
from hmbench.dataset import TEST_SPLIT, TRAIN_SPLIT, Dataset, dataset_label
from hmbench.engine import fitting, preflight, rates, seeds
from hmbench.engine.plan import RunPlan
from hmbench.estimator import Estimator


@dataclass
class JobForecast:
    """One job of the plan as the run will do it.

    Attributes:
        estimator, dataset: the job (the estimator's registry name).
        action: ``"train"`` (no fitted state cached: it fits first), ``"cached"`` (its fitted
            state is in the cache, or an earlier job of the plan trains it), ``"run"`` (nothing
            to fit), ``"ensemble"`` (a seed ensemble: no training, no estimate), or ``"skip"``
            (``reason``).
        fit_s, estimate_s: expected seconds of the fit and of the estimate step (None:
            unknown); fit_s is 0 unless the action is ``"train"``.
        basis: where the figures come from: ``"measured here"``, ``"typical × machine"`` or
            ``"unknown"``.
    """

    estimator: str
    dataset: str
    action: str
    fit_s: float | None = 0.0
    estimate_s: float | None = None
    basis: str = "unknown"
    reason: str | None = None
    #: The job's label (``JobResult.label``: ``NAME (seed N)`` for one of several seeds); None: the estimator.
    label: str | None = None
    #: One of several seeds' jobs: its seed.
    seed: int | None = None

    @property
    def name(self) -> str:
        return self.label or self.estimator


@dataclass
class Forecast:
    """Every job of a plan as the run will do it; ``seeds``: the plan's ``--seeds`` (empty: one seed)."""

    jobs: list[JobForecast] = field(default_factory=list)
    seeds: tuple[int, ...] = ()

    @property
    def trainings(self) -> list[JobForecast]:
        return [j for j in self.jobs if j.action == "train"]

    def total_s(self) -> tuple[float, bool]:
        """Expected seconds of every job, and whether every job's time is known."""
        known = [s for j in self.jobs for s in (j.fit_s, j.estimate_s) if j.action != "skip"]
        return sum(s for s in known if s is not None), all(s is not None for s in known)


def forecast(plan: RunPlan, checked: preflight.Checked) -> Forecast:
    """Every job of ``plan`` as the run will do it, with expected times (see the module docstring).

    ``checked``: the plan's preflight (``preflight.check``), whose opened datasets and
    ``--train-on`` dataset the forecast reads, as the run will.
    """
    opened = dict(checked.datasets)
    train_dataset = checked.train_dataset
    result = Forecast(seeds=plan.seeds if len(plan.seeds) > 1 else ())
    specs = seeds.job_specs(plan)
    # Fitted-state keys an earlier job of the plan trains: with --train-on, the jobs of every
    # dataset share one training, which the first of them does and the others find cached.
    planned_fits: set[tuple[str, str]] = set()
    for dataset_entry, arg in plan.datasets:
        label = dataset_label(dataset_entry.name, arg)
        dataset = opened.get(label) or dataset_entry.load()(arg)
        opened[label] = dataset
        test_pairs = dataset.count(TEST_SPLIT, plan.protocol, plan.limit)
        for spec in specs:
            job_label = spec.label if spec.seed is not None or spec.ensemble else None
            if spec.ensemble:
                result.jobs.append(JobForecast(spec.entry.name, label, "ensemble", 0.0, 0.0, "no training",
                                               label=job_label))
                continue
            try:
                setup = fitting.set_up_job(spec.entry, dataset, seeds.plan_for(plan, spec.seed), train_dataset)
            except Exception as exc:  # the run records it as a failed job; the forecast says so
                result.jobs.append(JobForecast(spec.entry.name, label, "skip", None, None,
                                               reason=f"fails to set up: {type(exc).__name__}: {exc}",
                                               label=job_label, seed=spec.seed))
                continue
            job = _job(setup.estimator, label, setup.skip, train_dataset or dataset, plan, test_pairs, planned_fits)
            result.jobs.append(dataclasses.replace(job, label=job_label, seed=spec.seed))
    return result


def _job(estimator: Estimator, label: str, skip: str | None, train: Dataset, plan: RunPlan,
         test_pairs: int | None, planned_fits: set[tuple[str, str]]) -> JobForecast:
    if skip:
        return JobForecast(estimator.name, label, "skip", None, None, reason=skip)
    per_pair, estimate_basis = rates.expected_estimate_s_per_pair(estimator)
    estimate_s = per_pair * test_pairs if per_pair is not None and test_pairs is not None else None
    if estimate_s is None:
        estimate_basis = "unknown"
    if not estimator.trainable:
        return JobForecast(estimator.name, label, "run", 0.0, estimate_s, estimate_basis)
    key = fitting.fit_key(estimator, train, plan.protocol, plan.limit)
    if cache.fitted_dir(estimator.name, key).is_dir() or (estimator.name, key) in planned_fits:
        return JobForecast(estimator.name, label, "cached", 0.0, estimate_s, estimate_basis)
    planned_fits.add((estimator.name, key))
    fit_s, fit_basis = rates.expected_fit_s(estimator, train.count(TRAIN_SPLIT, plan.protocol, plan.limit))
    return JobForecast(estimator.name, label, "train", fit_s, estimate_s, _weaker(fit_basis, estimate_basis))


_BASES = ("unknown", "typical × machine", "measured here")


def _weaker(*bases: str) -> str:
    """The least certain of a job's figures' bases (``_BASES``, from least to most)."""
    return min(bases, key=_BASES.index)
