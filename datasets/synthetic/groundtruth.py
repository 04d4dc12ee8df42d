"""Exact optical flow, hand masks and occlusions between two rendered frames.

Each pixel of the first frame shows one layer (``render``'s label image); that layer's
homographies at the two frames map the pixel to where the same surface point appears in
the second frame. The result is exact for the rendered world: head rotation and
translation (parallax of the near table), the partner's own motion and the hands' own
motion all included.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, MutableMapping
from functools import lru_cache, partial

import cv2
import numpy as np

_OUTSIDE = 255  # label (and surface id) of positions outside the second frame


@lru_cache(maxsize=8)
def _pixel_grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    u, v = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
    u.setflags(write=False)
    v.setflags(write=False)
    return u, v


def pair_flow(labels0: np.ndarray, homographies0: np.ndarray, labels1: np.ndarray, homographies1: np.ndarray,
              groups: np.ndarray, is_hand: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flow from frame 0 to frame 1 and the masks that say where it cannot be checked.

    Args:
        labels0, labels1: (H, W) uint8 layer index per pixel (``render.NO_LABEL``: none).
        homographies0, homographies1: (L, 3, 3) float64 texel -> pixel per layer, NaN where a
            layer is absent from that frame.
        groups: (L,) int surface id per layer, 0 to 253; a pixel that lands on another
            surface is occluded (the room's walls, floor and ceiling are one surface).
        is_hand: (L,) bool, which layers are hands.

    Returns:
        flow: (H, W, 2) float32 pixels (dx, dy): ``first[v, u]`` shows the point that is at
            ``(u + dx, v + dy)`` in the second frame (0 where the point ends up behind
            the camera; those pixels are marked occluded).
        hand_mask: (H, W) bool, a hand covers the pixel in either frame.
        occlusion_mask: (H, W) bool, the first frame's point is not visible in the second
            frame (it leaves the image, or a hand or another surface covers it).
    """
    height, width = labels0.shape
    n_layers = len(homographies0)
    present = np.isfinite(homographies0).all(axis=(1, 2)) & np.isfinite(homographies1).all(axis=(1, 2))
    layers = np.flatnonzero(present)
    # Per layer, first-frame pixel -> second-frame pixel, as nine look-up tables by label.
    table = np.zeros((9, 256), np.float32)
    table[[0, 4, 8]] = 1.0  # identity for absent layers and NO_LABEL
    if len(layers):
        M = homographies1[layers] @ np.linalg.inv(homographies0[layers])
        table[:, layers] = (M / M[:, 2:3, 2:3]).reshape(-1, 9).T
    # Surface ids (uint8): 254 for "no surface", 255 for "outside the image".
    surface = np.full(256, 254, np.uint8)
    surface[layers] = np.asarray(groups)[layers]
    surface[_OUTSIDE] = _OUTSIDE
    hand_of = np.zeros(256, np.uint8)
    hand_of[:n_layers] = np.asarray(is_hand, bool)

    u, v = _pixel_grid(height, width)
    c = [cv2.LUT(labels0, table[j]) for j in range(9)]
    den = c[6] * u + c[7] * v + c[8]
    x1 = (c[0] * u + c[1] * v + c[2]) / den
    y1 = (c[3] * u + c[4] * v + c[5]) / den
    behind = den <= 0  # the point passes behind the camera: no image position, flow set to 0
    flow = cv2.merge([x1 - u, y1 - v])
    flow[behind] = 0.0

    landed = cv2.remap(labels1, x1, y1, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=_OUTSIDE)
    occlusion = (cv2.LUT(landed, surface) != cv2.LUT(labels0, surface)) | behind | (cv2.LUT(labels0, surface) >= 254)
    hand0: np.ndarray = cv2.LUT(labels0, hand_of)  # uint8 0/1 (OpenCV's stubs type it integer or floating)
    hand_mask = (hand0 | cv2.LUT(labels1, hand_of)).view(bool)
    return flow, hand_mask, occlusion


class LazyTruthExtra(MutableMapping):
    """``Pair.truth_extra`` whose arrays are computed the first time any of them is read.

    Holds ``flow``, ``hand_mask`` and ``occlusion_mask`` (see ``pair_flow``). The runner
    strips truth before estimators see a pair, so unread flow costs nothing; code that
    wants it (flow pretraining, export, tests) just reads it.

    Args:
        compute: called once, without arguments, returns the dict of arrays.
    """

    KEYS = ("flow", "hand_mask", "occlusion_mask")

    def __init__(self, compute: Callable[[], dict[str, np.ndarray]]) -> None:
        self._compute: Callable[[], dict[str, np.ndarray]] | None = compute
        self._values: dict[str, np.ndarray] = {}

    def _resolved(self) -> dict[str, np.ndarray]:
        if self._compute is not None:
            self._values = dict(self._compute())
            self._compute = None
        return self._values

    def __getitem__(self, key: str) -> np.ndarray:
        return self._resolved()[key]

    def __setitem__(self, key: str, value: np.ndarray) -> None:
        self._resolved()[key] = value

    def __delitem__(self, key: str) -> None:
        del self._resolved()[key]

    def __contains__(self, key: object) -> bool:
        return key in (self.KEYS if self._compute is not None else self._values)

    def __iter__(self) -> Iterator[str]:
        return iter(self.KEYS if self._compute is not None else self._values)

    def __len__(self) -> int:
        return len(self.KEYS) if self._compute is not None else len(self._values)

    def __repr__(self) -> str:
        state = "not computed yet" if self._compute is not None else "computed"
        return f"LazyTruthExtra({', '.join(self)}; {state})"


def lazy_pair_flow(labels0: Callable[[], np.ndarray], homographies0: np.ndarray, labels1: Callable[[], np.ndarray],
                   homographies1: np.ndarray, groups: np.ndarray, is_hand: np.ndarray) -> LazyTruthExtra:
    """``pair_flow``'s arrays as a ``LazyTruthExtra``.

    Same arguments as ``pair_flow``, except that the label images come from functions
    called only when the flow is first read (so they, too, are drawn only then).
    """
    return LazyTruthExtra(partial(_flow_dict, labels0, homographies0, labels1, homographies1, groups, is_hand))


def _flow_dict(labels0: Callable[[], np.ndarray], homographies0: np.ndarray, labels1: Callable[[], np.ndarray],
               homographies1: np.ndarray, groups: np.ndarray, is_hand: np.ndarray) -> dict[str, np.ndarray]:
    flow, hand_mask, occlusion = pair_flow(labels0(), homographies0, labels1(), homographies1, groups, is_hand)
    return {"flow": flow, "hand_mask": hand_mask, "occlusion_mask": occlusion}
