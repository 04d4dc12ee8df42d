"""What a run does, as data: ``RunPlan`` (estimators x datasets under one protocol) and its checks.

The command line (``hmbench.cli``) and the Python API build a plan; ``runner.run``,
``fitting.train`` and ``prediction.predict`` carry it out. Nothing here opens a dataset or
builds an estimator.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hmbench.engine import executors
from hmbench.engine.executors import Executor
from hmbench.errors import HmbenchError
from hmbench.protocol import Protocol
from hmbench.registry import Entry


@dataclass
class RunPlan:
    """What ``run`` does: estimators x datasets under one protocol."""

    estimators: list[Entry]
    datasets: list[tuple[Entry, str | None]]
    protocol: Protocol
    out_dir: Path
    limit: int | None = None
    seed: int = 0
    device: str = "cpu"
    batch_size: int = 64
    command: list[str] = field(default_factory=list)
    #: Keyword arguments for estimator factories, by estimator name (``"*"``: every estimator),
    #: e.g. ``{"*": {"profile": "cpu"}, "vgg-flow": {"weights": "w.pt"}}``. A factory gets only
    #: those its signature names (see ``construct_estimator``).
    estimator_options: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: Keep a dataset's test pairs in memory after the first estimator's pass, up to this
    #: many MB, so the others do not render or decode them again (0: always stream).
    pair_cache_mb: int = 2048
    #: Where tasks run (``executors.create``): ``"local"``, ``"process"`` or ``"dask"``,
    #: with ``workers`` (process pool or LocalCluster size) and ``scheduler`` (dask).
    executor: str = "local"
    workers: int | None = None
    scheduler: str | None = None
    #: Tries after a task's first failure (None: ``executors.DEFAULT_RETRIES``, none on local).
    retries: int | None = None
    #: Pairs per task, a multiple of ``batch_size`` (None: the whole split on local, about
    #: four tasks per worker elsewhere).
    shard_size: int | None = None
    #: Threads for torch, OpenCV and hmbench's pool in this process (``hmbench.threads``;
    #: None: leave this process's settings alone; the CLI's default is the CPU cores).
    #: Pool workers of ``process``/``dask`` use one each.
    threads: int | None = None
    #: Continue the run already in ``out_dir`` (``hmbench.resume``) instead of replacing it.
    resume: bool = False
    #: Where learned estimators train (``--train-on``): this dataset's train split for
    #: every dataset scored; None: each dataset's own.
    train_on: tuple[Entry, str | None] | None = None
    #: Several training seeds (``--seeds``, see ``engine.seeds``): every learned estimator that
    #: takes a seed trains and is scored once per seed, ``seed`` being the first; empty: one seed,
    #: ``seed``, as always.
    seeds: tuple[int, ...] = ()
    #: With several seeds, one more job per such estimator: the median of its seeds (``--ensemble``).
    ensemble: bool = False


def effective_retries(plan: RunPlan, executor: Executor) -> int:
    """``plan.retries``, or the default: none in this process, ``executors.DEFAULT_RETRIES`` elsewhere."""
    if plan.retries is not None:
        return plan.retries
    return 0 if executor.in_process else executors.DEFAULT_RETRIES


def check_shard_size(plan: RunPlan) -> None:
    """Shards are cut at batch boundaries, so every executor batches pairs the same way."""
    size, batch = plan.shard_size, plan.batch_size
    if size is not None and (size < 1 or size % batch):
        multiple = max(1, -(-size // batch)) * batch
        raise HmbenchError(f"--shard-size {size} is not a multiple of --batch-size {batch}",
                           hint=f"shards are cut at batch boundaries so that every executor gives the same "
                                f"predictions; e.g. --shard-size {multiple}")


def parse_dataset_specs(spec: str) -> list[tuple[str, str | None]]:
    """``"synthetic,recording:/data/x"`` -> ``[("synthetic", None), ("recording", "/data/x")]``."""
    out: list[tuple[str, str | None]] = []
    for raw in spec.split(","):
        raw = raw.strip()
        if not raw:
            continue
        name, sep, arg = raw.partition(":")
        out.append((name, arg if sep else None))
    if not out:
        raise HmbenchError(f"no dataset named in {spec!r}", hint="e.g. --datasets synthetic")
    return out
