"""One Aria camera stream as a frame source: decoded by index, rectified, resized, RGB.

A VRS file indexes every record, so a frame is read by its index without decoding the ones
before it: a shard of a distributed run reads only its own frames.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hmbench_datasets.aria.library import open_vrs
from hmbench_datasets.aria.rectify import Rectifier
from hmbench_datasets.aria.streams import stream_labels
from hmbench_datasets.recording.frames import FrameSource
from hmbench_datasets.recording.problems import fail, note


class AriaFrames(FrameSource):
    """The frames of one camera stream of a VRS file, on the rectified pinhole.

    Attributes:
        path: the VRS file.
        label: the camera's sensor label (``camera-rgb``).
        stream: its stream id as text (``214-1``).
        times_s: (N,) float64 capture times on the device clock, seconds.
        size: (width, height) of the rectified frames.
        rectify: the fisheye-to-pinhole resampling.
    """

    def __init__(self, path: Path, provider: Any, stream: Any, label: str, times_s: np.ndarray,
                 rectify: Rectifier) -> None:
        self.path = Path(path)
        self._provider = provider
        self._stream = stream
        self.stream = str(stream)
        self.label = label
        self.times_s = np.asarray(times_s, dtype=np.float64)
        self.rectify = rectify
        self.size = (rectify.camera.width, rectify.camera.height)
        st = self.path.stat()
        self._stat = (st.st_size, st.st_mtime)

    def __getstate__(self) -> dict[str, Any]:
        # The library's provider does not pickle; a copy opens the file again when it reads.
        state = dict(self.__dict__)
        state["_provider"] = None
        state["_stream"] = None
        return state

    def _open(self) -> Any:
        if self._provider is None:
            self._provider = open_vrs(self.path)
            self._stream = stream_labels(self._provider).get(self.label)
            if self._stream is None:
                raise fail(self.path, f"its {self.label} stream is gone", "check the file was not replaced")
        return self._provider

    def read(self, index: int) -> np.ndarray | None:
        """(h, w) or (h, w, 3) uint8 frame ``index`` as stored (fisheye), or None when it cannot be decoded."""
        provider = self._open()
        image, _record = provider.get_image_data_by_index(self._stream, int(index))
        if not image.is_valid():
            return None
        pixels = image.to_numpy_array()
        return pixels if pixels.size else None

    def iter_frames(self, indices: Iterable[int], width: int, height: int) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(index, (height, width, 3) uint8 RGB)``, rectified, for the sorted ``indices``.

        Grey SLAM frames are repeated into three channels. A frame that cannot be decoded
        ends the stream (its pairs and the later ones are counted as truncated).
        """
        self.decoded_until = None
        for k in sorted(set(int(i) for i in indices)):
            pixels = self.read(k)
            if pixels is None:
                self.decoded_until = k
                note(f"{self.path}: frame {k} of {self.label} cannot be decoded; later pairs are skipped. "
                     "Re-download the file if it was cut short")
                return
            upright = self.rectify(pixels)
            if (upright.shape[1], upright.shape[0]) != (width, height):
                interp = cv2.INTER_AREA if (upright.shape[1] > width or upright.shape[0] > height) else cv2.INTER_LINEAR
                upright = cv2.resize(upright, (width, height), interpolation=interp)
            if upright.ndim == 2:
                upright = np.repeat(upright[:, :, None], 3, axis=2)
            yield k, np.ascontiguousarray(upright[:, :, :3])

    def first_frame(self, width: int, height: int) -> np.ndarray:
        """Frame 0, rectified (``FrameSource.first_frame``), without the note of a stream that stops."""
        if self.read(0) is None:
            raise fail(self.path, f"the first frame of {self.label} cannot be decoded",
                       "re-download the file if it was cut short; check it opens in projectaria-tools")
        return next(iter(self.iter_frames([0], width, height)))[1]

    def info(self) -> dict[str, Any]:
        """The file, the stream and the pinhole (for the dataset's fingerprint)."""
        return {"vrs": str(self.path), "stream": self.stream, "camera_label": self.label,
                "frames": int(self.times_s.size), "size": list(self.size), "bytes": self._stat[0],
                "mtime": self._stat[1], **self.rectify.info()}
