"""The learned estimators' ``input_camera`` option: frames resampled to one canonical pinhole camera.

A network trained on the synthetic lab's 70° camera learns how many degrees a pixel of
flow is for that lens only; a GoPro HERO5 wide (about 118° horizontal at 16:9) or a phone
(about 70° at 4:3) sees the same head rotation as other pixel motion. With
``input_camera=canonical`` each frame is first resampled to one canonical camera, a pure change
of intrinsics (``H = K_canonical · K_pair⁻¹``, no rotation), so that a pixel of the network's
input stands for the same angle whatever camera filmed the pair:

- square pixels, centred principal point (``(S - 1) / 2``), S x S pixels (the profile's
  input side), horizontal and vertical field of view ``CANONICAL_FOV_DEG``;
- the frame is area-downscaled first so that the remaining warp's scale is near 1 (no
  aliasing), then warped with ``cv2.warpPerspective`` (bilinear);
- what the canonical camera sees outside the source frame is black (0).

``native`` (the default, the paper's) keeps today's plain resize of the whole frame.
"""

from __future__ import annotations

import cv2
import numpy as np

from hmbench.errors import HmbenchError
from hmbench.pair import Camera

#: The input_camera option's values; the first is the default.
CAMERA_MODES = ("native", "canonical")
NATIVE = "native"
CANONICAL = "canonical"
#: Horizontal and vertical field of view of the canonical camera: the synthetic lab's, so
#: that on the lab the resampling is (nearly) the identity.
CANONICAL_FOV_DEG = 70.0


def key_fields(mode: str) -> dict[str, object]:
    """What keys a cache entry made in camera ``mode`` (``canonical``): the mode and the FOV."""
    return {"mode": mode, "fov_deg": CANONICAL_FOV_DEG}


def check_camera_mode(mode: str) -> str:
    """``mode`` if it is one of ``CAMERA_MODES``.

    Raises:
        HmbenchError: any other value.
    """
    if mode not in CAMERA_MODES:
        raise HmbenchError(f"unknown input_camera {mode!r}",
                           hint=f"use one of {', '.join(CAMERA_MODES)} "
                                "(--input-camera canonical, or --option NAME.input_camera=canonical)")
    return mode


def canonical_camera(size_px: int) -> Camera:
    """The canonical camera at ``size_px`` x ``size_px``: square pixels, centred, ``CANONICAL_FOV_DEG``
    horizontally and vertically."""
    return Camera.from_fov(size_px, size_px, CANONICAL_FOV_DEG)


def canonical_homography(camera: Camera, size_px: int) -> np.ndarray:
    """(3, 3) float64 ``K_canonical · K⁻¹``: pixel of ``camera`` -> pixel of the canonical camera.

    Convention: pixel centres at integer coordinates (``hmbench.pair.Camera``), as
    ``cv2.warpPerspective`` uses them.
    """
    return canonical_camera(size_px).K @ np.linalg.inv(camera.K)


def canonical_frame(img: np.ndarray, camera: Camera, size_px: int) -> np.ndarray:
    """One frame as the canonical camera at ``size_px`` would see it.

    Args:
        img: (H, W, C) or (H, W) uint8 (or float32) image.
        camera: its intrinsics, in pixels; rescaled to (W, H) first when given at another
            resolution (``Camera.scaled``).
        size_px: side S of the canonical image.

    Returns:
        (S, S, C) or (S, S), the dtype of ``img``; 0 where the canonical view leaves the
        source frame.
    """
    h, w = img.shape[:2]
    if (camera.width, camera.height) != (w, h):
        camera = camera.scaled(w, h)
    f_c = canonical_camera(size_px).fx
    # area-downscale each axis that the warp would shrink, so the warp's remaining scale is ~1
    sx, sy = min(1.0, f_c / camera.fx), min(1.0, f_c / camera.fy)
    w2, h2 = max(1, int(round(w * sx))), max(1, int(round(h * sy)))
    if (w2, h2) != (w, h):
        img = cv2.resize(img, (w2, h2), interpolation=cv2.INTER_AREA)
        camera = camera.scaled(w2, h2)
    homography = canonical_homography(camera, size_px)
    return cv2.warpPerspective(img, homography, (size_px, size_px), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def canonical_frames(first: np.ndarray, second: np.ndarray, camera: Camera | None,
                     size_px: int) -> tuple[np.ndarray, np.ndarray]:
    """A pair's two frames resampled to the canonical camera (see ``canonical_frame``).

    Args:
        first, second: (H, W, 3) uint8 RGB.
        camera: the pair's intrinsics at (W, H).
        size_px: side S.

    Returns:
        ``(first, second)``, each (S, S, 3) uint8 RGB.

    Raises:
        HmbenchError: ``camera`` is None (the estimator declares the need; a pair without
            one at estimate time is answered NaN before this is called).
    """
    if camera is None:
        raise HmbenchError("input_camera=canonical needs the pair's camera intrinsics, and this pair has none",
                           hint="give the dataset a camera (e.g. --camera or --hfov), or use input_camera=native")
    return canonical_frame(first, camera, size_px), canonical_frame(second, camera, size_px)
