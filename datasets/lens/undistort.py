"""Frames remapped onto a pinhole camera: the lens's distortion undone before the protocol's resize.

``Undistorter`` holds the pixel map of one lens at one frame size: every pixel of the pinhole
frame samples the stored frame where the lens imaged that direction (``cv2.fisheye`` for the
fisheye model, ``cv2.initUndistortRectifyMap`` for the standard one). The pinhole keeps the
lens's own camera matrix and the frame size, so the picture's centre keeps its resolution;
for a fisheye the widest part of the field is cut off, and pixels the lens does not see are
black (``valid_fraction`` says how many are not).

``UndistortedFrames`` wraps any ``FrameSource``: it decodes at the stored size, remaps, then
resizes to what the protocol asks, so estimators see a pinhole picture whose intrinsics are
``Undistorter.camera`` scaled like any other.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

import cv2
import numpy as np

from hmbench.pair import Camera
from hmbench_datasets.lens.profile import FISHEYE
from hmbench_datasets.recording.frames import FrameSource


class Undistorter:
    """The map from a distorted frame of ``size`` to the pinhole with the same camera matrix.

    Args:
        K: (3, 3) float64 camera matrix at ``size``.
        D: (n,) distortion coefficients of ``model``.
        model: ``"fisheye"`` or ``"standard"`` (``profile.FISHEYE``, ``profile.STANDARD``).
        size: (width, height) of the stored frames, pixels.
        info: what the results record about the lens (a profile's ``describe()``).

    Convention: the pinhole's axes are the lens's (x right, y down, z forward); only the
    pixels move, so truth and angular velocities need no change.
    """

    def __init__(self, K: np.ndarray, D: np.ndarray, model: str, size: tuple[int, int],
                 info: dict[str, Any] | None = None) -> None:
        self.K = np.asarray(K, dtype=np.float64)
        self.D = np.asarray(D, dtype=np.float64).ravel()
        self.model = model
        self.size = (int(size[0]), int(size[1]))
        self._info = dict(info or {})
        self._maps: tuple[np.ndarray, np.ndarray] | None = None
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        # OpenCV's pixel centres sit at integers, as hmbench's Camera's do.
        self.camera = Camera(fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy), width=self.size[0],
                             height=self.size[1])

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_maps"] = None  # rebuilt where it is used: a shard's worker gets the lens, not 2 float images
        return state

    @property
    def maps(self) -> tuple[np.ndarray, np.ndarray]:
        """(H, W) float32 source column and row of every pinhole pixel."""
        if self._maps is None:
            w, h = self.size
            if self.model == FISHEYE:
                self._maps = cv2.fisheye.initUndistortRectifyMap(self.K, self.D[:4], np.eye(3), self.K, (w, h),
                                                                 cv2.CV_32FC1)
            else:
                self._maps = cv2.initUndistortRectifyMap(self.K, self.D, None, self.K, (w, h), cv2.CV_32FC1)
        return self._maps

    @property
    def valid_fraction(self) -> float:
        """Share of pinhole pixels that sample inside the stored frame."""
        mx, my = self.maps
        w, h = self.size
        inside = (mx >= 0) & (mx <= w - 1) & (my >= 0) & (my <= h - 1) & np.isfinite(mx) & np.isfinite(my)
        return float(inside.mean())

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 frame as stored -> (H, W, 3) uint8 pinhole frame (black outside the lens)."""
        mx, my = self.maps
        return cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def info(self) -> dict[str, Any]:
        """The lens, its pinhole and how much of it the lens sees (for the dataset's config)."""
        return {**self._info, "undistorted": True, "distortion_model": self.model,
                "distortion_coeffs": [round(float(c), 9) for c in self.D],
                "pinhole": [round(v, 4) for v in (self.camera.fx, self.camera.fy, self.camera.cx, self.camera.cy)],
                "pinhole_valid_fraction": round(self.valid_fraction, 4)}


class UndistortedFrames(FrameSource):
    """``source``'s frames remapped by ``undistort`` at their stored size, then resized.

    Attributes as ``FrameSource``: ``times_s`` and ``size`` are the source's.
    """

    def __init__(self, source: FrameSource, undistort: Undistorter) -> None:
        if tuple(source.size) != undistort.size:
            raise ValueError(f"undistortion map is {undistort.size}, frames are {source.size}")
        self.source = source
        self.undistort = undistort
        self.path = source.path
        self.times_s = source.times_s
        self.size = source.size

    def iter_frames(self, indices: Iterable[int], width: int, height: int) -> Iterator[tuple[int, np.ndarray]]:
        w0, h0 = self.size
        for k, rgb in self.source.iter_frames(indices, w0, h0):
            flat = self.undistort(rgb)
            if (w0, h0) != (width, height):
                interp = cv2.INTER_AREA if (w0 > width or h0 > height) else cv2.INTER_LINEAR
                flat = cv2.resize(flat, (width, height), interpolation=interp)
            yield k, flat

    def info(self) -> dict[str, Any]:
        return {**self.source.info(), **self.undistort.info()}
