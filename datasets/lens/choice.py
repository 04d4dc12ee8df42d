"""Which lens a video gets: a named profile, a ``camera.json`` beside it, the database, or none.

In this order (the first that applies wins):

1. ``lens_profile=FILE_OR_NAME`` (``hmbench predict --lens-profile``): a Gyroflow profile file,
   or a profile of hmbench's database by its path or file name; ``lens_profile=none`` turns
   profiles off (frames as stored, the source's other intrinsics).
2. ``<name>.camera.json`` or ``camera.json`` beside the video. With a ``"lens_profile"`` key
   (a database name, or a file relative to the camera.json) its frames are undistorted with
   that profile, and its ``fx, fy, cx, cy`` (or ``hfov_deg``), when present, are the pinhole of
   the undistorted frames (what ``hmbench sync --fit-camera --write`` writes after fitting
   undistorted frames); without one it is the camera of the frames as stored.
3. The profile of hmbench's copy of Gyroflow's database that fits the camera's metadata
   (``database.find``).

Where none applies the caller falls back to what it did before (a GoPro lens default, or no
intrinsics). The results say which: ``lens_profile`` (None, or the profile's name) and
``lens_profile_why``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hmbench.errors import HmbenchError
from hmbench.pair import Camera
from hmbench_datasets.lens import database
from hmbench_datasets.lens.profile import LensProfile, read_profile
from hmbench_datasets.lens.undistort import UndistortedFrames, Undistorter
from hmbench_datasets.recording.frames import FrameSource
from hmbench_datasets.recording.intrinsics import camera_file, camera_json_beside
from hmbench_datasets.recording.manifest import camera_kind, read_camera
from hmbench_datasets.recording.problems import fail

OFF = "none"


@dataclass
class LensChoice:
    """The lens of one video.

    Attributes:
        undistort: the remap of its frames, or None (frames as stored).
        camera: intrinsics of the frames as handed on (undistorted ones when ``undistort``),
            or None when nothing gave any.
        provenance: ``camera_from``, ``intrinsics``, ``lens_profile``, ``lens_profile_why`` and the
            profile's own description, for the results.
    """

    undistort: Undistorter | None = None
    camera: Camera | None = None
    provenance: dict[str, Any] = field(default_factory=dict)

    def frames(self, source: FrameSource) -> FrameSource:
        """``source`` as estimators should see it: undistorted when a profile applies."""
        return source if self.undistort is None else UndistortedFrames(source, self.undistort)


def resolve(text: str, relative_to: Path | None = None) -> LensProfile:
    """A profile named by ``text``: a file (relative to ``relative_to``), or a database name.

    Raises:
        HmbenchError: neither a readable profile file nor a profile of the database.
    """
    path = Path(text).expanduser()
    if relative_to is not None and not path.is_absolute():
        path = relative_to / path
    if path.is_file():
        return read_profile(path)
    found = database.by_name(text)
    if found is None:
        raise HmbenchError(f"lens profile {text!r} is neither a file nor a profile of hmbench's database",
                           hint="give a Gyroflow profile .json, or a name from the database (e.g. "
                                "'GoPro/GoPro_HERO5 Black__Medium_2.7k_16by9_2704x1520-59.94fps'); "
                                "see docs/lens-profiles.md")
    return found


def with_profile(profile: LensProfile, size: tuple[int, int], why: str, camera: Camera | None = None,
                 camera_from: str | None = None, kind: str = "lens profile") -> LensChoice:
    """Frames of ``size`` undistorted with ``profile``; ``camera`` (if given) replaces the pinhole's."""
    undistort = Undistorter(profile.scaled(*size), profile.D, profile.model, size, profile.describe())
    pinhole = undistort.camera if camera is None else camera.scaled(*size)
    return LensChoice(undistort, pinhole, {"camera_from": camera_from or f"lens profile {profile.name}",
                                           "intrinsics": kind, **profile.describe(), "lens_profile_why": why})


def choose(video: Path, size: tuple[int, int], query: database.CameraQuery | None,
           named: str | None = None) -> LensChoice:
    """The lens of ``video`` (frames of ``size`` = (width, height)), by the rules of the module docstring.

    Raises:
        HmbenchError: a named profile that cannot be found or read, a camera.json that cannot
            be read, or a profile of another aspect ratio than the footage.
    """
    if named is not None and named.lower() != OFF:
        return with_profile(resolve(named), size, "named with lens_profile=")
    beside = camera_json_beside(video)
    if beside is not None:
        return _from_camera_json(beside, size)
    if named is not None:
        return LensChoice(provenance={"lens_profile": None, "lens_profile_why": "lens_profile=none"})
    if query is None:
        return LensChoice(provenance={"lens_profile": None,
                                      "lens_profile_why": "the file names no camera model to look a profile up by"})
    profile, why = database.find(query)
    if profile is None:
        return LensChoice(provenance={"lens_profile": None, "lens_profile_why": why})
    return with_profile(profile, size, why)


def _from_camera_json(path: Path, size: tuple[int, int]) -> LensChoice:
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise fail(path, f"cannot be read as JSON ({exc})", "fix or remove the camera.json") from None
    if not (isinstance(value, dict) and value.get("lens_profile")):
        stored_camera, provenance = camera_file(path)
        return LensChoice(None, stored_camera, {**provenance, "lens_profile": None,
                                                "lens_profile_why": f"{path.name} gives the camera of the stored "
                                                                    "frames"})
    name = value["lens_profile"]
    if not isinstance(name, str):
        raise fail(path, '"lens_profile" must be a profile\'s file or database name (a string)',
                   'e.g. "lens_profile": "GoPro/GoPro_HERO5 Black__Medium_2.7k_16by9_2704x1520-59.94fps"')
    profile = resolve(name, path.parent)
    camera = read_camera(value, path, path.parent) if ("fx" in value or "hfov_deg" in value) else None
    return with_profile(profile, size, f"named in {path}", camera, str(path) if camera else None,
                        camera_kind(value, path.parent) if camera else "lens profile")
