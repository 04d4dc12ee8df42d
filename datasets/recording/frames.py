"""Frame sources: a video file decoded as a stream, or a folder of images with a times file.

Both give ``times_s`` (presentation time of every frame, known before decoding) and
``iter_frames(indices, width, height)``, which yields only the requested frames, resized
and in RGB. Nothing holds more than the frame being decoded, so an hour of video costs no
more memory than a second of it.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hmbench.errors import HmbenchError
from hmbench_datasets.recording import mp4
from hmbench_datasets.recording.problems import fail, note, warn
from hmbench_datasets.recording.tables import read_frames

MP4_SUFFIXES = {".mp4", ".mov", ".m4v", ".3gp"}
#: Files a folder of frames without a times file is made of (``ImageFrames.at_rate``).
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm"}


def _to_rgb(bgr: np.ndarray, width: int, height: int) -> np.ndarray:
    h, w = bgr.shape[:2]
    if (w, h) != (width, height):
        interp = cv2.INTER_AREA if (w > width or h > height) else cv2.INTER_LINEAR
        bgr = cv2.resize(bgr, (width, height), interpolation=interp)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


class FrameSource:
    """Frames with known times.

    Attributes:
        path: the video file or the times file (for messages).
        times_s: (N,) float64 increasing presentation times, seconds.
        size: (width, height) of the frames as stored.
        decoded_until: after ``iter_frames`` stopped early (truncated video), the first frame
            index that could not be decoded; else None.
    """

    path: Path
    times_s: np.ndarray
    size: tuple[int, int]
    decoded_until: int | None = None

    def iter_frames(self, indices: Iterable[int], width: int, height: int) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(index, (height, width, 3) uint8 RGB)`` for the sorted ``indices``."""
        raise NotImplementedError

    def info(self) -> dict[str, Any]:
        """What identifies the pictures (for the dataset's fingerprint)."""
        raise NotImplementedError

    def first_frame(self, width: int, height: int) -> np.ndarray:
        """Frame 0 as ``iter_frames`` gives it: what the preflight decodes to know the source is readable.

        Raises:
            HmbenchError: it cannot be decoded.
        """
        for _, rgb in self.iter_frames([0], width, height):
            return rgb
        raise fail(self.path, "its first frame cannot be decoded (damaged, truncated, or a format OpenCV cannot "
                   "read)", "check it plays; re-copy it, or re-encode it: ffmpeg -i IN -c:v libx264 OUT.mp4")


class VideoFrames(FrameSource):
    """A video decoded by OpenCV (FFmpeg), frame by frame.

    Frame times come from the container: the MP4/MOV sample tables (exact, variable frame
    rate included) or, for other containers, frame index / frame rate.
    """

    def __init__(self, path: str | Path, named_by: str = "the dataset path"):
        self.path = Path(path)
        if not self.path.is_file():
            raise fail(self.path, "video not found", f"check the path, or correct {named_by}")
        cap = cv2.VideoCapture(str(self.path))
        try:
            if not cap.isOpened():
                raise fail(self.path, "OpenCV cannot open this video (unknown format, damaged or truncated)",
                           "check it plays; re-encode with: ffmpeg -i IN -c:v libx264 OUT.mp4")
            count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            fps = float(cap.get(cv2.CAP_PROP_FPS))
            self.size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        finally:
            cap.release()
        if min(self.size) <= 0:  # FFmpeg opened the file but found no picture size: nothing to decode or scale
            raise fail(self.path, f"its video track reports a {self.size[0]}x{self.size[1]} frame size",
                       "the file is damaged; re-copy it, or re-encode it: ffmpeg -i IN -c:v libx264 OUT.mp4")
        times = None
        self.timing = "container frame rate"
        if self.path.suffix.lower() in MP4_SUFFIXES:
            try:
                video = next((t for t in mp4.read_tracks(self.path) if t.handler == "vide"), None)
            except HmbenchError:
                video = None
            if video is not None and video.n > 0:
                times = video.presentation_s()
                self.timing = "MP4 sample table"
                if count > 0 and abs(count - times.size) > 0:
                    warn(self.path, f"the decoder reports {count} frames, the MP4 index {times.size}",
                         "using the index's times for the first frames; re-mux with ffmpeg if pairs look off")
                    times = times[:count] if count < times.size else times
        if times is None:
            if count <= 0 or not np.isfinite(fps) or fps <= 0:
                raise fail(self.path, "the container states no frame count or rate",
                           "re-mux it into MP4: ffmpeg -i IN -c copy OUT.mp4")
            times = np.arange(count) / fps
        if times.size < 2:
            raise fail(self.path, f"has {times.size} frame(s); a pair needs at least two", "use a longer video")
        self.times_s = np.asarray(times, dtype=np.float64)
        self._stat: os.stat_result | None
        try:
            self._stat = self.path.stat()
        except OSError:
            self._stat = None

    def iter_frames(self, indices: Iterable[int], width: int, height: int) -> Iterator[tuple[int, np.ndarray]]:
        wanted = iter(sorted(set(int(i) for i in indices)))
        nxt = next(wanted, None)
        self.decoded_until = None
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise fail(self.path, "OpenCV cannot open this video any more", "check the file was not moved or changed")
        try:
            i = 0
            while nxt is not None:
                if not cap.grab():
                    self.decoded_until = i
                    note(f"{self.path}: decoding stopped at frame {i} of {self.times_s.size} "
                         f"(t = {self.times_s[min(i, self.times_s.size - 1)]:.3f} s); the file is truncated or "
                         "damaged; later pairs are skipped. Re-copy the file, or re-encode it with ffmpeg")
                    return
                if i == nxt:
                    ok, bgr = cap.retrieve()
                    if not ok or bgr is None:
                        self.decoded_until = i
                        note(f"{self.path}: frame {i} cannot be decoded; later pairs are skipped")
                        return
                    yield i, _to_rgb(bgr, width, height)
                    nxt = next(wanted, None)
                i += 1
        finally:
            cap.release()

    def first_frame(self, width: int, height: int) -> np.ndarray:
        """Frame 0, decoded on its own (no note of a stopped decoding: the error says it)."""
        cap = cv2.VideoCapture(str(self.path))
        try:
            ok, bgr = cap.read() if cap.isOpened() else (False, None)
        finally:
            cap.release()
        if not ok or bgr is None:
            raise fail(self.path, f"its first frame cannot be decoded, though the container lists "
                       f"{self.times_s.size} frames (damaged or truncated)",
                       "check it plays; re-copy it, or re-encode it: ffmpeg -i IN -c:v libx264 OUT.mp4")
        return _to_rgb(bgr, width, height)

    def info(self) -> dict[str, Any]:
        st = self._stat
        return {"video": str(self.path), "frames": int(self.times_s.size), "size": list(self.size),
                "timing": self.timing, "bytes": st.st_size if st else None, "mtime": st.st_mtime if st else None}


