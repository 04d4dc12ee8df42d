"""``hmbench predict``: one estimator over every pair of the user's own footage, nothing scored.

A PATH is read by the dataset plugin whose ``Dataset.opens`` answers highest (a GoPro file,
a recording, any other video or frames folder), or by the one the user names as
``NAME:ARG``; predict reads its ``PREDICT_SPLIT`` (every pair, truth where the source has a
sensor). The estimator is built, checked and fitted by the same job set-up as ``run``
(``fitting.set_up_job``, ``fitting.fit``: ``--weights``, the cache ``hmbench train`` filled,
or ``--train-on``). Pairs go through ``evaluation.evaluate_batches`` in this process, or as
shards on an executor (``shards.run_shard``), pairs without truth kept; rows are handed on in
pair order as they finish, so memory holds a batch of frames, never the video.
"""

from __future__ import annotations

import dataclasses
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hmbench import cache, threads
from hmbench.dataset import PREDICT_SPLIT, Dataset, dataset_label, open_pairs, wants_clip
from hmbench.engine import executors, fitting, preflight, readers
from hmbench.engine.evaluation import Evaluation, evaluate_batches
from hmbench.engine.executors import Executor
from hmbench.engine.plan import RunPlan, effective_retries
from hmbench.engine.shards import FittedState, ShardTask, auto_shard_size, plan_shards, run_shard
from hmbench.errors import HmbenchError
from hmbench.protocol import Protocol
from hmbench.registry import Entry, Registry
from hmbench.reporter import Reporter
from hmbench.results.store import PREDICT_BASE_COLUMNS as BASE_COLUMNS
from hmbench.results.store import PREDICT_DIRECTION_COLUMNS as DIRECTION_COLUMNS
from hmbench.results.store import PREDICT_TAIL_COLUMNS as TAIL_COLUMNS
from hmbench.results.store import PREDICT_TRUTH_COLUMN as TRUTH_COLUMN


@dataclass
class Source:
    """One PATH of ``predict``: the text the user gave (the CSV's ``source``) and the dataset that reads it."""

    text: str
    entry: Entry
    arg: str | None
    dataset: Dataset | None = None

    @property
    def label(self) -> str:
        """The dataset's label (``NAME:ARG``), as the preflight keys what it opened."""
        return dataset_label(self.entry.name, self.arg)


def open_source(text: str, registry: Registry, query: Mapping[str, str]) -> Source:
    """Which dataset reads ``text``, with ``query`` (``intrinsics``, ``hfov``, ``fps``) added to its argument.

    As for ``run -d`` (``readers``): ``NAME:ARG`` names a registered dataset
    (``gopro:clip.mp4``, or a plugin's kind no other dataset opens); otherwise an existing
    path goes to the dataset whose ``opens`` answers highest.

    Raises:
        HmbenchError: nothing exists there, no dataset opens it, or two open it equally well.
    """
    name, sep, arg = text.partition(":")
    path = Path(text).expanduser()
    if sep and name in registry.entries:
        entry = registry.get(name)
    elif path.exists():
        entry, arg = readers.reader_of(path, registry, text), str(path.resolve())  # workers may run elsewhere
    else:
        raise HmbenchError(f"{text} does not exist", hint=f"give {readers.KINDS}, or NAME:ARG for a dataset")
    if query:
        arg = f"{arg}{'&' if '?' in arg else '?'}" + "&".join(f"{k}={v}" for k, v in query.items())
    return Source(text, entry, arg)


def _opened(source: Source) -> Dataset:
    """``source``'s dataset, as the preflight opened it (or constructed now)."""
    if source.dataset is None:
        source.dataset = source.entry.load()(source.arg)
    return source.dataset


def _needs_hint(missing: frozenset[str], train_hint: str) -> str:
    if "camera" in missing:
        return ("give the camera: --hfov DEG (its horizontal field of view), --camera camera.json, or a "
                "camera.json beside the file")
    if "train" in missing:
        return train_hint
    return "choose an estimator without that need (hmbench list shows needs)"


