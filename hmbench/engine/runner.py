"""Runs a plan's estimator x dataset jobs: fits, estimates, times and scores them, isolating failures.

One job is one estimator on one dataset: fit on the train split (or load the fitted state
from the cache), estimate the test split in batches, score it. A job that raises, returns
garbage or is interrupted is recorded as such; the other jobs go on, and every finished
job is already on disk (``results.RunWriter`` rewrites run.json after each).

The estimate step is cut into tasks, (estimator, dataset, shard of pairs), that an
executor runs (``executors``: in this process, a process pool, a Dask cluster; ``shards``:
the task itself). Fitting (``fitting``) happens here, once per job, on ``local``; on other
executors a dataset's trainings run first as tasks of their own (``train_tasks``), and the
fitted state travels to the workers. ``local`` without ``shard_size`` runs the whole split as
one in-process task.

With several seeds (``plan.seeds``, ``seeds``) a learned estimator is one job per seed, and
with ``plan.ensemble`` one more made of their predictions (``ensemble``). When the jobs are
done, the run records its paired comparisons and seed groups (``results.paired``).
"""

from __future__ import annotations

import importlib.metadata
import time
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hmbench import cache, results, threads
from hmbench import flow as hflow
from hmbench.clip import input_frames
from hmbench.dataset import TEST_SPLIT, Dataset, dataset_label, open_range, wants_clip
from hmbench.engine import ensemble, environment, executors, fitting, preflight, rates, resume, seeds, train_tasks
from hmbench.engine.evaluation import Evaluation, InvalidPredictions, evaluate  # noqa: F401 (re-exported)
from hmbench.engine.executors import Executor, TaskInterrupted, TaskOutcome
from hmbench.engine.plan import RunPlan, check_shard_size, effective_retries, parse_dataset_specs  # noqa: F401
from hmbench.engine.replay import Stream, TestPairs
from hmbench.engine.scoring import BOOTSTRAP_RESAMPLES, predictions_frame, score_evaluation
from hmbench.engine.shards import (
    FittedState,
    Shard,
    ShardStore,
    ShardTask,
    auto_shard_size,
    evaluate_in_process,
    failure_text,
    plan_shards,
    run_shard,
)
from hmbench.errors import HmbenchError
from hmbench.estimator import Estimator
from hmbench.pair import Pair
from hmbench.protocol import Protocol
from hmbench.registry import Entry
from hmbench.reporter import Reporter
from hmbench.results import paired


