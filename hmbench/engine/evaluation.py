"""Running one estimator over a stream of pairs: batches, blind pairs, checks, timing.

A batch whose estimator call raises is estimated again pair by pair, and a pair that still
raises is recorded as NaN (``RaisedPairs`` counts them and keeps the first error), so one
pair that an estimator cannot handle costs that pair, not the job. Predictions of the
wrong shape or sign are a broken estimator, not a hard pair: they fail the job.

``evaluate`` is what every executor runs, in-process or on a worker: the runner calls it on
a whole test split or on one shard of it (``Evaluation.concat`` joins shards back in order),
so predictions do not depend on where they were computed. ``evaluate_batches`` yields the
same evaluation batch by batch, for callers that stream their rows (``hmbench predict``).
"""

from __future__ import annotations

import itertools
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hmbench import flow
from hmbench.estimator import Estimator
from hmbench.pair import Pair


class InvalidPredictions(Exception):
    """An estimator returned something that is not one speed per pair."""


@dataclass
class RaisedPairs:
    """Pairs whose estimate raised even on their own (recorded as NaN predictions).

    Attributes:
        count: how many pairs raised.
        first_error: ``"TypeName: message"`` of the first, or None.
        first_pair_id: its ``pair_id``, or None.
        first_traceback: its traceback, or None.
    """

    count: int = 0
    first_error: str | None = None
    first_pair_id: str | None = None
    first_traceback: str | None = None

    def add(self, pair_id: str, exc: BaseException) -> None:
        """Count one pair that raised ``exc`` (call from its ``except`` block, for the traceback)."""
        if self.count == 0:
            self.first_error, self.first_pair_id = f"{type(exc).__name__}: {exc}", pair_id
            self.first_traceback = traceback.format_exc()
        self.count += 1

    @classmethod
    def merge(cls, parts: Sequence[RaisedPairs]) -> RaisedPairs:
        """The raised pairs of consecutive shards: counts added, the earliest first error kept."""
        first = next((p for p in parts if p.count), cls())
        return cls(sum(p.count for p in parts), first.first_error, first.first_pair_id, first.first_traceback)

    def to_dict(self) -> dict[str, Any]:
        return {"count": self.count, "first_error": self.first_error, "first_pair_id": self.first_pair_id}


@dataclass
class Evaluation:
    """Predictions of one estimator on one stream of pairs, and how long they took.

    Arrays are (N,) unless noted; ``omega_*`` are (N, 3) rad/s or None.
    """

    pair_ids: list[str]
    dt_s: np.ndarray
    truth_deg_s: np.ndarray
    prediction_deg_s: np.ndarray
    truth_omega_rad_s: np.ndarray | None
    prediction_omega_rad_s: np.ndarray | None
    batch_wall_s: list[float] = field(default_factory=list)
    batch_cpu_s: list[float] = field(default_factory=list)
    batch_sizes: list[int] = field(default_factory=list)
    raised: RaisedPairs = field(default_factory=RaisedPairs)
    #: (N, 2) float64 ``meta["t0_s"]``, ``meta["t1_s"]`` of each pair (seconds), or None
    #: when a pair's dataset does not give them.
    times_s: np.ndarray | None = None

    @property
    def n(self) -> int:
        return len(self.pair_ids)

    @classmethod
    def concat(cls, parts: Sequence[Evaluation]) -> Evaluation:
        """One evaluation from consecutive shards' evaluations, in the order given."""
        parts = [p for p in parts if p.n] or list(parts[:1])  # a shard without scorable pairs adds nothing
        if len(parts) == 1:
            return parts[0]
        omegas = [p.truth_omega_rad_s for p in parts]
        preds = [p.prediction_omega_rad_s for p in parts]
        times = [p.times_s for p in parts]
        return cls(
            pair_ids=[i for p in parts for i in p.pair_ids],
            dt_s=np.concatenate([p.dt_s for p in parts]),
            truth_deg_s=np.concatenate([p.truth_deg_s for p in parts]),
            prediction_deg_s=np.concatenate([p.prediction_deg_s for p in parts]),
            truth_omega_rad_s=joined(np.concatenate, omegas),
            prediction_omega_rad_s=joined(np.concatenate, preds),
            batch_wall_s=[s for p in parts for s in p.batch_wall_s],
            batch_cpu_s=[s for p in parts for s in p.batch_cpu_s],
            batch_sizes=[s for p in parts for s in p.batch_sizes],
            raised=RaisedPairs.merge([p.raised for p in parts]),
            times_s=joined(np.concatenate, times),
        )

    def timing(self) -> dict[str, Any]:
        """Median per-pair wall and process-CPU time over batches, and throughput."""
        sizes = np.asarray(self.batch_sizes, dtype=float)
        if sizes.size == 0:
            return {"ms_per_pair_wall": None, "ms_per_pair_cpu": None, "pairs_per_s": None, "batches": 0}
        wall = np.asarray(self.batch_wall_s) / sizes
        cpu = np.asarray(self.batch_cpu_s) / sizes
        total_wall = float(np.sum(self.batch_wall_s))
        return {
            "ms_per_pair_wall": float(np.median(wall) * 1e3),
            "ms_per_pair_cpu": float(np.median(cpu) * 1e3),
            "pairs_per_s": float(sizes.sum() / total_wall) if total_wall > 0 else None,
            "batches": int(sizes.size),
        }


def joined(join: Callable[[list[np.ndarray]], np.ndarray], arrays: Sequence[np.ndarray | None]) -> np.ndarray | None:
    """``join(arrays)`` (``np.concatenate``, ``np.stack``) when every array is there, else None:
    one part without angular velocity or times makes the whole without."""
    present = [a for a in arrays if a is not None]
    return join(present) if len(present) == len(arrays) else None


