"""Aria's fisheye frames as an upright pinhole camera, with the library's own calibration.

Aria lenses are fisheyes (the ``Fisheye624`` model). Estimators expect a pinhole camera, so
every frame is resampled onto one: ``calibration.get_linear_camera_calibration`` makes the
pinhole (square pixels, principal point at the image centre, the source's
``T_Device_Camera``), ``calibration.rotate_camera_calib_cw90deg`` turns it upright (Aria
stores its images a quarter turn anticlockwise), and the pixel map between the two comes
from ``calibration.distort_by_calibration``, so the projection is the library's, not an
approximation. The intrinsics handed to estimators are exactly the pinhole's.

The map is computed once per camera: ``distort_by_calibration`` resamples two float images
holding each source pixel's own column and row, and bilinear interpolation of a linear
ramp returns the sampled position itself (to float32 rounding, about 1e-4 px). Each frame
is then one ``cv2.remap``, some 30 times faster than calling the library per frame.

Convention: the pinhole's camera frame is hmbench's (x right, y down, z forward in the
upright image); ``R_device_camera`` (3, 3) maps its vectors to the Aria device frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from hmbench.pair import Camera
from hmbench_datasets.aria.library import aria
from hmbench_datasets.recording.intrinsics import field_of_view_deg

DEFAULT_FOV_DEG = 90.0


def parse_fov_deg(text: str | None) -> float:
    """``fov_deg=`` (the pinhole's horizontal field of view, degrees), default 90.

    Raises:
        HmbenchError: not a number in (0, 170).
    """
    if text is None:
        return DEFAULT_FOV_DEG
    return field_of_view_deg(text, 170.0, "aria: fov_deg", "fov_deg=90 (the default)")


@dataclass
class Rectifier:
    """A fisheye camera's frames resampled onto an upright pinhole.

    Attributes:
        source: the factory ``CameraCalibration`` of the stream (fisheye, as stored).
        pinhole: the library's upright ``CameraCalibration`` of the frames handed on.
        camera: the same intrinsics as hmbench's ``Camera``.
        map_x, map_y: (H, W) float32 source pixel of every pinhole pixel (-1: outside the
            source image).
        R_device_camera: (3, 3) float64 rotation of the pinhole's frame into the device frame.
        fov_deg: the pinhole's horizontal field of view.
        valid_fraction: share of pinhole pixels the lens sees (1.0 unless ``fov_deg`` exceeds it).
    """

    source: Any
    pinhole: Any
    camera: Camera
    map_x: np.ndarray
    map_y: np.ndarray
    R_device_camera: np.ndarray
    fov_deg: float
    valid_fraction: float

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """(h, w) or (h, w, 3) uint8 frame as stored -> (H, W) or (H, W, 3) uint8 pinhole frame."""
        return cv2.remap(image, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=0)

    def info(self) -> dict[str, Any]:
        """The lens and the pinhole, for the dataset's config."""
        return {"lens_model": str(self.source.get_model_name()).split(".")[-1],
                "lens_params": [round(float(p), 9) for p in np.asarray(self.source.get_projection_params()).ravel()],
                "lens_size": [int(v) for v in np.asarray(self.source.get_image_size()).ravel()],
                "pinhole_fov_deg": self.fov_deg, "pinhole_valid_fraction": round(self.valid_fraction, 6),
                "upright": True}


def rectifier(source: Any, fov_deg: float = DEFAULT_FOV_DEG) -> Rectifier:
    """The upright pinhole for a fisheye ``CameraCalibration`` and its pixel map.

    The pinhole keeps the lens's focal length (its resolution at the image centre), so it
    is ``2 f tan(fov_deg / 2)`` pixels square, but no larger than the lens's image: a wide
    pinhole gets a shorter focal length instead of a map of many megapixels.
    """
    cal = aria().calibration
    w, h = (int(v) for v in np.asarray(source.get_image_size()).ravel())
    half_width = math.tan(math.radians(fov_deg) / 2.0)
    f = float(np.asarray(source.get_focal_lengths()).ravel()[0])
    size = max(2, min(int(round(2.0 * f * half_width)), max(w, h)))
    f = size / (2.0 * half_width)
    flat = cal.get_linear_camera_calibration(size, size, f, source.get_label(), source.get_transform_device_camera())
    upright = cal.rotate_camera_calib_cw90deg(flat)
    # +1 so that 0 (what the library writes where the lens sees nothing) marks "outside".
    cols = np.broadcast_to(np.arange(1, w + 1, dtype=np.float32), (h, w)).copy()
    rows = np.broadcast_to(np.arange(1, h + 1, dtype=np.float32)[:, None], (h, w)).copy()
    # The library resamples in the pinhole's own pixel grid and ignores its T_Device_Camera, so
    # the map is made for the pinhole as stored and turned a quarter clockwise here, as
    # rotate_camera_calib_cw90deg turns the calibration.
    map_x = np.rot90(np.asarray(cal.distort_by_calibration(cols, flat, source), dtype=np.float32), k=-1)
    map_y = np.rot90(np.asarray(cal.distort_by_calibration(rows, flat, source), dtype=np.float32), k=-1)
    valid = (map_x > 0.5) & (map_y > 0.5)
    map_x = np.where(valid, map_x - 1.0, -1.0).astype(np.float32)
    map_y = np.where(valid, map_y - 1.0, -1.0).astype(np.float32)
    fx, fy = (float(v) for v in np.asarray(upright.get_focal_lengths()).ravel())
    cx, cy = (float(v) for v in np.asarray(upright.get_principal_point()).ravel())
    pw, ph = (int(v) for v in np.asarray(upright.get_image_size()).ravel())
    camera = Camera(fx=fx, fy=fy, cx=cx, cy=cy, width=pw, height=ph)
    R = np.asarray(upright.get_transform_device_camera().rotation().to_matrix(), dtype=np.float64).reshape(3, 3)
    return Rectifier(source, upright, camera, map_x, map_y, R, fov_deg, float(valid.mean()))
