"""Pair and Camera: the one data type that flows from datasets to estimators."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hmbench.clip import Clip


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics, in pixels, at the resolution of the frames they belong to.

    Convention: x to the right, y down, z forward (OpenCV); pixel centres sit at integer
    coordinates, ``(0, 0)`` being the centre of the top-left pixel.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"Camera focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if not (self.width > 0 and self.height > 0):
            raise ValueError(f"Camera size must be positive, got {self.width}x{self.height}")

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> Camera:
        """A centred camera with square pixels and horizontal field of view ``hfov_deg``."""
        if not 0.0 < hfov_deg < 180.0:
            raise ValueError(f"horizontal field of view must be in (0, 180) degrees, got {hfov_deg}")
        fx = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        return cls(fx=fx, fy=fx, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, width=width, height=height)

    def scaled(self, width: int, height: int) -> Camera:
        """These intrinsics for the same image resized to ``width x height``.

        Pixel centres map as ``u' = (u + 0.5) * sx - 0.5``, which is what ``cv2.resize`` does.
        """
        sx, sy = width / self.width, height / self.height
        return Camera(
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
            width=width,
            height=height,
        )

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def hfov_deg(self) -> float:
        return float(np.degrees(2.0 * np.arctan(self.width / (2.0 * self.fx))))


@dataclass
class Pair:
    """Two frames ``dt`` seconds apart, and what is known about the head motion between them.

    Attributes:
        first: (H, W, 3) uint8 RGB, the earlier frame.
        second: (H, W, 3) uint8 RGB, the later frame.
        dt: seconds between the two frames.
        camera: intrinsics at this pair's resolution, or None when unknown.
        truth: angular head speed in deg/s: the angle of the relative rotation between the
            two frames divided by ``dt``. None when unknown (and always None when an
            estimator sees the pair).
        angular_velocity: (3,) float64 rad/s in the first camera's frame, or None: the mean
            angular velocity over the pair, ``rotvec(R_rel) / dt``, so its norm equals
            ``truth`` in rad/s. Convention: camera axes x right, y down, z forward;
            ``R_rel = R_first^T R_second`` (camera-to-world orientations), see
            ``hmbench.geometry``.
        meta: free-form description: ``sequence``, ``frame0``, ``frame1``, ``t0_s``, ``t1_s``.
        pair_id: unique within a dataset split; used in predictions.csv.
        truth_extra: ground-truth arrays that only a dataset can know, e.g. ``flow``
            ((H, W, 2) float32 pixels, first -> second) and ``hand_mask`` ((H, W) bool).
            Removed, like ``truth``, before an estimator sees the pair.
        clip: every frame from ``first`` to ``second`` inclusive (the clip track), or None:
            a ``hmbench.clip.Clip`` of ``Δt + 1`` frames, each (H, W, 3) uint8 RGB,
            read-only, resized like the pair, in time order (``clip[0]`` is ``first``,
            ``clip[-1]`` is ``second``). Set only for estimators that need ``"clip"`` and
            datasets that provide it; its frames are shared with overlapping pairs' clips.
    """

    first: np.ndarray
    second: np.ndarray
    dt: float
    camera: Camera | None = None
    truth: float | None = None
    angular_velocity: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    pair_id: str = ""
    truth_extra: dict[str, np.ndarray] = field(default_factory=dict)
    clip: Clip | None = None

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the frames."""
        return self.first.shape[:2]

    def blind(self) -> Pair:
        """This pair without any ground truth: what the runner hands to estimators."""
        return dataclasses.replace(self, truth=None, angular_velocity=None, truth_extra={})
