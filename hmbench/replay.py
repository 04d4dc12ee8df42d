"""A dataset's test split as the estimators of a run read it: streamed, or replayed from memory.

Rendering or decoding a split again for each estimator can cost more than the estimators
themselves, so ``TestPairs`` keeps the pairs of the first full pass when they fit a memory
budget and replays them to the estimators after it. A split larger than the budget simply
streams every time (``Stream``), so long recordings still need no more memory than a batch.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

from hmbench.dataset import Dataset
from hmbench.pair import Pair
from hmbench.protocol import Protocol

TEST_SPLIT = "test"


class Stream:
    """A dataset's test split as ``pairs()`` gives it, opened afresh on every iteration."""

    def __init__(self, dataset: Dataset, protocol: Protocol, limit: int | None):
        self.dataset, self.protocol, self.limit = dataset, protocol, limit

    def __iter__(self) -> Iterator[Pair]:
        return iter(self.dataset.pairs(TEST_SPLIT, self.protocol, self.limit))


class TestPairs(Stream):
    """The test split, streamed, then replayed from memory once one pass has finished within
    ``budget_mb`` (0: always stream)."""

    def __init__(self, dataset: Dataset, protocol: Protocol, limit: int | None, budget_mb: int):
        super().__init__(dataset, protocol, limit)
        self.budget_bytes = budget_mb * 2**20
        self.kept: list[Pair] | None = None

    def __iter__(self) -> Iterator[Pair]:
        if self.kept is not None:
            yield from self.kept
            return
        kept: list[Pair] | None = [] if self.budget_bytes > 0 else None
        size = 0
        for pair in super().__iter__():
            if kept is not None:
                size += pair.first.nbytes + pair.second.nbytes
                if size > self.budget_bytes:
                    kept = None
                else:  # copies: a dataset may reuse its frame buffers; truth_extra is never scored
                    kept.append(dataclasses.replace(pair, first=pair.first.copy(), second=pair.second.copy(),
                                                    truth_extra={}))
            yield pair
        self.kept = kept  # only a pass that ran to the end is replayed
