"""``SyntheticDataset``: the default, embedded dataset (``--datasets synthetic[:PRESET:key=value...]``).

Like the paper's data (Sec. 4), the train split is three sequences and the test split one,
each with its own seeds; at the paper's protocol (frame step 5, stride 1) they hold 24,950
and 8,797 pairs. Pairs stream: frames are rendered once each, when first needed (with the
next needed ones, a batch at a time), and kept only while a pair still needs them.
"""

from __future__ import annotations

from collections.abc import Iterator, MutableMapping
from typing import Any, ClassVar

import numpy as np

from hmbench import geometry
from hmbench.clip import Clip
from hmbench.dataset import Dataset, PairTruth
from hmbench.errors import HmbenchError
from hmbench.pair import Pair
from hmbench.protocol import PAPER, Protocol
from hmbench_datasets.synthetic import variation
from hmbench_datasets.synthetic.config import SyntheticConfig, parse_arg
from hmbench_datasets.synthetic.framecache import FrameCache
from hmbench_datasets.synthetic.groundtruth import lazy_pair_flow
from hmbench_datasets.synthetic.motion import pair_speeds_deg_s
from hmbench_datasets.synthetic.sequence import FrameRenderer, SyntheticSequence

SEQUENCES = {"train": 3, "test": 1}
_BATCH = 16  # frames rendered together when streaming