def _batches(pairs: Iterable[Pair], size: int) -> Iterator[list[Pair]]:
    it = iter(pairs)
    while batch := list(itertools.islice(it, size)):
        yield batch


def _check_speeds(values: Any, n: int, estimator: str) -> np.ndarray:
    try:
        out = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InvalidPredictions(f"{estimator} returned {type(values).__name__}, not numbers: {exc}") from None
    if out.shape != (n,):
        raise InvalidPredictions(f"{estimator} returned {out.size} speeds for a batch of {n} pairs")
    if np.any(np.isinf(out)) or np.any(out[np.isfinite(out)] < 0):
        raise InvalidPredictions(f"{estimator} returned infinite or negative speeds (use NaN for 'cannot answer')")
    return out


def _check_omegas(values: Any, n: int, estimator: str) -> np.ndarray:
    try:
        out = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidPredictions(f"{estimator} returned {type(values).__name__}, not numbers: {exc}") from None
    if out.shape != (n, 3):
        raise InvalidPredictions(f"{estimator} returned angular velocities of shape {out.shape}, expected ({n}, 3)")
    if np.any(np.isinf(out)):
        raise InvalidPredictions(f"{estimator} returned infinite angular velocities")
    return out


def evaluate(estimator: Estimator, pairs: Iterable[Pair], batch_size: int = 64,
             on_batch: Callable[[int], None] | None = None, keep_unlabeled: bool = False) -> Evaluation:
    """Run ``estimator`` over ``pairs`` in batches, handing it pairs without ground truth.

    Pairs whose ``truth`` is None are passed over (they cannot be scored), unless
    ``keep_unlabeled``: then they are estimated too, with NaN truth (what ``hmbench
    predict`` needs). Only the estimator's own call is timed (with the shared flows it read,
    ``hmbench.flow.charged``); for a batch that raised, its pair-by-pair pass.

    Raises:
        InvalidPredictions: the estimator returned the wrong number or kind of values.
        KeyboardInterrupt: passed on at once, never recorded as a raised pair.
    """
    parts = []
    for part in evaluate_batches(estimator, pairs, batch_size, keep_unlabeled):
        parts.append(part)
        if on_batch is not None:
            on_batch(part.n)
    return Evaluation.concat(parts) if parts else Evaluation([], *(np.zeros(0),) * 3, None, None)


def evaluate_batches(estimator: Estimator, pairs: Iterable[Pair], batch_size: int = 64,
                     keep_unlabeled: bool = False) -> Iterator[Evaluation]:
    """``evaluate``, one ``Evaluation`` per batch as each finishes (so callers can stream rows)."""
    with_direction = estimator.gives_direction
    kept = pairs if keep_unlabeled else (p for p in pairs if p.truth is not None)
    for batch in _batches(kept, batch_size):
        raised = RaisedPairs()
        blind = [p.blind() for p in batch]
        wall0, cpu0 = _clock()
        try:
            values = _estimate(estimator, blind, with_direction)
        except (KeyboardInterrupt, InvalidPredictions):
            raise
        except Exception:  # one pair the estimator cannot handle must not cost the batch
            wall0, cpu0 = _clock()
            values = _estimate_one_by_one(estimator, blind, with_direction, raised)
        wall1, cpu1 = _clock()
        omegas = [p.angular_velocity for p in batch]
        times = [(p.meta.get("t0_s"), p.meta.get("t1_s")) for p in batch]
        yield Evaluation(
            pair_ids=[p.pair_id for p in batch],
            dt_s=np.asarray([p.dt for p in batch], dtype=np.float64),
            truth_deg_s=np.asarray([np.nan if p.truth is None else float(p.truth) for p in batch], dtype=np.float64),
            prediction_deg_s=np.degrees(np.linalg.norm(values, axis=1)) if with_direction else values,
            truth_omega_rad_s=joined(np.stack, omegas),
            prediction_omega_rad_s=values if with_direction else None,
            batch_wall_s=[wall1 - wall0],
            batch_cpu_s=[cpu1 - cpu0],
            batch_sizes=[len(batch)],
            raised=raised,
            times_s=np.asarray(times, dtype=np.float64) if all(None not in t for t in times) else None,
        )


def _clock() -> tuple[float, float]:
    """(wall s, process CPU s) for timing a batch; the flows an estimator read from the run's
    shared flows (``hmbench.flow.charged``) count as if it had computed them."""
    shared_cpu_s, shared_wall_s = flow.charged()
    return time.perf_counter() + shared_wall_s, time.process_time() + shared_cpu_s


def _estimate(estimator: Estimator, blind: list[Pair], with_direction: bool) -> np.ndarray:
    """The estimator's checked answer for a batch: (B, 3) rad/s with direction, else (B,) deg/s."""
    if with_direction:
        return _check_omegas(estimator.estimate_angular_velocity_batch(blind), len(blind), estimator.name)
    return _check_speeds(estimator.estimate_batch(blind), len(blind), estimator.name)


def _estimate_one_by_one(estimator: Estimator, blind: list[Pair], with_direction: bool,
                         raised: RaisedPairs) -> np.ndarray:
    """``_estimate`` pair by pair; a pair that raises gets NaN and is added to ``raised``."""
    rows = []
    for pair in blind:
        try:
            rows.append(_estimate(estimator, [pair], with_direction)[0])
        except (KeyboardInterrupt, InvalidPredictions):
            raise
        except Exception as exc:
            raised.add(pair.pair_id, exc)
            rows.append(np.full(3, np.nan) if with_direction else np.nan)
    return np.array(rows, dtype=np.float64)