@dataclass
class _Prepared:
    """One source, checked, with the estimator that will read it."""

    source: Source
    setup: fitting.JobSetUp
    fitted: FittedState | None


def _prepare(entry: Entry, sources: Sequence[Source], plan: RunPlan, reporter: Reporter,
             train_hint: str, train_dataset: Dataset | None) -> list[_Prepared]:
    """Set up (and fit, or restore) the estimator for every source before anything is written."""
    prepared = []
    for source in sources:
        dataset = _opened(source)
        setup = fitting.set_up_job(entry, dataset, plan, train_dataset)
        if setup.skip:
            estimator = setup.estimator
            missing = frozenset(set(estimator.needs) - set(dataset.provides))  # which fix to suggest
            if not missing and estimator.trainable:
                missing = frozenset({"train"})
            raise HmbenchError(f"{entry.name} cannot predict {source.text}: it {setup.skip}",
                               hint=_needs_hint(missing, train_hint))
        fitted = None
        if setup.estimator.trainable:  # the state hmbench train cached, or trained now, once
            trained_on = train_dataset or dataset
            info = fitting.fit(setup.estimator, trained_on, plan, reporter)
            fitted = FittedState.read(cache.fitted_dir(entry.name, info["fit_key"]))
            how = "from the cache" if info["fit_cache"] == "hit" else f"trained now, in {info['fit_s']:.1f} s"
            reporter.message(f"{entry.name}: state trained on {trained_on.label} ({how})")
        prepared.append(_Prepared(source, setup, fitted))
    return prepared


def columns(gives_direction: bool, with_truth: bool) -> list[str]:
    """The CSV's header for an estimator and a set of sources."""
    return [*BASE_COLUMNS, *(DIRECTION_COLUMNS if gives_direction else ()),
            *((TRUTH_COLUMN,) if with_truth else ()), *TAIL_COLUMNS]


def rows(source: str, ev: Evaluation, estimator: str, protocol: Protocol, header: Sequence[str]) -> pd.DataFrame:
    """One row per pair of ``ev``, with the columns of ``header`` (see ``columns``)."""
    times = ev.times_s if ev.times_s is not None else np.full((ev.n, 2), np.nan)
    frame = pd.DataFrame({"source": source, "pair_id": ev.pair_ids, "t0_s": times[:, 0], "t1_s": times[:, 1],
                          "speed_deg_s": ev.prediction_deg_s})
    if DIRECTION_COLUMNS[0] in header:
        omega = ev.prediction_omega_rad_s if ev.prediction_omega_rad_s is not None else np.full((ev.n, 3), np.nan)
        for i, name in enumerate(DIRECTION_COLUMNS):
            frame[name] = omega[:, i]
    if TRUTH_COLUMN in header:
        frame[TRUTH_COLUMN] = ev.truth_deg_s
    frame["estimator"], frame["width_px"], frame["height_px"] = estimator, protocol.width, protocol.height
    return frame[list(header)]


def check(plan: RunPlan, sources: Sequence[Source], reporter: Reporter | None = None) -> preflight.Checked:
    """The preflight of a prediction (``preflight.check``): the estimator, its options and every
    source opened and checked, each source given the dataset opened for it."""
    plan = dataclasses.replace(plan, datasets=[(source.entry, source.arg) for source in sources])
    checked = preflight.check(plan, "predict", reporter, named={s.label: s.text for s in sources})
    for source in sources:
        source.dataset = checked.datasets[source.label]
    return checked


