"""The learned side of a job: building the estimator, fitting it or restoring it from the cache.

``set_up_job`` builds an estimator for a job and says why it cannot run there (an unmet
need, no train split to learn from); ``fit`` trains it on a train split, or restores the
state an earlier run or ``hmbench train`` cached under the same key (estimator
``describe()``, the training dataset's fingerprint, protocol, limit). ``train`` is
``hmbench train``. ``--train-on``'s dataset is opened once, by the preflight.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Literal

from hmbench import cache, threads
from hmbench.dataset import TRAIN_SPLIT, Dataset, dataset_label, open_pairs, wants_clip
from hmbench.engine import options, preflight, rates, seeds
from hmbench.engine.plan import RunPlan
from hmbench.engine.shards import failure_text
from hmbench.estimator import Estimator
from hmbench.pair import Pair
from hmbench.protocol import Protocol
from hmbench.registry import Entry
from hmbench.reporter import Reporter


def fit_key(estimator: Estimator, dataset: Dataset, protocol: Protocol, limit: int | None) -> str:
    return cache.cache_key({"estimator": estimator.describe(), "dataset": dataset.fingerprint(),
                            "protocol": protocol.to_dict(), "train_limit": limit})


@dataclass
class TrainRow:
    """One estimator x dataset (x seed) of ``hmbench train``.

    Attributes:
        status: ``"ok"`` (trained, or found in the cache), ``"skipped"`` (nothing to train, or
            an unmet need) or ``"failed"``; error, hint, traceback: why not ok.
        seed: the job's seed in a run of several seeds (None otherwise).
        fit_s, fit_cache, fit_key, fitted_dir: for an ok row, the fit's seconds, ``"hit"`` or
            ``"miss"``, the cache key and where the fitted state is.
    """

    estimator: str
    dataset: str
    status: Literal["ok", "skipped", "failed"] = "ok"
    error: str | None = None
    hint: str | None = None
    traceback: str | None = None
    seed: int | None = None
    fit_s: float | None = None
    fit_cache: str | None = None
    fit_key: str | None = None
    fitted_dir: str | None = None


@dataclass
class JobSetUp:
    """An estimator built for one job, and whether it can run on the job's dataset.

    Attributes:
        estimator: built with the plan's options, on the plan's device.
        recipe: the factory and keyword arguments it was built with (what workers call).
        setup_s: seconds the construction took.
        skip: why it cannot run on this dataset (an unmet need, no train split to learn
            from), or None.
    """

    estimator: Estimator
    recipe: tuple[Callable[..., Estimator], dict[str, Any]]
    setup_s: float
    skip: str | None


def set_up_job(entry: Entry, dataset: Dataset, plan: RunPlan, train_dataset: Dataset | None = None) -> JobSetUp:
    """Build ``entry``'s estimator for ``dataset`` (what ``run`` and ``train`` both do first).

    ``train_dataset``: where a learned estimator trains (``--train-on``; default ``dataset``),
    which must then provide a train split and what the estimator needs too.
    """
    t0 = time.perf_counter()
    factory, kwargs = options.estimator_recipe(entry, plan.estimator_options)
    estimator = factory(**kwargs)
    estimator.device = plan.device
    setup_s = time.perf_counter() - t0
    train = train_dataset or dataset
    skip = _unmet(estimator, dataset)
    if skip is None and estimator.trainable:
        skip = _unmet(estimator, train) or (None if TRAIN_SPLIT in train.splits else
                                             f"needs training, and {train.label} has no {TRAIN_SPLIT} split")
    return JobSetUp(estimator, (factory, kwargs), setup_s, skip)


def _unmet(estimator: Estimator, dataset: Dataset) -> str | None:
    missing = set(estimator.needs) - set(dataset.provides)
    return f"needs {', '.join(sorted(missing))}, which {dataset.label} does not provide" if missing else None


def fit(estimator: Estimator, dataset: Dataset, plan: RunPlan, reporter: Reporter,
        label: str | None = None) -> dict[str, Any]:
    """Fit on the train split, or restore the cached state; returns what to record.

    ``label``: the job's name in progress messages (``vgg-flow (seed 1)``; default the estimator's).
    """
    key = fit_key(estimator, dataset, plan.protocol, plan.limit)
    directory = cache.fitted_dir(estimator.name, key)
    if directory.is_dir():
        try:
            estimator.load_fitted(directory)
            return {"fit_s": 0.0, "fit_cache": "hit", "fit_key": key}
        except Exception as exc:  # an unreadable entry is refitted, not fatal
            reporter.message(f"cached state of {estimator.name} in {directory} unreadable ({exc}); refitting")
            shutil.rmtree(directory, ignore_errors=True)
    fit_s = train_fresh(estimator, dataset, plan.protocol, plan.limit, reporter, label)
    cache.write_dir_atomically(directory, estimator.save_fitted)
    rates.record_fit(estimator, fit_s, dataset.count(TRAIN_SPLIT, plan.protocol, plan.limit))
    # Trainings in torch are reproducible for one thread count, not across them (parallel sums
    # add in another order): run.json says which this one had.
    return {"fit_s": fit_s, "fit_cache": "miss", "fit_key": key, "fit_threads": threads.counts()["torch_threads"]}


def train_fresh(estimator: Estimator, dataset: Dataset, protocol: Protocol, limit: int | None,
                reporter: Reporter, label: str | None = None) -> float:
    """``estimator.fit`` on ``dataset``'s train split, whatever the cache holds; returns the seconds it took.

    What ``fit`` does on a cache miss, and a training task on a worker (``train_tasks``) does.
    """
    reporter.job_started(label or estimator.name, dataset.label, "fit", dataset.count(TRAIN_SPLIT, protocol, limit))

    def counted(pairs: Iterable[Pair]) -> Iterator[Pair]:
        for p in pairs:
            yield p
            reporter.advance(1)

    estimator.prepare_fit(reporter=reporter, dataset_label=dataset.label, train_key=cache.cache_key(
        {"dataset": dataset.fingerprint(), "protocol": protocol.to_dict(), "train_limit": limit}))
    t0 = time.perf_counter()
    clips = wants_clip(dataset, estimator.needs)
    estimator.fit(counted(open_pairs(dataset, TRAIN_SPLIT, protocol, limit, with_clip=clips)))
    return time.perf_counter() - t0


def train(plan: RunPlan, reporter: Reporter | None = None,
          checked: preflight.Checked | None = None) -> list[TrainRow]:
    """Fit every trainable estimator of the plan on each dataset's train split, into the cache.

    What ``hmbench train`` does: the same fit (and cache key) as ``run``'s, without the test
    split; with several seeds (``plan.seeds``), once per seed of each estimator that trains
    from one. Returns one ``TrainRow`` per estimator x dataset (x seed).
    ``checked``: the plan's preflight, when the caller made it; else it is made here.

    Raises:
        HmbenchError: before anything trains, for anything the preflight refuses.
    """
    if checked is None:
        checked = preflight.check(plan, "train", reporter)
    plan = checked.applied(plan)
    reporter = reporter or Reporter()
    if plan.threads is not None:
        threads.configure(plan.threads)
    rows: list[TrainRow] = []
    specs = [spec for spec in seeds.job_specs(plan) if not spec.ensemble]
    for dataset_entry, arg in plan.datasets:
        dataset = checked.datasets[dataset_label(dataset_entry.name, arg)]
        for spec in specs:
            entry = spec.entry
            row = TrainRow(entry.name, dataset.label, seed=spec.seed if plan.seeds else None)
            rows.append(row)
            try:
                job = set_up_job(entry, dataset, seeds.plan_for(plan, spec.seed))
                if not job.estimator.trainable:
                    row.status, row.error = "skipped", "nothing to train (not a learned estimator, or given --weights)"
                elif job.skip:
                    row.status, row.error = "skipped", job.skip
                else:
                    info = fit(job.estimator, dataset, seeds.plan_for(plan, spec.seed), reporter)
                    row.fit_s, row.fit_cache, row.fit_key = info["fit_s"], info["fit_cache"], info["fit_key"]
                    row.fitted_dir = str(cache.fitted_dir(entry.name, info["fit_key"]))
            except Exception as exc:  # one broken estimator never takes down the others
                row.status, row.hint = "failed", getattr(exc, "hint", None)
                row.error, row.traceback = failure_text(exc)
    return rows