def run_job(entry: Entry, dataset: Dataset, plan: RunPlan, reporter: Reporter,
            test_pairs: Iterable[Pair] | None = None, executor: Executor | None = None,
            dataset_factory: Callable[[str | None], Dataset] | None = None,
            train_dataset: Dataset | None = None, seed: int | None = None,
            trainings: train_tasks.Trainings | None = None) -> tuple[results.JobResult, pd.DataFrame | None]:
    """One estimator on one dataset. Raises only KeyboardInterrupt; failures are returned.

    ``executor`` runs the estimate step's tasks (default: in this process); workers open
    the dataset as ``dataset_factory(dataset.arg)`` (default: its class). A learned
    estimator trains on ``train_dataset`` (default: ``dataset``). ``seed``: the training seed
    of one of several seeds' jobs (``seeds.JobSpec.seed``). ``trainings``: what the training
    tasks on the executor came to (``train_tasks.train_all``).
    """
    result = results.JobResult(entry.name, dataset.label, plugin=entry.plugin,
                               plugin_version=_distribution_version(entry.plugin), seed=seed)
    executor = executor or executors.LocalExecutor()
    bootstrap_seed = plan.seed
    plan = seeds.plan_for(plan, seed)
    try:
        setup = fitting.set_up_job(entry, dataset, plan, train_dataset)
        estimator = setup.estimator
        result.estimator_info = {**estimator.describe(), "resolved_config": estimator.resolved_config()}
        result.input_frames = input_frames(estimator.needs, plan.protocol.frame_step)
        if estimator.paper is not None:  # the leaderboard's reference table is made of these
            result.paper = estimator.paper.to_dict()
        if setup.skip:
            return result.end("skipped", setup.skip), None
        fit_info: dict[str, Any] = {"fit_s": 0.0}
        if estimator.trainable:
            train = train_dataset or dataset
            result.trained_on = train.label
            on_worker = (trainings or train_tasks.Trainings()).fit_info(
                estimator.name, fitting.fit_key(estimator, train, plan.protocol, plan.limit))
            fit_info = {**fitting.fit(estimator, train, plan, reporter, result.label), **(on_worker or {})}
        total = dataset.count(TEST_SPLIT, plan.protocol, plan.limit)
        reporter.job_started(result.label, dataset.label, "estimate", total)
        clips = wants_clip(dataset, estimator.needs)
        if test_pairs is None or (clips and not getattr(test_pairs, "with_clip", False)):
            test_pairs = Stream(dataset, plan.protocol, plan.limit, clips)
        job = _Job(entry, dataset, dataset_factory or type(dataset), plan, estimator, setup.recipe, fit_info,
                   executor, test_pairs, result.label)
        ev, result.tasks = job.estimate(total, reporter)
        if ev.n == 0:
            raise HmbenchError(f"{dataset.label} has no scorable pairs in its {TEST_SPLIT} split")
        if ev.raised.count:  # scored as unanswered; the leaderboard notes them
            result.raised_pairs = ev.raised.to_dict()
        if ev.raised.count == ev.n:  # not a hard pair: a broken estimator
            # memory that ran out may pass; a bug will not
            return result.end("failed", ev.raised.first_error, traceback=ev.raised.first_traceback,
                              retryable=(ev.raised.first_error or "").startswith("MemoryError")), None
        if ev.raised.count:
            reporter.message(f"{entry.name} on {dataset.label}: {ev.raised.count} pair(s) raised and count as NaN; "
                             f"the first, {ev.raised.first_pair_id}: {ev.raised.first_error}")
        result.metrics = score_evaluation(ev, plan.protocol, bootstrap_seed)
        result.split, result.dt_s = TEST_SPLIT, float(np.median(ev.dt_s))
        result.timing = {"setup_s": setup.setup_s, **fit_info, **ev.timing(), **threads.counts()}
        if executor.in_process and not plan.resume:  # the next forecast's rate; not a worker's or a part's
            rates.record_estimate(entry.name, ev.n, result.tasks.get("estimate_wall_s") or 0.0)
        return result, predictions_frame(ev, result.label, dataset.label, TEST_SPLIT)
    except (KeyboardInterrupt, TaskInterrupted):
        raise _Interrupted(result.end("interrupted", "interrupted by the user", retryable=True)) from None
    except _ShardFailed as failed:
        result.tasks = failed.tasks
        return result.end("failed", failed.outcome.error, traceback=failed.outcome.traceback,
                          retryable=failed.outcome.passing), None
    except train_tasks.TrainingFailed as failed:
        return result.end("failed", f"training task: {failed.outcome.error}", traceback=failed.outcome.traceback), None
    except Exception as exc:  # one broken estimator never takes down the others
        error, trace = failure_text(exc)
        return result.end("failed", error, traceback=trace, retryable=executors.passing(exc)), None


def _distribution_version(distribution: str) -> str | None:
    """The installed version of a plugin's distribution (None for one registered by hand)."""
    try:
        return importlib.metadata.version(distribution)
    except (importlib.metadata.PackageNotFoundError, ValueError):
        return None


class _ShardFailed(Exception):
    """A task of the job failed on every try; what finished is in the shard store."""

    def __init__(self, outcome: TaskOutcome, tasks: dict[str, Any]):
        super().__init__(outcome.error)
        self.outcome, self.tasks = outcome, tasks