def predict(plan: RunPlan, sources: Sequence[Source], write: Callable[[pd.DataFrame], None], *,
            header: Callable[[list[str]], None] | None = None, stride: int = 1, reporter: Reporter | None = None,
            executor: Executor | None = None, train_hint: str = "", checked: preflight.Checked | None = None) -> int:
    """Estimate every pair of every source with the plan's one estimator; returns how many pairs.

    Args:
        plan: a ``RunPlan`` with one estimator; its protocol is the training protocol, and
            ``stride`` sets the pairs' (``Protocol.pair_stride``). ``limit``: at most that
            many pairs per source (and per train split, as in ``run``).
        sources: from ``open_source``.
        write: receives the rows (``rows``) of each finished batch or shard, in pair order.
        header: receives the column names once, before the first rows.
        executor: where the estimate runs (default: this process); the same rows anywhere.
        train_hint: the hint for a learned estimator that has nothing to learn from.
        checked: the prediction's preflight (``check``), when the caller made it; else it is
            made here.

    Raises:
        HmbenchError: before any row, for a source no dataset reads or an estimator that
            cannot run on it (no camera, nothing to train on); while streaming, for a
            source that turns out unreadable (e.g. frames of mixed sizes).
    """
    if checked is None:
        checked = check(plan, sources, reporter)
    plan = checked.applied(plan)
    reporter = reporter or Reporter()
    executor = executor or executors.LocalExecutor()
    if plan.threads is not None:
        threads.configure(plan.threads)
    (entry,) = plan.estimators
    prepared = _prepare(entry, sources, plan, reporter, train_hint, checked.train_dataset)
    protocol = dataclasses.replace(plan.protocol, pair_stride=stride)
    totals = [_opened(item.source).count(PREDICT_SPLIT, protocol, plan.limit) for item in prepared]
    for item, total in zip(prepared, totals):
        if total == 0:
            raise HmbenchError(f"{item.source.text} has no two frames {protocol.frame_step} apart to pair",
                               hint="use a smaller --frame-step, or a longer video")
    names = columns(prepared[0].setup.estimator.gives_direction, any(_opened(p.source).has_truth for p in prepared))
    if header is not None:
        header(names)
    total_pairs = 0
    for item, total in zip(prepared, totals):
        dataset = _opened(item.source)
        reporter.job_started(entry.name, item.source.text, "predict", total)
        parts = (_in_process(item, dataset, protocol, plan, reporter) if executor.in_process else
                 _on_workers(item, dataset, protocol, plan, total, executor, effective_retries(plan, executor),
                             reporter))
        for ev in parts:
            write(rows(item.source.text, ev, entry.name, protocol, names))
            total_pairs += ev.n
    return total_pairs


def _in_process(item: _Prepared, dataset: Dataset, protocol: Protocol, plan: RunPlan,
                reporter: Reporter) -> Iterator[Evaluation]:
    pairs = open_pairs(dataset, PREDICT_SPLIT, protocol, plan.limit,
                       with_clip=wants_clip(dataset, item.setup.estimator.needs))
    for ev in evaluate_batches(item.setup.estimator, pairs, plan.batch_size, keep_unlabeled=True):
        reporter.advance(ev.n)
        yield ev


def _on_workers(item: _Prepared, dataset: Dataset, protocol: Protocol, plan: RunPlan, total: int | None,
                executor: Executor, retries: int, reporter: Reporter) -> Iterator[Evaluation]:
    """The source's shards on ``executor``, yielded in pair order as the ones before them finish."""
    size = plan.shard_size or (auto_shard_size(total, plan.batch_size, executor.workers) if total else None)
    shards = plan_shards(total, size)
    factory, kwargs = item.setup.recipe
    shared, job = executor.share(item.fitted), uuid.uuid4().hex
    calls = [(s, run_shard, (ShardTask(job, factory, kwargs, plan.device, item.source.entry.load(), item.source.arg,
                                       PREDICT_SPLIT, protocol, plan.limit, plan.batch_size, s, keep_unlabeled=True,
                                       with_clip=wants_clip(dataset, item.setup.estimator.needs)),
                             shared)) for s in shards]
    done: dict[Any, Evaluation] = {}
    following = 0
    for outcome in executors.run_tasks(executor, calls, retries):
        if not outcome.ok:
            raise HmbenchError(f"{item.source.text}, {outcome.key}: {outcome.error}",
                               hint="fix the source (the error names it); the output was not written")
        done[outcome.key] = outcome.value.evaluation
        reporter.advance(outcome.value.evaluation.n)
        reporter.tasks_done(len(done) + following, len(shards))
        while following < len(shards) and shards[following] in done:
            yield done.pop(shards[following])
            following += 1
