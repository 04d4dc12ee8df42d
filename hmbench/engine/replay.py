"""A dataset's test split as the estimators of a run read it: streamed, or replayed from memory.

Rendering or decoding a split again for each estimator can cost more than the estimators
themselves, so ``TestPairs`` keeps the pairs of the first full pass when they fit a memory
budget and replays them to the estimators after it. A split larger than the budget simply
streams every time (``Stream``), so long recordings still need no more memory than a batch.
The replay keeps each frame once (``hmbench.clip.FrameStore``, keyed by sequence and frame
index): overlapping pairs and clips share it, so clips cost no memory beyond the frames.
With ``with_clip`` the pairs carry clips (some estimator of the run needs them).
``TestPairs.flows`` holds the flows between the split's frames that several estimators
compute (``hmbench.flow.SharedFlows``, within the same memory budget again), so that each
is computed once per run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

from hmbench.clip import FrameStore, frame_keys, stored_clip
from hmbench.dataset import TEST_SPLIT, Dataset, open_pairs
from hmbench.flow import SharedFlows
from hmbench.pair import Pair
from hmbench.protocol import Protocol


class Stream:
    """A dataset's test split as ``pairs()`` gives it, opened afresh on every iteration."""

    def __init__(self, dataset: Dataset, protocol: Protocol, limit: int | None, with_clip: bool = False):
        self.dataset, self.protocol, self.limit, self.with_clip = dataset, protocol, limit, with_clip

    def __iter__(self) -> Iterator[Pair]:
        return iter(open_pairs(self.dataset, TEST_SPLIT, self.protocol, self.limit, with_clip=self.with_clip))


class TestPairs(Stream):
    """The test split, streamed, then replayed from memory once one pass has finished within
    ``budget_mb`` (0: always stream); ``flows``: flows between its frames, shared by the
    estimators of the run up to ``budget_mb`` too (0: none kept)."""

    def __init__(self, dataset: Dataset, protocol: Protocol, limit: int | None, budget_mb: int,
                 with_clip: bool = False):
        super().__init__(dataset, protocol, limit, with_clip)
        self.budget_bytes = budget_mb * 2**20
        self.kept: list[Pair] | None = None
        self.store: FrameStore | None = None
        self.flows = SharedFlows(self.budget_bytes)

    def __iter__(self) -> Iterator[Pair]:
        if self.kept is not None:
            yield from self.kept
            return
        kept: list[Pair] | None = [] if self.budget_bytes > 0 else None
        store = FrameStore()
        loose = 0  # bytes of frames that no key identifies, copied per pair
        for pair in super().__iter__():
            if kept is not None:
                kept.append(_kept(pair, store))
                if frame_keys(pair) is None:
                    loose += pair.first.nbytes + pair.second.nbytes
                if store.nbytes + loose > self.budget_bytes:
                    kept, store = None, FrameStore()  # over budget: let the frames go now
            yield pair
        self.kept = kept  # only a pass that ran to the end is replayed
        self.store = store if kept is not None else None  # the frames the replay holds, once each (None: it streams)


def _kept(pair: Pair, store: FrameStore) -> Pair:
    """``pair`` as the replay keeps it: frames from ``store`` (copies: a dataset may reuse its
    frame buffers), no ``truth_extra`` (never scored)."""
    keys = frame_keys(pair)
    if keys is None:
        return dataclasses.replace(pair, first=pair.first.copy(), second=pair.second.copy(), truth_extra={})
    clip = None if pair.clip is None else stored_clip(pair.clip, store)
    return dataclasses.replace(pair, first=store.keep(keys[0], pair.first), second=store.keep(keys[1], pair.second),
                               truth_extra={}, clip=clip)