class SyntheticDataset(Dataset):
    """A head camera rotating in a rendered lab, with hands; exact truth and flow.

    Args:
        arg: ``PRESET[:key=value...]`` (see ``config.parse_arg``); None means ``lab``.

    Raises:
        HmbenchError: unknown preset or option, or a value out of range.
    """

    name: ClassVar[str] = "synthetic"
    # 2: textures prefiltered instead of 2x supersampled frames, blended cut-out edges.
    # 3: hand_anchor, body by default (hands on a torso and in the world; screen is version 2's world).
    version: ClassVar[str] = "3"
    splits: ClassVar[tuple[str, ...]] = ("train", "test")
    provides: ClassVar[frozenset[str]] = frozenset({"camera", "angular_velocity", "flow", "clip"})
    seekable = True  # any frame renders on its own

    def __init__(self, arg: str | None = None) -> None:
        super().__init__(arg)
        self.settings: SyntheticConfig = parse_arg(arg)
        self._sequences: dict[str, list[SyntheticSequence]] = {}

    def config(self) -> dict[str, Any]:
        """Every option that determines the pairs (the frame cache switch left out); with
        ``vary``, also which photographs textures may use (``variation.photos_fingerprint``)."""
        config = self.settings.to_dict()
        if self.settings.vary:
            config["photos"] = variation.photos_fingerprint()
        return config

    def check(self, protocol: Protocol) -> None:
        """Nothing to read: the options were parsed when constructed (``config.parse_arg``); the
        splits are laid out and, for ``vary``, the sample photographs looked for (``Dataset.check``)."""
        for split in self.splits:
            self.count(split, protocol)
        self.config()

    def sequences(self, split: str) -> list[SyntheticSequence]:
        """The split's sequences (three for train, one for test, or more with
        ``sequence_pairs``), built lazily."""
        self._check_split(split)
        if split not in self._sequences:
            total = self.settings.train_pairs if split == "train" else self.settings.test_pairs
            n = SEQUENCES[split]
            if self.settings.sequence_pairs:
                n = max(n, -(-total // self.settings.sequence_pairs))
            sizes = [total // n + (1 if k < total % n else 0) for k in range(n)]
            # A sequence of P pairs at the paper's protocol has P + frame_step frames.
            self._sequences[split] = [SyntheticSequence(self.settings, split, k, size + PAPER.frame_step)
                                      for k, size in enumerate(sizes) if size > 0]
        return self._sequences[split]

    def count(self, split: str, protocol: Protocol, limit: int | None = None) -> int:
        """Exact number of pairs ``pairs()`` yields."""
        total = sum(self.count_in_sequence(seq, protocol) for seq in self.sequences(split))
        return total if limit is None else min(total, _check_limit(limit))

    @staticmethod
    def count_in_sequence(seq: SyntheticSequence, protocol: Protocol) -> int:
        """Pairs of one sequence under ``protocol``."""
        return len(_starts(seq.n_frames, protocol))

    def truths(self, split: str, protocol: Protocol, limit: int | None = None) -> np.ndarray:
        """(P,) float64 truth in deg/s of the pairs ``pairs()`` yields, in order, without rendering."""
        dt = protocol.frame_step / self.settings.fps
        out = [pair_speeds_deg_s(seq.motion.orientations, starts, starts + protocol.frame_step, dt)
               for seq in self.sequences(split) for starts in [_starts(seq.n_frames, protocol)]]
        speeds = np.concatenate(out) if out else np.zeros(0)
        return speeds if limit is None else speeds[:_check_limit(limit)]

    def pairs(self, split: str, protocol: Protocol, limit: int | None = None,
              with_flow: bool = True, with_clip: bool = False) -> Iterator[Pair]:
        """Stream the pairs of ``split``.

        Args:
            split: ``"train"`` or ``"test"``.
            protocol: resolution, frame step and pair stride.
            limit: at most this many pairs (always the first ones).
            with_flow: give ``truth_extra`` the keys ``flow`` ((H, W, 2) float32 pixels,
                first -> second), ``hand_mask`` ((H, W) bool, a hand in either frame) and
                ``occlusion_mask`` ((H, W) bool, the first frame's point is hidden or out
                of view in the second). They are computed when first read (a
                ``groundtruth.LazyTruthExtra``), and so are the label images they come
                from, so pairs whose truth is never read cost nothing for them; False
                leaves ``truth_extra`` empty.
            with_clip: give every pair its ``clip`` (``hmbench.clip.Clip``): frames
                ``frame0 .. frame1``, each rendered once and shared by the clips that show it.

        Yields:
            ``Pair`` with frames (H, W, 3) uint8 RGB, ``dt = frame_step / fps``, exact
            intrinsics, ``truth`` (deg/s), ``angular_velocity`` ((3,) rad/s, first camera
            frame), ``pair_id`` ``"{split}/s{k}/{frame0:06d}"`` and ``meta``.
        """
        stop = self.count(split, protocol) if limit is None else _check_limit(limit)
        return self._pairs_between(split, protocol, 0, stop, with_flow, with_clip)

    # The base takes ``**options`` (whatever its ``pairs`` takes); this one names its two options,
    # so an unknown one is still a TypeError. The ignore goes when the base names them.
    def pairs_range(self, split: str, protocol: Protocol, start: int, stop: int,  # type: ignore[override]
                    with_flow: bool = True, with_clip: bool = False) -> Iterator[Pair]:
        """Pairs ``start`` to ``stop - 1`` of ``pairs(split, protocol)``, rendering only their frames."""
        return self._pairs_between(split, protocol, _check_limit(start), _check_limit(stop), with_flow, with_clip)

    def _pairs_between(self, split: str, protocol: Protocol, start: int, stop: int,
                       with_flow: bool, with_clip: bool = False) -> Iterator[Pair]:
        stride = protocol.pair_stride
        offset = 0  # index of the sequence's first pair in the split
        for seq in self.sequences(split):
            if offset >= stop:
                return
            starts = _starts(seq.n_frames, protocol)
            mine = starts[max(0, start - offset):max(0, stop - offset)]
            offset += len(starts)
            if not mine.size:
                continue
            frames = _FrameSource(self, seq, seq.renderer(protocol.width, protocol.height),
                                  _needed(mine, protocol, with_clip))
            for f0 in mine.tolist():
                yield self._make_pair(seq, frames, f0, protocol, with_flow, with_clip)
                frames.forget_before(f0 + stride)

    def pair(self, split: str, protocol: Protocol, index: int, with_flow: bool = True) -> Pair:
        """The ``index``-th pair of ``pairs(split, protocol)``, rendered on its own (random access)."""
        n = self.count(split, protocol)
        if not 0 <= index < n:
            raise HmbenchError(f"pair index {index} is out of range for split {split!r}: valid 0 to {n - 1}")
        for seq in self.sequences(split):
            starts = _starts(seq.n_frames, protocol)
            if index < len(starts):
                frames = _FrameSource(self, seq, seq.renderer(protocol.width, protocol.height),
                                      _needed(starts[index:index + 1], protocol))
                return self._make_pair(seq, frames, int(starts[index]), protocol, with_flow)
            index -= len(starts)
        raise AssertionError("unreachable")

    def _make_pair(self, seq: SyntheticSequence, frames: _FrameSource, f0: int, protocol: Protocol,
                   with_flow: bool, with_clip: bool = False) -> Pair:
        fps = self.settings.fps
        f1 = f0 + protocol.frame_step
        first, second = frames.get(f0), frames.get(f1)
        truth = self._truth(seq, f0, protocol)
        extra: MutableMapping[str, np.ndarray] = {}
        if with_flow:
            renderer = frames.renderer
            extra = lazy_pair_flow(first.labels, first.homographies, second.labels, second.homographies,
                                   renderer.groups, renderer.is_hand)
        return Pair(
            first=first.image,
            second=second.image,
            dt=truth.dt_s,
            camera=frames.renderer.camera,
            truth=truth.truth_deg_s,
            angular_velocity=truth.angular_velocity_rad_s,
            meta={"sequence": seq.name, "frame0": f0, "frame1": f1, "t0_s": f0 / fps, "t1_s": f1 / fps},
            pair_id=truth.pair_id,
            # ``Pair.truth_extra`` is declared a dict, but any mapping serves (it is only read by
            # key): a LazyTruthExtra computes the flow when first read. The ignore goes when the
            # core declares a MutableMapping.
            truth_extra=extra,  # type: ignore[arg-type]
            clip=Clip(seq.name, range(f0, f1 + 1), [frames.get(f).image for f in range(f0, f1 + 1)])
            if with_clip else None,
        )

    def pair_truths(self, split: str, protocol: Protocol, limit: int | None = None) -> Iterator[PairTruth]:
        """The truth of ``pairs(split, protocol, limit)``, from the head motion alone (nothing
        is rendered): the same ids and values, computed by the same code as the pairs'."""
        left = self.count(split, protocol) if limit is None else _check_limit(limit)
        for seq in self.sequences(split):
            for f0 in _starts(seq.n_frames, protocol)[:left].tolist():
                yield self._truth(seq, f0, protocol)
                left -= 1
            if left <= 0:
                return

    def _truth(self, seq: SyntheticSequence, f0: int, protocol: Protocol) -> PairTruth:
        """The truth of the pair starting at frame ``f0`` of ``seq``: what ``pairs`` and
        ``pair_truths`` both give."""
        dt = protocol.frame_step / self.settings.fps
        R = seq.motion.orientations
        rotvec = geometry.matrix_to_rotvec(geometry.relative_rotation(R[f0], R[f0 + protocol.frame_step]))
        speed_deg_s = float(np.degrees(np.linalg.norm(rotvec)) / dt)  # the rotation vector's norm is the angle
        return PairTruth(pair_id=f"{seq.name}/{f0:06d}", dt_s=dt, truth_deg_s=speed_deg_s,
                         angular_velocity_rad_s=rotvec / dt)

    def _check_split(self, split: str) -> None:
        if split not in self.splits:
            raise HmbenchError(f"unknown split {split!r} for dataset synthetic; valid splits: {', '.join(self.splits)}")


class _Frame:
    """A rendered frame; its labels are drawn when first asked for, unless given."""

    __slots__ = ("image", "_labels", "homographies", "_renderer")

    def __init__(self, image: np.ndarray, labels: np.ndarray | None, homographies: np.ndarray,
                 renderer: FrameRenderer) -> None:
        self.image, self._labels, self.homographies, self._renderer = image, labels, homographies, renderer

    def labels(self) -> np.ndarray:
        """(H, W) uint8 layer per pixel (``render.NO_LABEL``: none)."""
        if self._labels is None:
            self._labels = self._renderer.render_labels(self.homographies)
        return self._labels


class _FrameSource:
    """Renders each frame of a sequence once, keeps it while pairs need it, uses the disk cache.

    Args:
        needed: (F,) sorted frames the caller will ask for; a miss renders the next
            ``_BATCH`` of them at once (``FrameRenderer.render_frames``).
    """

    def __init__(self, dataset: SyntheticDataset, seq: SyntheticSequence, renderer: FrameRenderer,
                 needed: np.ndarray) -> None:
        self.renderer = renderer
        self.needed = needed
        self.window: dict[int, _Frame] = {}
        self.disk = None
        if dataset.settings.cache:
            key = f"{dataset.fingerprint()}-{seq.split}-s{seq.index}-{renderer.width}x{renderer.height}"
            self.disk = FrameCache(key, seq.n_frames, renderer.width, renderer.height)

    def get(self, frame: int) -> _Frame:
        if frame not in self.window:
            self._load_from(frame)
        return self.window[frame]

    def forget_before(self, frame: int) -> None:
        for old in [f for f in self.window if f < frame]:
            del self.window[old]

    def _load_from(self, frame: int) -> None:
        """Load ``frame`` and the needed frames after it, up to ``_BATCH`` in all."""
        i = int(np.searchsorted(self.needed, frame))
        later = [f for f in self.needed[i:i + _BATCH].tolist() if f > frame and f not in self.window]
        batch = [frame] + later[:_BATCH - 1]
        Gs = dict(zip(batch, self.renderer.homographies_batch(batch)))
        if self.disk is None:
            # No labels yet: most callers never read the flow they are made for (the runner).
            drawn = self.renderer.render_frames(batch, False, [Gs[f] for f in batch])
            for f, (image, _) in zip(batch, drawn):
                self.window[f] = _Frame(image, None, Gs[f], self.renderer)
            return
        hits = {f: self.disk.get(f) for f in batch}
        misses = [f for f in batch if hits[f] is None]
        if misses:
            rendered = self.renderer.render_frames(misses, True, [Gs[f] for f in misses])
            for f, (image, labels) in zip(misses, rendered):
                assert labels is not None  # rendered with labels
                self.disk.put(f, image, labels)
                hits[f] = image, labels
        for f in batch:
            hit = hits[f]
            assert hit is not None  # every miss was rendered
            self.window[f] = _Frame(hit[0], hit[1], Gs[f], self.renderer)


def _needed(starts: np.ndarray, protocol: Protocol, with_clip: bool = False) -> np.ndarray:
    """(F,) sorted frames that the pairs starting at ``starts`` (P,) show (every frame of
    their clips with ``with_clip``)."""
    if with_clip:
        return np.unique(starts[:, None] + np.arange(protocol.frame_step + 1)[None, :])
    return np.union1d(starts, starts + protocol.frame_step)


def _starts(n_frames: int, protocol: Protocol) -> np.ndarray:
    """(P,) int64 first frames of a sequence's pairs."""
    return np.arange(0, max(0, n_frames - protocol.frame_step), protocol.pair_stride, dtype=np.int64)


def _check_limit(limit: int) -> int:
    if limit < 0:
        raise HmbenchError(f"limit must be >= 0 pairs, got {limit}")
    return int(limit)
