"""Shards: a job's test split cut into ranges of pairs, the task that evaluates one, their files.

A task is (estimator, dataset, shard). ``ShardTask`` carries everything a worker needs and
nothing live: the estimator's factory and options, the dataset's factory and argument, the
protocol and the shard's pair range. The fitted state travels beside it as ``FittedState``
(the files the estimator's ``save_fitted`` wrote; fitting happens once, in the runner).
On the worker ``run_shard`` builds the estimator, restores that state, opens the dataset
and evaluates ``dataset.pairs_range(start, stop)``; it keeps both for the job's next shard.

Shards are cut at batch boundaries, so every executor hands the estimator the same batches
and predictions agree pair for pair. ``ShardStore`` writes each finished shard into the run
directory as it arrives, so a lost worker (or runner) loses no finished shard.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import shutil
import socket
import tempfile
import threading
import traceback
from collections import OrderedDict
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hmbench.dataset import Dataset, open_pairs, open_range
from hmbench.engine.evaluation import Evaluation, InvalidPredictions, RaisedPairs, evaluate
from hmbench.engine.executors import TaskError, TaskInterrupted, passing
from hmbench.errors import HmbenchError
from hmbench.estimator import Estimator
from hmbench.pair import Pair
from hmbench.protocol import Protocol
from hmbench.results import atomic_write_bytes, atomic_write_json, json_safe

SHARDS_DIR = "shards"
#: In each job's shard folder: which job the shards belong to (see ``ShardStore.finished``).
_IDENTITY_FILE = "job.json"
#: Shards planned per worker when ``--shard-size`` is not given: room to even out slow shards.
SHARDS_PER_WORKER = 4
#: Jobs (estimator objects) and datasets a worker thread keeps for the shards that follow.
_KEEP = 2


@dataclass(frozen=True)
class Shard:
    """Pairs ``start`` to ``stop - 1`` of a split; ``stop`` None: to the end (size unknown)."""

    start: int
    stop: int | None

    def __str__(self) -> str:
        return f"pairs {self.start}-" + ("end" if self.stop is None else str(self.stop - 1))


def plan_shards(total: int | None, shard_size: int | None) -> list[Shard]:
    """Consecutive shards of ``shard_size`` pairs covering ``total``; one shard when either is None."""
    if total is None or shard_size is None or total <= shard_size:
        return [Shard(0, total)]
    return [Shard(a, min(a + shard_size, total)) for a in range(0, total, shard_size)]


def auto_shard_size(total: int, batch_size: int, workers: int) -> int:
    """About ``SHARDS_PER_WORKER`` shards per worker, in whole batches, at least one batch."""
    per_shard = -(-total // (SHARDS_PER_WORKER * max(1, workers)))
    return max(1, -(-per_shard // batch_size)) * batch_size


@dataclass
class FittedState:
    """The files of a fitted state directory, so it can travel to a worker without a shared disk."""

    files: dict[str, bytes]

    @classmethod
    def read(cls, directory: Path) -> FittedState:
        return cls({p.relative_to(directory).as_posix(): p.read_bytes()
                    for p in sorted(directory.rglob("*")) if p.is_file()})

    def write(self, directory: Path) -> None:
        """The files into ``directory`` (as ``save_fitted`` wrote them)."""
        for name, data in self.files.items():
            path = Path(directory) / name
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)

    def restore(self, estimator: Estimator) -> None:
        """``estimator.load_fitted`` from a temporary copy of the files."""
        with tempfile.TemporaryDirectory(prefix="hmbench-fitted-") as tmp:
            self.write(Path(tmp))
            estimator.load_fitted(Path(tmp))


@dataclass
class ShardTask:
    """One shard of one job, as a worker receives it (picklable: factories travel by reference).

    Attributes:
        job: identifies the job's estimator and fitted state; a worker reuses the
            estimator it built for the same ``job``.
        keep_unlabeled: estimate pairs without truth too (``evaluate``'s option; predict).
        with_clip: read the pairs with their clips (the estimator needs ``"clip"``).
    """

    job: str
    estimator_factory: Callable[..., Estimator]
    estimator_kwargs: dict[str, Any]
    device: str
    dataset_factory: Callable[[str | None], Dataset]
    dataset_arg: str | None
    split: str
    protocol: Protocol
    limit: int | None
    batch_size: int
    shard: Shard
    keep_unlabeled: bool = False
    with_clip: bool = False


@dataclass
class ShardResult:
    """What a worker sends back: the shard's evaluation and where it ran."""

    evaluation: Evaluation
    worker: str


def failure_text(exc: BaseException) -> tuple[str, str | None]:
    """How a failure is recorded: ``"TypeName: message"`` and a traceback (None for user errors)."""
    quiet = isinstance(exc, (HmbenchError, InvalidPredictions))
    return f"{type(exc).__name__}: {exc}", None if quiet else traceback.format_exc()


def guarded(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` with its failure as ``TaskError`` and an interrupt as ``TaskInterrupted``."""
    try:
        return fn(*args)
    except KeyboardInterrupt:
        raise TaskInterrupted("interrupted by the user") from None
    except Exception as exc:
        raise TaskError(*failure_text(exc), passing=passing(exc)) from None


def evaluate_in_process(estimator: Estimator, pairs: Callable[[], Iterable[Pair]], batch_size: int,
                        on_batch: Callable[[int], None] | None) -> Evaluation:
    """A shard evaluated with the runner's own estimator (``local``); ``pairs()`` opens it afresh per try."""
    return guarded(lambda: evaluate(estimator, pairs(), batch_size, on_batch))


class _WorkerCache(threading.local):
    """Per worker thread: the last estimators (by job) and datasets built here."""

    def __init__(self) -> None:
        self.estimators: OrderedDict[str, Estimator] = OrderedDict()
        self.datasets: OrderedDict[tuple[str, str | None], Dataset] = OrderedDict()


_cache = _WorkerCache()


def _kept(store: OrderedDict[Any, Any], key: Any, make: Callable[[], Any]) -> Any:
    if key in store:
        store.move_to_end(key)
    else:
        store[key] = make()
        while len(store) > _KEEP:
            store.popitem(last=False)
    return store[key]


def _build_estimator(task: ShardTask, fitted: FittedState | None) -> Estimator:
    estimator = task.estimator_factory(**task.estimator_kwargs)
    estimator.device = task.device
    if fitted is not None:
        fitted.restore(estimator)
    return estimator


def run_shard(task: ShardTask, fitted: FittedState | None) -> ShardResult:
    """Evaluate one shard on this worker (what ``process`` and ``dask`` run)."""

    def work() -> ShardResult:
        estimator = _kept(_cache.estimators, task.job, lambda: _build_estimator(task, fitted))
        factory = task.dataset_factory
        dataset = _kept(_cache.datasets, (f"{factory.__module__}.{factory.__qualname__}", task.dataset_arg),
                        lambda: factory(task.dataset_arg))
        start, stop = task.shard.start, task.shard.stop
        pairs = (open_pairs(dataset, task.split, task.protocol, task.limit, with_clip=task.with_clip)
                 if stop is None else
                 open_range(dataset, task.split, task.protocol, start, stop, with_clip=task.with_clip))
        return ShardResult(evaluate(estimator, pairs, task.batch_size, keep_unlabeled=task.keep_unlabeled),
                           f"{socket.gethostname()}:{os.getpid()}")

    return guarded(work)


class ShardStore:
    """Finished shards under ``RUN_DIR/shards/<job>/``, one ``.npz`` each, written atomically."""

    def __init__(self, run_dir: Path):
        self.root = Path(run_dir) / SHARDS_DIR

    def job_dir(self, estimator: str, dataset: str) -> Path:
        """A file-system-safe folder name for one job, unique per (estimator, dataset)."""
        raw = f"{estimator}@{dataset}"
        safe = re.sub(r"[^A-Za-z0-9._@-]+", "_", raw)[:80]
        return self.root / f"{safe}-{hashlib.sha256(raw.encode()).hexdigest()[:8]}"

    def write(self, job_dir: Path, shard: Shard, ev: Evaluation, identity: dict[str, Any]) -> Path:
        """Store a finished shard; ``identity`` (JSON: the estimator's ``describe()``, the
        dataset's fingerprint, the shard size) says which job it belongs to."""
        job_dir.mkdir(parents=True, exist_ok=True)
        identity_file = job_dir / _IDENTITY_FILE
        if not identity_file.is_file():
            atomic_write_json(identity_file, identity)
        arrays: dict[str, np.ndarray] = {
            "pair_ids": np.asarray(ev.pair_ids, dtype=str), "dt_s": ev.dt_s, "truth_deg_s": ev.truth_deg_s,
            "prediction_deg_s": ev.prediction_deg_s, "batch_wall_s": np.asarray(ev.batch_wall_s, dtype=float),
            "batch_cpu_s": np.asarray(ev.batch_cpu_s, dtype=float),
            "batch_sizes": np.asarray(ev.batch_sizes, dtype=int),
            "raised_count": np.asarray(ev.raised.count),
            "raised_first": np.asarray([ev.raised.first_pair_id or "", ev.raised.first_error or "",
                                        ev.raised.first_traceback or ""], dtype=str)}
        for name in ("truth_omega_rad_s", "prediction_omega_rad_s"):
            if getattr(ev, name) is not None:
                arrays[name] = getattr(ev, name)
        buf = io.BytesIO()
        np.savez(buf, **arrays)  # type: ignore[arg-type]  # numpy's stub reads **arrays as its keywords
        path = self._path(job_dir, shard)
        atomic_write_bytes(path, buf.getvalue())
        return path

    @staticmethod
    def _path(job_dir: Path, shard: Shard) -> Path:
        return job_dir / f"{shard.start:09d}-{'end' if shard.stop is None else f'{shard.stop:09d}'}.npz"

    def finished(self, job_dir: Path, shards: list[Shard], identity: dict[str, Any]) -> dict[Shard, Evaluation]:
        """The shards of ``shards`` already stored for this job (what a resumed job keeps).

        Nothing when the stored shards belong to another estimator version or
        configuration, dataset or shard size (``identity`` differs), or cannot be read.
        """
        try:
            stored = json.loads((job_dir / _IDENTITY_FILE).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}
        if stored != json_safe(identity):
            return {}
        out: dict[Shard, Evaluation] = {}
        for shard in shards:
            path = self._path(job_dir, shard)
            if path.is_file():
                try:
                    out[shard] = self.read(path)
                except (OSError, ValueError, KeyError):  # half a file: compute the shard again
                    continue
        return out

    @staticmethod
    def read(path: Path) -> Evaluation:
        """A shard file back as an ``Evaluation``."""
        with np.load(path) as z:
            def get(name: str) -> np.ndarray | None:
                return z[name] if name in z.files else None

            first = [str(v) or None for v in z["raised_first"]] if "raised_first" in z.files else [None] * 3
            count = int(z["raised_count"]) if "raised_count" in z.files else 0
            raised = RaisedPairs(count, first[1], first[0], first[2])
            return Evaluation(pair_ids=[str(i) for i in z["pair_ids"]], dt_s=z["dt_s"], truth_deg_s=z["truth_deg_s"],
                              prediction_deg_s=z["prediction_deg_s"], truth_omega_rad_s=get("truth_omega_rad_s"),
                              prediction_omega_rad_s=get("prediction_omega_rad_s"),
                              batch_wall_s=z["batch_wall_s"].tolist(), batch_cpu_s=z["batch_cpu_s"].tolist(),
                              batch_sizes=z["batch_sizes"].tolist(), raised=raised)

    def discard(self, job_dir: Path) -> None:
        """Remove a job's shards (its rows are in predictions.csv now), and ``shards/`` once empty."""
        shutil.rmtree(job_dir, ignore_errors=True)
        try:
            self.root.rmdir()
        except OSError:
            pass
