"""Trainings as tasks: a dataset's learned estimators trained on the executor's workers, then scored as usual.

On ``--executor local`` a job fits in the runner's process when its turn comes
(``fitting.fit``), one after another, as always. On ``process`` and ``dask`` the runner first
hands every training that a dataset's jobs need (each seed of each learned estimator whose
fitted state is not in the cache) to the executor as tasks (``TrainTask``, run by
``run_training``), so that a pool of two workers trains two seeds at once; a single training
stays in process, where it has every thread. A worker builds the
estimator from its factory and options as a shard task does, opens the train split, trains
(``fitting.train_fresh``, one thread as every pool worker) and sends the fitted state's files
back; the runner writes them into the cache in one rename (``cache.write_dir_atomically``), as
a fit in process does, so that the jobs then restore them from there. A training that fails on
every try fails its job with the task's error; the other jobs go on.
"""

from __future__ import annotations

import os
import socket
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hmbench import cache
from hmbench.dataset import Dataset
from hmbench.engine import executors, fitting, seeds
from hmbench.engine.executors import Executor, TaskOutcome
from hmbench.engine.plan import RunPlan, effective_retries
from hmbench.engine.shards import FittedState, guarded
from hmbench.estimator import Estimator
from hmbench.protocol import Protocol
from hmbench.reporter import Reporter


@dataclass
class TrainTask:
    """One training, as a worker receives it (picklable: factories travel by reference).

    Attributes:
        estimator: the estimator's name; fit_key: its fitted state's cache key, as the runner
            computed it (``fitting.fit_key``).
        estimator_factory, estimator_kwargs, device: how to build it (the job's recipe).
        dataset_factory, dataset_arg: how to open the dataset it trains on.
        protocol, limit: the train split's protocol and ``--limit``.
    """

    estimator: str
    fit_key: str
    estimator_factory: Callable[..., Estimator]
    estimator_kwargs: dict[str, Any]
    device: str
    dataset_factory: Callable[[str | None], Dataset]
    dataset_arg: str | None
    protocol: Protocol
    limit: int | None


@dataclass
class Trained:
    """What a worker sends back: the fitted state's files, the training's seconds, where it ran."""

    state: FittedState
    fit_s: float
    worker: str


def run_training(task: TrainTask) -> Trained:
    """Train one estimator on this worker (what ``process`` and ``dask`` run)."""

    def work() -> Trained:
        estimator = task.estimator_factory(**task.estimator_kwargs)
        estimator.device = task.device
        dataset = task.dataset_factory(task.dataset_arg)
        fit_s = fitting.train_fresh(estimator, dataset, task.protocol, task.limit, Reporter())
        with tempfile.TemporaryDirectory(prefix="hmbench-trained-") as tmp:
            estimator.save_fitted(Path(tmp))
            state = FittedState.read(Path(tmp))
        return Trained(state, fit_s, f"{socket.gethostname()}:{os.getpid()}")

    return guarded(work)


class TrainingFailed(Exception):
    """The training task of a job failed on every try."""

    def __init__(self, outcome: TaskOutcome):
        super().__init__(outcome.error)
        self.outcome = outcome


@dataclass
class Trainings:
    """How the training tasks of a dataset's jobs went, by (estimator name, fit key).

    Attributes:
        done: what a job records of its training (``fit_s``, ``fit_cache`` miss, ``fit_key``,
            ``fit_worker``, ``fit_attempts``); its state is in the cache.
        failed: the outcome of each training that failed on every try.
    """

    done: dict[tuple[str, str], dict[str, Any]] = field(default_factory=dict)
    failed: dict[tuple[str, str], TaskOutcome] = field(default_factory=dict)

    def fit_info(self, estimator: str, key: str) -> dict[str, Any] | None:
        """What the job of ``estimator`` with fitted-state ``key`` records of its training; None when
        no task trained it.

        Raises:
            TrainingFailed: its training task failed.
        """
        if (estimator, key) in self.failed:
            raise TrainingFailed(self.failed[(estimator, key)])
        return self.done.get((estimator, key))


def train_all(specs: list[seeds.JobSpec], dataset: Dataset, dataset_factory: Callable[[str | None], Dataset],
              plan: RunPlan, executor: Executor, reporter: Reporter, train_dataset: Dataset | None = None
              ) -> Trainings:
    """Every training the jobs ``specs`` on ``dataset`` need, as tasks on ``executor``; none in process,
    and none when only one is needed.

    ``train_dataset``: ``--train-on``'s dataset (default: ``dataset``), opened on the workers
    from ``plan.train_on``. A job that cannot be set up, is skipped or finds its state cached
    has no task; its job does what it always did.
    """
    trainings = Trainings()
    if executor.in_process:
        return trainings
    train = train_dataset or dataset
    factory, arg = (plan.train_on[0].load(), plan.train_on[1]) if plan.train_on else (dataset_factory, dataset.arg)
    tasks: dict[tuple[str, str], TrainTask] = {}
    for spec in specs:
        if spec.ensemble:
            continue
        job_plan = seeds.plan_for(plan, spec.seed)
        try:
            setup = fitting.set_up_job(spec.entry, dataset, job_plan, train_dataset)
        except Exception:  # the job fails at its own set-up, and says why
            continue
        estimator = setup.estimator
        if setup.skip or not estimator.trainable:
            continue
        key = fitting.fit_key(estimator, train, plan.protocol, plan.limit)
        if (estimator.name, key) not in tasks and not cache.fitted_dir(estimator.name, key).is_dir():
            recipe_factory, kwargs = setup.recipe
            tasks[(estimator.name, key)] = TrainTask(estimator.name, key, recipe_factory, kwargs, plan.device,
                                                     factory, arg, plan.protocol, plan.limit)
    if len(tasks) < 2:  # one training is faster here, on every thread, than on a one-thread worker
        return trainings
    reporter.job_started(f"{len(tasks)} training(s)", dataset.label, "fit", len(tasks))
    calls = [(key, run_training, (task,)) for key, task in tasks.items()]
    for outcome in executors.run_tasks(executor, calls, effective_retries(plan, executor)):
        if not outcome.ok:
            trainings.failed[outcome.key] = outcome
        else:
            trained: Trained = outcome.value
            cache.write_dir_atomically(cache.fitted_dir(*outcome.key), trained.state.write)
            trainings.done[outcome.key] = {"fit_s": trained.fit_s, "fit_cache": "miss", "fit_key": outcome.key[1],
                                           "fit_worker": trained.worker, "fit_attempts": outcome.attempts}
        reporter.advance(1)
    return trainings
