"""The ``telemetry`` dataset: any video whose gyro Gyroflow's telemetry-parser reads.

``--datasets telemetry:FILE_OR_DIR[?OPTIONS]``: one video, or every video in a folder (and
below). OPTIONS, besides ``recording``'s (``train=``, ``test=``, ``train_fraction=``,
``intrinsics=``, ``hfov=``):

- ``lens_profile=FILE_OR_NAME|none``: a Gyroflow lens profile (by default one is looked up from
  the file's camera model and settings; see docs/lens-profiles.md);
- ``axes=SPEC``: the camera axis of each of the parser's channels (see ``motion``);
- ``truth=gyro``: the body's gyro even for stabilised footage;
- ``time_offset_s=S``: ``t_video = t_parser - S``.

Truth and axes are described in ``motion``; each recording's ``camera_model``, ``axes_from``,
``truth`` and lens are in run.json. ``hmbench predict FILE`` opens a video as this dataset
when the parser reads a gyro in it and no other dataset recognises it better (a GoPro file is
``gopro``'s; name ``telemetry:FILE`` to read it here). See docs/telemetry.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hmbench.errors import HmbenchError
from hmbench_datasets.gopro.lens import camera_for
from hmbench_datasets.gopro.settings import camera_query
from hmbench_datasets.gopro.telemetry import has_telemetry
from hmbench_datasets.lens import database
from hmbench_datasets.lens.choice import LensChoice, choose, resolve, with_profile
from hmbench_datasets.recording.dataset import RecordingDataset
from hmbench_datasets.recording.frames import FrameSource, VideoFrames
from hmbench_datasets.recording.recording import Recording
from hmbench_datasets.telemetry.library import Parsed, library, parse
from hmbench_datasets.telemetry.motion import camera_axes, gopro_settings, truth_track

VIDEO_SUFFIXES = {".mp4", ".mov", ".insv", ".mkv", ".avi", ".m4v", ".mxf", ".braw", ".360"}


def load_telemetry(path: Path, name: str, opts: dict[str, str]) -> Recording:
    """One video and its parsed gyro as a recording.

    Raises:
        HmbenchError: a file the parser or OpenCV cannot read, no gyro in it, stabilised
            footage without an image orientation, a bad option.
    """
    parsed = parse(path)
    frames: FrameSource = VideoFrames(path, "the dataset path")
    axes, axes_from = camera_axes(parsed, opts.get("axes"))
    offset = _offset(opts.get("time_offset_s"))
    truth = opts.get("truth")
    if truth not in (None, "gyro"):
        raise HmbenchError(f"telemetry: truth={truth!r}", hint="the only choice is truth=gyro (the default takes the "
                                                                "image orientation of stabilised footage)")
    track, truth_info = truth_track(parsed, axes, offset, use_gyro=truth == "gyro")
    info: dict[str, Any] = {"camera_model": f"{parsed.brand} {parsed.model}".strip() or "unknown",
                            "gyro_samples": int(parsed.t_s.size),
                            "gyro_rate_hz": round(float(1.0 / np.median(np.diff(parsed.t_s))), 3),
                            "axes_from": axes_from, "reader": f"telemetry-parser {_version()}", **truth_info}
    camera = None
    if not ({"intrinsics", "hfov"} & set(opts)):  # a camera the user names is of the frames as stored
        choice = lens_choice(parsed, path, frames, opts.get("lens_profile"))
        frames, camera = choice.frames(frames), choice.camera
        info.update(choice.provenance)
    return Recording(name=name, frames=frames, track=track, camera=camera, time_offset_s=offset, info=info)


def lens_choice(parsed: Parsed, path: Path, frames: FrameSource, named: str | None) -> LensChoice:
    """The lens of a parsed video: a named profile, a camera.json, the profile the file names (a
    ``.gcsv``'s ``lensprofile``), the database by its model and settings; for a GoPro the lens
    default of its mode last."""
    size = frames.size
    fps = 1.0 / float(np.median(np.diff(frames.times_s)))
    if parsed.brand == "GoPro":
        settings = gopro_settings(parsed)
        return camera_for(path, size[0], size[1], None, camera_query(parsed.model, settings, size, fps), named)
    own = parsed.tag("Lens", "Name")
    if named is None and isinstance(own, str) and own and database.by_name(own) is not None:
        return with_profile(resolve(own), size, "named by the file's own metadata (lens profile tag)")
    query = database.CameraQuery(parsed.brand, parsed.model, None, None, size[0], size[1], fps) \
        if parsed.brand and parsed.model else None
    return choose(path, size, query, named)


def _offset(text: str | None) -> float:
    if text is None:
        return 0.0
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not np.isfinite(value):
        raise HmbenchError(f"telemetry: time_offset_s={text!r} is not a number of seconds",
                           hint="e.g. time_offset_s=0.02 (t_video = t_sensor - offset; hmbench sync estimates it)")
    return value


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("telemetry-parser")
    except PackageNotFoundError:
        return "unknown"


class TelemetryDataset(RecordingDataset):
    """Videos with a gyro telemetry-parser reads; truth from it (or the image orientation)."""

    name = "telemetry"
    version = "1"
    options = ("train", "test", "train_fraction", "intrinsics", "hfov", "lens_profile", "axes", "truth",
               "time_offset_s")

    @classmethod
    def opens(cls, path: Path) -> int:
        """2 for a video whose gyro the parser reads and that no adapter recognises better (a GoPro
        MP4 is ``gopro``'s); 0 otherwise, or when telemetry-parser is not installed."""
        if not (path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES) or has_telemetry(path):
            return 0
        try:
            library()
            parse(path)
        except HmbenchError:
            return 0
        return 2

    def _discover(self, root: Path) -> list[Recording]:
        library()  # one line saying what to install, before anything else is checked
        if root.is_file():
            return [load_telemetry(root, root.stem, self.opts)]
        if not root.exists():
            raise HmbenchError(f"telemetry: {root} does not exist", hint="give a video file or a folder of them")
        files = sorted(p for p in root.rglob("*") if p.suffix.lower() in VIDEO_SUFFIXES and p.is_file())
        if not files:
            raise HmbenchError(f"telemetry: no video files in {root}", hint="give a video file or a folder of them")
        return [load_telemetry(p, p.relative_to(root).with_suffix("").as_posix(), self.opts) for p in files]
