"""The clip track's input: every frame of a pair, from ``first`` to ``second``, each stored once.

A ``Clip`` is a light, read-only sequence of frames on a ``Pair`` (``Pair.clip``). Its frames
are references to arrays that a ``FrameStore`` (or a dataset's own frame window) holds once
per (sequence, frame index): at stride 1, pair ``i``'s clip is frames ``i .. i + Δt`` and
pair ``i + 1``'s is ``i + 1 .. i + 1 + Δt``, so consecutive clips share Δt frames, not copies.

Datasets that put ``"clip"`` in ``Dataset.provides`` attach clips only when asked
(``with_clip=True``, see ``hmbench.dataset.open_pairs``); the runner asks only when an
estimator of the job needs ``"clip"``, so estimators that do not pay nothing.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterator, Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pair.py holds a Clip
    from hmbench.pair import Pair

#: The name estimators put in ``needs`` and datasets in ``provides`` for clip input.
CLIP = "clip"


class Clip(Sequence[np.ndarray]):
    """The frames of one pair, first to second inclusive, in time order.

    Attributes:
        sequence: the name of the sequence the frames come from (``Pair.meta["sequence"]``).
        indices: (T,) frame indices within the sequence, consecutive, ``T = Δt + 1``;
            ``indices[0]`` is the pair's first frame and ``indices[-1]`` its second.

    ``clip[k]`` is frame ``indices[k]``: (H, W, 3) uint8 RGB, read-only, resized like the
    pair (``clip[0]`` equals ``pair.first``, ``clip[-1]`` equals ``pair.second``). The
    arrays are shared with other pairs' clips; never write to them.
    """

    __slots__ = ("sequence", "indices", "_frames")

    def __init__(self, sequence: str, indices: Sequence[int], frames: Sequence[np.ndarray]) -> None:
        if len(indices) != len(frames) or len(frames) < 2:
            raise ValueError(f"a clip needs at least two frames and one index per frame, got "
                             f"{len(frames)} frames and {len(indices)} indices")
        self.sequence = sequence
        self.indices = tuple(int(i) for i in indices)
        self._frames = tuple(_read_only(f) for f in frames)

    def __len__(self) -> int:
        return len(self._frames)

    def __getitem__(self, k: int) -> np.ndarray:  # type: ignore[override]  # ints only, no slices
        return self._frames[k]

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter(self._frames)

    def key(self, k: int) -> tuple[str, int]:
        """(sequence, frame index) of frame ``k``: what ``FrameStore`` keys it by."""
        return self.sequence, self.indices[k]

    def stack(self) -> np.ndarray:
        """(T, H, W, 3) uint8 RGB: the frames as one (new) array."""
        return np.stack(self._frames)

    @property
    def nbytes(self) -> int:
        """Bytes of the frames if each were stored on its own (shared frames count again)."""
        return sum(f.nbytes for f in self._frames)


class FrameStore:
    """Frames kept once each, keyed by (sequence, frame index): what replays and clips share.

    ``keep(key, frame)`` returns the stored frame for ``key``, storing a read-only copy of
    ``frame`` the first time (a dataset may reuse its buffers).
    """

    def __init__(self) -> None:
        self._frames: dict[Hashable, np.ndarray] = {}
        self.nbytes = 0

    def keep(self, key: Hashable, frame: np.ndarray) -> np.ndarray:
        stored = self._frames.get(key)
        if stored is None:
            stored = _read_only(frame.copy())
            self._frames[key] = stored
            self.nbytes += stored.nbytes
        return stored

    def __len__(self) -> int:
        return len(self._frames)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._frames


def frame_keys(pair: Pair) -> tuple[Hashable, Hashable] | None:
    """(key of ``first``, key of ``second``) for a ``FrameStore``, from the clip or from
    ``meta`` (``sequence``, ``frame0``, ``frame1``); None when the pair does not say."""
    if pair.clip is not None:
        return pair.clip.key(0), pair.clip.key(-1)
    meta = pair.meta
    if all(k in meta for k in ("sequence", "frame0", "frame1")):
        return (meta["sequence"], int(meta["frame0"])), (meta["sequence"], int(meta["frame1"]))
    return None


def stored_clip(clip: Clip, store: FrameStore) -> Clip:
    """``clip`` with its frames taken from (or put in) ``store``."""
    return Clip(clip.sequence, clip.indices, [store.keep(clip.key(k), f) for k, f in enumerate(clip)])


def input_frames(needs: frozenset[str] | set[str], frame_step: int) -> int:
    """Frames an estimator sees per pair: ``frame_step + 1`` with clips, else 2."""
    return frame_step + 1 if CLIP in needs else 2


def _read_only(frame: np.ndarray) -> np.ndarray:
    view = frame.view()
    view.flags.writeable = False
    return view
