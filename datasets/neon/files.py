"""The files of a Neon native recording folder, by part, checked before the library reads them.

A Neon recording folder holds ``info.json``, ``calibration.bin`` and, per part N of a
recording that was split (the Companion app starts a new part after a pause or a reconnect):

- ``Neon Scene Camera v1 psN.mp4`` and ``.time``: the scene video and one little-endian int64
  nanosecond timestamp per frame;
- ``extimu psN.raw`` and ``.time`` (``imu psN.raw`` in newer formats): IMU packets, each a
  little-endian uint16 length and a protobuf message, and one timestamp per packet.

The library (pupil-labs-neon-recording) skips a part silently when one of its files is
missing, and fails deep inside numpy when one is cut short; the checks here name the file and
the fix first. Frames and IMU share the Companion's clock.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hmbench_datasets.recording.problems import fail, warn

SCENE = "Neon Scene Camera v1"
IMU_NAMES = ("imu", "extimu")
INFO = "info.json"
CALIBRATION = "calibration.bin"
_PART = re.compile(r"^(?P<stem>.+) ps(?P<n>\d+)\.(?P<ext>mp4|time|raw)$")
_FIX_COPY = "copy the recording folder again from the Companion device or Pupil Cloud (native format)"


@dataclass
class Part:
    """The files of one part (None where absent)."""

    number: int
    video: Path | None = None
    video_time: Path | None = None
    imu_raw: Path | None = None
    imu_time: Path | None = None


@dataclass
class ScenePart:
    """A part with its scene video and the video's frame times: what ``scan`` keeps."""

    number: int
    video: Path
    video_time: Path


@dataclass
class NeonFolder:
    """What ``scan`` found: the folder, its calibration and parts, IMU timestamps per part (int64 ns)."""

    path: Path
    calibration: Path
    parts: dict[int, ScenePart] = field(default_factory=dict)
    imu_times_ns: dict[int, np.ndarray] = field(default_factory=dict)
    imu_files: list[Path] = field(default_factory=list)


def is_neon_folder(path: Path) -> bool:
    """True for a folder with ``info.json`` and a Neon scene video or IMU file (cheap: names only)."""
    if not (path.is_dir() and (path / INFO).is_file()):
        return False
    return any(_PART.match(p.name) and (p.name.startswith(SCENE) or p.name.startswith(IMU_NAMES))
               for p in path.iterdir())


def read_times(path: Path) -> np.ndarray:
    """(N,) int64 nanosecond timestamps of a ``.time`` file.

    Raises:
        HmbenchError: the file is empty, cut inside a timestamp, or its times go backwards.
    """
    size = path.stat().st_size
    if size == 0 or size % 8:
        raise fail(path, f"is {size} bytes, not a whole number of 8-byte timestamps (cut short or damaged)",
                   _FIX_COPY)
    t = np.fromfile(path, dtype="<i8")
    if np.any(np.diff(t) < 0):
        k = int(np.argmax(np.diff(t) < 0))
        raise fail(path, f"its timestamps go backwards at entry {k + 1} of {t.size} (damaged)", _FIX_COPY)
    return t


def count_packets(path: Path) -> int:
    """How many length-prefixed packets an IMU ``.raw`` file holds.

    Raises:
        HmbenchError: the file is empty or its last packet is cut short.
    """
    data = path.read_bytes()
    offset = count = 0
    while offset + 2 <= len(data):
        offset += 2 + int.from_bytes(data[offset:offset + 2], "little")
        count += 1
    if not data or offset != len(data):
        raise fail(path, f"its IMU packets do not fill the file ({len(data)} bytes; the last packet is cut short)",
                   _FIX_COPY)
    return count


def scan(folder: Path) -> NeonFolder:
    """The parts of a Neon folder, with every file a part needs checked.

    Parts with IMU data but no scene video are warned about and skipped (their video was
    not copied, or the scene camera was off).

    Raises:
        HmbenchError: not a Neon folder, no calibration, a part whose video lacks its
            ``.time`` (or the reverse), an IMU file without its partner, a cut or damaged
            ``.time`` or ``.raw`` file, packets and timestamps that do not pair up, no IMU or
            no scene video at all.
    """
    if not (folder / INFO).is_file():
        raise fail(folder, f"has no {INFO}, so it is not a Neon native recording folder",
                   "give the folder of one Neon recording in native format (or a folder of them)")
    calibration = folder / CALIBRATION
    if not calibration.is_file():
        raise fail(calibration, "not found: the scene camera's intrinsics are in it", _FIX_COPY)
    parts: dict[int, Part] = {}
    for p in sorted(folder.iterdir()):
        m = _PART.match(p.name)
        if not m:
            continue
        stem, ext, n = m["stem"], m["ext"], int(m["n"])
        part = parts.setdefault(n, Part(n))
        if stem == SCENE:
            if ext == "mp4":
                part.video = p
            elif ext == "time":
                part.video_time = p
        elif stem in IMU_NAMES and ext in ("raw", "time"):
            if part.imu_raw is not None and ext == "raw" or part.imu_time is not None and ext == "time":
                continue  # both imu and extimu: the library reads imu first
            setattr(part, "imu_raw" if ext == "raw" else "imu_time", p)
    out = NeonFolder(folder, calibration)
    for n, part in sorted(parts.items()):
        _check_imu(part, out)
        if part.video is None:
            if part.video_time is not None:
                if part.imu_raw is None:
                    warn(part.video_time, "has no scene video beside it", "that part is skipped")
            elif part.imu_raw is not None:
                warn(folder, f"part {n} has IMU data ({part.imu_raw.name}) but no scene video", "that part is skipped")
            continue
        if part.video_time is None:
            raise fail(part.video.with_suffix(".time"), "not found: the frame times of "
                       f"{part.video.name} are in it", _FIX_COPY)
        out.parts[n] = ScenePart(n, part.video, part.video_time)
    if not out.imu_times_ns:
        raise fail(folder, "has no IMU files (extimu psN.raw and .time), so no truth",
                   "export the recording with its IMU data (native format)")
    if not out.parts:
        raise fail(folder, f"has no scene video ({SCENE} psN.mp4 with its .time)",
                   "copy the scene video with the recording")
    return out


def _check_imu(part: Part, out: NeonFolder) -> None:
    raw, time = part.imu_raw, part.imu_time
    if time is None:
        if raw is not None:
            raise fail(raw.with_suffix(".time"), f"not found: {raw.name} needs it", _FIX_COPY)
        return
    if raw is None:
        raise fail(time.with_suffix(".raw"), f"not found: {time.name} needs it", _FIX_COPY)
    t = read_times(time)
    # The older extimu format is length-prefixed protobuf; the newer imu format is checked by
    # the library's reader (``recording.read_gyro`` compares its count with the timestamps).
    packets = count_packets(raw) if raw.name.startswith("extimu") else t.size
    if packets != t.size:
        raise fail(raw, f"holds {packets} IMU packets but {time.name} has {t.size} timestamps", _FIX_COPY)
    out.imu_times_ns[part.number] = t
    out.imu_files.append(raw)