class ImageFrames(FrameSource):
    """A folder of images (anything OpenCV reads) listed with their times in a CSV (``t_s,file``).

    ``at_rate`` lists a folder without a times file instead: its images in name order, at a
    frame rate the user gives (``hmbench predict FOLDER --fps N``).
    """

    def __init__(self, times_csv: str | Path, folder: str | Path, named_by: str = '"frames" in recording.json'):
        self.path = Path(times_csv)
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise fail(self.folder, "image folder not found", f"create it, or correct {named_by}")
        t, files, line = read_frames(self.path, named_by)
        self._open(t, files, line)

    @classmethod
    def at_rate(cls, folder: str | Path, fps: float) -> ImageFrames:
        """Every image file in ``folder`` (``IMAGE_SUFFIXES``), in name order, ``1 / fps`` s apart."""
        self = cls.__new__(cls)
        self.path = self.folder = Path(folder)
        files = sorted(f.name for f in self.folder.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file())
        if not (np.isfinite(fps) and fps > 0):
            raise fail(self.folder, f"--fps {fps:g} is not a frame rate", "give frames per second, e.g. --fps 30")
        self._open(np.arange(len(files)) / float(fps), files, None)
        return self

    def _open(self, t: np.ndarray, files: Iterable[str], line: np.ndarray | None) -> None:
        """Times (N,) s, file names relative to ``folder`` and their CSV lines (None: no CSV)."""
        if t.size < 2:
            raise fail(self.path, f"lists {t.size} frame(s); a pair needs at least two",
                       "list every frame, one per row")
        self.times_s = t
        self.files = [self.folder / f for f in files]
        self.lines = line
        missing = [k for k, f in enumerate(self.files) if not f.is_file()]
        if missing:
            k = missing[0]
            raise fail(self.path, f"{len(missing)} listed image(s) do not exist, the first {self.files[k]}",
                       f"check the file names, relative to {self.folder}", line=self._line(k))
        first = self._read(0)
        self.size = (first.shape[1], first.shape[0])
        self._bytes = int(sum(f.stat().st_size for f in self.files))

    def _line(self, k: int) -> int | None:
        return None if self.lines is None else int(self.lines[k])

    def _read(self, k: int) -> np.ndarray:
        bgr = cv2.imread(str(self.files[k]), cv2.IMREAD_COLOR)
        if bgr is None:
            raise fail(self.path, f"image {self.files[k]} cannot be read (not an image, or damaged)",
                       "replace it, or delete its row (its pairs are then skipped)", line=self._line(k))
        return bgr

    def iter_frames(self, indices: Iterable[int], width: int, height: int) -> Iterator[tuple[int, np.ndarray]]:
        self.decoded_until = None
        for k in sorted(set(int(i) for i in indices)):
            bgr = self._read(k)
            if (bgr.shape[1], bgr.shape[0]) != self.size:
                raise fail(self.path, f"image {self.files[k]} is {bgr.shape[1]}x{bgr.shape[0]}, but {self.files[0]} is "
                           f"{self.size[0]}x{self.size[1]}; one recording needs one frame size",
                           "resize all frames to one size (the intrinsics assume it), or split the recording",
                           line=self._line(k))
            yield k, _to_rgb(bgr, width, height)

    def info(self) -> dict[str, Any]:
        return {"frames_csv": str(self.path) if self.lines is not None else None, "folder": str(self.folder),
                "frames": int(self.times_s.size), "size": list(self.size), "bytes": self._bytes,
                **({"fps": float(1.0 / (self.times_s[1] - self.times_s[0]))} if self.lines is None else {})}
