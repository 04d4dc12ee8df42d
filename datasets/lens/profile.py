"""Gyroflow lens profiles: a calibrated lens (OpenCV fisheye or standard model) at its calibration size.

A profile is one JSON file of Gyroflow's database (github:gyroflow/lens_profiles, CC0 1.0):
``calib_dimension`` (the frame size it was calibrated at), ``fisheye_params.camera_matrix``
and ``fisheye_params.distortion_coeffs``, and ``distortion_model``: absent or null means the
OpenCV fisheye model (four coefficients k1..k4, ``cv2.fisheye``), ``"opencv_standard"`` the
OpenCV standard model (k1, k2, p1, p2, k3, k4, k5, k6, s1..s4, ``cv2.undistort``). Read as
Gyroflow reads it (``lens_profile.rs``): unless ``asymmetrical`` is true the principal point is
the centre of the calibration frame, and a ``crop`` divides the focal lengths.

Profiles that post-process the picture (``digital_lens``: GoPro SuperView, HyperView), stretch
it (``input_horizontal_stretch`` other than 1: anamorphic lenses) or use another distortion
model cannot be undone with one OpenCV remap, and are refused.

``scaled`` gives the camera matrix at the footage's size. A profile of another resolution with
the same aspect ratio is scaled per axis; a mode that crops the sensor differently from the
calibrated one is then only approximated (the results say which profile was used).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hmbench_datasets.recording.problems import fail

FISHEYE = "fisheye"
STANDARD = "standard"
#: Gyroflow's ``distortion_model`` names this reader understands (None: Gyroflow's default).
MODELS = {None: FISHEYE, "opencv_fisheye": FISHEYE, "opencv_standard": STANDARD}
#: Largest relative difference of aspect ratio between a profile and the footage it is scaled to.
ASPECT_TOLERANCE = 0.02


@dataclass(frozen=True)
class LensProfile:
    """One calibrated lens at its calibration size.

    Attributes:
        name: the profile's name (its file name without ``.json`` for database entries).
        source: where it came from: a database path (``GoPro/....json``) or a file.
        model: ``"fisheye"`` or ``"standard"``.
        width, height: the calibration frame size, pixels.
        K: (3, 3) float64 camera matrix at that size (principal point and crop applied).
        D: (n,) float64 distortion coefficients (4 for fisheye, 4..14 for standard).
        readout_ms: rolling-shutter readout time of a frame (None when unknown).
        fields: brand, model, lens mode, setting, fps as the profile states them.
    """

    name: str
    source: str
    model: str
    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    readout_ms: float | None = None
    fields: tuple[tuple[str, Any], ...] = ()

    def scaled(self, width: int, height: int) -> np.ndarray:
        """(3, 3) camera matrix for frames of ``width x height`` (the same aspect ratio).

        Raises:
            HmbenchError: the aspect ratios differ by more than ``ASPECT_TOLERANCE``.
        """
        if not fits_aspect(self.width, self.height, width, height):
            raise fail(self.source, f"the lens profile is calibrated at {self.width}x{self.height}, another aspect "
                                    f"ratio than the footage's {width}x{height}",
                       "choose a profile of the footage's aspect ratio (docs/lens-profiles.md, `hmbench lens`)")
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, 0] *= sx
        K[0, 2] *= sx
        K[1, 1] *= sy
        K[1, 2] *= sy
        return K

    def describe(self) -> dict[str, Any]:
        """What the results record about the profile (run.json's dataset config)."""
        return {"lens_profile": self.name, "lens_profile_source": self.source,
                "lens_profile_size": [self.width, self.height],
                **({"frame_readout_ms": self.readout_ms} if self.readout_ms else {})}


def fits_aspect(w0: int, h0: int, w1: int, h1: int) -> bool:
    """True when ``w0 x h0`` and ``w1 x h1`` have the same aspect ratio within ``ASPECT_TOLERANCE``."""
    return abs(math.log((w0 / h0) / (w1 / h1))) <= ASPECT_TOLERANCE


def read_profile(path: str | Path) -> LensProfile:
    """The profile in a Gyroflow lens-profile JSON file.

    Raises:
        HmbenchError: the file is missing, not JSON, lacks a field, or describes a lens this
            reader cannot undo (see the module docstring); the message names the field.
    """
    path = Path(path)
    if not path.is_file():
        raise fail(path, "lens profile not found", "check the path given to --lens-profile or lens_profile=")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise fail(path, f"is not a readable lens-profile JSON file ({exc})",
                   "give a Gyroflow lens profile (.json) as written by Gyroflow's lens calibrator") from None
    return profile_from_json(data, str(path), path.stem)


def profile_from_json(data: Any, source: str, name: str | None = None) -> LensProfile:
    """A ``LensProfile`` from a Gyroflow profile's parsed JSON (``source`` names it in errors).

    Raises:
        HmbenchError: as ``read_profile``.
    """
    if not isinstance(data, dict):
        raise fail(source, "is not a lens profile (a JSON object)", "give a Gyroflow lens profile (.json)")
    model_name = data.get("distortion_model")
    if model_name not in MODELS:
        raise fail(source, f'its "distortion_model" is {model_name!r}; hmbench reads the OpenCV fisheye and '
                           "standard models only", "choose a profile of an OpenCV model, or give --camera instead")
    if data.get("digital_lens"):
        raise fail(source, f'it describes a post-processed picture ("digital_lens": {data["digital_lens"]!r}), '
                           "which one remap cannot undo", "record without SuperView/HyperView, or give --camera")
    stretch = [data.get(k) or 1.0 for k in ("input_horizontal_stretch", "input_vertical_stretch")]
    if any(abs(float(s) - 1.0) > 1e-6 for s in stretch):
        raise fail(source, f"it stretches the picture (input stretch {stretch[0]:g} x {stretch[1]:g}, an "
                           "anamorphic lens)", "give --camera for de-squeezed footage instead")
    try:
        dims = data["calib_dimension"]
        width, height = int(dims["w"]), int(dims["h"])
        params = data["fisheye_params"]
        K = np.asarray(params["camera_matrix"], dtype=np.float64)
        D = np.asarray(params["distortion_coeffs"], dtype=np.float64).ravel()
    except (KeyError, TypeError, ValueError) as exc:
        raise fail(source, f"lacks a readable calibration ({exc!r} in calib_dimension or fisheye_params)",
                   "give a complete Gyroflow lens profile") from None
    model = MODELS[model_name]
    if K.shape != (3, 3) or not (width > 0 and height > 0) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 \
            or K[1, 1] <= 0:
        raise fail(source, f'its "fisheye_params.camera_matrix" ({K.tolist()}) or "calib_dimension" is not a camera',
                   "give a complete Gyroflow lens profile")
    wanted = (4,) if model == FISHEYE else (4, 5, 8, 12, 14)
    if D.size not in wanted or not np.all(np.isfinite(D)):
        raise fail(source, f'its "fisheye_params.distortion_coeffs" has {D.size} values; the {model} model takes '
                           f"{' or '.join(map(str, wanted))}", "give a complete Gyroflow lens profile")
    K = K.copy()
    if not data.get("asymmetrical"):  # as Gyroflow reads it: the principal point at the centre
        K[0, 2], K[1, 2] = width / 2.0, height / 2.0
    crop = data.get("crop")
    if crop:
        K[0, 0] /= float(crop)
        K[1, 1] /= float(crop)
    readout = data.get("frame_readout_time")
    fields = tuple((k, data.get(k)) for k in ("camera_brand", "camera_model", "lens_model", "camera_setting", "fps"))
    return LensProfile(name=name or str(data.get("name") or source), source=source, model=model, width=width,
                       height=height, K=K, D=D, readout_ms=float(readout) if readout else None, fields=fields)
