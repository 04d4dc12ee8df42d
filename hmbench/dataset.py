"""The Dataset base class: splits of pairs under a protocol, and a fingerprint for caches."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from typing import Any, ClassVar

from hmbench.cache import cache_key
from hmbench.pair import Pair
from hmbench.protocol import Protocol


class Dataset:
    """A source of pairs with ground truth.

    Attributes:
        name: registry name (``"synthetic"``).
        version: bump when the same configuration would yield different pairs.
        splits: split names; the runner fits on ``"train"`` and scores ``"test"``.
        provides: what every pair carries, from ``{"camera", "angular_velocity", "flow"}``;
            compared with ``Estimator.needs``.

    A dataset is constructed from the text after the colon in ``--datasets NAME:ARG``
    (``None`` when there is no colon).
    """

    name: ClassVar[str] = ""
    version: ClassVar[str] = "1"
    splits: ClassVar[tuple[str, ...]] = ("train", "test")
    provides: ClassVar[frozenset[str]] = frozenset()
    #: True when ``pairs_range`` reads only what its pairs need; False when it falls back
    #: to streaming the split from its first pair (recorded in run.json).
    seekable: bool = False

    def __init__(self, arg: str | None = None) -> None:
        self.arg = arg

    def pairs(self, split: str, protocol: Protocol, limit: int | None = None) -> Iterator[Pair]:
        """Stream the pairs of ``split`` at the protocol's resolution and frame step.

        Frames are (protocol.height, protocol.width, 3) uint8 RGB; ``dt`` follows from the
        frame step; intrinsics are rescaled to the protocol's resolution. At most ``limit``
        pairs, always the same ones for the same arguments.
        """
        raise NotImplementedError

    def pairs_range(self, split: str, protocol: Protocol, start: int, stop: int) -> Iterator[Pair]:
        """Pairs ``start`` to ``stop - 1`` of ``pairs(split, protocol)``: the same pairs, in order.

        What one shard of a distributed run reads. The default streams ``pairs()`` from
        the first pair and drops those before ``start``, so a late shard decodes or renders
        everything before it; datasets that can go straight to a pair override this and
        set ``seekable``.
        """
        return itertools.islice(self.pairs(split, protocol, stop), start, None)

    def count(self, split: str, protocol: Protocol, limit: int | None = None) -> int | None:
        """How many pairs ``pairs()`` will yield, if known cheaply (for progress bars)."""
        return None

    def config(self) -> dict[str, Any]:
        """Everything that determines the pairs; hashed into ``fingerprint``."""
        return {"arg": self.arg}

    @property
    def label(self) -> str:
        """How results name this dataset: ``name`` or ``name:arg``."""
        return self.name if self.arg is None else f"{self.name}:{self.arg}"

    def fingerprint(self) -> str:
        """Short hash of name, version and configuration; keys caches and results."""
        return cache_key({"name": self.name, "version": self.version, "config": self.config()}, length=16)
