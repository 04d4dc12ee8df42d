"""The Dataset base class: splits of pairs under a protocol, their truth alone, and a fingerprint for caches."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from hmbench.cache import cache_key
from hmbench.clip import CLIP
from hmbench.pair import Pair
from hmbench.protocol import Protocol

#: The split ``hmbench predict`` reads from a dataset that opened a bare path (``opens``):
#: every pair of the source in time order, with truth where the source measured it (None
#: elsewhere). Not listed in ``splits``, which are the benchmark's.
PREDICT_SPLIT = "all"
#: The splits a run fits learned estimators on and scores.
TRAIN_SPLIT, TEST_SPLIT = "train", "test"


@dataclass(frozen=True)
class PairTruth:
    """What scoring needs of a pair, without its frames (``Dataset.pair_truths``).

    Attributes:
        pair_id: the pair's ``Pair.pair_id``.
        dt_s: seconds between its frames (``Pair.dt``).
        truth_deg_s: ``Pair.truth`` (None: the pair has no truth and is not scored).
        angular_velocity_rad_s: ``Pair.angular_velocity``, (3,) float64 rad/s, or None.
            Convention: the first camera's frame, x right, y down, z forward.
    """

    pair_id: str
    dt_s: float
    truth_deg_s: float | None
    angular_velocity_rad_s: np.ndarray | None

    @classmethod
    def of(cls, pair: Pair) -> PairTruth:
        """The truth a pair carries."""
        return cls(pair.pair_id, pair.dt, pair.truth, pair.angular_velocity)


def dataset_label(name: str, arg: str | None) -> str:
    """How results name a dataset given as ``--datasets NAME[:ARG]``: ``name`` or ``name:arg``
    (known before the dataset is opened, so a run can name one that fails to open)."""
    return name if arg is None else f"{name}:{arg}"


class Dataset:
    """A source of pairs with ground truth.

    Attributes:
        name: registry name (``"synthetic"``).
        version: bump when the same configuration would yield different pairs.
        splits: split names; the runner fits on ``"train"`` and scores ``"test"``.
        provides: what every pair carries, from ``{"camera", "angular_velocity", "flow",
            "clip"}``; compared with ``Estimator.needs``. A dataset that provides
            ``"clip"`` accepts the keyword ``with_clip=False`` on ``pairs`` and
            ``pairs_range``: with True every pair carries ``Pair.clip``, its frames shared
            between overlapping pairs (see ``hmbench.clip``). Callers go through
            ``open_pairs``/``open_range``, which pass it only when True.

    A dataset is constructed from the text after the colon in ``--datasets NAME:ARG``
    (``None`` when there is no colon).

    ``hmbench predict PATH`` and ``hmbench run -d PATH`` open PATH with the dataset whose
    ``opens(PATH)`` answers highest, constructed with PATH as its ARG (predict adds
    ``?intrinsics=FILE``, ``?hfov=DEG`` or ``?fps=N`` when the user gives ``--camera``,
    ``--hfov`` or ``--fps``); predict reads its ``PREDICT_SPLIT``.

    Before a run, a training or a prediction writes anything, the engine's preflight
    (``hmbench.engine.preflight``) constructs every dataset it names once and calls
    ``check``; a bad ARG or an unreadable file is then one error (exit 2), and the run
    reuses the opened datasets.
    """

    name: ClassVar[str] = ""
    version: ClassVar[str] = "1"
    splits: ClassVar[tuple[str, ...]] = ("train", "test")
    provides: ClassVar[frozenset[str]] = frozenset()
    #: True when ``pairs_range`` reads only what its pairs need; False when it falls back
    #: to streaming the split from its first pair (recorded in run.json).
    seekable: bool = False
    #: False for sources that never carry truth (a bare video): ``hmbench predict`` then
    #: writes no truth column for them.
    has_truth: bool = True

    @classmethod
    def opens(cls, path: Path) -> int:
        """How well this dataset reads ``path`` for ``hmbench predict``: 0 not at all (the
        default), 1 as a generic reader (any video), 2 by recognising the source's own
        metadata (a manifest, telemetry). The highest answer opens it."""
        return 0

    def __init__(self, arg: str | None = None) -> None:
        self.arg = arg

    def check(self, protocol: Protocol) -> None:
        """Open the data far enough to know that it is readable: optional, cheap, before anything runs.

        Called once by the preflight, after construction, with the run's protocol. Not a
        full decode: read what a damaged or wrong file fails first (a container's structure
        and the first frame, the sensor stream being there), so that a mistake is found in
        seconds, not halfway through a run. The constructor is where ARG's options are
        parsed against what the dataset declares (an unknown key, preset or value: name the
        closest valid one and the valid values).

        Raises:
            HmbenchError: naming the file, the field and the fix. What fails later anyway (a
                frame damaged halfway) fails only this dataset's jobs, as before.

        The default does nothing: construction is then the whole check.
        """

    def pairs(self, split: str, protocol: Protocol, limit: int | None = None) -> Iterator[Pair]:
        """Stream the pairs of ``split`` at the protocol's resolution and frame step.

        Frames are (protocol.height, protocol.width, 3) uint8 RGB; ``dt`` follows from the
        frame step; intrinsics are rescaled to the protocol's resolution. At most ``limit``
        pairs, always the same ones for the same arguments.
        """
        raise NotImplementedError

    def pairs_range(self, split: str, protocol: Protocol, start: int, stop: int, **options: Any) -> Iterator[Pair]:
        """Pairs ``start`` to ``stop - 1`` of ``pairs(split, protocol)``: the same pairs, in order.

        What one shard of a distributed run reads. The default streams ``pairs()`` from
        the first pair and drops those before ``start``, so a late shard decodes or renders
        everything before it; datasets that can go straight to a pair override this and
        set ``seekable``. ``options`` (``with_clip``) go to ``pairs``.
        """
        return itertools.islice(self.pairs(split, protocol, stop, **options), start, None)

    def count(self, split: str, protocol: Protocol, limit: int | None = None) -> int | None:
        """How many pairs ``pairs()`` will yield, if known cheaply (for progress bars)."""
        return None

    def pair_truths(self, split: str, protocol: Protocol, limit: int | None = None) -> Iterator[PairTruth]:
        """The truth of the pairs ``pairs(split, protocol, limit)`` yields, in the same order.

        What ``hmbench score`` reads to score predictions made elsewhere. The default
        iterates ``pairs()`` (so it renders or decodes every frame); a dataset that knows
        its truth without the frames (the synthetic one, from its motion) overrides it,
        and must then give exactly the pairs, ids and values ``pairs()`` gives, bit for bit.
        """
        for pair in self.pairs(split, protocol, limit):
            yield PairTruth.of(pair)

    def config(self) -> dict[str, Any]:
        """Everything that determines the pairs; hashed into ``fingerprint``."""
        return {"arg": self.arg}

    @property
    def label(self) -> str:
        """How results name this dataset: ``name`` or ``name:arg``."""
        return dataset_label(self.name, self.arg)

    def fingerprint(self) -> str:
        """Short hash of name, version and configuration; keys caches and results."""
        return cache_key({"name": self.name, "version": self.version, "config": self.config()}, length=16)


def wants_clip(dataset: Dataset, needs: frozenset[str] | set[str] | None) -> bool:
    """True when an estimator with ``needs`` gets clips from ``dataset`` (it needs and it provides)."""
    return CLIP in (needs or ()) and CLIP in dataset.provides


def open_pairs(dataset: Dataset, split: str, protocol: Protocol, limit: int | None = None, *,
               with_clip: bool = False) -> Iterator[Pair]:
    """``dataset.pairs``, with clips when ``with_clip`` (the keyword is passed only then, so a
    dataset that never provides clips needs no such parameter)."""
    if with_clip:  # only a dataset that provides "clip" takes the keyword
        return dataset.pairs(split, protocol, limit, with_clip=True)  # type: ignore[call-arg]
    return dataset.pairs(split, protocol, limit)


def open_range(dataset: Dataset, split: str, protocol: Protocol, start: int, stop: int, *,
               with_clip: bool = False) -> Iterator[Pair]:
    """``dataset.pairs_range``, with clips when ``with_clip`` (as ``open_pairs``)."""
    if with_clip:
        return dataset.pairs_range(split, protocol, start, stop, with_clip=True)
    return dataset.pairs_range(split, protocol, start, stop)
