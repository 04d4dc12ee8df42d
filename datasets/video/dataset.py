"""The ``video`` dataset: footage with no sensor, for ``hmbench predict``.

``video:PATH[?OPTIONS]``: PATH is a video file (anything OpenCV decodes) or a folder of
frames, with a ``frames.csv`` (``t_s,file``, names relative to the folder) or at a rate
given as ``fps=N``. OPTIONS (``&``-separated): ``fps=N`` (a frames folder without
frames.csv), ``intrinsics=FILE`` (a camera.json) or ``hfov=DEG``, ``lens_profile=FILE_OR_NAME``
(a Gyroflow lens profile: frames undistorted with it, ``hmbench predict --lens-profile``);
without them a ``<name>.camera.json`` or ``camera.json`` beside the video (inside the folder)
gives the intrinsics (and may name a lens profile, see ``lens.choice``), and otherwise there
are none (estimators that need a camera then say so).

It has no truth, so nothing to score or train on: only ``PREDICT_SPLIT``. The pairs are
read by ``RecordingDataset`` (a recording without a sensor track), so video decoding,
resizing, pair planning and shards are the same as for recordings.
"""

from __future__ import annotations

from pathlib import Path

from hmbench.dataset import PREDICT_SPLIT
from hmbench.errors import HmbenchError
from hmbench.protocol import Protocol
from hmbench_datasets.lens.choice import choose
from hmbench_datasets.recording.dataset import RecordingDataset
from hmbench_datasets.recording.frames import IMAGE_SUFFIXES, FrameSource, ImageFrames, VideoFrames
from hmbench_datasets.recording.recording import PairPlan, Recording

FRAMES_CSV = "frames.csv"
#: Files the generic video reader leaves alone: they are not pictures (a misnamed argument
#: gets "nothing opens it" instead of an OpenCV error). An Aria ``.vrs`` waits for an
#: ``aria`` dataset whose ``opens`` recognises it.
_NOT_VIDEO = {".json", ".csv", ".txt", ".md", ".npy", ".npz", ".vrs"}


class VideoDataset(RecordingDataset):
    """A video file or a folder of frames, without truth: only ``PREDICT_SPLIT``."""

    name = "video"
    version = "1"
    options = ("fps", "intrinsics", "hfov", "lens_profile")
    has_truth = False

    @classmethod
    def opens(cls, path: Path) -> int:
        """1 (a generic reader) for any file but a few that are not pictures, and for a
        folder with frames.csv or image files (``Dataset.opens``)."""
        if path.is_file():
            return 0 if path.suffix.lower() in _NOT_VIDEO else 1
        if path.is_dir():
            images = (f for f in path.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
            return 1 if (path / FRAMES_CSV).is_file() or next(images, None) is not None else 0
        return 0

    def __init__(self, arg: str | None = None) -> None:
        super().__init__(arg)
        # hmbench.dataset.Dataset declares splits and provides ClassVar, but what a recording
        # holds (its camera, its split names) decides them per instance: the ignores go when
        # the base declares them as instance attributes with class defaults.
        self.splits = ()  # type: ignore[misc]  # nothing to score or train on
        self.provides = frozenset(  # type: ignore[misc]
            {"clip"} | ({"camera"} if self.recordings[0].camera is not None else set()))

    def _discover(self, root: Path) -> list[Recording]:
        frames = self._frames(root)
        camera, info = None, {}
        if not ({"intrinsics", "hfov"} & set(self.opts)):  # a camera the user names is of the frames as stored
            choice = choose(root, frames.size, None, self.opts.get("lens_profile"))
            frames, camera, info = choice.frames(frames), choice.camera, choice.provenance
        return [Recording(name=root.stem if root.is_file() else root.name, frames=frames, track=None,
                          camera=camera, info=info)]

    def _frames(self, root: Path) -> FrameSource:
        fps = self.opts.get("fps")
        if root.is_dir():
            if (root / FRAMES_CSV).is_file():
                if fps is not None:
                    raise HmbenchError(f"video: {root / FRAMES_CSV} gives the frame times, and fps={fps} too",
                                       hint="leave out --fps, or remove frames.csv to space frames 1/fps apart")
                return ImageFrames(root / FRAMES_CSV, root, f"the frames folder {root}")
            if fps is None:
                raise HmbenchError(f"video: {root} is a folder of frames without {FRAMES_CSV}, so the frame "
                                   "times are unknown", hint=f"give the frame rate (--fps 30), or write "
                                                             f"{root / FRAMES_CSV} with the columns t_s,file")
            try:
                rate = float(fps)
            except ValueError:
                rate = float("nan")
            return ImageFrames.at_rate(root, rate)
        if fps is not None:
            raise HmbenchError(f"video: fps={fps} is for a folder of frames; {root} is a video with its own times",
                               hint="leave out --fps")
        if not root.exists():
            raise HmbenchError(f"video: {root} does not exist", hint="give a video file or a folder of frames")
        return VideoFrames(root, "the path given")

    def _plans(self, split: str, protocol: Protocol) -> list[tuple[Recording, PairPlan]]:
        if split != PREDICT_SPLIT:
            raise HmbenchError(f"{self.label} has no ground truth, so no {split} split to score or train on",
                               hint=f"predict its head speed: hmbench predict {self.root}")
        return super()._plans(split, protocol)
