"""Default pinhole intrinsics for GoPro lens modes, and the ``camera.json`` that overrides them.

GoPro lenses (other than "Linear") are fisheyes; a pinhole camera is only an approximation,
good near the image centre. For fisheye modes the default focal length is the centre
magnification of an equidistant fisheye with the mode's horizontal field of view,
``f = (W / 2) / (HFOV / 2)`` (HFOV in radians); for Linear (distortion-corrected in camera)
it is the pinhole ``f = (W / 2) / tan(HFOV / 2)``. Horizontal fields of view are GoPro's
nominal HERO5-HERO7 figures for 16:9 video, rounded; the principal point is the image centre.
Calibrate and write a ``camera.json`` for anything precise.

``camera_for`` now looks for a Gyroflow lens profile first (``hmbench_datasets.lens.choice``:
``lens_profile=``, a ``camera.json`` beside the file, the database by the file's model, lens
mode and stabilisation); these defaults are the fallback, for the lens mode the file names.
"""

from __future__ import annotations

import math
from pathlib import Path

from hmbench.errors import HmbenchError
from hmbench.pair import Camera
from hmbench_datasets.lens.choice import LensChoice, choose
from hmbench_datasets.lens.database import CameraQuery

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


def camera_for(video: Path, width: int, height: int, lens: str | None, query: CameraQuery | None = None,
               lens_profile: str | None = None) -> LensChoice:
    """The lens of a GoPro file: ``lens=MODE`` (this default, nothing else), else a lens profile or
    a ``camera.json`` (``lens.choice.choose``), else the default of the lens mode the file names
    (``query.mode``; the factory Wide when it names none).

    Returns the choice: frames to undistort (or not), the camera, and where it came from.
    """
    if lens is None:
        choice = choose(video, (width, height), query, lens_profile)
        if choice.camera is not None:
            return choice
        named = query.mode if query is not None and query.mode in LENS_MODES else None
        mode = named or DEFAULT_LENS
        return LensChoice(None, default_camera(width, height, mode),
                          {**choice.provenance, "intrinsics": "lens default",
                           "camera_from": f"default for lens mode {mode!r}"
                                          + (" (named by the file)" if named else "")})
    return LensChoice(None, default_camera(width, height, lens), {"camera_from": f"default for lens mode {lens!r}",
                                                                  "intrinsics": "lens default"})
