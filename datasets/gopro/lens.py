"""Default pinhole intrinsics for GoPro lens modes, and the ``camera.json`` that overrides them.

GoPro lenses (other than "Linear") are fisheyes; a pinhole camera is only an approximation,
good near the image centre. For fisheye modes the default focal length is the centre
magnification of an equidistant fisheye with the mode's horizontal field of view,
``f = (W / 2) / (HFOV / 2)`` (HFOV in radians); for Linear (distortion-corrected in camera)
it is the pinhole ``f = (W / 2) / tan(HFOV / 2)``. Horizontal fields of view are GoPro's
nominal HERO5-HERO7 figures for 16:9 video, rounded; the principal point is the image centre.
Calibrate and write a ``camera.json`` for anything precise.
"""

from __future__ import annotations

import math
from pathlib import Path

from hmbench.errors import HmbenchError
from hmbench.pair import Camera
from hmbench_datasets.recording.intrinsics import Provenance, camera_beside

# mode -> (horizontal field of view in degrees at 16:9, projection)
LENS_MODES = {
    "wide": (118.0, "fisheye"),
    "superview": (118.0, "fisheye"),  # stretched 4:3 -> 16:9 in camera: non-uniform, only roughly right
    "medium": (94.0, "fisheye"),
    "narrow": (64.0, "fisheye"),
    "linear": (86.0, "pinhole"),
}
DEFAULT_LENS = "wide"  # the cameras' factory setting; HERO5 files do not record the mode


def default_camera(width: int, height: int, lens: str = DEFAULT_LENS) -> Camera:
    """Pinhole intrinsics approximating ``lens`` at ``width x height``."""
    if lens not in LENS_MODES:
        raise HmbenchError(f"gopro: unknown lens mode {lens!r}", hint=f"use one of {', '.join(LENS_MODES)}")
    hfov_deg, projection = LENS_MODES[lens]
    half = math.radians(hfov_deg) / 2.0
    f = (width / 2.0) / (half if projection == "fisheye" else math.tan(half))
    return Camera(fx=f, fy=f, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, width=width, height=height)


def camera_for(video: Path, width: int, height: int, lens: str | None) -> tuple[Camera, Provenance]:
    """Intrinsics for a GoPro file: ``<name>.camera.json`` or ``camera.json`` beside it (given,
    or fitted by ``hmbench sync --fit-camera``), else the lens default.

    Returns the camera and where it came from (``intrinsics.Provenance``, for the results).
    """
    if lens is None:
        camera, provenance = camera_beside(video)
        if camera is not None:
            return camera, provenance
    mode = lens or DEFAULT_LENS
    return default_camera(width, height, mode), {"camera_from": f"default for lens mode {mode!r}",
                                                 "intrinsics": "lens default"}
