"""What a run will cost before it starts: which jobs train, which read the cache, and how long they take.

``forecast(plan)`` sets up every job as the run would (``fitting.set_up_job``, the fitted
state's cache key) without fitting or estimating anything, and estimates each job's time
from the rates measured on this machine (``hmbench.engine.rates``), else from what the
estimator declares scaled to this machine's speed; with neither, its time is unknown and
the forecast says so. ``hmbench run`` prints a summary before training, and ``--dry-run``
the whole forecast instead of running.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hmbench import cache
from hmbench.dataset import TEST_SPLIT, Dataset, dataset_label
from hmbench.engine import fitting, preflight, rates
from hmbench.engine.plan import RunPlan

from hmbench.estimator import Estimator


@dataclass
class JobForecast:
    """One job of the plan as the run will do it.

    Attributes:
        estimator, dataset: the job.
        action: ``"train"`` (no fitted state cached: it fits first), ``"cached"`` (its fitted
            state is in the cache), ``"run"`` (nothing to fit), or ``"skip"`` (``reason``).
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


@dataclass
class Forecast:
    jobs: list[JobForecast] = field(default_factory=list)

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
    result = Forecast()
    for dataset_entry, arg in plan.datasets:
        label = dataset_label(dataset_entry.name, arg)
        dataset = opened.get(label) or dataset_entry.load()(arg)
        opened[label] = dataset
        test_pairs = dataset.count(TEST_SPLIT, plan.protocol, plan.limit)
        for entry in plan.estimators:
            try:
                setup = fitting.set_up_job(entry, dataset, plan, train_dataset)
            except Exception as exc:  # the run records it as a failed job; the forecast says so
                result.jobs.append(JobForecast(entry.name, label, "skip", None, None,
                                               reason=f"fails to set up: {type(exc).__name__}: {exc}"))
                continue
            result.jobs.append(_job(setup.estimator, label, setup.skip, train_dataset or dataset, plan, test_pairs))
    return result


def _job(estimator: Estimator, label: str, skip: str | None, train: Dataset, plan: RunPlan,
         test_pairs: int | None) -> JobForecast:
    if skip:
        return JobForecast(estimator.name, label, "skip", None, None, reason=skip)
    per_pair = rates.estimate_s_per_pair(estimator.name)
    estimate_s = per_pair * test_pairs if per_pair is not None and test_pairs else None
    if not estimator.trainable:
        return JobForecast(estimator.name, label, "run", 0.0, estimate_s, "measured here" if estimate_s else "unknown")
    key = fitting.fit_key(estimator, train, plan.protocol, plan.limit)
    if cache.fitted_dir(estimator.name, key).is_dir():
        return JobForecast(estimator.name, label, "cached", 0.0, estimate_s, "measured here" if estimate_s else "unknown")
    fit_s, basis = rates.expected_fit_s(estimator, train.count(fitting.TRAIN_SPLIT, plan.protocol, plan.limit))
    return JobForecast(estimator.name, label, "train", fit_s, estimate_s, basis)