@dataclass
class _Job:
    """The estimate step of one job: its shards as tasks on the executor, gathered in order."""

    entry: Entry
    dataset: Dataset
    dataset_factory: Callable[[str | None], Dataset]
    plan: RunPlan
    estimator: Estimator
    recipe: tuple[Callable[..., Estimator], dict[str, Any]]
    fit_info: dict[str, Any]
    executor: Executor
    test_pairs: Iterable[Pair]
    label: str

    def shard_size(self, total: int | None) -> int | None:
        if self.plan.shard_size is not None:
            return self.plan.shard_size
        if self.executor.in_process or not total:
            return None
        return auto_shard_size(total, self.plan.batch_size, self.executor.workers)

    def calls(self, shards: list[Shard], reporter: Reporter) -> list[tuple[Shard, Callable[..., Any], tuple[Any, ...]]]:
        """``(shard, fn, args)`` per shard, for ``executors.run_tasks``."""
        plan, dataset = self.plan, self.dataset
        clips = wants_clip(dataset, self.estimator.needs)
        if self.executor.in_process:  # the runner's own estimator; a whole split replays from memory
            def pairs(shard: Shard) -> Callable[[], Iterable[Pair]]:
                if len(shards) == 1:
                    return lambda: self.test_pairs
                stop = shard.stop
                assert stop is not None  # several shards: the split's size is known
                return lambda: open_range(dataset, TEST_SPLIT, plan.protocol, shard.start, stop, with_clip=clips)
            return [(s, evaluate_in_process, (self.estimator, pairs(s), plan.batch_size, reporter.advance))
                    for s in shards]
        fitted = None
        if self.estimator.trainable:  # what fitting.fit wrote or found in the cache, as the workers will load it
            fitted = FittedState.read(cache.fitted_dir(self.entry.name, self.fit_info["fit_key"]))
        shared = self.executor.share(fitted)
        factory, kwargs = self.recipe
        job = uuid.uuid4().hex  # workers keep the estimator they built for this job's later shards
        return [(s, run_shard, (ShardTask(job, factory, kwargs, plan.device, self.dataset_factory, dataset.arg,
                                          TEST_SPLIT, plan.protocol, plan.limit, plan.batch_size, s,
                                          with_clip=clips), shared))
                for s in shards]

    def estimate(self, total: int | None, reporter: Reporter) -> tuple[Evaluation, dict[str, Any]]:
        """The job's evaluation over every shard, and what run.json records about its tasks."""
        size = self.shard_size(total)
        shards = plan_shards(total, size)
        store = ShardStore(self.plan.out_dir)
        job_dir = store.job_dir(self.label, self.dataset.label)
        identity = {"estimator": self.estimator.describe(), "dataset": self.dataset.fingerprint(), "shard_size": size}
        # A resumed job keeps the shards its interrupted run finished, if they are this job's.
        parts: dict[Shard, Evaluation] = store.finished(job_dir, shards, identity) if self.plan.resume else {}
        info: dict[str, Any] = {"count": len(shards), "shard_size": size, "retried": 0, "workers": 0,
                                "reused": len(parts)}
        if parts:
            reporter.advance(sum(ev.n for ev in parts.values()))
        workers: set[str] = set()
        t0 = time.perf_counter()
        calls = [call for call in self.calls(shards, reporter) if call[0] not in parts]
        # In this process the estimators of a run share the flows between the split's frames.
        shared_flows = getattr(self.test_pairs, "flows", None) if self.executor.in_process else None
        with hflow.sharing(shared_flows):
            for outcome in executors.run_tasks(self.executor, calls, effective_retries(self.plan, self.executor)):
                info["retried"] += outcome.attempts - 1
                if not outcome.ok:
                    info.update(failed_shard=[outcome.key.start, outcome.key.stop], attempts=outcome.attempts,
                                finished=len(parts), finished_dir=str(job_dir) if parts else None)
                    raise _ShardFailed(outcome, info)
                ev = outcome.value
                if not self.executor.in_process:
                    ev = outcome.value.evaluation
                    workers.add(outcome.value.worker)
                    reporter.advance(ev.n)
                parts[outcome.key] = ev
                if len(shards) > 1:  # a lost worker or an interrupt loses no finished shard
                    store.write(job_dir, outcome.key, ev, identity)
                    reporter.tasks_done(len(parts), len(shards))
        info.update(estimate_wall_s=time.perf_counter() - t0, workers=len(workers) or 1)
        store.discard(job_dir)
        return Evaluation.concat([parts[s] for s in shards]), info


