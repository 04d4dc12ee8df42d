"""Input layouts of the learned estimators and how their inputs are normalised.

A layout names the parts stacked along the channel axis, in order:

- ``flow``: dense optical flow first -> second (``hmbench.flow``, DIS medium preset, the
  same flow as ``linreg``), 2 channels (x, y), in pixels *at the network's input
  resolution* (flow computed on the pair's frames is resized and its vectors scaled with
  it), divided by ``FLOW_SCALE_PX``.
- ``first``, ``second``: RGB frames resized to the input resolution (area filter), 3
  channels each, as ``value / 255 - IMAGE_MEAN``, i.e. in [-0.5, 0.5].

With ``camera="canonical"`` (``canonical``) each pair's frames are first resampled to the
canonical S x S camera from the pair's own intrinsics, and every part is made from those:
flow is then computed on the canonical frames, in canonical pixels (one pixel is the same
angle whatever camera filmed the pair).

Raw parts are what training stores (flow float16 pixels, frames uint8), so that every
epoch reuses the flow; ``to_tensor`` turns them into the network's normalised input.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from hmbench import flow
from hmbench.pair import Pair
from hmbench_estimators.cnn import canonical

#: Flow is fed as pixels / FLOW_SCALE_PX (about +-3 for the speeds DIS can follow at 128x128).
FLOW_SCALE_PX = 10.0
#: Frames are fed as value / 255 - IMAGE_MEAN.
IMAGE_MEAN = 0.5
#: The shared flow method (``hmbench.flow``), as used by ``linreg``.
FLOW_METHOD = "dis"

PART_CHANNELS = {"flow": 2, "first": 3, "second": 3}
#: dtype in which each raw part is stored.
PART_DTYPES = {"flow": np.float16, "first": np.uint8, "second": np.uint8}


@dataclass(frozen=True)
class Layout:
    """What the network sees: ``parts`` stacked along channels, in order.

    Attributes:
        name: recorded in checkpoints (``flow``, ``flow+first``, ...).
        parts: a subset of ``("flow", "first", "second")`` in channel order.
    """

    name: str
    parts: tuple[str, ...]

    @property
    def channels(self) -> int:
        return sum(PART_CHANNELS[p] for p in self.parts)

    @property
    def part_channels(self) -> tuple[int, ...]:
        """Channels of each part, in order (the streams of a late-fusion network)."""
        return tuple(PART_CHANNELS[p] for p in self.parts)

    @property
    def needs_flow(self) -> bool:
        return "flow" in self.parts


FLOW = Layout("flow", ("flow",))
FLOW_VISUAL = Layout("flow+first", ("flow", "first"))
FLOW_DOUBLE_VISUAL = Layout("flow+first+second", ("flow", "first", "second"))
DOUBLE_VISUAL = Layout("first+second", ("first", "second"))


def _resize_image(img: np.ndarray, size_px: int) -> np.ndarray:
    if img.shape[:2] == (size_px, size_px):
        return img
    shrink = img.shape[0] >= size_px and img.shape[1] >= size_px
    return cv2.resize(img, (size_px, size_px), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def _resize_flow(f: np.ndarray, size_px: int) -> np.ndarray:
    """(H, W, 2) pixels -> (S, S, 2) pixels at the new resolution."""
    h, w = f.shape[:2]
    if (h, w) == (size_px, size_px):
        return f
    out = _resize_image(f, size_px)
    return out * np.array([size_px / w, size_px / h], dtype=np.float32)


def raw_parts(pairs: Sequence[Pair], layout: Layout, size_px: int, flow_method: str = FLOW_METHOD,
              workers: int | None = None, camera: str = canonical.NATIVE) -> dict[str, np.ndarray]:
    """The raw parts of ``layout`` for B pairs.

    Args:
        pairs: B pairs; frames (H, W, 3) uint8 RGB, any sizes (each is resized to S x S).
        layout: which parts to compute.
        size_px: side S of the network input.
        flow_method: ``hmbench.flow`` method.
        workers: threads for the flow (``hmbench.flow.pair_flow_batch``: shared within a run).
        camera: ``native`` (the whole frame resized) or ``canonical`` (the frames resampled
            to the canonical camera first, ``canonical.canonical_frames``).

    Returns:
        ``flow``: (B, 2, S, S) float16 pixels at S x S; ``first``, ``second``: (B, 3, S, S)
        uint8 RGB. Only the parts the layout names.

    Raises:
        HmbenchError: ``camera="canonical"`` and a pair has no camera.
    """
    if canonical.check_camera_mode(camera) == canonical.CANONICAL:
        pairs = [canonical_pair(p, size_px) for p in pairs]
    out: dict[str, np.ndarray] = {}
    if layout.needs_flow:
        out["flow"] = np.empty((len(pairs), 2, size_px, size_px), dtype=np.float16)
        for idx in _indices_by_frame_size(pairs):  # a batch of flows must share one size
            flows = flow.pair_flow_batch([pairs[i].first for i in idx], [pairs[i].second for i in idx], flow_method,
                                         workers=workers)
            flows = np.nan_to_num(flows, nan=0.0, posinf=0.0, neginf=0.0)
            out["flow"][idx] = np.stack([_resize_flow(f, size_px) for f in flows]).transpose(0, 3, 1, 2)
    for part in ("first", "second"):
        if part in layout.parts:
            imgs = [_resize_image(getattr(p, part), size_px) for p in pairs]
            out[part] = np.ascontiguousarray(np.stack(imgs).transpose(0, 3, 1, 2))
    return out


def canonical_pair(pair: Pair, size_px: int) -> Pair:
    """``pair`` with both frames resampled to the canonical S x S camera, and that camera.

    Raises:
        HmbenchError: the pair has no camera.
    """
    first, second = canonical.canonical_frames(pair.first, pair.second, pair.camera, size_px)
    return dataclasses.replace(pair, first=first, second=second, camera=canonical.canonical_camera(size_px), clip=None)


def _indices_by_frame_size(pairs: Sequence[Pair]) -> list[list[int]]:
    """Indices of ``pairs`` grouped by frame size (H, W), in order of first appearance."""
    groups: dict[tuple[int, ...], list[int]] = {}
    for i, p in enumerate(pairs):
        groups.setdefault(p.first.shape[:2], []).append(i)
    return list(groups.values())


def to_tensor(raw: Mapping[str, np.ndarray], layout: Layout, device: str | torch.device = "cpu") -> torch.Tensor:
    """(B, C, S, S) float32 normalised network input from raw parts (see ``raw_parts``)."""
    chunks = []
    for part in layout.parts:
        t = torch.from_numpy(np.ascontiguousarray(raw[part])).to(device)
        if part == "flow":
            chunks.append(t.float() / FLOW_SCALE_PX)
        else:
            chunks.append(t.float() / 255.0 - IMAGE_MEAN)
    return torch.cat(chunks, dim=1) if len(chunks) > 1 else chunks[0]