class _Interrupted(Exception):
    def __init__(self, result: results.JobResult):
        super().__init__("interrupted")
        self.result = result


def dataset_meta(dataset: Dataset, protocol: Protocol, limit: int | None) -> dict[str, Any]:
    """What run.json records of a dataset (``datasets.LABEL``); ``hmbench score`` records the same."""
    return {"name": dataset.name, "arg": dataset.arg, "fingerprint": dataset.fingerprint(),
            "version": dataset.version, "config": dataset.config(), "provides": sorted(dataset.provides),
            "test_pairs": dataset.count(TEST_SPLIT, protocol, limit), "seekable": dataset.seekable}


def run(plan: RunPlan, reporter: Reporter | None = None, executor: Executor | None = None,
        checked: preflight.Checked | None = None) -> tuple[str, list[results.JobResult]]:
    """Run every job of the plan; returns the final status and the job results (a resumed
    run's kept jobs first).

    Status is ``"complete"`` (every job ok or skipped), ``"failed"`` or ``"interrupted"``.
    ``executor`` defaults to the one the plan names, started here and stopped at the end.
    ``checked``: the plan's preflight (``preflight.check``), when the caller made it; else
    it is made here, before anything is written.

    Raises:
        HmbenchError: before anything is written, for anything the preflight refuses (an
            unknown option, a dataset that cannot be opened, ...), an executor that cannot
            start (see ``executors.create``), a ``shard_size`` that is not a multiple of
            ``batch_size``, or seeds that cannot run (``seeds.check_plan``).
    """
    check_shard_size(plan)
    if plan.retries is not None and plan.retries < 0:
        raise HmbenchError(f"--retries {plan.retries} must be 0 or more", hint="e.g. --retries 2")
    if checked is None:
        checked = preflight.check(plan, "run", reporter)
    plan = checked.applied(plan)
    if executor is None:
        with executors.create(plan.executor, plan.workers, plan.scheduler) as own:
            return run(plan, reporter, own, checked)
    reporter = reporter or Reporter()
    if plan.threads is not None:
        threads.configure(plan.threads)
    train_dataset = checked.train_dataset
    if plan.resume:
        run_file = Path(plan.out_dir) / results.RUN_FILE
        resume.check_unchanged(plan, results.read_meta(plan.out_dir), run_file, checked.datasets, train_dataset)
        writer = results.RunWriter.reopen(plan.out_dir, resume.KEPT_STATUSES, environment.environment())
    else:
        writer = results.RunWriter(plan.out_dir, {
            "command": plan.command, "cwd": str(Path.cwd()), "seed": plan.seed, "protocol": plan.protocol.to_dict(),
            "limit": plan.limit, "device": plan.device, "batch_size": plan.batch_size, "threads": plan.threads,
            "bootstrap_resamples": BOOTSTRAP_RESAMPLES, "pair_cache_mb": plan.pair_cache_mb,
            "executor": {**executor.describe(), "retries": effective_retries(plan, executor),
                         "shard_size": plan.shard_size},
            "environment": environment.environment(), "datasets": {},
            "train_on": None if train_dataset is None else {"label": train_dataset.label,
                                                            "fingerprint": train_dataset.fingerprint()},
            **({"seeds": list(plan.seeds)} if len(plan.seeds) > 1 else {}),
            **({"ensemble": True} if plan.ensemble else {}),
        })
    done = [results.JobResult.from_json(job) for job in writer.meta["results"]]  # a resumed run's kept jobs
    finished = {(job.label, job.dataset) for job in done}
    specs = seeds.job_specs(plan)
    status = "complete"
    try:
        for dataset_entry, arg in plan.datasets:
            label = dataset_label(dataset_entry.name, arg)
            todo = [spec for spec in specs if (spec.label, label) not in finished]
            if not todo:
                continue
            try:
                dataset = checked.datasets[label]
                recorded = writer.meta["datasets"].get(dataset.label, {})  # a resumed run's dt_s stays
                described = dataset_meta(dataset, plan.protocol, plan.limit)
                writer.meta["datasets"][dataset.label] = {**recorded, **described}
            except Exception as exc:  # a dataset that fails anyway fails its jobs, not the run
                hint = getattr(exc, "hint", None)
                why = f"{exc} (hint: {hint})" if hint else str(exc)
                reporter.message(f"dataset {label} failed: {why}")
                for spec in todo:
                    failed = results.JobResult(spec.entry.name, label, "failed",
                                               f"dataset: {type(exc).__name__}: {why}", plugin=spec.entry.plugin,
                                               retryable=executors.passing(exc), seed=spec.seed,
                                               ensemble={"seeds": list(spec.ensemble)} if spec.ensemble else None)
                    writer.add_result(failed, None)
                    done.append(failed)
                    reporter.job_finished(failed)
                continue
            test_pairs = TestPairs(dataset, plan.protocol, plan.limit, plan.pair_cache_mb,
                                   with_clip=any(wants_clip(dataset, spec.entry.needs) for spec in todo))
            trainings = train_tasks.train_all(todo, dataset, dataset_entry.load(), plan, executor, reporter,
                                              train_dataset)
            rows = ensemble.SeedRows(plan.out_dir, dataset.label)
            for spec in todo:
                if spec.ensemble:
                    result, predictions = ensemble.ensemble_job(spec, dataset.label, done, rows.of, plan)
                else:
                    result, predictions = run_job(spec.entry, dataset, plan, reporter, test_pairs, executor,
                                                  dataset_entry.load(), train_dataset, spec.seed, trainings)
                if result.dt_s is not None:  # the leaderboard states Δt in seconds too
                    writer.meta["datasets"][dataset.label].setdefault("dt_s", result.dt_s)
                writer.add_result(result, predictions)
                rows.keep(result.label, predictions)
                done.append(result)
                reporter.job_finished(result)
    except _Interrupted as stop:
        writer.add_result(stop.result, None)
        done.append(stop.result)
        reporter.job_finished(stop.result)
        status = "interrupted"
    except (KeyboardInterrupt, TaskInterrupted):  # between jobs, opening a dataset, or in a training task
        status = "interrupted"
    if status != "interrupted" and any(r.status == "failed" for r in done):
        status = "failed"
    _record_statistics(writer, plan, reporter)
    writer.finish(status)
    return status, done


def _record_statistics(writer: results.RunWriter, plan: RunPlan, reporter: Reporter) -> None:
    """run.json's paired ``comparisons`` and ``seed_groups`` of every finished job (``results.paired``).

    They are extras over each job's own scores: a failure here is a message, never a failed run.
    """
    for key in ("comparisons", "seed_groups"):  # a resumed run's are made anew
        writer.meta.pop(key, None)
    try:
        writer.meta.update(paired.run_statistics(results.load(plan.out_dir), plan.seed))
    except Exception as exc:  # noqa: BLE001 - the jobs are saved; the comparisons are not needed to read them
        reporter.message(f"paired comparisons not recorded: {type(exc).__name__}: {exc}")
